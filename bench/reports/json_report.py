"""JSON report: the run record itself (schema: bench/run_record.schema.json)."""

from __future__ import annotations

from pathlib import Path

from bench.reports.formatting import report_basename
from bench.run_record import RunRecord


def write_json(record: RunRecord, recording: object | None, out_dir: Path) -> Path:
    return record.save(Path(out_dir) / f"{report_basename(record)}.json")
