"""Hostile property test: ``bench score`` on real recordings with random damage.

Copies of the two base recordings (tests/reliability/conftest.py: amplitude_step,
scored PASS and FAIL) get one to four random kinds of damage: bits flipped in a
chunk, a chunk header, a message index, an attachment, a digit of a limit of the
attached spec (issue 12 case 5) or of a scale of its DBC, a metadata record or one
of its digits,
the summary, the footer or anywhere; the file cut anywhere; a record inserted (a
copy of one of its own records, or a random one) at a record boundary or at any
byte; bytes appended; the data-section CRC zeroed (a recording from before the
recorder wrote it, so only the other checks remain). ``bench score --json`` runs
in-process (click's CliRunner) on each, and the invariants are:

* no traceback, and the exit code is one of README's (0 pass, 1 fail, 2 bad input,
  3 broken or inconclusive); a refusal (2) is one ``error:`` line;
* the input is unchanged (its SHA-256 before and after);
* the verdict is the undamaged recording's, with the same values, or ERROR: never
  another PASS, FAIL or INCONCLUSIVE.

``BENCH_HOSTILE_EXAMPLES`` sets the number of examples (default 40, the CI run; the
long run in docs/reliability.md used 2,000).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import mcap_damage as dmg
from click.testing import CliRunner
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from bench.cli import cli
from bench.exit_codes import ExitCode

EXAMPLES = int(os.environ.get("BENCH_HOSTILE_EXAMPLES", "40"))
HOSTILE = settings(max_examples=EXAMPLES, deadline=None, database=None,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
# the digits that decide these verdicts are drawn more often (x3): a limit or uncertainty
# of the recorded procedure in the attached spec (issue 12 case 5: 0.5 s -> 0.1 s), the
# scale or offset of the force and the commanded amplitude in the attached DBC
REGIONS = ("chunk", "chunk-header", "message-index", "attachment", "spec-limits",
           "spec-limits", "spec-limits", "dbc-scales", "dbc-scales", "dbc-scales", "metadata",
           "metadata-digits", "summary", "footer", "anywhere")
DIGITS = frozenset(b"0123456789")
SPEC_LIMIT_LINES = re.compile(rb"^(?:limit|uncertainty) = [^\n]*", re.MULTILINE)
SCORED_SECTION = re.compile(  # the base recordings' one procedure (conftest.py)
    rb"^\[procedures\.amplitude_step\.measurements\..*?(?=^\[procedures\.(?!amplitude_step))",
    re.MULTILINE | re.DOTALL)
DBC_SCALES = re.compile(rb"^ SG_ (?:Force|Amplitude) [^\n]*?(\([^)\n]*\))", re.MULTILINE)
positions = st.integers(min_value=0, max_value=2**31)
fractions = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)
flip = st.tuples(st.just("flip"), st.sampled_from(REGIONS), positions, st.integers(0, 7),
                 st.integers(1, 3))
cut = st.tuples(st.just("cut"), fractions)
inject = st.tuples(st.just("inject"), st.sampled_from(("copy", "random")), positions,
                   st.booleans(), positions, st.integers(0, 0xFF), st.binary(max_size=64))
append = st.tuples(st.just("append"), st.binary(min_size=1, max_size=32))
older = st.just(("older",))  # the data-section CRC 0, as a recording from before it
damages = st.lists(st.one_of(flip, flip, flip, cut, inject, append, older), min_size=1,
                   max_size=4)
EXIT_OF = {"PASS": ExitCode.PASS, "FAIL": ExitCode.FAIL, "INCONCLUSIVE": ExitCode.ERROR,
           "ERROR": ExitCode.ERROR}
_undamaged: dict[Path, dict[str, Any]] = {}


def _digits(blob: bytes, spans: list[tuple[int, int]], pattern: re.Pattern[bytes] | None = None
            ) -> list[tuple[int, int]]:
    """One-byte ranges of the ASCII digits in ``spans`` (in ``pattern``'s last group)."""
    if pattern is not None:
        spans = [m.span(m.lastindex or 0) for a, b in spans for m in pattern.finditer(blob, a, b)]
    return [(i, i + 1) for a, b in spans for i in range(a, b) if blob[i] in DIGITS]


def _bodies(records: list[dmg.Record]) -> list[tuple[int, int]]:
    return [(r.body, r.end) for r in records]


def _named_attachments(blob: bytes, prefix: str) -> list[dmg.Record]:
    out = []
    for r in dmg.of_kind(blob, dmg.ATTACHMENT):
        length = int.from_bytes(blob[r.body + 16: r.body + 20], "little")
        if blob[r.body + 20: r.body + 20 + length].startswith(prefix.encode()):
            out.append(r)
    return out


def _ranges(blob: bytes, region: str) -> list[tuple[int, int]]:
    recs = list(dmg.records(blob))
    data_end = next((r for r in recs if r.opcode == dmg.DATA_END), None)
    footer = next((r for r in recs if r.opcode == dmg.FOOTER), None)
    metadata = [r for r in recs
                if r.opcode == dmg.METADATA and (data_end is None or r.start < data_end.start)]
    if region == "chunk":
        return [(r.body, r.end) for r in recs if r.opcode == dmg.CHUNK]
    if region == "chunk-header":
        return [(r.start, r.body + 40) for r in recs if r.opcode == dmg.CHUNK]
    if region == "message-index":
        return [(r.start, r.end) for r in recs if r.opcode == dmg.MESSAGE_INDEX]
    if region == "attachment":
        return [(r.start, r.end) for r in recs if r.opcode == dmg.ATTACHMENT]
    if region == "spec-limits":
        sections = [m.span() for a, b in _bodies(_named_attachments(blob, "spec/"))
                    for m in SCORED_SECTION.finditer(blob, a, b)]
        return _digits(blob, sections, SPEC_LIMIT_LINES)
    if region == "dbc-scales":
        return _digits(blob, _bodies(_named_attachments(blob, "actuator.dbc")), DBC_SCALES)
    if region == "metadata":
        return [(r.start, r.end) for r in metadata]
    if region == "metadata-digits":
        return _digits(blob, _bodies(metadata))
    if region == "summary" and data_end is not None and footer is not None:
        return [(data_end.end, footer.start)]
    if region == "footer" and footer is not None:
        return [(footer.start, len(blob))]
    return [(0, len(blob))]


def _at(ranges: list[tuple[int, int]], index: int) -> int:
    total = sum(b - a for a, b in ranges)
    k = index % total
    for a, b in ranges:
        if k < b - a:
            return a + k
        k -= b - a
    raise AssertionError("unreachable")


def apply(blob: bytes, op: tuple[Any, ...]) -> bytes:
    kind = op[0]
    if kind == "flip" and not blob:
        return blob
    if kind == "flip":
        _, region, where, bit, count = op
        ranges = [(a, b) for a, b in _ranges(blob, region) if b > a] or [(0, len(blob))]
        if region in ("spec-limits", "dbc-scales", "metadata-digits"):
            bit, count = bit % 3, 1  # '5' ^ 4 = '1', '0' ^ 1 = '1', ...: another digit
        out = bytearray(blob)
        for i in range(count):  # neighbouring bytes: a burst
            pos = min(_at(ranges, where) + i, len(out) - 1)
            out[pos] ^= 1 << bit
        return bytes(out)
    if kind == "cut":
        return blob[: int(op[1] * len(blob))]
    if kind == "append":
        return blob + op[1]
    if kind == "older":
        ends = dmg.of_kind(blob, dmg.DATA_END)
        return dmg.without_data_crc(blob) if len(ends) == 1 else blob
    _, source, where, at_boundary, which, opcode, body = op
    recs = list(dmg.records(blob))
    if source == "copy" and recs:
        r = recs[which % len(recs)]
        record = blob[r.start: r.end]
    else:
        record = bytes([opcode]) + len(body).to_bytes(8, "little") + body
    pos = recs[where % len(recs)].start if at_boundary and recs else where % (len(blob) + 1)
    return blob[:pos] + record + blob[pos:]


def _score(path: Path) -> tuple[int, dict[str, Any] | None, str]:
    result = CliRunner().invoke(cli, ["score", str(path), "--json"])
    assert "Traceback" not in result.output, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), \
        repr(result.exception)
    out = result.stdout.strip()
    return result.exit_code, (json.loads(out) if out else None), result.stderr


