"""Stimulus parameters of the Table 4 procedures, with the reason for each default.

These say *what the bench asks the drive to do*; the acceptance limits (what
counts as a pass) live in the spec file. Every number here is the bench's
choice unless it is cited from the paper (Hao et al., IEEE Access 2020).

Capability used below: F_max(f) = 4 m r w^2 (paper eq. 3); with the nominal
m r = 0.02 kg m (drivers/limits.py) that is 1140 N at 19 Hz, 1460 N at
21.5 Hz and 1671 N at 23 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.protocol import RATED_FREQUENCY_HZ

# The levels and durations below are the ones procedures/table4.toml's spans were written
# for (its [procedures.*.parameters] tables): the spec's measurement spans (e.g. steady
# state over 1..2 s after the step) only fit inside an observation at least that long.
#
# 800 N is 55 % of F_max at the rated frequency and 70 % at 19 Hz: dtheta is then near
# 2 acos(0.55) = 113 deg, away from dtheta = 0 (where F is insensitive to dtheta) and from
# dtheta = pi (where a small dtheta error is a large relative force error).
BASE_AMPLITUDE_N = 800.0
# The amplitude step goes 500 -> 800 N: the middle of what 4 m r w^2 allows at 21.5 Hz,
# far from both zero and the amplitude limit (table4.toml).
AMPLITUDE_STEP_BASE_N = 500.0
# Settling before a step: the spin-up transient is over and the pre-step level is steady.
# 2 s is four times the Table 4 settling limit (0.5 s).
SETTLE_S = 2.0
# Observation after a step: the spec's settling span is 0..2 s and its steady-state span
# 1..2 s after the applied time (table4.toml).
OBSERVE_S = 2.0
# Spin-up from standstill to the working band: generous for any plausible drive; a drive
# that has not reached RUNNING by then is a run error, not a measurement.
SPIN_UP_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class MinimumForceParameters:
    """dtheta = pi at the rated frequency: commanded amplitude 0 N (paper Fig. 11(c))."""

    frequency_hz: float = RATED_FREQUENCY_HZ  # Table 4 rated operating frequency
    # Residual force is measured while the drive holds dtheta = pi; settle first because
    # the drive may arrive from a large force level of the previous procedure.
    settle_s: float = SETTLE_S
    observe_s: float = 3.0  # 64 periods; the spec's span is 0..3 s of the observation
    spin_up_timeout_s: float = SPIN_UP_TIMEOUT_S

    @property
    def planned_s(self) -> float:
        return self.settle_s + self.observe_s


@dataclass(frozen=True)
class AmplitudeStepParameters:
    """+300 N amplitude step at the rated frequency (Table 4, paper Fig. 12)."""

    frequency_hz: float = RATED_FREQUENCY_HZ
    base_amplitude_n: float = AMPLITUDE_STEP_BASE_N
    step_n: float = 300.0  # Table 4: "settling time of amplitude change 300 N"
    phase_deg: float = 0.0
    settle_s: float = SETTLE_S
    observe_s: float = OBSERVE_S
    spin_up_timeout_s: float = SPIN_UP_TIMEOUT_S

    @property
    def planned_s(self) -> float:
        return self.settle_s + self.observe_s


@dataclass(frozen=True)
class FrequencyStepParameters:
    """+1 Hz frequency step, 21.5 -> 22.5 Hz (Table 4, paper Fig. 13)."""

    base_frequency_hz: float = RATED_FREQUENCY_HZ
    step_hz: float = 1.0  # Table 4: "settling time of frequency change 1 Hz"
    amplitude_n: float = BASE_AMPLITUDE_N
    phase_deg: float = 0.0
    settle_s: float = SETTLE_S
    observe_s: float = OBSERVE_S
    spin_up_timeout_s: float = SPIN_UP_TIMEOUT_S

    @property
    def planned_s(self) -> float:
        return self.settle_s + self.observe_s


@dataclass(frozen=True)
class PhaseStepParameters:
    """180 deg phase step at the rated frequency (Table 4, paper Fig. 14)."""

    frequency_hz: float = RATED_FREQUENCY_HZ
    amplitude_n: float = BASE_AMPLITUDE_N
    base_phase_deg: float = 0.0
    step_deg: float = 180.0  # Table 4: "settling time of phase change 180 deg"
    settle_s: float = SETTLE_S
    observe_s: float = OBSERVE_S
    spin_up_timeout_s: float = SPIN_UP_TIMEOUT_S

    @property
    def planned_s(self) -> float:
        return self.settle_s + self.observe_s


@dataclass(frozen=True)
class FrequencyAccuracyParameters:
    """Steady operation at points across the working band 19..23 Hz (Table 4)."""

    # Both band edges, the rated frequency and points between (issue 5 asks for at least
    # these five).
    frequencies_hz: tuple[float, ...] = (19.0, 20.0, 21.5, 22.0, 23.0)
    amplitude_n: float = BASE_AMPLITUDE_N
    phase_deg: float = 0.0
    # Each point: settle (a 1..2.5 Hz change settles like the 1 Hz step: 1.5 s is three
    # times the 0.5 s settling limit) then observe (the spec's span is 0..2 s of it).
    settle_s: float = 1.5
    observe_s: float = 2.0
    spin_up_timeout_s: float = SPIN_UP_TIMEOUT_S

    @property
    def planned_s(self) -> float:
        return len(self.frequencies_hz) * (self.settle_s + self.observe_s)


@dataclass(frozen=True)
class SynchronizationParameters:
    """The paper's Fig. 11 conditions: reference dtheta = pi at the rated frequency."""

    frequency_hz: float = RATED_FREQUENCY_HZ
    settle_s: float = SETTLE_S
    # 3 s: 64 periods of the rated frequency, long enough to see the speed-difference
    # oscillation the eccentric load makes once per revolution (Fig. 11(a)); the spec's
    # span is 0..3 s of the observation.
    observe_s: float = 3.0
    spin_up_timeout_s: float = SPIN_UP_TIMEOUT_S

    @property
    def planned_s(self) -> float:
        return self.settle_s + self.observe_s
