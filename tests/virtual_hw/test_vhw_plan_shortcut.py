"""The per-block fast path of the supervisor's planning is bit-identical to the
elementwise evaluation: the same scripted commands give the same bytes of every
reference and of every telemetry signal with the shortcut on and off."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.limits import CommandLimits
from drivers.protocol import ControlRequest, DriveState, Strategy
from virtual_hw.interface import DriveIdentity, TelemetryBlock
from virtual_hw.simulation import VirtualDrive
from virtual_hw.supervisor import ReferencePlan, Supervisor, SupervisorConfig
from virtual_hw.supervisor_records import N_REFERENCE, R_ENABLED, R_THETA

IDENTITY = DriveIdentity((1, 2, 3), 42, 0x12345678, Strategy.CROSS_COUPLED)
PLAN_FIELDS = ("times_us", "mean_angle_rad", "half_difference_rad",
               "half_difference_rate_rad_s", "speed_rad_s", "state", "fault_bits", "enabled")
TELEMETRY_FIELDS = ("fast_time_us", "force_n", "position1_deg", "position2_deg",
                    "slow_time_us", "speed1_rpm", "speed2_rpm", "current1_a", "current2_a",
                    "status_time_us", "state", "fault_bits")
# (drive time us, command): enable, set-points (amplitude, frequency and phase steps,
# zero force), disable to rest, enable again; heartbeats stop at 3.2 s (watchdog).
SCRIPT: dict[int, tuple[str, tuple[float, ...]]] = {
    0: ("enable", ()), 100_000: ("force", (600.0, 21.5, 0.0)),
    1_200_000: ("force", (900.0, 20.0, 180.0)), 1_400_000: ("force", (0.0, 22.0, 90.0)),
    1_500_000: ("disable", ()), 2_800_000: ("enable", ()),
    2_900_000: ("force", (700.0, 19.5, 10.0)),
}
HEARTBEATS_UNTIL_US = 3_200_000
END_US = 3_800_000


def _same_bytes(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal dtype, shape and bytes (so -0.0 and 0.0 differ, unlike ==)."""
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _command(target: VirtualDrive | Supervisor, now_us: int, what: str,
             args: tuple[float, ...]) -> None:
    if isinstance(target, Supervisor):
        if what == "force":
            target.command_force(now_us, *args)
        else:
            request = ControlRequest.ENABLE if what == "enable" else ControlRequest.DISABLE
            target.control(now_us, int(request), int(target.strategy))
        return
    if what == "force":
        target.command_force(*args)
    else:
        request = ControlRequest.ENABLE if what == "enable" else ControlRequest.DISABLE
        target.control(int(request), int(target.strategy))


def _drive_telemetry(shortcut: bool, overrides: list[str], strategy: Strategy,
                     block_us: int) -> list[TelemetryBlock]:
    drive = VirtualDrive.from_file(overrides=overrides, strategy=strategy, seed=5)
    drive.supervisor.constant_segment_shortcut = shortcut
    blocks = []
    while drive.time_us < END_US:
        t = drive.time_us
        if t in SCRIPT:
            _command(drive, t, *SCRIPT[t])
        if t < HEARTBEATS_UNTIL_US:
            drive.heartbeat()
        blocks.append(drive.advance(min(t + block_us, (t // 100_000 + 1) * 100_000)))
    return blocks


@pytest.mark.parametrize(("overrides", "strategy", "block_us"), [
    ([], Strategy.CROSS_COUPLED, 100_000),
    (["defects.amplitude_slew_n_per_s=3000"], Strategy.CROSS_COUPLED, 100_000),
    ([], Strategy.PARALLEL, 35_000),
])
def test_drive_telemetry_is_identical_with_and_without_the_shortcut(
        overrides: list[str], strategy: Strategy, block_us: int) -> None:
    fast = _drive_telemetry(True, overrides, strategy, block_us)
    slow = _drive_telemetry(False, overrides, strategy, block_us)
    assert len(fast) == len(slow) > 30
    for a, b in zip(fast, slow, strict=True):
        for name in TELEMETRY_FIELDS:
            assert _same_bytes(getattr(a, name), getattr(b, name)), name
    states = {int(s) for block in fast for s in block.state}
    # The script reaches every state, so every fill path ran.
    assert {int(DriveState.DISABLED), int(DriveState.SPIN_UP), int(DriveState.RUNNING),
            int(DriveState.STOPPING), int(DriveState.FAULT)} <= states


def _supervisor_plans(shortcut: bool, slew: float | None) -> list[ReferencePlan]:
    sup = Supervisor(CommandLimits(), SupervisorConfig(amplitude_slew_n_per_s=slew),
                     IDENTITY, Strategy.CROSS_COUPLED)
    sup.constant_segment_shortcut = shortcut
    plans = []
    for start in range(0, END_US, 50_000):
        if start in SCRIPT:
            _command(sup, start, *SCRIPT[start])
        if start < HEARTBEATS_UNTIL_US:
            sup.heartbeat(start)
        plans.append(sup.plan(np.arange(start + 500, start + 50_001, 500, dtype=np.int64)))
    return plans


@pytest.mark.parametrize("slew", [None, 4000.0])
def test_plans_are_identical_with_and_without_the_shortcut(slew: float | None) -> None:
    fast = _supervisor_plans(True, slew)
    slow = _supervisor_plans(False, slew)
    for a, b in zip(fast, slow, strict=True):
        for name in PLAN_FIELDS:
            assert _same_bytes(getattr(a, name), getattr(b, name)), name
    running = [p for p in fast if np.all(p.state == int(DriveState.RUNNING))]
    assert running  # the shortcut's main case was planned
    # While running the mean angle advances by w* per sample (0.5 ms), rel. 1e-9.
    p = running[0]
    step = np.diff(p.mean_angle_rad)
    assert np.allclose(step, p.speed_rad_s[1:] * 500e-6, rtol=1e-9, atol=0.0)


def test_plan_into_writes_the_reference_rows() -> None:
    sup = Supervisor(CommandLimits(), SupervisorConfig(), IDENTITY, Strategy.CROSS_COUPLED)
    times = np.arange(1_000, 5_001, 1_000, dtype=np.int64)
    rows = np.full((N_REFERENCE, times.shape[0]), np.nan)
    state = np.full(times.shape[0], -1, dtype=np.int64)
    bits = np.full(times.shape[0], -1, dtype=np.int64)
    sup.plan_into(times, rows, state, bits)
    assert not np.isnan(rows).any()
    assert np.all(rows[R_ENABLED] == 0.0)  # at rest: loops off
    assert np.all(rows[R_THETA] == rows[R_THETA, 0])  # held angle
    assert np.all(state == int(DriveState.DISABLED)) and np.all(bits == 0)
    assert sup.time_us == 5_000
