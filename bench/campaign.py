"""The campaign runner behind ``bench run``: drive, record, then score, then report.

Per run (and per repeat) :func:`run_campaign`:

1. gets the run's bus from :class:`bench.campaign_target.CampaignTarget` (the
   configured bus, or a fresh embedded virtual actuator when none is configured);
2. starts a :class:`drivers.client.DriveClient`, asks the drive who it is, opens
   one recording ``<out>/<UTC timestamp>_<dut>_<strategy>_r<k>.mcap`` and writes
   the metadata records (bench, station, dut, run, spec, virtual_actuator) and the
   attachments (the DBC, the spec file, the virtual-actuator parameter file);
3. records run_start, selects the strategy, enables the drive, runs the selected
   procedures in campaign order, disables the drive, records run_end;
4. finishes the recording, THEN scores the file with
   :func:`procedures.scoring.score_recording` (the code ``bench score`` runs),
   builds the :class:`bench.run_record.RunRecord` and writes the reports.

A drive fault, lost telemetry or a refused command ends the run: an ``abort``
event with the reason, the drive disabled, the recording finished and scored
(the run is then ERROR). Ctrl-C or SIGTERM (see :class:`AbortGuard`) do the same
and skip the remaining repeats. Nothing here knows whether the drive is real.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench import __version__
from bench.campaign_progress import CampaignProgress, SilentProgress
from bench.campaign_target import CampaignTarget, TargetSession, VirtualActuatorSettings
from bench.errors import UsageError
from bench.exit_codes import ExitCode
from bench.run_record import RunRecord
from drivers.bus import BusConfig
from drivers.limits import CommandLimits
from drivers.protocol import BenchState, DriveState, Strategy
from drivers.station import Station
from procedures.results import Outcome, combine

DEFAULT_REPORT_FORMATS: tuple[str, ...] = ("terminal", "json", "junit", "html", "md")
SPEC_MEDIA_TYPE = "application/toml"
START_TIME_US = 20_000  # first wait: one DriveStatus period (DBC 20 ms) so drive time is known
# After the last procedure: wait (in drive time) for the drive to report DISABLED, so the
# recording shows the safe state. 5 s covers a spin-down from the top of the band with the
# virtual actuator's ramps; a drive that takes longer is left stopping (it is disabled).
SAFE_STATE_WAIT_US = 5_000_000
_SAFE_STATES = (DriveState.DISABLED, DriveState.FAULT)
_NAME_RE = re.compile(r"[^A-Za-z0-9.+-]+")


class RunAborted(BaseException):
    """Ctrl-C / SIGTERM: stop driving now (a BaseException so nothing swallows it)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class AbortGuard:
    """Turns an abort request (from a signal handler) into :class:`RunAborted`, once.

    Inside :meth:`shielded` (the safe stop, finishing the recording, scoring,
    writing reports) a request is only remembered, so the cleanup always completes;
    the campaign then skips its remaining repeats.
    """

    def __init__(self) -> None:
        self.requested: str | None = None
        self._shield = 0

    def request(self, reason: str) -> None:
        first = self.requested is None
        if first:
            self.requested = reason
        if first and self._shield == 0:
            raise RunAborted(reason)

    @contextmanager
    def shielded(self) -> Iterator[None]:
        self._shield += 1
        try:
            yield
        finally:
            self._shield -= 1


@dataclass(frozen=True)
class CampaignSettings:
    """Everything one ``bench run`` needs; build from options or in code."""

    bus: BusConfig | None = None  # None (and no station bus): the embedded virtual actuator
    station: Station | None = None
    procedures: tuple[str, ...] = ()  # empty: every registered procedure, in campaign order
    spec_path: Path | None = None  # None: the packaged Table 4 spec
    strategy: Strategy = Strategy.CROSS_COUPLED
    repeat: int = 1
    clock: str | None = None  # None: lockstep on the embedded actuator, realtime on a bus
    out_dir: Path = Path("logs")
    report_formats: tuple[str, ...] = DEFAULT_REPORT_FORMATS
    dut_serial: str | None = None
    operator: str | None = None
    virtual: VirtualActuatorSettings = field(default_factory=VirtualActuatorSettings)
    command_line: str = ""

    @property
    def bus_config(self) -> BusConfig | None:
        """The bus to run on: the given one, else the station's, else None (virtual)."""
        if self.bus is not None and not self.bus.is_empty:
            return self.bus
        if self.station is not None and self.station.bus is not None:
            return self.station.bus
        return None

    @property
    def clock_mode(self) -> str:
        if self.clock is not None:
            return self.clock
        return "lockstep" if self.bus_config is None else "realtime"


