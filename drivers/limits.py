"""What the bench may command: the working band and the force the actuator can make.

The force amplitude cannot exceed F_max(f) = 4 m r w^2 (paper eq. 3 with
dtheta = 0), w = 2 pi f; ``eccentric_moment_kg_m`` is m r of one eccentric wheel.
The default matches the nominal virtual actuator (virtual_hw/nominal.toml) and
is overridden per DUT from the station file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.errors import CommandInvalid
from drivers.protocol import BAND_MAX_HZ, BAND_MIN_HZ

NOMINAL_ECCENTRIC_MOMENT_KG_M = 0.02  # m = 0.4 kg at r = 0.05 m (see virtual_hw/nominal.toml)


@dataclass(frozen=True)
class CommandLimits:
    frequency_min_hz: float = BAND_MIN_HZ
    frequency_max_hz: float = BAND_MAX_HZ
    eccentric_moment_kg_m: float = NOMINAL_ECCENTRIC_MOMENT_KG_M

    def max_amplitude_n(self, frequency_hz: float) -> float:
        omega = 2.0 * math.pi * frequency_hz
        return 4.0 * self.eccentric_moment_kg_m * omega * omega

    def check(self, amplitude_n: float, frequency_hz: float, phase_deg: float) -> None:
        """Raise :class:`CommandInvalid` naming the quantity, the expected range and the value."""
        for name, value in (("amplitude", amplitude_n), ("frequency", frequency_hz),
                            ("phase", phase_deg)):
            if not math.isfinite(value):
                raise CommandInvalid(name, value, "a finite number")
        if not self.frequency_min_hz <= frequency_hz <= self.frequency_max_hz:
            raise CommandInvalid(
                "frequency", frequency_hz,
                f"{self.frequency_min_hz:g}..{self.frequency_max_hz:g} Hz (working band)",
                given=f"{frequency_hz:g} Hz")
        f_max = self.max_amplitude_n(frequency_hz)
        if not 0.0 <= amplitude_n <= f_max:
            raise CommandInvalid(
                "amplitude", amplitude_n, f"0..{f_max:.1f} N (4 m w^2 r at {frequency_hz:g} Hz)",
                given=f"{amplitude_n:g} N")
        if not 0.0 <= phase_deg < 360.0:
            raise CommandInvalid("phase", phase_deg, "0..<360 deg", given=f"{phase_deg:g} deg")
