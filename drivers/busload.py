"""Worst-case CAN bus load of the protocol's periodic traffic, from the DBC.

Every message with a ``GenMsgCycleTime`` attribute (cantools ``cycle_time``)
is counted at its cycle time; event-only messages (commands, identity) are not
periodic and are left out. Frame length is the worst case for classic CAN with
11-bit identifiers and ``n`` data bytes:

    bits(n) = 47 + 8 n + floor((34 + 8 n - 1) / 4)

47 bits of frame overhead (SOF, identifier, control, CRC, delimiters, ACK,
EOF, intermission) plus the data, plus the most stuff bits the 34 + 8n
stuffable bits can need (one per four after the first): 135 bits for n = 8.
DESIGN.md sets the budget: at most 50 % of the bitrate (1 Mbit/s).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from drivers.codec import load_database

DEFAULT_BITRATE = 1_000_000  # bit/s; the protocol is designed for 1 Mbit/s (DESIGN.md)
BUDGET_PERCENT = 50.0  # DESIGN.md, Protocol requirements


def worst_case_frame_bits(data_bytes: int) -> int:
    """Bits on the wire of a classic 11-bit-ID frame with ``data_bytes`` bytes, worst stuffing."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"expected 0..8 data bytes (classic CAN), but got {data_bytes}")
    return 47 + 8 * data_bytes + (34 + 8 * data_bytes - 1) // 4


@dataclass(frozen=True)
class MessageLoad:
    """Load of one periodic message."""

    name: str
    frame_id: int
    dlc: int
    cycle_ms: float
    frames_per_s: float
    bits_per_frame: int
    bits_per_s: float
    percent: float  # of the bitrate


@dataclass(frozen=True)
class BusLoad:
    """Per-message loads and the total, at one bitrate."""

    bitrate: int
    messages: tuple[MessageLoad, ...]
    event_messages: tuple[str, ...]  # messages without a cycle time (not counted)
    budget_percent: float = BUDGET_PERCENT

    @property
    def total_frames_per_s(self) -> float:
        return sum(m.frames_per_s for m in self.messages)

    @property
    def total_bits_per_s(self) -> float:
        return sum(m.bits_per_s for m in self.messages)

    @property
    def total_percent(self) -> float:
        return 100.0 * self.total_bits_per_s / self.bitrate

    @property
    def within_budget(self) -> bool:
        return self.total_percent <= self.budget_percent


def compute_bus_load(database: Any | None = None, bitrate: int = DEFAULT_BITRATE,
                     budget_percent: float = BUDGET_PERCENT) -> BusLoad:
    """Bus load of the periodic messages of ``database`` (default: drivers/actuator.dbc)."""
    if bitrate <= 0:
        raise ValueError(f"expected a bitrate > 0 bit/s, but got {bitrate}")
    db = database if database is not None else load_database()
    loads: list[MessageLoad] = []
    events: list[str] = []
    for message in sorted(db.messages, key=lambda m: m.frame_id):
        cycle = message.cycle_time
        if not cycle:
            events.append(message.name)
            continue
        frames = 1000.0 / float(cycle)
        bits = worst_case_frame_bits(int(message.length))
        loads.append(MessageLoad(
            name=message.name, frame_id=int(message.frame_id), dlc=int(message.length),
            cycle_ms=float(cycle), frames_per_s=frames, bits_per_frame=bits,
            bits_per_s=frames * bits, percent=100.0 * frames * bits / bitrate,
        ))
    return BusLoad(bitrate=bitrate, messages=tuple(loads), event_messages=tuple(events),
                   budget_percent=budget_percent)


def format_bus_load(load: BusLoad) -> str:
    """The per-message table and the total as plain text."""
    header = (f"{'message':<18} {'id':>5} {'dlc':>3} {'cycle ms':>8} {'frames/s':>9} "
              f"{'bits/frame':>10} {'bit/s':>9} {'% bus':>6}")
    lines = [header, "-" * len(header)]
    for m in load.messages:
        lines.append(f"{m.name:<18} 0x{m.frame_id:03X} {m.dlc:>3} {m.cycle_ms:>8g} "
                     f"{m.frames_per_s:>9.1f} {m.bits_per_frame:>10} {m.bits_per_s:>9.0f} "
                     f"{m.percent:>6.2f}")
    lines.append("-" * len(header))
    verdict = "within budget" if load.within_budget else "OVER BUDGET"
    lines.append(f"{'total':<18} {'':>5} {'':>3} {'':>8} {load.total_frames_per_s:>9.1f} "
                 f"{'':>10} {load.total_bits_per_s:>9.0f} {load.total_percent:>6.2f}")
    lines.append(f"bus load {load.total_percent:.2f} % of {load.bitrate} bit/s "
                 f"(worst-case bit stuffing; budget {load.budget_percent:g} %): {verdict}")
    if load.event_messages:
        lines.append("event messages, not counted: " + ", ".join(load.event_messages))
    return "\n".join(lines)
