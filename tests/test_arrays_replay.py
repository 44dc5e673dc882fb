"""The vectorized replay's array helpers against their per-frame definitions: the timeline
(``Timeline.map_array`` against ``Timeline.map``) and the block writer's stamps and lines."""

from __future__ import annotations

from typing import Any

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


@settings(max_examples=200, deadline=None)
@given(
    start=st.one_of(st.integers(0, 10**13), st.sampled_from([0, 999_999, 9_999_000_000, 1_999_999_999_999, 10**12])),
    steps=st.lists(st.sampled_from([0, 1, 333, 10_000, 999_999, 1_000_000, 7 * 10**9]), min_size=1, max_size=40),
)
def test_stamp_matrix_rows_are_the_stamp_texts(start: int, steps: list[int]) -> None:
    from cvsi_can.replay_outputs import _stamp_list, _stamp_text, stamp_matrix

    log_us = np.cumsum(np.array([start, *steps], dtype=np.int64))
    want = [_stamp_text(t) for t in log_us.tolist()]
    m = stamp_matrix(log_us)
    if m is None:  # only where the rows would differ in width
        assert len({len(w) for w in want}) > 1
    else:
        assert m.tobytes().decode("ascii") == "".join(want)
    assert _stamp_list(log_us, m) == want


class _Sent:
    """A CVSI_Diag source whose drain gives the block's (tick ordinal, payload) list."""

    def __init__(self, ident: str, sent: list[tuple[int, bytes]]) -> None:
        self.ident, self.sent = ident, sent

    def drain(self) -> list[tuple[int, bytes]]:
        out, self.sent = self.sent, []
        return out


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 30),
    ticks=st.lists(st.integers(0, 29), max_size=12),
    ident=st.sampled_from(["3E1", "18FF00AA", "3E1"]),
    lengths=st.sampled_from([(8,), (8, 6)]),
)
def test_status_block_places_every_diag_line_after_its_tick(
    tmp_path_factory: Any, n: int, ticks: list[int], ident: str, lengths: tuple[int, ...]
) -> None:
    """The block writer's lines (one matrix for status and CVSI_Diag lines where they have one
    width) are those written line by line: each CVSI_Diag line after its tick's status line."""
    from cvsi_can import replay_outputs as ro

    rng = np.random.default_rng(n)
    payloads = [bytes(rng.integers(0, 256, 8, dtype=np.uint8)) for _ in range(n)]
    sent = [
        (j, bytes(rng.integers(0, 256, lengths[k % len(lengths)], dtype=np.uint8)))
        for k, j in enumerate(sorted(ticks))
        if j < n
    ]
    log_us = 1_700_000_000_000_000 + np.arange(n, dtype=np.int64) * 10_000
    d = tmp_path_factory.mktemp("sb")
    out = ro.ReplayOutputs(str(d / "b.log"), None, False, 0x3E0, False)
    out.diag = _Sent(ident, list(sent))  # type: ignore[assignment]
    text = out._status_block(log_us, ro.stamp_matrix(log_us), payloads)
    want = []
    for j, (t, p) in enumerate(zip(log_us.tolist(), payloads, strict=True)):
        want.append(f"({ro._stamp_text(t)}) can0 3E0#{p.hex().upper()}\n")
        want += [f"({ro._stamp_text(t)}) can0 {ident}#{q.hex().upper()}\n" for i, q in sent if i == j]
    assert text == "".join(want)
    out.abort()
