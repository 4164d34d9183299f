"""VirtualDrive: the full virtual actuator (supervisor + loops + plant) as a DriveModel.

Composition: :class:`virtual_hw.supervisor.Supervisor` (state machine, command
validation, watchdog, references of eqs. 5-6) is planned at the position-loop
times of each block; :func:`virtual_hw.kernel.run_block` runs the firmware loops
and both sides' plants over the whole block in one call. Faults the loops find
(over-current, over-speed, a stuck encoder) are latched through the supervisor
at the end of the block in which they were found (the supervisor's rule), so the
firmware reacts within one block (<= 100 ms at the node's block sizes, virtual_hw/node.py).

Noise comes from two numpy Generators spawned from ``seed`` (current sensor,
force sensor), consumed in time order, so the telemetry depends only on the seed
and on the commands and their drive times -- not on how time is cut into blocks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from drivers.protocol import Strategy
from virtual_hw.errors import VirtualHwError
from virtual_hw.interface import (
    FAST_PERIOD_US,
    SLOW_PERIOD_US,
    STATUS_PERIOD_US,
    DriveIdentity,
    TelemetryBlock,
)
from virtual_hw.kernel import (
    G_TRUE_FORCE,
    N_GLOBAL,
    N_REFERENCE,
    N_TIMING,
    R_DE,
    R_E,
    R_ENABLED,
    R_THETA,
    R_W,
    T_CUR,
    T_DT,
    T_N,
    T_POS,
    T_SPD,
    T_STUCK_FROM,
    T_STUCK_SIDE,
    T_T0,
    run_block,
)
from virtual_hw.loops import (
    C_ENC,
    C_ENCCHK,
    C_PHIPREV,
    N_CONTROLLER,
    firmware_parameters,
    quantise,
)
from virtual_hw.parameters import ActuatorConfig, load_config
from virtual_hw.plant import PLANT_STATES, X_PHIM, X_THL, initial_plant_state, side_parameters
from virtual_hw.supervised_drive import SupervisedDrive
from virtual_hw.supervisor import Supervisor

RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
IntArray = npt.NDArray[np.int64]


def _grid(start_exclusive: int, stop_inclusive: int, period: int) -> IntArray:
    """Multiples of ``period`` in (start, stop]."""
    first = (start_exclusive // period + 1) * period
    return np.arange(first, stop_inclusive + 1, period, dtype=np.int64)


class VirtualDrive(SupervisedDrive):
    """Firmware + plant of the virtual actuator in drive time (implements DriveModel)."""

    def __init__(self, config: ActuatorConfig, *, strategy: Strategy | None = None,
                 seed: int = 0) -> None:
        p = config.parameters
        self._config = config
        self._dt_us = p.simulation.step_us
        fw = p.firmware
        self._current_period_us = round(1e6 / fw.current_rate_hz)
        self._speed_period_us = round(1e6 / fw.speed_rate_hz)
        self._position_period_us = round(1e6 / fw.position_rate_hz)
        self._side = side_parameters(config)
        self._fw = firmware_parameters(config)
        self._plant = initial_plant_state(gear_ratio=p.load.gear_ratio)
        self._ctrl = np.zeros((2, N_CONTROLLER))
        quantum = 2.0 * math.pi / 2**p.sensors.encoder_bits
        self._encoder_bits = p.sensors.encoder_bits
        for s in (0, 1):
            self._ctrl[s, C_PHIPREV] = self._plant[s, X_PHIM]
            self._ctrl[s, C_ENC] = quantise(self._plant[s, X_THL], quantum)
            self._ctrl[s, C_ENCCHK] = self._ctrl[s, C_ENC]
        self._glob = np.zeros(N_GLOBAL)
        current_seed, force_seed = np.random.SeedSequence(seed).spawn(2)
        self._current_rng = np.random.default_rng(current_seed)
        self._force_rng = np.random.default_rng(force_seed)
        chosen = strategy if strategy is not None else p.simulation.strategy
        ident = p.identity
        self._firmware_version = ident.firmware_version
        self._serial = ident.serial_number
        self._build_hash = config.parameter_hash
        self._supervisor = Supervisor(config.command_limits, config.supervisor,
                                      self._identity_for(Strategy(chosen)), Strategy(chosen))
        d = config.defects
        self._timing = np.zeros(N_TIMING, dtype=np.int64)
        self._timing[T_DT] = self._dt_us
        self._timing[T_CUR] = self._current_period_us
        self._timing[T_SPD] = self._speed_period_us
        self._timing[T_POS] = self._position_period_us
        self._timing[T_STUCK_SIDE] = d.stuck_encoder_side
        self._timing[T_STUCK_FROM] = round(d.stuck_encoder_from_s * 1e6)
        self._time_us = 0  # drive time (last until_us)
        self._sim_us = 0  # time the plant is integrated to (a multiple of the step)

    @classmethod
    def from_file(cls, path: str | Path | None = None, overrides: Sequence[str] = (), *,
                  strategy: Strategy | None = None, seed: int = 0) -> VirtualDrive:
        """Build from a parameter file (default: the nominal one) and overrides."""
        return cls(load_config(path, overrides), strategy=strategy, seed=seed)

    # -- DriveModel properties ------------------------------------------------
    @property
    def config(self) -> ActuatorConfig:
        return self._config

    @property
    def supervisor(self) -> Supervisor:
        return self._supervisor

    @property
    def time_us(self) -> int:
        return self._time_us

    @property
    def step_us(self) -> int:
        return self._dt_us

    def plant_state(self) -> dict[str, tuple[float, float]]:
        """True plant states of both sides (diagnostics; not on the wire)."""
        return {name: (float(self._plant[0, i]), float(self._plant[1, i]))
                for i, name in enumerate(PLANT_STATES)}

    @property
    def true_force_n(self) -> float:
        """Actual output force at the last step (before the force sensor)."""
        return float(self._glob[G_TRUE_FORCE])

    def _identity_for(self, strategy: Strategy) -> DriveIdentity:
        return DriveIdentity(firmware_version=self._firmware_version,
                             serial_number=self._serial, build_hash=self._build_hash,
                             strategy=strategy)

    # -- simulation -----------------------------------------------------------------
    def advance(self, until_us: int) -> TelemetryBlock:
        """Run firmware and plant until ``until_us``; one kernel call for the block."""
        until_us = int(until_us)
        previous = self._time_us
        if until_us < previous:
            raise VirtualHwError(
                f"advance: expected a drive time >= {previous} us, but got {until_us} us")
        dt = self._dt_us
        t0 = self._sim_us
        t_end = max(t0, (until_us // dt) * dt)
        n_steps = (t_end - t0) // dt
        period = self._position_period_us
        ticks = np.arange(-(-t0 // period) * period, t_end, period, dtype=np.int64)
        status_times = _grid(previous, until_us, STATUS_PERIOD_US)
        planned_status = status_times[status_times <= t_end]
        plan_times = self._plan_times(ticks, planned_status, t_end)
        plan = self._supervisor.plan(plan_times)
        n_ticks = ticks.shape[0]
        at_ticks: slice | IntArray = slice(0, n_ticks)
        if plan_times.shape[0] > n_ticks + 1:
            at_ticks = np.searchsorted(plan_times, ticks)
        fast_times = _grid(t0, t_end, FAST_PERIOD_US)
        slow_times = _grid(t0, t_end, SLOW_PERIOD_US)
        fast = np.empty((fast_times.shape[0], 3))
        slow = np.empty((slow_times.shape[0], 4))
        faults = 0
        if n_steps:
            ref = np.empty((N_REFERENCE, n_ticks))
            ref[R_THETA] = plan.mean_angle_rad[at_ticks]
            ref[R_E] = plan.half_difference_rad[at_ticks]
            ref[R_DE] = plan.half_difference_rate_rad_s[at_ticks]
            ref[R_W] = plan.speed_rad_s[at_ticks]
            ref[R_ENABLED] = plan.enabled[at_ticks]
            timing = self._timing.copy()
            timing[T_T0] = t0
            timing[T_N] = n_steps
            current_noise = np.asarray(
                self._current_rng.standard_normal((n_steps, 2), dtype=np.float32))
            force_noise = np.asarray(
                self._force_rng.standard_normal((fast_times.shape[0],), dtype=np.float32))
            faults = run_block(
                self._plant, self._ctrl, self._glob, self._side, self._fw,
                int(self._supervisor.strategy), timing, ref, current_noise, force_noise,
                fast, slow)
        self._sim_us = t_end
        self._time_us = until_us
        at_status = np.searchsorted(plan_times, planned_status)
        state = np.empty(status_times.shape[0], dtype=np.int64)
        bits = np.empty(status_times.shape[0], dtype=np.int64)
        n_planned = planned_status.shape[0]
        state[:n_planned] = plan.state[at_status]
        bits[:n_planned] = plan.fault_bits[at_status]
        if faults:
            self._supervisor.fault(t_end, int(faults))
            if n_planned and planned_status[-1] == t_end:
                state[n_planned - 1] = int(self._supervisor.state)
                bits[n_planned - 1] = self._supervisor.fault_bits
        state[n_planned:] = int(self._supervisor.state)
        bits[n_planned:] = self._supervisor.fault_bits
        return self._telemetry(fast_times, fast, slow_times, slow, status_times, state, bits)

    def _plan_times(self, ticks: IntArray, status: IntArray, t_end: int) -> IntArray:
        """Position-loop times plus the status times that are not among them."""
        if status.shape[0] == 0:
            return ticks
        if STATUS_PERIOD_US % self._position_period_us == 0:  # all but t_end are ticks
            return np.append(ticks, t_end) if status[-1] == t_end else ticks
        return np.union1d(ticks, status)

    def _telemetry(self, fast_times: IntArray, fast: npt.NDArray[np.float64],
                   slow_times: IntArray, slow: npt.NDArray[np.float64],
                   status_times: IntArray, state: IntArray, bits: IntArray) -> TelemetryBlock:
        counts_per_turn = 2**self._encoder_bits
        lsb_rad = 2.0 * math.pi / counts_per_turn
        positions = (np.rint(fast[:, 1:3] / lsb_rad) % counts_per_turn) * (360.0 / counts_per_turn)
        return TelemetryBlock(
            fast_time_us=fast_times,
            force_n=fast[:, 0].copy(),
            position1_deg=positions[:, 0].copy(),
            position2_deg=positions[:, 1].copy(),
            slow_time_us=slow_times,
            speed1_rpm=slow[:, 0] * RAD_S_TO_RPM,
            speed2_rpm=slow[:, 1] * RAD_S_TO_RPM,
            current1_a=slow[:, 2].copy(),
            current2_a=slow[:, 3].copy(),
            status_time_us=status_times,
            state=state,
            fault_bits=bits,
        )