@dataclass(frozen=True)
class RunResult:
    """One run: its record (verdict), its recording and the report files written."""

    record: RunRecord
    recording_path: Path
    report_paths: tuple[Path, ...]
    aborted: bool = False
    error: str = ""  # why the run stopped early (drive fault, timeout, abort), if it did


@dataclass(frozen=True)
class CampaignResult:
    runs: tuple[RunResult, ...]
    aborted: bool = False

    @property
    def records(self) -> tuple[RunRecord, ...]:
        return tuple(r.record for r in self.runs)

    @property
    def recording_paths(self) -> tuple[Path, ...]:
        return tuple(r.recording_path for r in self.runs)

    @property
    def outcome(self) -> Outcome:
        if self.aborted:
            return Outcome.ERROR
        return combine(r.record.outcome for r in self.runs)

    @property
    def exit_code(self) -> ExitCode:
        return exit_code_for(self.outcome)


def exit_code_for(outcome: Outcome) -> ExitCode:
    """0 pass, 1 fail, 3 error or inconclusive (bench/exit_codes.py)."""
    return {Outcome.PASS: ExitCode.PASS, Outcome.FAIL: ExitCode.FAIL,
            Outcome.INCONCLUSIVE: ExitCode.ERROR, Outcome.ERROR: ExitCode.ERROR}[outcome]


def resolve_procedures(names: Sequence[str]) -> tuple[Any, ...]:
    """Procedure instances for ``names`` (empty: all), in the order given; bad name -> usage."""
    from procedures.registry import UnknownProcedure, all_procedures, get_procedure

    if not names:
        return all_procedures()
    try:
        return tuple(get_procedure(name) for name in names)
    except UnknownProcedure as exc:
        raise UsageError(f"--procedure: {exc}") from None


def load_campaign_spec(settings: CampaignSettings) -> Any:
    """The spec (file or Table 4) with the station's spec overrides applied."""
    from procedures.spec import apply_overrides, load_spec

    spec = load_spec(settings.spec_path)
    if settings.station is not None and settings.station.spec_overrides:
        spec = apply_overrides(spec, settings.station.spec_overrides)
    return spec


def run_campaign(settings: CampaignSettings, *, progress: CampaignProgress | None = None,
                 abort: AbortGuard | None = None) -> CampaignResult:
    """Run the campaign ``settings`` describe; see the module docstring."""
    if settings.repeat < 1:
        raise UsageError(f"--repeat: expected a count >= 1, but got {settings.repeat}")
    if settings.clock_mode not in ("lockstep", "realtime"):
        raise UsageError(f"--clock: expected lockstep or realtime, but got {settings.clock!r}")
    from bench.reports import parse_formats

    formats = parse_formats(settings.report_formats)
    procedures = resolve_procedures(settings.procedures)
    spec = load_campaign_spec(settings)
    watcher: CampaignProgress = progress if progress is not None else SilentProgress()
    guard = abort if abort is not None else AbortGuard()
    limits = settings.station.limits if settings.station is not None else CommandLimits()
    runs: list[RunResult] = []
    with CampaignTarget(settings.bus_config, settings.clock_mode, limits,
                        settings.virtual) as target:
        for index in range(settings.repeat):
            if guard.requested is not None:
                break
            with target.session(index) as session:
                run = _CampaignRun(settings, spec, procedures, formats, session, index,
                                   watcher, guard)
                runs.append(run.execute())
            if runs[-1].aborted:
                break
    return CampaignResult(runs=tuple(runs), aborted=guard.requested is not None
                          or any(r.aborted for r in runs))


def recording_name(started: datetime, dut: str, strategy: Strategy, index: int) -> str:
    """``20250131T120000Z_<dut>_<strategy>_r<k>.mcap`` (characters safe in any file system)."""
    stamp = started.strftime("%Y%m%dT%H%M%SZ")
    safe_dut = _NAME_RE.sub("-", dut).strip("-") or "dut"
    return f"{stamp}_{safe_dut}_{strategy.label}_r{index}.mcap"


def _unique_path(directory: Path, name: str) -> Path:
    path = directory / name
    stem, counter = path.stem, 1
    while path.exists():
        path = directory / f"{stem}-{counter}.mcap"
        counter += 1
    return path


