"""The campaign runner behind ``bench run``: drive, record, then score, then report.

Before anything is opened, :func:`check_planned_commands` checks every command the
selected procedures will send (``Procedure.planned_commands``) against the limits
the bench will use (the station's, else the embedded virtual actuator's own, else
the nominal ones): a plan outside them is a usage error naming the procedure, the
parameter, the range and the value.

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

import hashlib
import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from bench.campaign_progress import CampaignProgress, SilentProgress
from bench.campaign_target import CampaignTarget, VirtualActuatorSettings
from bench.errors import UsageError
from bench.exit_codes import ExitCode, exit_code_for
from bench.run_record import RunRecord
from drivers.bus import BusConfig
from drivers.limits import CommandLimits
from drivers.protocol import Strategy
from drivers.station import Station
from procedures.results import Outcome, combine

DEFAULT_REPORT_FORMATS: tuple[str, ...] = ("terminal", "json", "junit", "html", "md")
SPEC_MEDIA_TYPE = "application/toml"
START_TIME_US = 20_000  # first wait: one DriveStatus period (DBC 20 ms) so drive time is known
# How long the bench waits for the drive's first telemetry. A drive that has just been
# powered (or a virtual actuator compiling its numba kernels on first use, several seconds
# on a fresh install) is silent for a while; after the first telemetry the client's own
# short timeouts apply.
FIRST_CONTACT_TIMEOUT_S = 60.0
# After the last procedure, and after an abort's disable: wait (in drive time) for the drive
# to report DISABLED, so the recording shows the safe state. The nominal virtual actuator
# stops in about 1 s of drive time; 5 s leaves room for a slower drive, which is then left
# stopping (it is disabled).
SAFE_STATE_WAIT_US = 5_000_000
# a DUT serial longer than this is shortened in file names (metadata keeps all of it)
MAX_DUT_NAME_CHARS = 64
_NAME_RE = re.compile(r"[^A-Za-z0-9.+-]+")


class RunAborted(BaseException):
    """Ctrl-C / SIGTERM: stop driving now (a BaseException so nothing swallows it)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class AbortGuard:
    """An abort request (from a signal handler) that the run acts on at its next check.

    :meth:`request` only records the reason, so a signal never interrupts the bench in
    the middle of a lock, a frame or a file write. The run calls :meth:`check` from its
    progress hooks (the drive client's and the procedures', at least every 0.2 s of
    wall time while it waits for the drive) and between procedures; ``check`` raises
    :class:`RunAborted`. Inside :meth:`shielded` (the safe stop, finishing the
    recording, scoring, reports) it does not raise, so the cleanup always completes;
    the campaign then skips its remaining repeats.
    """

    def __init__(self) -> None:
        self.requested: str | None = None
        self._shield = 0

    def request(self, reason: str) -> None:
        if self.requested is None:
            self.requested = reason

    def check(self) -> None:
        if self.requested is not None and self._shield == 0:
            raise RunAborted(self.requested)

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
    # where the recorder decodes and writes (bench.recording.writer.RECORDER_WORKERS):
    # a child process by default, so the recording work leaves the drive client's GIL
    recorder_worker: str = "process"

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


def resolve_procedures(names: Sequence[str], spec: Any) -> tuple[Any, ...]:
    """Procedures for ``names`` (empty: all) with the stimulus of ``spec``; bad name -> usage."""
    from procedures.registry import UnknownProcedure, procedures_from_spec

    try:
        return procedures_from_spec(spec, names)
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
    from bench.campaign_run import CampaignRun
    from bench.reports import parse_formats

    formats = parse_formats(settings.report_formats)
    spec = load_campaign_spec(settings)
    procedures = resolve_procedures(settings.procedures, spec)
    watcher: CampaignProgress = progress if progress is not None else SilentProgress()
    guard = abort if abort is not None else AbortGuard()
    station_limits = settings.station.limits if settings.station is not None else None
    target = CampaignTarget(settings.bus_config, settings.clock_mode, station_limits,
                            settings.virtual)
    # before any bus is opened or anything is sent: every command of the plan must pass
    # the limits the bench will check it with
    check_planned_commands(procedures, target.limits, _limits_source(settings))
    runs: list[RunResult] = []
    with target:
        for index in range(settings.repeat):
            if guard.requested is not None:
                break
            with target.session(index) as session:
                run = CampaignRun(settings, spec, procedures, formats, session, index,
                                   watcher, guard)
                runs.append(run.execute())
            if runs[-1].aborted:
                break
    return CampaignResult(runs=tuple(runs), aborted=guard.requested is not None
                          or any(r.aborted for r in runs))


def _limits_source(settings: CampaignSettings) -> str:
    if settings.station is not None:
        return f"the station's limits ({settings.station.source or settings.station.station_id})"
    if settings.bus_config is None:
        return "the virtual actuator's limits"
    return "the nominal limits"


def check_planned_commands(procedures: Sequence[Any], limits: CommandLimits,
                           limits_source: str = "the command limits") -> None:
    """Refuse (UsageError) a campaign whose procedures would send a command ``limits``
    refuse: the message names the procedure, the parameter, the expected range and the
    given value (:meth:`procedures.procedure.Procedure.planned_commands`)."""
    from drivers.errors import CommandInvalid

    for procedure in procedures:
        for command in procedure.planned_commands():
            try:
                limits.check(*command.values)
            except CommandInvalid as exc:
                source = command.sources.get(exc.quantity)
                parameter = (f"parameter {source}" if source is not None
                             else f"the {exc.quantity} it sets")
                raise UsageError(
                    f"procedure {procedure.name}: {parameter} (the {exc.quantity} of its "
                    f"{command.purpose} command, checked against {limits_source}): "
                    f"expected {exc.limit}, but got {exc.given}") from None


def recording_name(started: datetime, dut: str, strategy: Strategy, index: int) -> str:
    """``20250131T120000Z_<dut>_<strategy>_r<k>.mcap`` (characters safe in any file system).

    A DUT serial longer than :data:`MAX_DUT_NAME_CHARS` is shortened in the name (its
    start and a hash of the whole, so two long serials still give two names); the
    recording's metadata keeps the full serial."""
    stamp = started.strftime("%Y%m%dT%H%M%SZ")
    safe_dut = _NAME_RE.sub("-", dut).strip("-") or "dut"
    if len(safe_dut) > MAX_DUT_NAME_CHARS:
        digest = hashlib.sha256(dut.encode("utf-8", "surrogatepass")).hexdigest()[:12]
        safe_dut = f"{safe_dut[:MAX_DUT_NAME_CHARS - 13]}-{digest}"
    return f"{stamp}_{safe_dut}_{strategy.label}_r{index}.mcap"


def unique_recording_path(directory: Path, name: str) -> Path:
    """Claim ``directory/name``, or ``name-1``, ``name-2`` ... when taken: the file is
    created exclusively (empty), so two runs started at once into one directory never get
    the same file (:func:`bench.output_files.claim_new_file`)."""
    from bench.output_files import claim_new_file

    path = Path(name)
    return claim_new_file(directory, path.stem, path.suffix)
