"""Procedure windows built from synthetic force with known truth (no drive, no file).

Not a test module: imported by tests/procedures/test_procedures_*.py. The scorers only
read :class:`procedures.window.ProcedureWindow` records, so a window built here is
scored exactly like one decoded from a recording.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from procedures.spec import default_spec_path, parse_spec
from procedures.spec_records import Spec
from procedures.window import ForceCommandRecord, ProcedureWindow, ReferenceTimeline

US_PER_S = 1_000_000
Gain = Callable[[np.ndarray], np.ndarray]


def command(sequence: int, amplitude_n: float, frequency_hz: float, phase_deg: float,
            applied_us: int, purpose: str) -> ForceCommandRecord:
    """An applied, acknowledged force command (sent 2 ms before it took effect)."""
    return ForceCommandRecord(sequence, amplitude_n, frequency_hz, phase_deg,
                              sent_us=applied_us - 2_000, applied_us=applied_us, result=0,
                              purpose=purpose)


def window_from_commands(procedure: str, commands: Sequence[ForceCommandRecord], *,
                         start_us: int, end_us: int, gain: Gain | None = None,
                         phase_offset_deg: float = 0.0, noise_rms_n: float = 5.0,
                         force: Callable[[np.ndarray, ReferenceTimeline], np.ndarray] | None
                         = None, seed: int = 1) -> ProcedureWindow:
    """A window whose force follows the reference of ``commands`` at 1 kHz.

    Default force: gain(t) * F*(t) with the phase shifted by ``phase_offset_deg``, plus
    white noise; ``force(t, reference)`` replaces the noiseless part.
    """
    reference = ReferenceTimeline.from_commands(commands)
    t = np.arange(start_us, end_us, 1_000, dtype=np.int64)
    if force is not None:
        x = force(t, reference)
    else:
        g = gain(t) if gain is not None else np.ones(t.size)
        x = g * reference.amplitude_n(t) * np.cos(reference.phase_rad(t)
                                                  + np.radians(phase_offset_deg))
    x = x + np.random.default_rng(seed).normal(0.0, noise_rms_n, t.size)
    return ProcedureWindow(procedure=procedure, parameters={}, start_us=start_us,
                           end_us=end_us, completed=True, reason="",
                           commands=tuple(commands), reference=reference,
                           force_time_us=t, force_n=np.round(x, 1))


def spec_with(edit: Callable[[dict[str, Any]], None]) -> Spec:
    """The packaged spec with ``edit`` applied to its parsed TOML tables."""
    data = tomllib.loads(default_spec_path().read_text(encoding="utf-8"))
    edit(data)
    return parse_spec(data, path="<edited>")


def measurement_table(data: dict[str, Any], procedure: str, name: str) -> dict[str, Any]:
    table: dict[str, Any] = data["procedures"][procedure]["measurements"][name]
    return table
