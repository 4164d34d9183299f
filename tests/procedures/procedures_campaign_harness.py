"""Shared helpers of the procedure tests: run procedures in lockstep and record them.

Not a test module: imported by tests/procedures/test_procedures_*.py.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import can

from drivers.client import DriveClient
from drivers.errors import DriverError
from drivers.protocol import Strategy
from procedures.procedure import Procedure, ProcedureContext, Progress
from virtual_hw.interface import DriveModel, LinkDefects
from virtual_hw.node import VirtualActuatorNode


@contextlib.contextmanager
def lockstep_client(model: DriveModel, *,
                    link_defects: LinkDefects | None = None) -> Iterator[DriveClient]:
    """A DriveClient in lockstep with a VirtualActuatorNode on a private virtual bus."""
    channel = f"procedures-test-{uuid.uuid4().hex}"
    drive_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    bench_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    node = VirtualActuatorNode(drive_bus, model, clock="lockstep",
                               link_defects=link_defects or LinkDefects())
    client = DriveClient(bench_bus, clock="lockstep")
    try:
        node.start()
        client.start()
        yield client
    finally:
        client.close()
        node.stop()
        bench_bus.shutdown()
        drive_bus.shutdown()


def record_campaign(path: Path, model: DriveModel, procedures: Sequence[Procedure], *,
                    strategy: Strategy = Strategy.CROSS_COUPLED,
                    link_defects: LinkDefects | None = None,
                    finish_run: bool = True,
                    before: Callable[[DriveClient, Any], None] | None = None,
                    progress: Callable[[Progress], None] | None = None) -> Path:
    """Run ``procedures`` on ``model`` and write the recording to ``path``.

    A procedure that raises ends the run like ``bench run`` would: an abort event and
    no run_end (the exception is swallowed; the recording says what happened).
    """
    from bench.recording.writer import Recorder

    with lockstep_client(model, link_defects=link_defects) as client:
        recorder = Recorder(path)
        client.add_listener(recorder)
        try:
            client.advance_until(20_000)
            client.select_strategy(strategy)
            recorder.event("run_start", drive_time_us=client.drive_time_us,
                           procedures=[p.name for p in procedures])
            if before is not None:
                before(client, recorder)
            ctx = ProcedureContext(client=client, event=recorder.event,
                                   progress=progress or (lambda _: None))
            try:
                for procedure in procedures:
                    procedure.run(ctx)
            except DriverError as exc:
                recorder.event("abort", drive_time_us=client.drive_time_us,
                               reason=f"{type(exc).__name__}: {exc}")
                return path
            if finish_run:
                recorder.event("run_end", drive_time_us=client.drive_time_us)
        finally:
            client.remove_listener(recorder)
            recorder.finish()
    return path
