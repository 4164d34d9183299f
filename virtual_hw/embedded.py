"""The virtual actuator embedded in the bench's process, on a python-can ``virtual`` bus.

    with start_embedded(build_ideal_drive) as actuator:
        bus = can.Bus(interface="virtual", channel=actuator.channel)
        ...

The node gets its own Bus object on a fresh channel (unique per call unless one
is given), so the bench talks to it through python-can exactly as to hardware.
"""

from __future__ import annotations

import itertools
import os
import uuid
from collections.abc import Callable
from types import TracebackType

import can

from virtual_hw.interface import DriveModel, LinkDefects
from virtual_hw.node import ClockMode, VirtualActuatorNode

_sequence = itertools.count(1)


def unique_channel_name() -> str:
    """A python-can virtual channel name no other caller in this process uses."""
    return f"virtual-actuator-{os.getpid()}-{next(_sequence)}-{uuid.uuid4().hex[:8]}"


class EmbeddedActuator:
    """A running node on its own virtual bus; stop() is idempotent."""

    def __init__(self, node: VirtualActuatorNode, bus: can.BusABC, channel: str) -> None:
        self.node = node
        self.bus = bus
        self.channel = channel
        self._stopped = False

    @property
    def model(self) -> DriveModel:
        return self.node.model

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        self.node.stop()
        self.bus.shutdown()

    def __enter__(self) -> EmbeddedActuator:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


def start_embedded(
    model_factory: Callable[[], DriveModel],
    *,
    clock: ClockMode = "lockstep",
    link_defects: LinkDefects = LinkDefects(),  # noqa: B008 - frozen record
    channel: str | None = None,
) -> EmbeddedActuator:
    """Build a model, put its node on a virtual channel and start it."""
    name = channel if channel is not None else unique_channel_name()
    model = model_factory()
    bus = can.Bus(interface="virtual", channel=name)
    try:
        node = VirtualActuatorNode(bus, model, clock=clock, link_defects=link_defects)
        node.start()
    except BaseException:
        bus.shutdown()
        raise
    return EmbeddedActuator(node, bus, name)


__all__ = ["EmbeddedActuator", "start_embedded", "unique_channel_name"]