class _CampaignRun:
    """One run of the campaign (one repeat)."""

    def __init__(self, settings: CampaignSettings, spec: Any, procedures: Sequence[Any],
                 formats: Sequence[str], session: TargetSession, index: int,
                 progress: CampaignProgress, guard: AbortGuard) -> None:
        self.settings = settings
        self.spec = spec
        self.procedures = tuple(procedures)
        self.formats = tuple(formats)
        self.session = session
        self.index = index
        self.progress = progress
        self.guard = guard
        self.procedure = ""
        self.step = "start"
        self.fraction = 0.0

    def execute(self) -> RunResult:
        from drivers.client import DriveClient

        s = self.session
        client = DriveClient(s.bus, clock=s.clock, limits=s.limits,  # type: ignore[arg-type]
                             progress=self._client_progress)
        self._recorder: Any = None
        self._path: Path | None = None
        error = ""
        aborted = False
        try:
            client.start()
            self.progress.attach_client(client)
            client.advance_until(client.drive_time_us + START_TIME_US)
            identity = client.identity()
            self._open_recording(client, identity)
            self._drive(client, self._recorder)
        except RunAborted as exc:
            aborted, error = True, exc.reason
        except KeyboardInterrupt:
            self.guard.requested = self.guard.requested or "interrupted (KeyboardInterrupt)"
            aborted, error = True, self.guard.requested
        except Exception as exc:
            if self._recorder is None:  # nothing recorded yet: a plain error of the command
                with self.guard.shielded():
                    client.close()
                    self.progress.attach_client(None)
                raise
            error = f"{type(exc).__name__}: {exc}"
        with self.guard.shielded():
            recorder = self._recorder
            try:
                if recorder is not None and self._path is not None:
                    self._stop_safely(client, recorder, error, aborted)
            finally:
                client.close()
                self.progress.attach_client(None)
                if recorder is not None:
                    recorder.finish()
            if recorder is None or self._path is None:  # aborted before anything was recorded
                raise RunAborted(error or "aborted")
            return self._score_and_report(self._path, aborted, error)

    # -- driving -----------------------------------------------------------------
    def _open_recording(self, client: Any, identity: Any) -> None:
        from bench.recording.writer import Recorder

        st = self.settings
        started = datetime.now(UTC)
        self.started_utc = started
        dut = st.dut_serial or (st.station.dut_serial if st.station else None) \
            or f"sn{identity.serial_number}"
        self.dut_serial = dut
        directory = Path(st.out_dir)
        directory.mkdir(parents=True, exist_ok=True)
        path = _unique_path(directory, recording_name(started, dut, st.strategy, self.index))
        self.progress.run_started(self.index, st.repeat, str(path), self.session.description)
        recorder = Recorder(path)
        self._recorder = recorder
        client.add_listener(recorder)
        self._write_metadata(recorder, identity, started)
        self._path = path

    def _write_metadata(self, recorder: Any, identity: Any, started: datetime) -> None:
        st, s, spec = self.settings, self.session, self.spec
        station = st.station
        operator = st.operator or (station.operator if station else None) or ""
        recorder.add_metadata("bench", {"version": __version__,
                                        "command_line": st.command_line})
        recorder.add_metadata("station", {
            "id": station.station_id if station else "",
            "operator": operator,
            "source": station.source if station else "",
            "target": s.description,
        })
        major, minor, patch = identity.firmware_version
        recorder.add_metadata("dut", {
            "serial": self.dut_serial,
            "identity": identity.version_string,
            "firmware_version": f"{major}.{minor}.{patch}",
            "protocol_version": ".".join(str(v) for v in identity.protocol_version),
            "serial_number": identity.serial_number,
            "build_hash": f"{identity.build_hash:08x}",
            "strategy": st.strategy.label,
        })
        recorder.add_metadata("run", {
            "clock_mode": s.clock,
            "repeat_index": self.index,
            "repeat_count": st.repeat,
            "procedures": json.dumps([p.name for p in self.procedures]),
            "start_utc": started.isoformat(timespec="microseconds").replace("+00:00", "Z"),
            "virtual": "true" if s.virtual else "false",
            "limits": json.dumps({"frequency_min_hz": s.limits.frequency_min_hz,
                                  "frequency_max_hz": s.limits.frequency_max_hz,
                                  "eccentric_moment_kg_m": s.limits.eccentric_moment_kg_m}),
        })
        recorder.add_metadata("spec", {"path": spec.path, "hash": spec.hash,
                                       "overrides": json.dumps(dict(spec.overrides))})
        if s.virtual:
            recorder.add_metadata("virtual_actuator", dict(s.metadata))
        spec_file = Path(spec.path)
        if spec_file.is_file():
            recorder.attach(f"spec/{spec_file.name}", spec_file.read_bytes(), SPEC_MEDIA_TYPE)
        for item in s.attachments:
            recorder.attach(item.name, item.data, item.media_type)

    def _drive(self, client: Any, recorder: Any) -> None:
        from procedures.procedure import ProcedureContext

        st = self.settings
        client.bench_state = BenchState.RUNNING
        recorder.event("run_start", drive_time_us=client.drive_time_us,
                       procedures=[p.name for p in self.procedures], strategy=st.strategy.label,
                       repeat_index=self.index, clock=self.session.clock)
        self._control(client, recorder, "select_strategy",
                      lambda: client.select_strategy(st.strategy))
        self._control(client, recorder, "enable", client.enable)
        ctx = ProcedureContext(client=client, event=recorder.event, spec=self.spec,
                               progress=self._procedure_progress)
        for position, procedure in enumerate(self.procedures, start=1):
            self.procedure, self.step, self.fraction = procedure.name, "start", 0.0
            self.progress.procedure_started(procedure.name, position, len(self.procedures))
            procedure.run(ctx)

    def _control(self, client: Any, recorder: Any, request: str, action: Any) -> Any:
        recorder.event("command_sent", drive_time_us=client.drive_time_us, command="control",
                       request=request, purpose=request)
        ack = action()
        recorder.event("command_ack", drive_time_us=int(ack.applied_time_us),
                       sequence=int(ack.sequence), command_kind=int(ack.kind),
                       result=int(ack.result), applied_time_us=int(ack.applied_time_us),
                       purpose=request)
        return ack

    def _stop_safely(self, client: Any, recorder: Any, error: str, aborted: bool) -> None:
        """Disable the drive (at once when aborting), record abort/run_end."""
        from drivers.errors import DriverError

        if aborted or error:
            client.bench_state = BenchState.ABORTING
            recorder.event("abort", drive_time_us=client.drive_time_us,
                           procedure=self.procedure, reason=error or "aborted")
            self.progress.message(f"bench run: stopping ({error or 'aborted'}); "
                                  "disabling the drive")
        disabled = False
        try:
            self._control(client, recorder, "disable", client.disable)
            disabled = True
        except DriverError as exc:
            recorder.event("note", drive_time_us=client.drive_time_us,
                           text=f"disable failed: {exc}")
            self.progress.message(f"bench run: warning: could not disable the drive: {exc}")
        if disabled and not aborted:
            self._wait_for_safe_state(client)
        client.bench_state = BenchState.IDLE if not (aborted or error) else BenchState.ABORTING
        recorder.event("run_end", drive_time_us=client.drive_time_us,
                       completed=not (aborted or error), aborted=aborted, reason=error)

    def _wait_for_safe_state(self, client: Any) -> None:
        from drivers.errors import DriverError

        deadline = client.drive_time_us + SAFE_STATE_WAIT_US
        try:
            while client.drive_time_us < deadline:
                status = client.status
                if status is not None and status.state in _SAFE_STATES:
                    return
                client.advance_until(client.drive_time_us + START_TIME_US, allow_fault=True)
        except DriverError:
            return  # already disabled; the recording shows what the drive did

    # -- scoring and reports ----------------------------------------------------------
    def _score_and_report(self, path: Path, aborted: bool, error: str) -> RunResult:
        from bench.recording import Recording
        from bench.reports import write_reports
        from procedures.scoring import score_recording

        started = time.monotonic()
        with Recording.open(path) as recording:
            scored = score_recording(recording, self.spec)
            record = RunRecord.from_recording(path, scored, repeat_index=self.index,
                                              recording=recording)
            written = write_reports(self.formats, record, recording, path.parent)
        self.progress.run_finished(
            self.index, self.settings.repeat,
            f"{record.outcome.value} (scored and reported in {time.monotonic() - started:.1f} s)",
            str(path))
        return RunResult(record=record, recording_path=path, report_paths=tuple(written),
                         aborted=aborted, error=error)

    # -- progress ----------------------------------------------------------------------
    def _procedure_progress(self, item: Any) -> None:
        self.procedure, self.step, self.fraction = item.procedure, item.step, item.fraction
        self.progress.update(item.procedure, item.step, int(item.drive_time_us), item.fraction)

    def _client_progress(self, drive_time_us: int, amplitude: float | None) -> None:
        self.progress.update(self.procedure or "start", self.step, int(drive_time_us),
                             self.fraction)
