"""Injectable defects of the virtual drive: how a bad firmware build or a worn
actuator is played, so the bench can be shown to catch it.

Every field is neutral by default (scale 1, offset 0, off). They are set in the
``[defects]`` table of the parameter file or by overrides such as
``defects.phase_offset_deg=10``. The link defects of that table (dropouts,
corrupted frames, a drive that stops answering) go to
:class:`virtual_hw.interface.LinkDefects` for the CAN node; the others act in
the model:

* ``side2_*_scale``: side-to-side parameter mismatch (side 2 scaled);
* ``extra_backlash1/2_rad``: added backlash per side (eq. 30 half gap);
* ``*_gain_scale``: firmware loop-gain errors (Kp and Ki scaled together);
* ``frequency_scale_error``: the firmware makes f* (1 + error) instead of f*;
* ``phase_offset_deg``: the firmware adds an offset to phi*;
* ``amplitude_slew_n_per_s``: a slow command slew (overrides the supervisor's);
* ``stuck_encoder_side/from_s``: one load encoder freezes from a drive time on.
"""

from __future__ import annotations

from dataclasses import dataclass

from virtual_hw.interface import LinkDefects
from virtual_hw.parameter_spec import spec


@dataclass(frozen=True)
class Defects:
    side2_inertia_scale: float = spec("1", 0.0, 100.0, lo_open=True, default=1.0)
    side2_friction_scale: float = spec("1", 0.0, 100.0, default=1.0)
    side2_torque_constant_scale: float = spec("1", 0.0, 10.0, lo_open=True, default=1.0)
    extra_backlash1_rad: float = spec("rad", 0.0, 0.5, default=0.0)
    extra_backlash2_rad: float = spec("rad", 0.0, 0.5, default=0.0)
    current_gain_scale: float = spec("1", 0.0, 100.0, lo_open=True, default=1.0)
    speed_gain_scale: float = spec("1", 0.0, 100.0, lo_open=True, default=1.0)
    position_gain_scale: float = spec("1", 0.0, 100.0, lo_open=True, default=1.0)
    difference_gain_scale: float = spec("1", 0.0, 100.0, lo_open=True, default=1.0)
    frequency_scale_error: float = spec("1 (relative)", -0.5, 0.5, default=0.0)
    phase_offset_deg: float = spec("deg", -360.0, 360.0, default=0.0)
    amplitude_slew_n_per_s: float = spec("N/s (0: nominal)", 0.0, None, default=0.0)
    stuck_encoder_side: int = spec("side", choices=(0, 1, 2), default=0)
    stuck_encoder_from_s: float = spec("s", 0.0, None, default=0.0)
    dropout_start_s: float | None = spec("s", 0.0, None, default=None)
    dropout_duration_s: float = spec("s", 0.0, None, default=0.0, allow_inf=True)
    corrupt_every_n: int = spec("frames", 0, None, default=0)
    stop_answering_at_s: float | None = spec("s", 0.0, None, default=None)

    @property
    def link(self) -> LinkDefects:
        """The defects the CAN node injects."""
        return LinkDefects(
            dropout_start_s=self.dropout_start_s,
            dropout_duration_s=self.dropout_duration_s,
            corrupt_every_n=self.corrupt_every_n,
            stop_answering_at_s=self.stop_answering_at_s,
        )
