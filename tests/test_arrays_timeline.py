"""The replay's vectorized timeline (``Timeline.map_array``) against the per-frame one (``Timeline.map``)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cvsi_can.replay import Timeline

_STEPS = st.sampled_from([0, 1, 250, 10_000, 10_000, 10_000, -3, -2_000, 2_000_001, -2_000_001, 5_000_000])


@settings(max_examples=200, deadline=None)
@given(
    start=st.integers(0, 2**40),
    blocks=st.lists(st.lists(_STEPS, min_size=0, max_size=30), min_size=1, max_size=4),
)
def test_map_array_is_map_per_frame(start: int, blocks: list[list[int]]) -> None:
    one, many = Timeline(2_000_000), Timeline(2_000_000)
    t = start
    for steps in blocks:
        ts = []
        for s in steps:
            t += s
            ts.append(t)
        want_off = []
        want = []
        for x in ts:
            want_off.append(one.offset)
            want.append(one.map(x))
        eff, off = many.map_array(np.array(ts, dtype=np.int64))
        assert eff.tolist() == want and off.tolist() == want_off
        state = ("offset", "last", "backwards", "max_backwards_us", "gaps", "gap_skipped_us")
        assert [getattr(many, k) for k in state] == [getattr(one, k) for k in state]


def test_map_array_in_order_block_keeps_each_frame_time() -> None:
    tl = Timeline(2_000_000)
    tl.map_array(np.array([5_000_000], dtype=np.int64))
    tl.map_array(np.array([9_000_000], dtype=np.int64))  # a gap: the stretch is shifted back 2 s
    assert tl.offset == -2_000_000 and tl.gaps == 1
    ts = np.arange(9_000_000, 10_000_000, 10_000, dtype=np.int64)
    eff, off = tl.map_array(ts)
    assert eff.tolist() == (ts - 2_000_000).tolist() and set(off.tolist()) == {-2_000_000}
    assert tl.last == 10_000_000 - 10_000 - 2_000_000 and tl.backwards == 0
