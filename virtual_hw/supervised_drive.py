"""What every drive model shares: commands go to the firmware supervisor at the
model's current drive time, and state, strategy, faults and identity come from it.

A model (virtual_hw.simulation.VirtualDrive, virtual_hw.ideal_model.IdealDriveModel)
adds its plant and :meth:`advance`; together they implement
virtual_hw.interface.DriveModel.
"""

from __future__ import annotations

import abc
import dataclasses

from drivers.protocol import DriveState, Strategy
from virtual_hw.interface import CommandOutcome, DriveIdentity, TelemetryBlock
from virtual_hw.supervisor import Supervisor


class SupervisedDrive(abc.ABC):
    """Base of the drive models: the supervisor-facing half of DriveModel."""

    @property
    @abc.abstractmethod
    def supervisor(self) -> Supervisor:
        """The firmware's discrete logic (state machine, references, watchdog)."""

    @property
    @abc.abstractmethod
    def time_us(self) -> int:
        """The model's drive time (the end of the last advance)."""

    @abc.abstractmethod
    def advance(self, until_us: int) -> TelemetryBlock:
        """Run firmware and plant until ``until_us``."""

    @property
    def state(self) -> DriveState:
        return self.supervisor.state

    @property
    def strategy(self) -> Strategy:
        return self.supervisor.strategy

    @property
    def fault_bits(self) -> int:
        return self.supervisor.fault_bits

    @property
    def identity(self) -> DriveIdentity:
        """The power-up identity, naming the strategy selected now."""
        return dataclasses.replace(self.supervisor.identity, strategy=self.strategy)

    def command_force(self, amplitude_n: float, frequency_hz: float,
                      phase_deg: float) -> CommandOutcome:
        return self.supervisor.command_force(self.time_us, amplitude_n, frequency_hz,
                                             phase_deg)

    def control(self, request: int, strategy: int) -> CommandOutcome:
        return self.supervisor.control(self.time_us, request, strategy)

    def heartbeat(self) -> None:
        self.supervisor.heartbeat(self.time_us)
