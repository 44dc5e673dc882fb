"""The step kernel (``step.StepKernel``) against the functional step (``step.step_values``).

``step_values`` runs the same kernel, loaded from the state record every tick; so this pins the
kernel's own state handling — its state kept in place from tick to tick, ``save``/``restore``,
``load`` and the ``state`` snapshot — against a state that makes the round trip through the
records every tick.  Both on the same held inputs, tick by tick, on simulated drives decoded
through the profile's DBC, with input gaps and the shell's re-step: on an unstable class the
tick is stepped again from the saved state with the yaw rate withdrawn (what ``MonitorCore``
does when a frozen input vetoes the class).  Every ``TickOutput`` field (floats by ``repr``) and
the state must agree.  (The outputs themselves are pinned by ``tests/test_core_golden.py``.)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator

import pytest

from cvsi_can import classifier
from cvsi_can.config import Config, load_config
from cvsi_can.core import MonitorCore
from cvsi_can.params import QUANTITIES
from cvsi_can.step import StepContext, StepKernel, StepState, step_values
from cvsi_can.types import Cvsi, Evidence, TickOutput

NAN = math.nan
INPUTS = QUANTITIES  # step_values' input order
_EMPTY: frozenset[str] = frozenset()
_YAW: frozenset[str] = frozenset(("yaw_rate",))


def fields(out: TickOutput) -> str:
    """Every field, floats by ``repr`` (exact), the name sets sorted."""
    values = [getattr(out, name) for name in out._fields]
    return repr([sorted(v) if isinstance(v, frozenset) else v for v in values])


def held_inputs(cfg: Config, scenario: str, seed: int) -> Iterator[tuple[float, list[float]]]:
    """(tick instant, the latest decoded value of each input) at 100 Hz, with gaps: the yaw
    rate unknown for 0.6 s, the steering for 0.3 s, the rear-right wheel for 0.2 s."""
    from cvsi_can.sim import simulate_drive

    drive = simulate_drive(load_config(None, "default"), scenario, seed=seed)
    decoder = MonitorCore(cfg).decoder
    latest = dict.fromkeys(INPUTS, NAN)
    frames = drive.frames
    i = 0
    t = frames[0].timestamp + 0.005
    while i < len(frames):
        while i < len(frames) and frames[i].timestamp <= t:
            f = frames[i]
            for s in decoder.decode(f.timestamp, f.arbitration_id, bytes(f.data), f.is_extended_id):
                latest[s.quantity] = s.value
            i += 1
        values = [latest[q] for q in INPUTS]
        if 2.0 <= t < 2.6:
            values[5] = NAN
        if 4.0 <= t < 4.3:
            values[0] = NAN
        if 5.0 <= t < 5.2:
            values[4] = NAN
        yield t, values
        t += 0.01


def _configs() -> dict[str, Config]:
    cfg = load_config(None, "default")
    est = cfg.estimator
    return {
        "default": cfg,
        "lateral-accel": cfg.replace(estimator=dataclasses.replace(est, source="lateral_accel")),
        "no-kinematic": cfg.replace(estimator=dataclasses.replace(est, kinematic=False, speed_method="mean")),
        "non-driven": cfg.replace(estimator=dataclasses.replace(est, speed_method="non_driven", filter_cutoff=2.0)),
    }


CONFIGS = _configs()
DRIVES = (("breakaway", 1), ("mu-split", 1), ("sine-dwell", 7), ("oversteer-vehicle", 1), ("slalom", 7))


@pytest.mark.parametrize("config", sorted(CONFIGS))
@pytest.mark.parametrize(("scenario", "seed"), DRIVES)
def test_kernel_steps_as_step_values(config: str, scenario: str, seed: int) -> None:
    cfg = CONFIGS[config]
    ctx = StepContext.from_config(cfg)
    kernel = StepKernel(ctx)
    state = StepState()
    unstable = 0
    for k, (now, values) in enumerate(held_inputs(cfg, scenario, seed)):
        stale = _YAW if values[5] != values[5] else _EMPTY
        previous = state
        state, expected = step_values(previous, now, *values, stale, _EMPTY, ctx)
        kernel.save()
        out = kernel.step(now, *values, stale, _EMPTY)
        assert fields(out) == fields(expected), (now, k)
        if expected.cvsi is not None and expected.cvsi.unstable:
            # the shell's re-step: the same tick from the previous state, the yaw rate vetoed
            unstable += 1
            again = [*values[:5], NAN, values[6]]
            state, expected = step_values(previous, now, *again, stale, _YAW, ctx)
            kernel.restore()
            out = kernel.step(now, *again, stale, _YAW)
            assert fields(out) == fields(expected), (now, k, "re-step")
        assert kernel.unstable == (expected.cvsi is not None and expected.cvsi.unstable)
        assert kernel.cvsi == state.classifier.cvsi
        assert [kernel.speed, kernel.steering_wheel_angle, kernel.yaw_rate, kernel.lateral_accel] == pytest.approx(
            [state.speed, state.steering_wheel_angle, state.yaw_rate, state.lateral_accel], nan_ok=True, rel=0, abs=0
        )
        if k % 50 == 0:
            assert kernel.state == state, (now, k)
    assert kernel.state == state
    if scenario in ("breakaway", "mu-split") and config == "default":
        assert unstable > 0  # the re-step was exercised


def test_load_continues_from_a_state_and_state_is_a_snapshot() -> None:
    cfg = CONFIGS["default"]
    ctx = StepContext.from_config(cfg)
    ticks = list(held_inputs(cfg, "breakaway", 1))
    first = StepKernel(ctx)
    for now, values in ticks[:300]:
        first.step(now, *values, _EMPTY, _EMPTY)
    snapshot = first.state
    second = StepKernel(ctx)
    second.load(snapshot)
    assert second.state == snapshot
    for now, values in ticks[300:]:
        a = first.step(now, *values, _EMPTY, _EMPTY)
        b = second.step(now, *values, _EMPTY, _EMPTY)
        assert fields(a) == fields(b)
    assert first.state == second.state
    assert snapshot != first.state  # the snapshot did not move with the kernel
    # save / restore: back to the saved state, however many ticks later
    first.save()
    saved = first.state
    for now, values in ticks[-5:]:
        first.step(now + 1.0, *values, _EMPTY, _EMPTY)
    first.restore()
    assert first.state == saved


def test_the_kernels_codes_are_the_enums_values() -> None:
    """The kernel compares classes and verdicts as ints: they must be the enums' values."""
    assert [classifier.cvsi_code(c) for c in Cvsi] == [int(c) for c in Cvsi]
    assert all(classifier.cvsi_of(int(c)) is c for c in Cvsi)
    assert classifier.cvsi_of(classifier.CVSI_NOT_AVAILABLE) is None
    assert [classifier.cvsi_unstable(int(c)) for c in Cvsi] == [c.unstable for c in Cvsi]
    assert not classifier.cvsi_unstable(classifier.CVSI_NOT_AVAILABLE)
    codes = {
        Evidence.UNAVAILABLE: classifier.EVIDENCE_UNAVAILABLE,
        Evidence.NONE: classifier.EVIDENCE_NONE,
        Evidence.CONFIRMS: classifier.EVIDENCE_CONFIRMS,
        Evidence.STRONG: classifier.EVIDENCE_STRONG,
        Evidence.CONTRADICTED: classifier.EVIDENCE_CONTRADICTED,
    }
    assert all(int(e) == code and classifier.evidence_of(code) is e for e, code in codes.items())
