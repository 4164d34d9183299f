"""Counter classification: the batch path equals the scalar tracker, and is linear.

Streams are built from the faults a bus shows (in order, losses, repeats, stuck counters,
frames from the past, resynchronisation after a long gap) and checked frame by frame with
:class:`drivers.e2e.CounterTracker` (the reference) and at once with the batch functions.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.e2e import (
    COUNTER_MODULO,
    FRAME_CHECKS,
    CounterTracker,
    FrameCheck,
    check_counter_rows,
    check_counter_streams,
)

# one step of a stream: (kind, amount)
_STEP = st.one_of(
    st.tuples(st.just("next"), st.integers(1, 40)),  # a run of in-order frames
    st.tuples(st.just("lose"), st.integers(1, 6)),  # frames lost, then the next one
    st.tuples(st.just("repeat"), st.integers(1, 5)),  # the last frame again
    st.tuples(st.just("stuck"), st.integers(2, 60)),  # the counter stops moving
    st.tuples(st.just("back"), st.integers(1, 8)),  # a frame from the past
    st.tuples(st.just("jump"), st.integers(0, COUNTER_MODULO - 1)),  # resync after a gap
)


def _stream(start: int, steps: list[tuple[str, int]]) -> list[int]:
    out = [start]
    for kind, amount in steps:
        last = out[-1]
        if kind == "next":
            out += [(last + k) % COUNTER_MODULO for k in range(1, amount + 1)]
        elif kind == "lose":
            out.append((last + amount + 1) % COUNTER_MODULO)
        elif kind in ("repeat", "stuck"):
            out += [last] * amount
        elif kind == "back":
            out.append((last - amount) % COUNTER_MODULO)
        else:  # a new position, then frames that follow it (what resynchronises)
            out += [amount, (amount + 1) % COUNTER_MODULO, (amount + 2) % COUNTER_MODULO]
    return out


STREAMS = st.builds(_stream, st.integers(0, COUNTER_MODULO - 1), st.lists(_STEP, max_size=25))


def _scalar(tracker: CounterTracker, counters: list[int]) -> list[tuple[FrameCheck, int]]:
    return [tracker.check(c) for c in counters]


def _batch(codes: np.ndarray, lost: np.ndarray) -> list[tuple[FrameCheck, int]]:  # type: ignore[type-arg]
    return [(FRAME_CHECKS[int(k)], int(n)) for k, n in zip(codes, lost, strict=True)]


@settings(max_examples=400, deadline=None)
@given(STREAMS, st.integers(0, 3))
def test_batch_classification_equals_the_scalar_tracker(counters: list[int],
                                                        primed: int) -> None:
    scalar, batch = CounterTracker(), CounterTracker()
    for c in counters[:primed]:  # a tracker that already saw part of the stream
        scalar.check(c)
        batch.check(c)
    rest = counters[primed:]
    expected = _scalar(scalar, rest)
    assert _batch(*check_counter_rows(batch, np.array(rest, dtype=np.int64))) == expected
    assert (batch.last, batch.candidate) == (scalar.last, scalar.candidate)


@settings(max_examples=200, deadline=None)
@given(st.lists(STREAMS, min_size=1, max_size=4), st.lists(st.integers(1, 50), max_size=6))
def test_streams_classified_together_and_in_batches_equal_the_scalar_tracker(
        streams: list[list[int]], cuts: list[int]) -> None:
    """Several streams in one call, fed in batches (state carried between batches)."""
    expected = [_scalar(CounterTracker(), s) for s in streams]
    trackers = [CounterTracker() for _ in streams]
    got: list[list[tuple[FrameCheck, int]]] = [[] for _ in streams]
    position = [0] * len(streams)
    for cut in [*cuts, max(map(len, streams))]:
        parts = [s[p:p + cut] for s, p in zip(streams, position, strict=True)]
        position = [p + len(part) for p, part in zip(position, parts, strict=True)]
        present = [k for k, part in enumerate(parts) if part]
        if not present:
            continue
        lengths = [len(parts[k]) for k in present]
        heads = np.cumsum([0, *lengths[:-1]]).astype(np.intp)
        codes, lost = check_counter_streams([trackers[k] for k in present], heads,
                                            np.concatenate([parts[k] for k in present]))
        outcomes = _batch(codes, lost)
        for k, head, length in zip(present, heads.tolist(), lengths, strict=True):
            got[k] += outcomes[head:head + length]
    assert got == expected


class _CountingTracker(CounterTracker):
    """A tracker that counts the frames it had to check one by one."""

    __slots__ = ("calls",)

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def check(self, counter: int) -> tuple[FrameCheck, int]:
        self.calls += 1
        return super().check(counter)


def test_a_stuck_counter_is_classified_without_a_check_per_frame() -> None:
    """Linear work: runs of a stuck counter (repeated, or stuck out of order) cost one
    scalar check each, however long (this was quadratic: 13.6 s for 32,000 frames)."""
    for stuck in ([5] * 100_000, [*range(8), *([15] * 100_000)]):
        tracker = _CountingTracker()
        codes, lost = check_counter_rows(tracker, np.array(stuck, dtype=np.int64))
        assert tracker.calls <= 3, tracker.calls
        assert FRAME_CHECKS[int(codes[-1])] in (FrameCheck.REPEATED, FrameCheck.OUT_OF_ORDER)
        assert not lost.any()


def test_a_clean_stream_with_losses_is_accepted_without_scalar_checks() -> None:
    counters = np.concatenate([np.arange(1000), np.arange(1003, 2000)]) % COUNTER_MODULO
    tracker = _CountingTracker()
    codes, lost = check_counter_rows(tracker, counters)
    assert tracker.calls == 0
    assert [FRAME_CHECKS[int(c)] for c in codes[999:1001]] == [FrameCheck.OK,
                                                              FrameCheck.LOST_BEFORE]
    assert int(lost.sum()) == 3 and tracker.last == 1999 % COUNTER_MODULO
