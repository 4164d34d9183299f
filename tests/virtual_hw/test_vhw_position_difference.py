"""What the position-difference error at dtheta = pi is made of (docs/design-notes.md).

The synchronization measurement reads ~2 pi / 512 rad (32 counts of the 14-bit load
encoders) in nominal runs of both strategies. These tests pin the explanation on the
model itself: the error is a once-per-revolution excursion driven by the eccentric
masses' gravity torque (which reverses every turn, so each side crosses its gear
backlash), its size is set by the position-loop gain, the encoder grid only rounds
it, and with Kpp = Kpd and no regulator limit active the two strategies are the same
linear law, so they give the same error.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from vhw_drive_harness import DriveRun

from drivers.protocol import Strategy

FloatArray = npt.NDArray[np.float64]

FREQUENCY_HZ = 21.5  # the synchronization procedure's frequency (procedures/table4.toml)
# Steady span: 1 s (21 revolutions) after 1.3 s of spin-up and settling; the excursion
# is periodic per revolution, so 1 s holds every phase of it many times.
SPAN_S = (1.3, 2.3)
QUANTUM_14_BIT = 2 * math.pi / 2**14
HIGH_RESOLUTION = "sensors.encoder_bits=24"  # encoder grid far below the 16-bit telemetry LSB


def _error(overrides: list[str], strategy: Strategy = Strategy.CROSS_COUPLED
           ) -> tuple[FloatArray, FloatArray]:
    """(position-difference error rad, load angle theta_1 rad) over SPAN_S at 0 N."""
    run = DriveRun(strategy, overrides=overrides)
    run.command(0.0, FREQUENCY_HZ, 0.0)
    run.until(SPAN_S[1])
    t, _, p1, _ = run.fast()
    m = (t > SPAN_S[0]) & (t <= SPAN_S[1])
    return run.position_difference_error(*SPAN_S), p1[m]


def _peak(e: FloatArray) -> float:
    return float(np.max(np.abs(e)))


@pytest.fixture(scope="module")
def nominal() -> tuple[FloatArray, FloatArray]:
    return _error([])


def test_error_is_a_once_per_revolution_excursion(nominal: tuple[FloatArray,
                                                                  FloatArray]) -> None:
    e, theta1 = nominal
    basis = np.column_stack([np.ones_like(theta1), np.cos(theta1), np.sin(theta1)])
    c, *_ = np.linalg.lstsq(basis, e, rcond=None)
    residual = e - basis @ c
    # the first harmonic in the load angle carries > 90 % of the error's power
    assert float(np.mean(residual**2)) < 0.1 * float(np.mean(e**2))
    # side 1 leads (e > 0) around theta_1 = 90 deg, where its masses descend and the
    # gravity torque drives it while side 2 (at 270 deg) is braked
    leading = float(np.degrees(np.arctan2(c[2], c[1])))
    assert 45.0 < leading < 135.0


def test_gravity_torque_across_the_backlash_drives_the_error(
        nominal: tuple[FloatArray, FloatArray]) -> None:
    # no gravity torque: the friction keeps each mesh on its driving flank, no crossing
    weightless, _ = _error(["load.gravity_m_s2=0"])
    assert _peak(weightless) < 0.1 * _peak(nominal[0])
    # no backlash: the torque still reverses, but the loops hold the load through it
    tight, _ = _error(["load.backlash1_rad=0", "load.backlash2_rad=0"])
    assert _peak(tight) < 0.2 * _peak(nominal[0])
    # twice the gaps: about twice the error (it grows with alpha_1 + alpha_2)
    loose, _ = _error(["load.backlash1_rad=0.008", "load.backlash2_rad=0.012"])
    assert 1.6 * _peak(nominal[0]) < _peak(loose) < 2.4 * _peak(nominal[0])


def test_encoder_grid_only_rounds_the_error(nominal: tuple[FloatArray, FloatArray]) -> None:
    fine, _ = _error([HIGH_RESOLUTION])
    # the difference of two encoders is on the 14-bit grid; without it the peak moves
    # by at most one quantum (rounding), not to another size
    assert np.allclose(nominal[0] / QUANTUM_14_BIT, np.round(nominal[0] / QUANTUM_14_BIT),
                       atol=1e-3)
    assert abs(_peak(fine) - _peak(nominal[0])) <= QUANTUM_14_BIT + 1e-9
    # a stiffer position loop (both P gains doubled) shrinks the same excursion
    stiff, _ = _error([HIGH_RESOLUTION, "defects.position_gain_scale=2",
                       "defects.difference_gain_scale=2"])
    assert _peak(stiff) < 0.75 * _peak(fine)


def test_equal_gains_make_both_strategies_one_law(nominal: tuple[FloatArray,
                                                                 FloatArray]) -> None:
    parallel, _ = _error([], Strategy.PARALLEL)
    assert parallel.shape == nominal[0].shape
    # same linear map (virtual_hw/loops.py): the errors agree sample by sample to a
    # few encoder counts
    assert float(np.max(np.abs(parallel - nominal[0]))) <= 4 * QUANTUM_14_BIT + 1e-9
    # a different difference gain separates them: the cross-coupled error changes
    detuned, _ = _error(["defects.difference_gain_scale=2"])
    assert float(np.sqrt(np.mean((detuned - nominal[0]) ** 2))) > 0.2 * float(
        np.sqrt(np.mean(nominal[0] ** 2)))
