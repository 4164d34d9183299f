"""Outputs never lose or overwrite evidence (issue 12: items 1, 3, 4, 13, 14, 16).

Everything through the real commands: ``bench run`` as subprocesses (four at once into
one directory; one under RLIMIT_FSIZE so its disk is "full"), and ``bench export``,
``compare``, ``recover``, ``report`` and ``plot`` through the click group on a real
lockstep recording. An input's SHA-256 is compared before and after every refusal.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import resource
import signal
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from rel_support import bench_run, sha256

from bench.campaign import recording_name
from bench.cli import cli
from bench.exit_codes import ExitCode
from bench.output_files import MAX_NAME_BYTES, claim_new_file
from bench.recording.reader import Recording
from drivers.protocol import Strategy

PROCEDURE = ("--procedure", "phase_step")


def cli_run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, list(args))
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One real lockstep recording (phase_step), with its JSON run record beside it."""
    out = tmp_path_factory.mktemp("evidence")
    proc = bench_run(out, *PROCEDURE)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    return next(out.glob("*.mcap"))


def _one_error_line(err: str) -> None:
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err, err


# -- item 1: concurrent runs into one --out ---------------------------------------------
def _claim(directory: str, start: object, out: object) -> None:
    start.wait()  # type: ignore[attr-defined]
    paths = [claim_new_file(directory, "20250101T000000Z_sn1_cross-coupled_r0", ".mcap")
             for _ in range(25)]
    out.put([str(p) for p in paths])  # type: ignore[attr-defined]


def test_processes_claiming_one_name_at_once_each_get_their_own_file(tmp_path: Path) -> None:
    context = multiprocessing.get_context("spawn")
    start, results = context.Event(), context.Queue()
    workers = [context.Process(target=_claim, args=(str(tmp_path), start, results))
               for _ in range(6)]
    for worker in workers:
        worker.start()
    start.set()
    claimed = [path for _ in workers for path in results.get(timeout=60)]
    for worker in workers:
        worker.join(60)
    assert len(claimed) == 150 and len(set(claimed)) == 150  # never one file twice
    assert len(list(tmp_path.iterdir())) == 150


def test_four_runs_at_once_into_one_directory_give_four_recordings(tmp_path: Path) -> None:
    procs = [bench_run(tmp_path, *PROCEDURE) for _ in range(4)]
    errors = [p.communicate(timeout=900)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0, 0], errors
    recordings = sorted(tmp_path.glob("*.mcap"))
    records = [json.loads(p.read_text()) for p in sorted(tmp_path.glob("*.json"))]
    assert len(recordings) == 4 and len(records) == 4
    assert sorted(Path(r["recording"]["path"]).name for r in records) == \
        [p.name for p in recordings]  # each run record names its own recording
    logged = [line.split("-> ")[1] for err in errors for line in err.splitlines()
              if "-> " in line]
    assert len(set(logged)) == 4  # no two runs logged the same file
    for path in recordings:
        with Recording.open(path) as rec:
            assert not rec.truncated and rec.warnings == [] and rec.frame_count > 10_000
            assert len(rec.events("run_start")) == 1  # one run per file


# -- item 3: an output equal to (or linked to) an input ----------------------------------
@pytest.mark.parametrize("case", ["export-blf", "export-asc-symlink", "compare", "recover-same",
                                  "recover-hardlink", "report-spec", "plot-same"])
def test_no_command_writes_over_one_of_its_inputs(case: str, recording: Path,
                                                  tmp_path: Path) -> None:
    copy = tmp_path / "X.mcap"
    copy.write_bytes(recording.read_bytes())
    spec = tmp_path / "spec.toml"
    spec.write_bytes((Path(__file__).parents[2] / "procedures" / "table4.toml").read_bytes())
    link = tmp_path / "link.asc"
    if case == "export-asc-symlink":
        link.symlink_to(copy)
    if case == "recover-hardlink":
        os.link(copy, tmp_path / "hard.mcap")
    args = {
        "export-blf": ["export", str(copy), "--format", "blf", "-o", str(copy), "--force"],
        "export-asc-symlink": ["export", str(copy), "--format", "asc", "-o", str(link),
                               "--force"],
        "compare": ["compare", str(copy), "-c", str(copy), "-o", str(copy), "--force"],
        "recover-same": ["recover", str(copy), "-o", str(copy), "--force"],
        "recover-hardlink": ["recover", str(copy), "-o", str(tmp_path / "hard.mcap"),
                             "--force"],
        "report-spec": ["report", str(copy), "--spec", str(spec), "-f", "md", "-o",
                        str(tmp_path), "--force"],
        "plot-same": ["plot", str(copy), "-o", str(tmp_path / "X.png"), "--force"],
    }[case]
    if case == "report-spec":  # the md report named like the spec: <stem>.md is the spec
        spec.rename(tmp_path / "X.md")
        args[args.index(str(spec))] = str(tmp_path / "X.md")
        spec = tmp_path / "X.md"
    if case == "plot-same":
        os.link(copy, tmp_path / "X.png")  # the plot's name is a hard link of the recording
    before = {p: sha256(p) for p in (copy, spec)}
    code, _, err = cli_run(*args)
    assert code == ExitCode.USAGE, err
    _one_error_line(err)
    assert "expected an output path other than the input" in err
    assert {p: sha256(p) for p in (copy, spec)} == before
    assert not [p for p in tmp_path.iterdir() if ".partial" in p.name]  # no temporary left


