"""The kinds of rejected frames scoring counts per span (procedures/frame_faults.py)."""

from __future__ import annotations

import pytest

from drivers.e2e import FrameCheck
from drivers.plausibility import Implausible
from procedures.frame_faults import (
    REJECTED_CHECKS,
    REJECTED_KINDS,
    FrameFaults,
    describe_counts,
    detail_counts,
)


def test_every_refused_outcome_but_an_unknown_id_is_a_rejected_kind() -> None:
    assert set(REJECTED_CHECKS) == {c for c in FrameCheck if not c.usable} - {
        FrameCheck.UNKNOWN_ID}
    assert FrameCheck.IMPLAUSIBLE in REJECTED_CHECKS
    # implausible frames are told apart by the rule they broke
    assert [r for c, r in REJECTED_KINDS if c is FrameCheck.IMPLAUSIBLE] == list(Implausible)


def test_implausible_frames_are_counted_and_described_by_their_rule() -> None:
    faults = FrameFaults.from_times([1_000, 2_000], FrameCheck.IMPLAUSIBLE,
                                    Implausible.FORCE_BEYOND_BOUND)
    counts = faults.rejected_counts(0, 3_000)
    assert describe_counts(counts) == "implausible: force beyond 4 m r w^2 2"
    assert detail_counts(counts) == {"rejected_implausible_force_beyond_bound": 2.0}
    assert faults.rejected_times(0, 1_500).tolist() == [1_000]


def test_an_implausible_kind_needs_its_rule() -> None:
    with pytest.raises(ValueError, match=r"expected a rejected kind .*but got IMPLAUSIBLE"):
        FrameFaults.from_times([1_000], FrameCheck.IMPLAUSIBLE)
