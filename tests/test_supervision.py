"""The input supervision (cvsi_can/supervision.py) and the compiled CVSI_Status packing
(cvsi_can/status_pack.py) as MonitorCore uses them: the quantity indices, the block path
against the per-sample path on a drive with every fault the supervision checks, and the
Encoder's packer across the plan cache's pickling."""

from __future__ import annotations

import bisect
import math
import pickle

from cvsi_can import supervision
from cvsi_can.config import Config, load_config
from cvsi_can.core import MonitorCore, TickColumns
from cvsi_can.io.dbc import Encoder
from cvsi_can.params import QUANTITIES
from cvsi_can.types import Sample, TickOutput


def test_the_quantity_indices_are_the_positions_in_QUANTITIES() -> None:
    s = supervision
    assert [s.SWA, s.FL, s.FR, s.RL, s.RR, s.YAW, s.AY] == list(range(len(QUANTITIES))) == list(range(s.N_QUANTITIES))
    core = MonitorCore(load_config(None, "default"))
    assert [c.name for c in core.supervision.channels] == list(QUANTITIES)


def _faulty_samples(cfg: Config) -> list[Sample]:
    """A simulated slalom's samples with a jump, a babbling burst, a gap (stale) and a frozen
    steering wheel (the stuck check)."""
    from cvsi_can.sim import simulate_drive

    dec = MonitorCore(cfg).decoder
    out: list[Sample] = []
    frozen = None
    for f in simulate_drive(cfg, "slalom", seed=1).frames:
        for s in dec.decode(f.timestamp, f.arbitration_id, bytes(f.data), f.is_extended_id):
            q, t = s.quantity, s.timestamp
            if q == "yaw_rate" and 2.0 <= t < 2.5:
                continue  # stale
            if q == "yaw_rate" and 4.0 <= t < 4.03:
                s = Sample(q, s.value + 0.5, t)  # a jump: not held, implausible
            if q == "steering_wheel_angle" and 6.0 <= t < 8.5:
                frozen = s.value if frozen is None else frozen
                s = Sample(q, frozen, t)
            out.append(s)
            if q == "wheel_speed_rl" and 5.0 <= t < 5.2:
                out.extend([s] * 5)  # babbling
    return out


def test_tick_block_is_hold_and_tick_per_sample() -> None:
    """MonitorCore.tick_block (the vectorized replay's path, compiled end to end) gives the
    outputs, payloads and counters of hold_value + tick, in blocks of uneven length; without
    outputs the same payloads, and its CSV columns are those outputs' fields."""
    cfg = load_config(None, "default")
    samples = _faulty_samples(cfg)
    t0, t1 = samples[0].timestamp, samples[-1].timestamp
    ticks = [t0 + 0.005 + k * 0.01 for k in range(int((t1 - t0) / 0.01))]
    one = MonitorCore(cfg)
    want: list[tuple[TickOutput, bytes]] = []
    i = 0
    for t in ticks:
        while i < len(samples) and samples[i].timestamp <= t:
            one.hold(samples[i])
            i += 1
        want.append(one.tick(t))
    block = MonitorCore(cfg)
    bare = MonitorCore(cfg)  # without outputs: the payloads only (the -o replay)
    columns = TickColumns()
    bare_columns = TickColumns()
    got: list[tuple[TickOutput, bytes]] = []
    bare_payloads: list[bytes] = []
    done = 0
    for a, b in ((0, 7), (7, 300), (300, 301), (301, len(ticks))):
        holds = []
        for q in QUANTITIES:
            mine = [s for s in samples[done:] if s.quantity == q and s.timestamp <= ticks[b - 1]]
            stamps = [s.timestamp for s in mine]
            bounds = [0] + [bisect.bisect_right(stamps, t) for t in ticks[a:b]]
            holds.append((q, [s.value for s in mine], stamps, bounds))
        done += sum(1 for s in samples[done:] if s.timestamp <= ticks[b - 1])
        outs: list[TickOutput] = []
        payloads = block.tick_block(ticks[a:b], holds, outs, columns)
        got.extend(zip(outs, payloads, strict=True))
        bare_payloads.extend(bare.tick_block(ticks[a:b], holds, None, bare_columns if a else None))
    assert got == want
    assert bare_payloads == [p for _, p in want]
    outs = [o for o, _ in want]
    valid = [o.valid and o.cvsi is not None for o in outs]
    assert len(columns) == len(outs) and len(bare_columns) == len(outs) - 7
    for i, name in enumerate(
        ("speed", "steering_wheel_angle", "yaw_rate", "lateral_accel", "", "", "", "sideslip_rate")
    ):
        if name:
            assert _same(columns.column(i), [getattr(o, name) for o in outs]), name
            assert _same(bare_columns.column(i), [getattr(o, name) for o in outs[7:]]), name
    assert _same(columns.column(4), [math.nan if o.vch2 is None else o.vch2 for o in outs])
    cvsi = [int(o.cvsi) if v and o.cvsi is not None else None for o, v in zip(outs, valid, strict=True)]
    assert columns.column(5) == cvsi
    assert columns.column(6) == [1 if v else 0 for v in valid] and 0 < sum(columns.column(6)) < len(outs)
    assert columns.column(8) == [int(o.evidence) for o in outs] and len(set(columns.column(8))) > 1
    stats = one.stats
    assert stats == block.stats == bare.stats
    assert stats["jump_rejections"] and stats["babble_ticks"] and stats["stuck_ticks"] and stats["stale_ticks"]


def _same(a: list[float], b: list[float]) -> bool:
    """Equal, NaN equal to NaN (the columns keep the outputs' NaN)."""
    return len(a) == len(b) and all(x == y or (x != x and y != y) for x, y in zip(a, b, strict=True))


def test_the_packer_holds_the_counter_across_pickling() -> None:
    """io/plan.py pickles the Encoder: the compiled packer is left out and rebuilt on first use,
    with the alive counter where it was; setting the counter works before and after."""
    cfg = load_config(None, "default")
    enc = Encoder(cfg)
    enc.counter = 14  # before the packer exists
    out = TickOutput(0.0, False, None, None, None)
    first = [enc.encode(out) for _ in range(3)]
    assert enc.counter == 1 and enc.packer().counter == 1
    copy = pickle.loads(pickle.dumps(enc))
    assert copy._packer is None and copy.counter == 1
    assert copy.encode(out) == enc.encode(out)
    fresh = Encoder(cfg)
    fresh.counter = 14
    assert [fresh.encode(out) for _ in range(3)] == first
