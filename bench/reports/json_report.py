"""JSON report: the run record itself (schema: bench/run_record.schema.json)."""

from __future__ import annotations

from pathlib import Path

from bench.output_files import NEW_FILES_ONLY, OutputPolicy, write_output
from bench.reports.formatting import report_basename
from bench.run_record import RunRecord


def write_json(record: RunRecord, recording: object | None, out_dir: Path,
               policy: OutputPolicy = NEW_FILES_ONLY) -> Path:
    return write_output(Path(out_dir) / f"{report_basename(record)}.json", record.to_json(),
                        policy)
