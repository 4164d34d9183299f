"""Integrity checks of a recording's metadata against its attachments.

The byte-level checks (CRCs, sizes, the summary) are the scan's
(:mod:`bench.recording.scan`). These check what the recorder wrote about the run
against what it attached, so a changed spec, a changed override or changed
virtual-actuator parameters cannot pass for the recorded ones:

* the ``spec`` record's ``hash`` is the hash of the attached spec file and the
  recorded overrides (:func:`procedures.spec_records.spec_hash`);
* the ``virtual_actuator`` record's ``parameter_hash`` is the hash of its recorded
  ``parameters`` (:func:`virtual_hw.parameters.parameter_hash_of`);
* no two attachments share a name (which one would be used?);
* a recording written by ``bench recover`` from a damaged one keeps its source's
  problems (the ``recovered`` record's ``integrity_problems``).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections import Counter
from collections.abc import Mapping, Sequence

from procedures.spec_records import spec_hash
from virtual_hw.parameters import parameter_hash_of

SPEC_ATTACHMENT_PREFIX = "spec/"  # bench/campaign_run.py attaches the spec file under it
SPEC_METADATA = "spec"
VIRTUAL_METADATA = "virtual_actuator"
RECOVERED_METADATA = "recovered"
RECOVERED_PROBLEMS_KEY = "integrity_problems"


def metadata_problems(metadata: Mapping[str, Mapping[str, str]],
                      attachments: Sequence[tuple[str, bytes]]) -> list[str]:
    """The integrity problems of the recorded metadata (empty: consistent).

    ``attachments`` are the readable ones (those that passed their CRC) as (name, data)
    in file order; a spec hash recorded without a spec attachment cannot be checked.
    """
    problems = [f"{n} attachments are named {name!r}: expected each name once"
                for name, n in Counter(name for name, _ in attachments).items() if n > 1]
    problems += _spec_problems(metadata.get(SPEC_METADATA), attachments)
    problems += _parameter_problems(metadata.get(VIRTUAL_METADATA))
    for name, record in metadata.items():  # "recovered", "recovered#2" (recovered twice)
        if name.split("#")[0] == RECOVERED_METADATA:
            problems += _recovered_problems(record.get(RECOVERED_PROBLEMS_KEY, ""))
    return problems


def _recovered_problems(text: str) -> list[str]:
    if not text:
        return []
    try:
        listed = json.loads(text)
    except ValueError:
        listed = [text]
    if not isinstance(listed, list):
        listed = [listed]
    return [f"recovered from a damaged recording: {item}" for item in listed]


def _spec_problems(record: Mapping[str, str] | None,
                   attachments: Sequence[tuple[str, bytes]]) -> list[str]:
    recorded = (record or {}).get("hash", "")
    if not recorded:
        return []
    specs = [(n, d) for n, d in attachments if n.startswith(SPEC_ATTACHMENT_PREFIX)]
    if not specs:  # nothing to check against (a damaged one is a problem of its own; the
        return []  # pytest plugin records the hash of the spec without attaching it)
    overrides = _overrides((record or {}).get("overrides", ""))
    if overrides is None:
        return [f"the spec metadata's overrides are not a JSON object of numbers: "
                f"{(record or {}).get('overrides', '')[:80]!r}"]
    name, data = specs[0]
    actual = spec_hash(hashlib.sha256(data).hexdigest(), overrides)
    if actual != recorded:
        return [f"the recorded spec hash does not match the attached spec: expected "
                f"{recorded[:12]}... (the spec metadata), but {name} and the recorded "
                f"overrides give {actual[:12]}..."]
    return []


def _overrides(text: str) -> dict[str, float] | None:
    if not text:
        return {}
    try:
        value = json.loads(text)
    except ValueError:
        return None
    if not isinstance(value, dict):
        return None
    for v in value.values():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return None
    return {str(k): v for k, v in value.items()}


def _parameter_problems(record: Mapping[str, str] | None) -> list[str]:
    if not record:
        return []
    recorded, text = record.get("parameter_hash", ""), record.get("parameters", "")
    if not recorded or not text:
        return []
    try:
        expected = int(recorded, 16)
        plain = json.loads(text)
    except ValueError:
        return [f"the virtual_actuator metadata is unreadable (parameter_hash {recorded!r} "
                f"or its parameters are not valid)"]
    if not isinstance(plain, dict):
        return ["the virtual_actuator metadata's parameters are not a JSON object"]
    actual = parameter_hash_of(plain)
    if actual != expected:
        return [f"the recorded virtual-actuator parameter hash does not match its "
                f"parameters: expected {recorded} (the virtual_actuator metadata), but the "
                f"recorded parameters give {actual:08x}"]
    return []