def _values(record: dict[str, Any]) -> list[tuple[str, str, str, Any]]:
    return [(p["name"], m["name"], m["outcome"], m["value"])
            for p in record["procedures"] for m in p["measurements"]]


def undamaged(path: Path) -> dict[str, Any]:
    if path not in _undamaged:
        code, record, err = _score(path)
        assert code in (ExitCode.PASS, ExitCode.FAIL) and record is not None, err
        _undamaged[path] = record
    return _undamaged[path]


@HOSTILE
@given(base=st.sampled_from(("pass", "fail")), ops=damages)
def test_damaged_recordings_score_as_the_original_or_error(
        base_recordings: dict[str, Path], base: str, ops: list[tuple[Any, ...]]) -> None:
    source = base_recordings[base]
    original = undamaged(source)
    blob = source.read_bytes()
    for op in ops:
        blob = apply(blob, op)
    if blob == source.read_bytes():
        return  # e.g. the same bit flipped twice
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "damaged.mcap"
        path.write_bytes(blob)
        before = hashlib.sha256(blob).hexdigest()
        code, record, err = _score(path)
        assert hashlib.sha256(path.read_bytes()).hexdigest() == before, "input modified"
        assert sorted(p.name for p in Path(folder).iterdir()) == ["damaged.mcap"]
    event(f"exit {code}")
    assert code in (ExitCode.PASS, ExitCode.FAIL, ExitCode.USAGE, ExitCode.ERROR), err
    if code == ExitCode.USAGE:
        assert record is None
        assert len([li for li in err.splitlines() if li.startswith("error:")]) == 1, err
        return
    assert record is not None, err
    outcome = record["outcome"]
    assert code == EXIT_OF[outcome], (code, outcome)
    assert outcome in (original["outcome"], "ERROR"), (ops, outcome, record["reason"], err)
    if outcome == original["outcome"]:  # judged: exactly the undamaged values
        assert _values(record) == _values(original), (ops, err)