def test_an_existing_output_is_replaced_only_with_force(recording: Path, tmp_path: Path) -> None:
    target = tmp_path / "out.blf"
    target.write_bytes(b"someone else's evidence")
    code, _, err = cli_run("export", str(recording), "--format", "blf", "-o", str(target))
    assert code == ExitCode.USAGE and "exists (--force replaces it)" in err
    _one_error_line(err)
    assert target.read_bytes() == b"someone else's evidence"
    code, out, err = cli_run("export", str(recording), "--format", "blf", "-o", str(target),
                             "--force")
    assert code == 0, err
    assert target.read_bytes()[:4] == b"LOGG" and "wrote" in out  # python-can's BLF
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.blf"]
    fixed = tmp_path / "fixed.mcap"
    fixed.write_bytes(b"keep")
    code, _, err = cli_run("recover", str(recording), "-o", str(fixed))
    assert code == ExitCode.USAGE and fixed.read_bytes() == b"keep"
    reports = tmp_path / "reports"
    code, _, err = cli_run("report", str(recording), "-f", "json,md", "-o", str(reports))
    assert code == 0, err
    first = (reports / f"{recording.stem}.md").read_bytes()
    code, _, err = cli_run("report", str(recording), "-f", "md", "-o", str(reports))
    assert code == ExitCode.USAGE and "exists" in err
    assert (reports / f"{recording.stem}.md").read_bytes() == first
    code, _, err = cli_run("report", str(recording), "-f", "md", "-o", str(reports), "--force")
    assert code == 0, err


# -- item 4: export of a damaged recording ------------------------------------------------
def _first_chunk(path: Path) -> tuple[int, int]:
    """(offset, length) of the recording's first chunk, from its summary."""
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.chunk_indexes
    first = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    return first.chunk_start_offset, first.chunk_length


