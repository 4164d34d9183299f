"""Each kind of counter/CRC fault is detected, counted, and never yields values."""

from __future__ import annotations

import can
import pytest

from drivers.codec import Codec, Receiver, Transmitter
from drivers.e2e import FrameCheck

CODEC = Codec()
FORCE_ID = CODEC.frame_id("TelemetryForce")


def force_frames(count: int) -> list[can.Message]:
    tx = Transmitter(CODEC)
    return [tx.message("TelemetryForce", {"DriveTime": 1000 * (i + 1), "Force": 10.0 * i})
            for i in range(count)]


def corrupt(msg: can.Message, data: bytes) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, data=data,
                       is_extended_id=msg.is_extended_id)


def feed(frames: list[can.Message]) -> tuple[Receiver, list[FrameCheck], list[bool]]:
    rx = Receiver(CODEC)
    results = [rx.receive(m) for m in frames]
    return rx, [r.check for r in results], [r.signals is not None for r in results]


def test_in_order_frames_are_all_used() -> None:
    rx, checks, usable = feed(force_frames(20))  # wraps the 4-bit counter
    assert checks == [FrameCheck.OK] * 20 and all(usable)
    assert rx.stats.ok == 20 and rx.stats.errors == 0 and rx.stats.lost == 0


def test_lost_frames_are_counted_and_the_next_good_frame_is_used() -> None:
    frames = force_frames(6)
    rx, checks, usable = feed([frames[0], frames[1], frames[4], frames[5]])
    assert checks == [FrameCheck.OK, FrameCheck.OK, FrameCheck.LOST_BEFORE, FrameCheck.OK]
    assert all(usable)
    assert rx.stats.lost == 2
    assert rx.stats.per_message["TelemetryForce"]["lost"] == 2


@pytest.mark.parametrize(
    ("kind", "stat"),
    [("repeated", "repeated"), ("out_of_order", "out_of_order"), ("bad_crc", "bad_crc"),
     ("wrong_length", "wrong_length"), ("unknown_id", "unknown_id"),
     ("extended_id", "unknown_id")],
)
def test_faulty_frames_are_detected_counted_and_never_used(kind: str, stat: str) -> None:
    frames = force_frames(5)
    good = frames[:4]
    if kind == "repeated":
        bad = frames[3]
    elif kind == "out_of_order":
        bad = frames[1]
    elif kind == "bad_crc":
        data = bytearray(frames[4].data)
        data[5] ^= 0x01  # one flipped bit in the force value
        bad = corrupt(frames[4], bytes(data))
    elif kind == "wrong_length":
        bad = corrupt(frames[4], bytes(frames[4].data[:7]))
    elif kind == "unknown_id":
        bad = can.Message(arbitration_id=0x7FF, data=bytes(frames[4].data), is_extended_id=False)
    else:
        bad = can.Message(arbitration_id=FORCE_ID, data=bytes(frames[4].data),
                          is_extended_id=True)
    rx, checks, usable = feed([*good, bad])
    assert checks[:4] == [FrameCheck.OK] * 4 and all(usable[:4])
    assert checks[4] == FrameCheck(stat)
    assert usable[4] is False
    assert getattr(rx.stats, stat) == 1
    assert rx.stats.errors == 1 and rx.stats.ok == 4
    name = f"0x{bad.arbitration_id:03X}" if stat == "unknown_id" else "TelemetryForce"
    assert rx.stats.per_message[name][stat] == 1


def test_a_stream_resynchronises_after_a_counter_jump() -> None:
    frames = force_frames(16)
    # 0..3 arrive, then a gap lands the counter "behind" (delta > 7): two consecutive
    # frames after it resynchronise, the first is refused as out of order
    rx, checks, usable = feed([*frames[:4], frames[12], frames[13], frames[14]])
    assert checks[4] == FrameCheck.OUT_OF_ORDER and not usable[4]
    assert checks[5] == FrameCheck.LOST_BEFORE and usable[5]
    assert checks[6] == FrameCheck.OK
    assert rx.stats.out_of_order == 1
