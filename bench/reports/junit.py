"""JUnit XML report, the format CI systems (GitLab, Jenkins, GitHub actions) read.

Mapping (documented in docs/run-record.md):
- ``<testsuites>`` is the run, one ``<testsuite>`` per procedure, one ``<testcase>``
  per measurement (``classname`` = ``bench.<procedure>``).
- FAIL is ``<failure type="FAIL">`` whose message and text give value, limit and
  uncertainty; ERROR is ``<error type="ERROR">`` with the reason.
- INCONCLUSIVE is a ``<failure type="inconclusive">``: CI must not count a result
  that the bench could not decide as passed.
- An informational measurement never fails its test case: its verdict is in
  ``<system-out>``. A procedure without measurements, and a run-level reason
  (aborted, drive fault), are a test case named ``procedure`` / ``run`` with an ``<error>``.
- Characters XML 1.0 forbids (control characters in a serial, a reason, ...) are written
  as visible escapes (``\x01``): the file always parses.
"""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET
from pathlib import Path

from bench.output_files import NEW_FILES_ONLY, OutputPolicy, write_output
from bench.reports.formatting import (
    format_uncertainty,
    format_value,
    report_basename,
)
from bench.run_record import MeasurementRecord, ProcedureRecord, RunRecord
from bench.safe_text import xml_text
from procedures.results import Outcome


def render_junit(record: RunRecord) -> ET.ElementTree:
    root = ET.Element("testsuites", name="bench")
    totals = {"tests": 0, "failures": 0, "errors": 0}
    for procedure in record.procedures:
        suite = _suite(record, procedure)
        root.append(suite)
        for key in totals:
            totals[key] += int(suite.get(key, "0"))
    if record.reason:
        suite = ET.SubElement(root, "testsuite", name="run", tests="1", failures="0",
                              errors="1", skipped="0", time="0")
        case = ET.SubElement(suite, "testcase", name="run", classname="bench.run", time="0")
        ET.SubElement(case, "error", message=record.reason, type="ERROR").text = record.reason
        totals["tests"] += 1
        totals["errors"] += 1
    for key, value in totals.items():
        root.set(key, str(value))
    root.set("time", _seconds(record.start_drive_us, record.end_drive_us))
    _make_xml_safe(root)
    ET.indent(root)
    return ET.ElementTree(root)


def _make_xml_safe(root: ET.Element) -> None:
    """Every text and attribute without the characters XML 1.0 forbids (a serial with
    ``\x01`` would make the file ill-formed and a CI would lose every result)."""
    for element in root.iter():
        if element.text:
            element.text = xml_text(element.text)
        for key, value in element.attrib.items():
            element.set(key, xml_text(value))


def write_junit(record: RunRecord, recording: object | None, out_dir: Path,
                policy: OutputPolicy = NEW_FILES_ONLY) -> Path:
    data = io.BytesIO()
    render_junit(record).write(data, encoding="utf-8", xml_declaration=True)
    return write_output(Path(out_dir) / f"{report_basename(record)}.junit.xml",
                        data.getvalue(), policy)


def _suite(record: RunRecord, procedure: ProcedureRecord) -> ET.Element:
    suite = ET.Element("testsuite", name=procedure.name)
    if record.start_utc:
        suite.set("timestamp", record.start_utc.removesuffix("Z"))
    if record.station.id:
        suite.set("hostname", record.station.id)
    properties = ET.SubElement(suite, "properties")
    for name, value in (("dut.serial", record.dut.serial), ("dut.identity", record.dut.identity),
                        ("dut.strategy", record.dut.strategy), ("spec.hash", record.spec_hash),
                        ("clock", record.clock_mode), ("recording", record.recording_path),
                        ("repeat_index", str(record.repeat_index))):
        ET.SubElement(properties, "property", name=name, value=value)
    failures = errors = 0
    cases = [_case(procedure.name, m) for m in procedure.measurements]
    if not procedure.measurements:
        case = ET.Element("testcase", name="procedure", classname=f"bench.{procedure.name}",
                          time="0")
        reason = procedure.reason or "the procedure produced no measurements"
        ET.SubElement(case, "error", message=reason, type="ERROR").text = reason
        cases.append(case)
    for case in cases:
        failures += len(case.findall("failure"))
        errors += len(case.findall("error"))
        suite.append(case)
    suite.set("tests", str(len(cases)))
    suite.set("failures", str(failures))
    suite.set("errors", str(errors))
    suite.set("skipped", "0")
    suite.set("time", _seconds(procedure.start_drive_us, procedure.end_drive_us))
    return suite


def _case(procedure: str, m: MeasurementRecord) -> ET.Element:
    case = ET.Element("testcase", name=m.name, classname=f"bench.{procedure}", time="0")
    numbers = (f"value {format_value(m.value, m.unit)}, limit {m.describe_limit()}, "
               f"uncertainty {format_uncertainty(m)}")
    text = f"{numbers}\n{m.reason}" if m.reason else numbers
    if m.outcome is Outcome.ERROR:
        ET.SubElement(case, "error", message=m.reason or "measurement error",
                      type="ERROR").text = text
    elif m.informational:
        ET.SubElement(case, "system-out").text = f"informational: {m.outcome.value}; {text}"
    elif m.outcome is Outcome.FAIL:
        ET.SubElement(case, "failure", message=f"{m.name}: {m.reason or numbers}",
                      type="FAIL").text = text
    elif m.outcome is Outcome.INCONCLUSIVE:
        ET.SubElement(case, "failure", message=f"inconclusive: {m.reason or numbers}",
                      type="inconclusive").text = text
    else:
        ET.SubElement(case, "system-out").text = text
    return case


def _seconds(start_us: int | None, end_us: int | None) -> str:
    if start_us is None or end_us is None or end_us < start_us:
        return "0"
    return f"{(end_us - start_us) / 1e6:.3f}"