def test_export_of_a_damaged_recording_warns_and_counts_what_it_skipped(
        recording: Path, tmp_path: Path) -> None:
    data = recording.read_bytes()
    with Recording.open(recording) as rec:
        total = rec.frame_count
    start, length = _first_chunk(recording)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: start + length // 2])  # truncated inside the first chunk
    code, out, err = cli_run("export", str(cut), "--format", "blf", "-o",
                             str(tmp_path / "cut.blf"))
    assert code == 0, err
    assert "warning: recording cut.mcap is truncated" in err
    assert "frames after the damage are missing" in err  # no summary: the count is unknown
    cut_written = int(out.split()[1])
    assert cut_written < total
    flipped = bytearray(data)
    flipped[start + length // 2] ^= 0x10  # one bit in the middle of a compressed chunk
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(bytes(flipped))
    code, out, err = cli_run("export", str(bad), "--format", "asc", "-o",
                             str(tmp_path / "flip.asc"))
    assert code == 0, err
    assert "warning: damaged: skipped chunk" in err or "warning: damaged: corrupt" in err, err
    written = int(out.split()[1])
    print(f"\ntruncated in its first chunk: exported {cut_written} of {total} frames; one bit "
          f"flipped: {written} of {total}; stderr: {err.strip()}")
    assert written < total
    assert f"skipped {total - written} frame(s) of the {total} its summary states" in err


# -- item 13: one clear line instead of a traceback ----------------------------------------
def test_plot_to_a_name_matplotlib_cannot_write_is_one_line(recording: Path,
                                                            tmp_path: Path) -> None:
    code, _, err = cli_run("plot", str(recording), "-o", str(tmp_path / "x.txt"))
    assert code == ExitCode.USAGE and "expected an image file name ending in" in err
    assert "'.txt'" in err
    _one_error_line(err)
    assert list(tmp_path.iterdir()) == []


def test_recover_onto_a_symlink_loop_is_one_line(recording: Path, tmp_path: Path) -> None:
    loop_a, loop_b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    loop_a.symlink_to(loop_b)
    loop_b.symlink_to(loop_a)
    for extra in ((), ("--force",)):
        code, _, err = cli_run("recover", str(recording), "-o", str(loop_a), *extra)
        assert code == ExitCode.USAGE, err
        _one_error_line(err)
        assert "loop of symbolic links" in err or "exists" in err


# -- item 14: a full disk --------------------------------------------------------------------
def _limit_file_size(limit: int) -> None:  # runs in the child before exec
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG from write() instead of a kill
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


@pytest.mark.skipif(sys.platform == "win32", reason="needs RLIMIT_FSIZE (POSIX)")
def test_a_full_disk_stops_the_run_keeps_what_was_written_and_exits_3(
        recording: Path, tmp_path: Path) -> None:
    """RLIMIT_FSIZE makes every write past 300 kB fail (EFBIG) in the bench and its
    recorder worker: the real writer path meets a full disk partway through a realtime
    phase_step (its recording is about 950 kB; in realtime the recorder writes a chunk
    every second, so the failure comes while the drive is still running)."""
    limit = 300_000
    proc = bench_run(tmp_path, *PROCEDURE, "--clock", "realtime",
                     preexec_fn=lambda: _limit_file_size(limit))
    _, err = proc.communicate(timeout=600)
    print(f"\nfull disk at {limit} bytes: exit {proc.returncode}; {err.strip()[-600:]}")
    assert proc.returncode == ExitCode.ERROR, err
    assert "Traceback" not in err and "nothing was run" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: recording ") and "File too large" in last
    assert "the run was stopped there, at drive time" in last and "nothing was scored" in last
    assert "disabling the drive" in err  # the safe stop ran
    path = next(tmp_path.glob("*.mcap"))
    assert path.stat().st_size == limit  # everything that could be written is kept
    stopped_s = float(last.split("at drive time ")[1].split(" s")[0])
    with Recording.open(path) as rec:
        assert rec.truncated and rec.frame_count > 1000  # readable up to its last chunk
    assert not list(tmp_path.glob("*.json"))  # nothing scored from a broken recording
    with Recording.open(recording) as full:  # the same procedure, with room on the disk
        end_s = max(e.drive_time_us or 0 for e in full.events("run_end")) / 1e6
    print(f"stopped at drive time {stopped_s:.3f} s (a full run ends at {end_s:.3f} s)")
    assert stopped_s < end_s - 1.0  # stopped at the failure, not after the procedure


# -- item 16: a long serial -----------------------------------------------------------------
def test_a_long_serial_gives_a_file_name_that_fits_and_names_stay_distinct() -> None:
    from datetime import UTC, datetime

    started = datetime(2025, 1, 1, tzinfo=UTC)
    long_a, long_b = "A" * 299 + "1", "A" * 299 + "2"
    name_a = recording_name(started, long_a, Strategy.CROSS_COUPLED, 0)
    name_b = recording_name(started, long_b, Strategy.CROSS_COUPLED, 0)
    assert name_a != name_b
    for name in (name_a, name_b):  # the report names add at most ".junit.xml" - ".mcap"
        assert len(os.fsencode(name)) + len(".junit.xml") - len(".mcap") <= MAX_NAME_BYTES
    assert recording_name(started, "SN-1", Strategy.PARALLEL, 2) == \
        "20250101T000000Z_SN-1_parallel_r2.mcap"  # short serials unchanged


def test_bench_run_with_a_300_character_serial_records_all_of_it(tmp_path: Path) -> None:
    serial = "SN" + "0123456789" * 30
    proc = bench_run(tmp_path, *PROCEDURE, "--dut-serial", serial)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    path = next(tmp_path.glob("*.mcap"))
    assert len(os.fsencode(path.name)) < MAX_NAME_BYTES
    with Recording.open(path) as rec:
        assert rec.metadata["dut"]["serial"] == serial
    record = json.loads(next(tmp_path.glob("*.json")).read_text())
    assert record["dut"]["serial"] == serial


def test_a_name_too_long_for_the_file_system_is_one_line(recording: Path,
                                                         tmp_path: Path) -> None:
    code, _, err = cli_run("export", str(recording), "--format", "blf", "-o",
                           str(tmp_path / ("x" * 300 + ".blf")))
    assert code == ExitCode.USAGE and "at most 255 bytes" in err and "Errno" not in err
    _one_error_line(err)


def test_refused_commands_leave_nothing_behind(recording: Path, tmp_path: Path) -> None:
    before = sha256(recording)
    for args in (["export", str(recording), "--format", "blf", "-o", str(recording)],
                 ["recover", str(recording), "-o", str(recording)]):
        code, _, _ = cli_run(*args)
        assert code == ExitCode.USAGE
    assert sha256(recording) == before
    leftovers = [p for p in recording.parent.iterdir() if ".partial" in p.name]
    assert leftovers == []
