"""Bench test: the simulated car against the monitor, scored against the simulated truth.

Two ways to run the monitor on a drive, one scoring:

* :func:`run_realtime` — the car as a rest-bus node: its frames go out on a python-can bus
  (``virtual`` by default, ``socketcan vcan0`` where there is one) in real time, the real
  :class:`~cvsi_can.daemon.Daemon` runs against it in a thread, and the bench receives the
  CVSI_Status frames from the bus (decoded with the DBC, CRC and counter checked), stamping
  both directions on one monotonic clock: end-to-end latency and tick jitter come from there.
* :func:`run_offline` — :class:`~cvsi_can.core.MonitorCore` on the drive's own clock with the
  replay timeline rule (ticks at ``t0 + round(k·1e6/rate)`` µs, ``t0`` = first frame; every
  frame at or before a tick is fed first): deterministic and fast (many seeds).

:func:`score` is pure: truth + the monitor's outputs -> :class:`Score`.

Definitions (all ticks on the drive clock; the truth tick of an output at ``t`` is the last
truth tick at or before ``t``):

* **agreement** — output class == truth class, over ticks where the truth is available;
  an output that is not available there counts as wrong.
* **quasi-steady agreement** — the same over the truth's quasi-steady ticks (see
  :mod:`cvsi_can.sim.truth`): where the steady-state method (Eq. 12) is valid at all.
  Each also "within tolerance" (:func:`acceptable`): next to a band edge the neighbouring
  class counts as right when the yaw rate is only known to ±5 %.
* **false unstable alarm** — an output of −1, 4 or 5 while the truth class is available and none of them,
  except within ``grace_before`` before a truly unstable tick or ``grace_after`` after one
  (the output may lead the onset a little and lags the recovery by its filters).  Counted in
  ticks and in events (runs of consecutive alarm ticks).  On a sine with dwell that fails
  FMVSS 126's lateral stability, the ticks from the completion of steer (COS) to COS + 1.75 s
  where the car still yaws by ψ̇_thr are truly unstable too: that yaw, with the wheel
  straight, is what the standard fails the run for (the car yawing without steering input,
  the straight run's −1), whether or not the secant truth diverges (the 4 A runs: it does not).
* **detection delay** — from the onset (the truth's first *diverging* tick: past the
  effective critical speed, rear axle sliding, or a µ-split yaw) to the first unstable
  output at or after ``onset − grace_before``; missed if none within ``detect_window``.
* **Eq. 12 reference** — the classes the paper's bare formula gives (q = ψ̇_kin/ψ̇ − 1, Table 2
  bands, no filter, no guard): by default on the *raw bus signals* the monitor decodes
  (:func:`run_eq12_raw`: sample and hold, speed = mean of the four wheels), else on the truth's
  noise-free signals (:func:`eq12_reference`).  Its false unstable ticks show what the
  monitor's guards must remove, its delay what the guards cost.
* **sideslip delay** (spin, break-away, brake-in-turn, lift-off, failing sine with dwell) — from
  the moment |β| passes 5° on its way to the spin (the last upward crossing of 5° before |β|
  first passes 10°, or before its largest value when it never does; the truth's onset if |β|
  sits above 5° already) to the first unstable output; and whether that output came before
  |β| passed 10°.
* **FMVSS 126** — a sine-with-dwell run *fails* when the truth breaks the standard's
  lateral-stability criteria (:mod:`cvsi_can.sim.fmvss`); the monitor *flags* it when it
  outputs an unstable class between the beginning of steer and 1.75 s after its completion.
* **events** — runs of consecutive unstable output ticks: start, end, class, speed, the
  monitor's largest |β̇| and its kinematic evidence (when the core reports them), and whether
  the truth was unstable then.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from .config import Config
from .sim import NOT_AVAILABLE, UNSTABLE_CLASSES, Drive, Frame, Truth
from .sim.fmvss import Fmvss126, fmvss126
from .sim.truth import classify_q

__all__ = [
    "BETA_FLAG",
    "BETA_SPIN",
    "CLASSES",
    "FMVSS_WINDOW",
    "Event",
    "Outputs",
    "ProfileSpread",
    "RealtimeStats",
    "Score",
    "acceptable",
    "beta_reference_times",
    "class_table",
    "drive_fmvss",
    "eq12_reference",
    "events",
    "events_table",
    "format_table",
    "run_eq12_raw",
    "run_offline",
    "run_profile",
    "run_realtime",
    "score",
    "summary_table",
    "tradeoff_row",
    "tradeoff_table",
    "trust_table",
    "write_text_atomic",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

CLASSES: tuple[int, ...] = (-1, 0, 1, 2, 3, 4, 5)
YAW_TOLERANCE = 0.05  # relative, on 1 + q (see acceptable)
STEERING_TOLERANCE = math.radians(0.5)  # rad at the steering wheel
_UNSTABLE = sorted(UNSTABLE_CLASSES)
_SEVERITY = (5, -1, 4)  # most severe first (cvsi_can.events)
BETA_FLAG = math.radians(5.0)  # |β| from which a spin's detection delay is counted
BETA_SPIN = math.radians(10.0)  # … and before which it must be flagged
FMVSS_WINDOW = 1.75  # s after the completion of steer: the last FMVSS 126 criterion


@dataclass(frozen=True)
class Outputs:
    """The monitor's outputs on the drive clock; ``cvsi`` = NOT_AVAILABLE where not valid."""

    time: FloatArray
    cvsi: IntArray
    speed: FloatArray | None = None  # the monitor's vehicle speed (m/s)
    sideslip_rate: FloatArray | None = None  # the monitor's kinematic β̇ (rad/s), NaN where it has none
    evidence: tuple[str, ...] | None = None  # the monitor's kinematic evidence per tick ("" = none)
    episodes: tuple[Any, ...] | None = None  # the core's own episodes (cvsi_can.events.Episode)

    def __post_init__(self) -> None:
        if self.time.shape != self.cvsi.shape:
            raise ValueError("time and cvsi must have the same length")

    @staticmethod
    def from_lists(times: Sequence[float], classes: Sequence[int | None]) -> Outputs:
        return Outputs(
            np.asarray(times, dtype=float),
            np.asarray([NOT_AVAILABLE if c is None else int(c) for c in classes], dtype=np.int64),
        )


@dataclass(frozen=True)
class RealtimeStats:
    """What the bench measured on the bus (s)."""

    latency: FloatArray  # input frame sent -> next CVSI_Status received
    tick_interval: FloatArray  # between consecutive CVSI_Status frames received
    period: float
    frames_sent: int
    outputs_received: int
    crc_errors: int
    counter_errors: int
    missed_ticks: int
    lateness: FloatArray = field(default_factory=lambda: np.zeros(0))  # daemon: tick behind its deadline

    def summary(self) -> dict[str, float]:
        lat, iv, late = self.latency, self.tick_interval, self.lateness
        return {
            "lateness_p99": float(np.percentile(late, 99)) if late.size else math.nan,
            "latency_median": float(np.median(lat)) if lat.size else math.nan,
            "latency_p99": float(np.percentile(lat, 99)) if lat.size else math.nan,
            "latency_max": float(lat.max()) if lat.size else math.nan,
            "jitter_std": float(np.std(iv - self.period)) if iv.size else math.nan,
            "jitter_max": float(np.max(np.abs(iv - self.period))) if iv.size else math.nan,
        }


@dataclass(frozen=True)
class Event:
    """A run of consecutive unstable output ticks."""

    start: float  # s, drive clock
    end: float  # s, the last tick of the run
    cvsi: int  # the most severe class of the run (5, then −1, then 4), as cvsi_can.events says
    classes: tuple[int, ...]  # every class the run went through, in order of appearance
    speed: float  # m/s at the start (the monitor's; the truth's when the monitor gives none)
    max_sideslip_rate: float  # the monitor's largest |β̇| in the run (rad/s), NaN when it reports none
    true_max_sideslip_rate: float  # the truth's largest |β̇| in the run (rad/s)
    evidence: str  # the monitor's kinematic evidence seen in the run ("" when it reports none)
    true_unstable: bool  # the truth was unstable within the run's grace window
    truth_available: bool = True  # False: the truth has no class there (the car below v_min)


@dataclass(frozen=True)
class ProfileSpread:
    """How far the monitor's profile is off the simulated car in a bench run (relative, ±)."""

    cornering_stiffness: float = 0.20  # c'F and cR, each on its own
    mass: float = 0.10  # m and Jz, each on its own


def run_profile(config: Config, scenario: str, seed: int, spread: ProfileSpread | None = ProfileSpread()) -> Config:
    """The monitor's configuration for one bench run: the car's profile with c'F, cR, m and Jz
    each off by a factor drawn uniformly within ±``spread`` (seeded by scenario and seed), as
    every real car differs from its profile.  ``spread=None``: the profile is the car."""
    if spread is None:
        return config
    import dataclasses
    import zlib

    rng = np.random.default_rng([seed, zlib.crc32(scenario.encode()), 0x9F0F])
    f = rng.uniform(-1.0, 1.0, 4)
    v = config.vehicle
    return config.replace(
        vehicle=dataclasses.replace(
            v,
            front_cornering_stiffness=v.front_cornering_stiffness * (1.0 + spread.cornering_stiffness * float(f[0])),
            rear_cornering_stiffness=v.rear_cornering_stiffness * (1.0 + spread.cornering_stiffness * float(f[1])),
            mass=v.mass * (1.0 + spread.mass * float(f[2])),
            yaw_inertia=v.yaw_inertia * (1.0 + spread.mass * float(f[3])),
        )
    )


@dataclass(frozen=True)
class Score:
    scenario: str
    seed: int
    ticks: int
    agreement: float
    agreement_tolerant: float
    quasi_steady_ticks: int
    quasi_steady_agreement: float
    quasi_steady_agreement_tolerant: float
    confusion: IntArray  # [truth index, output index]; index len(CLASSES) = not available
    false_alarm_ticks: int
    false_alarm_events: int
    truly_unstable_ticks: int
    onset: float | None
    detection_delay: float | None  # None: no instability, or missed (see ``detected``)
    detected: bool
    reference_false_alarm_ticks: int
    reference_delay: float | None
    realtime: dict[str, float] = field(default_factory=dict)
    rate: float = 100.0  # Hz, of the ticks (for the hours driven)
    beta_flag_time: float | None = None  # |β| passed 5° on its way to the spin (see the module doc)
    beta_spin_time: float | None = None  # |β| first passed 10° (None: never)
    beta_delay: float | None = None  # first unstable output − beta_flag_time
    flagged_before_spin: bool | None = None  # that output came before |β| passed 10°
    reference_beta_delay: float | None = None
    flagged: bool = False  # any unstable output (within the FMVSS window on a sine with dwell)
    fmvss: Fmvss126 | None = None
    events: tuple[Event, ...] = ()

    @property
    def hours(self) -> float:
        return self.ticks / self.rate / 3600.0

    @property
    def fmvss_failed(self) -> bool:
        """A sine with dwell that fails FMVSS 126's lateral-stability criteria."""
        return self.fmvss is not None and not self.fmvss.stable

    @property
    def unstable_drive(self) -> bool:
        """The car really became unstable on this drive: the truth diverged, or (a sine with
        dwell, scored by FMVSS 126's own criteria) it failed the standard's lateral stability."""
        return self.onset is not None or self.fmvss_failed

    def precision(self, c: int) -> float:
        i = CLASSES.index(c)
        col = int(self.confusion[:, i].sum())
        return float(self.confusion[i, i]) / col if col else math.nan

    def recall(self, c: int) -> float:
        i = CLASSES.index(c)
        row = int(self.confusion[i, :].sum())
        return float(self.confusion[i, i]) / row if row else math.nan


def _index(classes: IntArray) -> IntArray:
    lut = {c: i for i, c in enumerate(CLASSES)}
    return np.asarray([lut.get(int(c), len(CLASSES)) for c in classes], dtype=np.int64)


def _runs(mask: BoolArray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the True runs."""
    if not mask.size:
        return []
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def eq12_reference(truth: Truth, config: Config) -> IntArray:
    """Table 2 on the noise-free signals with the bare steady-state ratio and no guards."""
    cp = config.classifier
    out = np.full(len(truth), NOT_AVAILABLE, dtype=np.int64)
    for k in range(len(truth)):
        if truth.speed[k] < cp.v_min:
            continue
        if abs(truth.steering_wheel_angle[k]) < cp.steering_wheel_angle_limit:
            out[k] = -1 if abs(truth.yaw_rate[k]) >= cp.yaw_rate_threshold else 0
        else:
            q = float(truth.q_kinematic[k])
            out[k] = 5 if not math.isfinite(q) else classify_q(q, cp)
    return out


def acceptable(
    truth: Truth,
    out: IntArray,
    config: Config,
    j: IntArray,
    *,
    yaw_tolerance: float = YAW_TOLERANCE,
    steering_tolerance: float = STEERING_TOLERANCE,
) -> BoolArray:
    """Output ticks whose class is right within the sensors' accuracy.

    A cornering truth tick also accepts the classes of q' with (1 + q') within
    ±``yaw_tolerance`` of (1 + q) — the yaw rate known to that relative accuracy (a 0.4 °/s
    offset is 3.5 % of 0.2 rad/s) — so a monitor is not marked wrong on the far side of a
    band edge it is sitting on; within ``steering_tolerance`` of δst,Lim the straight class 0
    and the cornering class are both accepted.
    """
    cp = config.classifier
    tc = truth.cvsi[j]
    ok = out == tc
    q = truth.q[j]
    swa = np.abs(truth.steering_wheel_angle[j])
    lim = cp.steering_wheel_angle_limit
    for k in np.flatnonzero(~ok & (tc != NOT_AVAILABLE)):
        c = int(out[k])
        if c == NOT_AVAILABLE:
            continue
        cornering_ok = False
        if math.isfinite(q[k]):
            hi = classify_q((1.0 + q[k]) * (1.0 + yaw_tolerance) - 1.0, cp)
            lo = classify_q((1.0 + q[k]) * (1.0 - yaw_tolerance) - 1.0, cp)
            cornering_ok = hi <= c <= lo
        near_limit = abs(swa[k] - lim) < steering_tolerance
        if tc[k] in (0, -1):
            ok[k] = near_limit and cornering_ok
        else:
            ok[k] = cornering_ok or (near_limit and c == 0)
    return ok


def _first_detection(
    onset: float, t: FloatArray, unstable_out: BoolArray, grace_before: float, window: float
) -> float | None:
    hit = np.flatnonzero(unstable_out & (t >= onset - grace_before) & (t <= onset + window))
    return float(t[hit[0]] - onset) if hit.size else None


def beta_reference_times(truth: Truth) -> tuple[float | None, float | None]:
    """(t at which |β| passed 5° on its way to the spin, t at which it first passed 10°).

    The 5° time is the last upward crossing of 5° before |β| first passes 10° (before its
    largest value when it never does); when |β| is above 5° from the first tick to there (a
    fast corner on this car's soft tyres), the truth's onset or the 10° crossing, whichever
    comes first.  (None, None): |β| stays below 5°.
    """
    b = np.abs(truth.beta)
    over = b > BETA_FLAG
    if not over.any():
        return None, None
    spin = np.flatnonzero(b > BETA_SPIN)
    top = int(spin[0]) if spin.size else int(np.argmax(b))
    below = np.flatnonzero(~over[: top + 1])
    if below.size:
        k5 = int(below[-1]) + 1
    else:
        # above 5° from the start (a fast corner on soft tyres): the onset, but never later
        # than the 10° crossing itself
        div = np.flatnonzero(truth.diverging)
        k5 = min(int(div[0]) if div.size else 0, top)
    t10 = float(truth.time[spin[0]]) if spin.size else None
    return float(truth.time[min(k5, len(truth) - 1)]), t10


def _first_at_or_after(t: FloatArray, mask: BoolArray, start: float) -> float | None:
    hit = np.flatnonzero(mask & (t >= start))
    return float(t[hit[0]]) if hit.size else None


def events(
    outputs: Outputs,
    truth: Truth,
    config: Config,
    *,
    grace: float = 0.2,
    truly_unstable: BoolArray | None = None,
) -> list[Event]:
    """Runs of consecutive unstable outputs, each described (see :class:`Event`);
    ``truly_unstable``: the truth's unstable ticks as :func:`score` counts them (default
    ``truth.unstable``)."""
    out_u = np.isin(outputs.cvsi, _UNSTABLE)
    rate = config.loop.rate
    j = np.clip(np.floor((outputs.time - truth.time[0]) * rate + 1e-6).astype(np.int64), 0, len(truth) - 1)
    true_beta_rate = np.gradient(truth.beta, 1.0 / rate) if len(truth) > 1 else np.zeros(len(truth))
    true_u = truth.unstable if truly_unstable is None else truly_unstable
    g = math.ceil(grace * rate)
    # the core's episodes (cvsi_can.events) where the runner collected them: the same runs,
    # described in the product's own terms; else described here from the classes alone
    by_start = {round(e.start * 1e6): e for e in outputs.episodes or ()}
    result = []
    for a, b in _runs(out_u):
        cls = outputs.cvsi[a:b]
        seen = tuple(dict.fromkeys(int(c) for c in cls.tolist()))
        worst = min(seen, key=_SEVERITY.index)
        speed = float(outputs.speed[a]) if outputs.speed is not None else float(truth.speed[j[a]])
        if outputs.sideslip_rate is not None and np.isfinite(outputs.sideslip_rate[a:b]).any():
            beta_rate = float(np.nanmax(np.abs(outputs.sideslip_rate[a:b])))
        else:
            beta_rate = math.nan
        ev = "" if outputs.evidence is None else ",".join(dict.fromkeys(e for e in outputs.evidence[a:b] if e))
        core_ep = by_start.get(round(float(outputs.time[a]) * 1e6))
        if core_ep is not None:
            worst = int(core_ep.cvsi)
            seen = tuple(int(c) for c in core_ep.classes)
            speed = float(core_ep.speed)
            beta_rate = float(core_ep.max_sideslip_rate)
            ev = _evidence_name(core_ep.evidence)
        lo, hi = max(int(j[a]) - g, 0), min(int(j[b - 1]) + g + 1, len(truth))
        result.append(
            Event(
                start=float(outputs.time[a]),
                end=float(outputs.time[b - 1]),
                cvsi=worst,
                classes=seen,
                speed=speed,
                max_sideslip_rate=beta_rate,
                true_max_sideslip_rate=float(np.max(np.abs(true_beta_rate[j[a] : j[b - 1] + 1]))),
                evidence=ev,
                true_unstable=bool(true_u[lo:hi].any()),
                truth_available=bool(np.any(truth.cvsi[j[a] : j[b - 1] + 1] != NOT_AVAILABLE)),
            )
        )
    return result


def score(
    truth: Truth,
    outputs: Outputs,
    config: Config,
    *,
    scenario: str = "",
    seed: int = 0,
    grace_before: float = 0.2,
    grace_after: float = 1.0,
    detect_window: float = 3.0,
    realtime: dict[str, float] | None = None,
    reference: Outputs | None = None,
    fmvss: Fmvss126 | None = None,
    flag_window: tuple[float, float] | None = None,
) -> Score:
    """Score ``outputs`` against ``truth`` (pure; definitions in the module docstring).

    ``reference``: the bare Eq. 12 outputs (:func:`run_eq12_raw`); default: Eq. 12 on the
    truth's noise-free signals.  ``fmvss``/``flag_window``: a sine with dwell's FMVSS 126
    result and the window (BOS, COS + 1.75 s) in which an unstable output counts as flagging it.
    """
    rate = config.loop.rate
    if len(truth) == 0:
        raise ValueError("empty truth")
    keep = (outputs.time >= truth.time[0]) & (outputs.time <= truth.time[-1] + 1.0 / rate)
    t = outputs.time[keep]
    out = outputs.cvsi[keep]
    j = np.clip(np.floor((t - truth.time[0]) * rate + 1e-6).astype(np.int64), 0, len(truth) - 1)
    tc = truth.cvsi[j]
    avail = tc != NOT_AVAILABLE
    n = len(CLASSES) + 1
    conf = np.zeros((n, n), dtype=np.int64)
    np.add.at(conf, (_index(tc), _index(out)), 1)
    agree = float(np.mean(out[avail] == tc[avail])) if avail.any() else math.nan
    qs = truth.quasi_steady[j] & avail
    qs_agree = float(np.mean(out[qs] == tc[qs])) if qs.any() else math.nan

    tol = acceptable(truth, out, config, j)
    agree_tol = float(np.mean(tol[avail])) if avail.any() else math.nan
    qs_agree_tol = float(np.mean(tol[qs])) if qs.any() else math.nan

    true_u = truth.unstable
    if fmvss is not None and not fmvss.stable and flag_window is not None:
        # the standard's failure: the yaw persisting after the completion of steer (module doc)
        cos = flag_window[1] - FMVSS_WINDOW
        true_u = true_u | (
            (truth.time >= cos - 1e-9)
            & (truth.time <= flag_window[1] + 1e-9)
            & (np.abs(truth.yaw_rate) >= config.classifier.yaw_rate_threshold)
            & (truth.cvsi != NOT_AVAILABLE)
        )
    # near a truly unstable tick an unstable output is not false: dilate the truth in time
    near = true_u.copy()
    for a, b in _runs(true_u):
        lo = max(0, a - math.ceil(grace_before * rate))
        hi = min(len(truth), b + math.ceil(grace_after * rate))
        near[lo:hi] = True
    out_u = np.isin(out, _UNSTABLE)
    # where the truth is not available (the car below v_min, e.g. the end of a spin) there is
    # nothing to be false against
    false = out_u & avail & ~np.isin(tc, _UNSTABLE) & ~near[j]
    div = truth.diverging
    onset = float(truth.time[np.flatnonzero(div)[0]]) if div.any() else None
    delay = _first_detection(onset, t, out_u, grace_before, detect_window) if onset is not None else None

    if reference is None:
        ref_t, ref_c = truth.time, eq12_reference(truth, config)
        ref_j = np.arange(len(truth))
    else:
        rk = (reference.time >= truth.time[0]) & (reference.time <= truth.time[-1] + 1.0 / rate)
        ref_t, ref_c = reference.time[rk], reference.cvsi[rk]
        ref_j = np.clip(np.floor((ref_t - truth.time[0]) * rate + 1e-6).astype(np.int64), 0, len(truth) - 1)
    ref_u = np.isin(ref_c, _UNSTABLE)
    ref_tc = truth.cvsi[ref_j]
    ref_false = int(np.sum(ref_u & (ref_tc != NOT_AVAILABLE) & ~np.isin(ref_tc, _UNSTABLE) & ~near[ref_j]))
    ref_delay = _first_detection(onset, ref_t, ref_u, grace_before, detect_window) if onset is not None else None

    t5, t10 = beta_reference_times(truth) if onset is not None else (None, None)
    beta_delay = ref_beta_delay = None
    before_spin: bool | None = None
    if t5 is not None and onset is not None:
        start = min(onset, t5) - grace_before
        t_flag = _first_at_or_after(t, out_u, start)
        t_ref = _first_at_or_after(ref_t, ref_u, start)
        if t_flag is not None and t_flag <= t5 + detect_window:
            beta_delay = t_flag - t5
        if t_ref is not None and t_ref <= t5 + detect_window:
            ref_beta_delay = t_ref - t5
        before_spin = beta_delay is not None and (t10 is None or t5 + beta_delay < t10)
    if flag_window is not None:
        flagged = bool(np.any(out_u & (t >= flag_window[0]) & (t <= flag_window[1])))
    else:
        flagged = bool(out_u.any())
    return Score(
        scenario=scenario,
        seed=seed,
        ticks=int(t.size),
        agreement=agree,
        agreement_tolerant=agree_tol,
        quasi_steady_ticks=int(qs.sum()),
        quasi_steady_agreement=qs_agree,
        quasi_steady_agreement_tolerant=qs_agree_tol,
        confusion=conf,
        false_alarm_ticks=int(false.sum()),
        false_alarm_events=len(_runs(false)),
        truly_unstable_ticks=int(true_u.sum()),
        onset=onset,
        detection_delay=delay,
        detected=delay is not None,
        reference_false_alarm_ticks=ref_false,
        reference_delay=ref_delay,
        realtime=dict(realtime or {}),
        rate=rate,
        beta_flag_time=t5,
        beta_spin_time=t10,
        beta_delay=beta_delay,
        flagged_before_spin=before_spin,
        reference_beta_delay=ref_beta_delay,
        flagged=flagged,
        fmvss=fmvss,
        events=tuple(
            events(Outputs(t, out, *_trim(outputs, keep)), truth, config, grace=grace_before, truly_unstable=true_u)
        ),
    )


def _trim(
    outputs: Outputs, keep: BoolArray
) -> tuple[FloatArray | None, FloatArray | None, tuple[str, ...] | None, tuple[Any, ...] | None]:
    ev = None if outputs.evidence is None else tuple(e for e, k in zip(outputs.evidence, keep, strict=True) if k)
    return (
        None if outputs.speed is None else outputs.speed[keep],
        None if outputs.sideslip_rate is None else outputs.sideslip_rate[keep],
        ev,
        outputs.episodes,
    )


# --------------------------------------------------------------------------- runners (shell)


def _ticks_with_frames(
    frames: Sequence[Frame], us: Sequence[int], rate: float
) -> Iterator[tuple[int, list[tuple[int, Frame]]]]:
    """The replay's tick grid (``cvsi_can.replay``: tick k at t0 + round(k·1e6/rate) µs, t0 = the
    first frame, up to the last) with the frames at or before each tick not yet given: the
    offline bench runs exactly the timeline ``cvsi-can replay`` does."""
    t0, end = us[0], us[-1]
    i, k, n = 0, 0, len(frames)
    while True:
        tick = t0 + round(k * 1e6 / rate)
        if tick > end:
            return
        batch = []
        while i < n and us[i] <= tick:
            batch.append((us[i], frames[i]))
            i += 1
        yield tick, batch
        k += 1


def run_offline(drive: Drive, config: Config) -> Outputs:
    """MonitorCore on the drive's clock, replay timeline rule (integer µs); the core's own
    episodes (:mod:`cvsi_can.events`) collected alongside."""
    from .core import MonitorCore
    from .events import EpisodeBuilder

    core = MonitorCore(config)
    frames = drive.frames
    if not frames:
        return Outputs(np.zeros(0), np.zeros(0, dtype=np.int64))
    us = [round(f.timestamp * 1e6) for f in frames]
    times: list[float] = []
    classes: list[int | None] = []
    speeds: list[float] = []
    beta_rates: list[float] = []
    evidence: list[str] = []
    builder = EpisodeBuilder()
    feed = core.feed
    for tick, batch in _ticks_with_frames(frames, us, config.loop.rate):
        for t, f in batch:
            feed(t / 1e6, f.arbitration_id, f.data, is_extended_id=f.is_extended_id)
        out, _ = core.tick(tick / 1e6)
        times.append(tick / 1e6)
        classes.append(int(out.cvsi) if out.valid and out.cvsi is not None else None)
        speeds.append(float(out.speed))
        # the kinematic indicator's fields, where the core reports them
        beta_rates.append(float(getattr(out, "sideslip_rate", math.nan)))
        ev = getattr(out, "evidence", None)
        evidence.append(_evidence_name(ev))
        builder.add(out)
    builder.finish()
    o = Outputs.from_lists(times, classes)
    return Outputs(
        o.time,
        o.cvsi,
        np.asarray(speeds, dtype=float),
        np.asarray(beta_rates, dtype=float),
        tuple(evidence),
        tuple(builder.done),
    )


def _evidence_name(ev: Any) -> str:
    """The evidence's name when it says something (not UNAVAILABLE / NONE), else ""."""
    if ev is None:
        return ""
    name = str(getattr(ev, "name", ev))
    return "" if name in ("UNAVAILABLE", "NONE", "") else name


def run_eq12_raw(drive: Drive, config: Config) -> Outputs:
    """The paper's bare Eq. 12 on the raw bus signals, on the replay timeline (module doc).

    The frames are decoded with the profile's decoder (units, signs, CRC and counter checks:
    what the bus says), the latest value of each signal is held, v is the mean of the four
    wheel speeds; no filter, no offset learning, no staleness, no guard, no hysteresis: Table 2's
    bands on q = ψ̇_kin / ψ̇ − 1 (ψ̇ = 0 while cornering: break-away, the formula's pole).
    """
    from .io.dbc import Decoder

    cp, p = config.classifier, config.vehicle
    kin = 1.0 / (p.steering_ratio * p.wheelbase)
    dec = Decoder(config)
    frames = drive.frames
    if not frames:
        return Outputs(np.zeros(0), np.zeros(0, dtype=np.int64))
    us = [round(f.timestamp * 1e6) for f in frames]
    held: dict[str, float] = {}
    wheels = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")
    times: list[float] = []
    classes: list[int | None] = []
    for tick, batch in _ticks_with_frames(frames, us, config.loop.rate):
        for t, f in batch:
            for smp in dec.decode(t / 1e6, f.arbitration_id, f.data, f.is_extended_id):
                held[smp.quantity] = smp.value
        times.append(tick / 1e6)
        if not all(w in held for w in wheels) or "steering_wheel_angle" not in held or "yaw_rate" not in held:
            classes.append(None)
            continue
        v = sum(held[w] for w in wheels) / 4.0
        swa, yaw = held["steering_wheel_angle"], held["yaw_rate"]
        if v < cp.v_min:
            classes.append(None)
        elif abs(swa) < cp.steering_wheel_angle_limit:
            classes.append(-1 if abs(yaw) >= cp.yaw_rate_threshold else 0)
        elif yaw == 0.0:
            classes.append(5)
        else:
            classes.append(classify_q(v * swa * kin / yaw - 1.0, cp))
    return Outputs.from_lists(times, classes)


def drive_fmvss(drive: Drive) -> tuple[Fmvss126 | None, tuple[float, float] | None]:
    """FMVSS 126 result and flag window (BOS, COS + 1.75 s) of a sine-with-dwell drive, else (None, None)."""
    notes = drive.scenario.notes
    if "fmvss126" not in notes:
        return None, None
    bos, cos = notes["start"], notes["end"]
    if cos + FMVSS_WINDOW > drive.duration:
        return None, None  # cut short (--duration): the standard's criteria cannot be read
    return fmvss126(drive.trajectory, bos, cos, factor=notes["factor"]), (bos, cos + FMVSS_WINDOW)


def score_drive(
    drive: Drive,
    outputs: Outputs,
    config: Config,
    *,
    scenario: str = "",
    realtime: dict[str, float] | None = None,
    raw_reference: bool = True,
) -> Score:
    """:func:`score` with everything a bench run scores: the bare Eq. 12 on the raw bus signals
    (``raw_reference``) and, on a sine with dwell, FMVSS 126."""
    fm, window = drive_fmvss(drive)
    return score(
        drive.truth,
        outputs,
        config,
        scenario=scenario or drive.scenario.name,
        seed=drive.seed,
        realtime=realtime,
        reference=run_eq12_raw(drive, config) if raw_reference else None,
        fmvss=fm,
        flag_window=window,
    )


def run_realtime(
    drive: Drive,
    config: Config,
    *,
    interface: str = "virtual",
    channel: str | None = None,
    lead_in: float = 0.3,
    tail: float = 0.1,
) -> tuple[Outputs, RealtimeStats]:
    """The drive's frames sent in real time on a bus with the daemon listening (see module doc)."""
    import can

    from .daemon import Daemon
    from .io.dbc import Encoder
    from .monitor import StatusDecoder

    channel = channel or f"cvsi-bench-{id(drive):x}"
    dec = StatusDecoder(config)
    extended = Encoder(config).is_extended_id
    bus = can.Bus(
        interface=interface,
        channel=channel,
        receive_own_messages=False,
        can_filters=[
            {
                "can_id": dec.can_id,
                "can_mask": 0x1FFFFFFF if extended else 0x7FF,
                "extended": extended,
            }
        ],
    )
    daemon = Daemon(config, interface=interface, channel=channel)
    stop = threading.Event()
    result: dict[str, Any] = {}

    def target() -> None:
        result["rc"] = daemon.run(stop)

    th = threading.Thread(target=target, name="cvsi-daemon", daemon=True)
    th.start()
    mono = time.monotonic
    rx_t: list[float] = []
    rx_c: list[int | None] = []
    rx_beta_rate: list[float] = []  # the daemon's SideslipRate (NaN = SNA)
    rx_evidence: list[str] = []  # "KINEMATIC" while its KinematicEvidence bit is set

    def receive(until: float) -> None:
        while True:
            remaining = until - mono()
            if remaining <= 0:
                return
            msg = bus.recv(timeout=remaining)
            if msg is None:
                continue
            now = mono()
            if msg.arbitration_id != dec.can_id or msg.is_error_frame:
                continue
            rx_t.append(now)
            view = dec.decode(bytes(msg.data))
            rx_c.append(int(view.cvsi) if view is not None and view.valid and view.cvsi is not None else None)
            beta_rate = view.sideslip_rate if view is not None else None
            rx_beta_rate.append(math.nan if beta_rate is None else beta_rate)
            rx_evidence.append("KINEMATIC" if view is not None and view.kinematic_evidence else "")

    try:
        # wait until the daemon ticks on the bus, then start the car a little later
        deadline = mono() + 5.0
        while not rx_t and mono() < deadline and th.is_alive():
            receive(mono() + 0.05)
        if not rx_t:
            why = f" (the daemon exited with status {result['rc']})" if "rc" in result else ""
            raise RuntimeError(f"no CVSI_Status from the daemon on {interface}:{channel} within 5 s{why}")
        rx_t.clear()
        rx_c.clear()
        rx_beta_rate.clear()
        rx_evidence.clear()
        t_start = mono() + lead_in
        sent: list[float] = []
        frames: list[Frame] = drive.frames
        messages = [
            can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=f.is_extended_id) for f in frames
        ]
        for f, msg in zip(frames, messages, strict=True):
            receive(t_start + f.timestamp)
            bus.send(msg)
            sent.append(mono())
        receive(mono() + tail)
    finally:
        stop.set()
        th.join(timeout=5.0)
        bus.shutdown()
    if result.get("rc", 0) not in (0, None):
        raise RuntimeError(f"the daemon exited with status {result['rc']}")
    rx = np.asarray(rx_t)
    tx = np.asarray(sent)
    nxt = np.searchsorted(rx, tx, side="right")
    ok = nxt < rx.size
    latency = rx[nxt[ok]] - tx[ok]
    keep = rx >= t_start
    stats = RealtimeStats(
        latency=latency,
        tick_interval=np.diff(rx[keep]),
        period=1.0 / config.loop.rate,
        frames_sent=len(sent),
        outputs_received=int(rx.size),
        crc_errors=dec.crc_errors,
        counter_errors=dec.counter_errors,
        missed_ticks=daemon.missed_ticks,
        lateness=np.asarray(list(daemon.lateness_ns), dtype=float) / 1e9,
    )
    # an output received at t reflects the car up to t: put it on the drive clock
    base = Outputs.from_lists((rx - t_start).tolist(), rx_c)
    beta_rate = np.asarray(rx_beta_rate, dtype=float)
    outputs = Outputs(base.time, base.cvsi, sideslip_rate=beta_rate, evidence=tuple(rx_evidence))
    return outputs, stats


# --------------------------------------------------------------------------- tables


def write_text_atomic(path: str, text: str) -> None:
    """UTF-8 text under the product's one output policy (cvsi_can/io/outputs.py: atomic for a
    file, keeping its mode; a device or FIFO written to; '-' is stdout)."""
    from .io.outputs import write_atomic

    write_atomic(path, text)


def _pct(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100.0 * x:.1f}"


def _ms(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{1000.0 * x:.0f}"


def format_table(scores: Sequence[Score]) -> str:
    """The headline table (markdown): one row per drive."""
    rt = any(s.realtime for s in scores)
    head = [
        "scenario",
        "seed",
        "ticks",
        "agree % (±5 %)",
        "quasi-steady agree % (±5 %) [ticks]",
        "false unstable ticks (events)",
        "onset s",
        "delay ms",
        "Eq. 12 ref: false unstable ticks",
        "Eq. 12 ref: delay ms",
    ]
    if rt:
        head += ["latency p50/p99 ms", "rx jitter σ/max ms", "daemon lateness p99 ms"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for s in scores:
        delay = _ms(s.detection_delay) if s.onset is not None and s.detected else ("missed" if s.onset else "–")
        ref_delay = _ms(s.reference_delay) if s.onset is not None else "–"
        row = [
            s.scenario,
            str(s.seed),
            str(s.ticks),
            f"{_pct(s.agreement)} ({_pct(s.agreement_tolerant)})",
            f"{_pct(s.quasi_steady_agreement)} ({_pct(s.quasi_steady_agreement_tolerant)}) [{s.quasi_steady_ticks}]",
            f"{s.false_alarm_ticks} ({s.false_alarm_events})",
            "–" if s.onset is None else f"{s.onset:.2f}",
            delay,
            str(s.reference_false_alarm_ticks),
            ref_delay,
        ]
        if rt:
            r = s.realtime
            row += [
                f"{_ms(r.get('latency_median'))}/{_ms(r.get('latency_p99'))}",
                f"{1000 * r.get('jitter_std', math.nan):.2f}/{1000 * r.get('jitter_max', math.nan):.2f}",
                f"{1000 * r.get('lateness_p99', math.nan):.2f}",
            ]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def summary_table(scores: Sequence[Score]) -> str:
    """One row per scenario over all its seeds (markdown): sums of ticks and alarms, tick-weighted
    agreement, the worst and the median detection delay."""
    groups: dict[str, list[Score]] = {}
    for s in scores:
        groups.setdefault(s.scenario, []).append(s)
    rt = any(s.realtime for s in scores)
    head = [
        "scenario",
        "drives",
        "ticks",
        "agree % (±5 %)",
        "quasi-steady agree % (±5 %) [ticks]",
        "false unstable ticks (events)",
        "delay ms median / max",
        "Eq. 12 ref: false unstable ticks",
        "Eq. 12 ref: delay ms median",
    ]
    if rt:
        head += ["latency p50/p99 ms (worst drive)", "daemon lateness p99 ms (worst drive)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]

    def wmean(vals: list[float], weights: list[int]) -> float:
        pairs = [(v, w) for v, w in zip(vals, weights, strict=True) if w and math.isfinite(v)]
        total = sum(w for _, w in pairs)
        return sum(v * w for v, w in pairs) / total if total else math.nan

    for name, ss in groups.items():
        ticks = [s.ticks for s in ss]
        qt = [s.quasi_steady_ticks for s in ss]
        unstable = [s for s in ss if s.onset is not None]
        if unstable:
            delays = [s.detection_delay for s in unstable]
            missed = sum(d is None for d in delays)
            got = sorted(d for d in delays if d is not None)
            delay = (f"{_ms(float(np.median(got)))} / {_ms(got[-1])}" if got else "–") + (
                f", {missed} missed" if missed else ""
            )
            refs = [s.reference_delay for s in unstable if s.reference_delay is not None]
            ref = _ms(float(np.median(refs))) if refs else "missed"
        else:
            delay, ref = "–", "–"
        row = [
            name,
            str(len(ss)),
            str(sum(ticks)),
            f"{_pct(wmean([s.agreement for s in ss], ticks))} "
            f"({_pct(wmean([s.agreement_tolerant for s in ss], ticks))})",
            f"{_pct(wmean([s.quasi_steady_agreement for s in ss], qt))} "
            f"({_pct(wmean([s.quasi_steady_agreement_tolerant for s in ss], qt))}) [{sum(qt)}]",
            f"{sum(s.false_alarm_ticks for s in ss)} ({sum(s.false_alarm_events for s in ss)})",
            delay,
            str(sum(s.reference_false_alarm_ticks for s in ss)),
            ref,
        ]
        if rt:
            row += [
                f"{_ms(max(s.realtime.get('latency_median', math.nan) for s in ss))}/"
                f"{_ms(max(s.realtime.get('latency_p99', math.nan) for s in ss))}",
                f"{1000 * max(s.realtime.get('lateness_p99', math.nan) for s in ss):.2f}",
            ]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def class_table(scores: Sequence[Score]) -> str:
    """Per-class precision and recall over all the drives (markdown)."""
    conf = sum((s.confusion for s in scores), np.zeros_like(scores[0].confusion))
    lines = ["| class | truth ticks | output ticks | precision % | recall % |", "|---|---|---|---|---|"]
    for i, c in enumerate(CLASSES):
        row, col = int(conf[i, :].sum()), int(conf[:, i].sum())
        p = conf[i, i] / col if col else math.nan
        r = conf[i, i] / row if row else math.nan
        lines.append(f"| {c} | {row} | {col} | {_pct(float(p))} | {_pct(float(r))} |")
    na = len(CLASSES)
    lines.append(f"| n/a | {int(conf[na, :].sum())} | {int(conf[:, na].sum())} | | |")
    return "\n".join(lines)


def events_table(scores: Sequence[Score], *, only_false: bool = False, limit: int | None = None) -> str:
    """Every unstable-output episode of the drives (markdown); ``only_false``: those where the
    truth was stable."""
    lines = [
        "| scenario | seed | start s | end s | class (seen) | speed m/s | max abs β̇ monitor / truth °/s "
        "| evidence | truth unstable |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    n = 0
    for s in scores:
        for e in s.events:
            if only_false and (e.true_unstable or not e.truth_available):
                continue
            n += 1
            if limit is not None and n > limit:
                continue
            mon = "–" if not math.isfinite(e.max_sideslip_rate) else f"{math.degrees(e.max_sideslip_rate):.1f}"
            lines.append(
                f"| {s.scenario} | {s.seed} | {e.start:.2f} | {e.end:.2f} | {e.cvsi} "
                f"({', '.join(str(c) for c in e.classes)}) | {e.speed:.1f} | {mon} / "
                f"{math.degrees(e.true_max_sideslip_rate):.1f} | {e.evidence or '–'} | "
                f"{'yes' if e.true_unstable else ('no' if e.truth_available else 'n/a (below v_min)')} |"
            )
    if limit is not None and n > limit:
        lines.append(f"| … {n - limit} more | | | | | | | | |")
    return "\n".join(lines)


# --------------------------------------------------------------------------- criteria

SPIN_SCENARIOS = frozenset(("breakaway", "brake-in-turn", "lift-off", "sine-dwell"))
"""Drives scored by the sideslip delay (when the truth diverges); µ-split and the oversteering
car have their own reference instants (the µ-split yaw, the critical speed)."""


@dataclass(frozen=True)
class Criterion:
    """One line of the verdict: what is claimed, the figure measured, and its status.

    ``status``: "met", "not met", "known limit" (a figure the product states but does not claim:
    its reason in ``note``) or "no data" (no drive of the kind in this run).
    """

    name: str
    target: str
    figure: str
    status: str
    note: str = ""

    @property
    def holds(self) -> bool:
        """False only for a claimed criterion that the run contradicts (what ``--check`` fails on)."""
        return self.status != "not met"


OVERSTEER_LIMIT_NOTE = (
    "physics-limited: just past the critical speed the unstable yaw pole is slow (+0.13 1/s at "
    "21 m/s, an e-folding time of 8 s), so no yaw-rate-based monitor sees the divergence sooner; "
    "see docs/accuracy.md"
)


def _by_scenario(some: Sequence[Score], of: Sequence[Score]) -> str:
    """ "sine-dwell 11 of 11, lift-off 1 of 6": how many of each scenario's drives, most first."""
    n: dict[str, int] = {}
    total: dict[str, int] = {}
    for s in of:
        total[s.scenario] = total.get(s.scenario, 0) + 1
    for s in some:
        n[s.scenario] = n.get(s.scenario, 0) + 1
    return ", ".join(f"{k} {v} of {total[k]}" for k, v in sorted(n.items(), key=lambda kv: (-kv[1], kv[0])))


def _whole_ms(x: float) -> int:
    return round(1000.0 * x)


def _fmt_ms(values: Sequence[float]) -> str:
    if not values:
        return "–"
    v = sorted(values)
    return f"median {1000 * float(np.median(v)):.0f} ms, max {1000 * v[-1]:.0f} ms"


def criteria(
    scores: Sequence[Score],
    *,
    spin_delay: float = 0.150,
    mu_split_delay: float = 0.100,
    oversteer_delay: float = 0.300,
    quasi_steady: float = 0.95,
) -> list[Criterion]:
    """Issue 13's goals evaluated on ``scores`` (pure).  The oversteering car's delay is a known
    limit (stated, not claimed); every other line is claimed."""
    out: list[Criterion] = []
    stable = [s for s in scores if not s.unstable_drive]
    false_drives = [s for s in stable if s.false_alarm_ticks]
    hours = sum(s.hours for s in stable)
    fig = f"{sum(s.false_alarm_ticks for s in stable)} ticks in {len(stable)} stable drives ({hours * 60:.1f} min)"
    if false_drives:
        worst = sorted(false_drives, key=lambda s: -s.false_alarm_ticks)[:4]
        fig += "; " + ", ".join(f"{s.scenario} seed {s.seed}: {s.false_alarm_ticks}" for s in worst)
    out.append(
        Criterion(
            "no false unstable tick on a stable drive",
            "0",
            fig,
            "no data" if not stable else ("met" if not false_drives else "not met"),
        )
    )
    spins = [s for s in scores if s.scenario in SPIN_SCENARIOS and s.unstable_drive and s.beta_flag_time is not None]
    delays = [s.beta_delay for s in spins if s.beta_delay is not None]
    missed = [s for s in spins if s.beta_delay is None]
    # compared at the printed resolution (whole ms), so that a line never reads "100 ms … not met"
    late = [s for s in spins if s.beta_delay is not None and _whole_ms(s.beta_delay) > _whole_ms(spin_delay)]
    fig = f"{len(spins)} drives: {_fmt_ms(delays)}" + (f", {len(missed)} missed" if missed else "")
    if late:
        fig += f", {len(late)} later than {spin_delay * 1000:.0f} ms ({_by_scenario(late, spins)})"
    out.append(
        Criterion(
            "spin / break-away / brake-in-turn flagged after abs(β) > 5°",
            f"<= {spin_delay * 1000:.0f} ms",
            fig,
            "no data" if not spins else ("met" if not late and not missed else "not met"),
        )
    )
    after10 = [s for s in spins if not s.flagged_before_spin]
    out.append(
        Criterion(
            "… and always before abs(β) > 10°",
            "every drive",
            f"{len(spins) - len(after10)} of {len(spins)}"
            + (f" (late or missed: {_by_scenario(after10, spins)})" if after10 else ""),
            "no data" if not spins else ("met" if not after10 else "not met"),
        )
    )
    for name, target, note in (
        ("mu-split", mu_split_delay, ""),
        ("oversteer-vehicle", oversteer_delay, OVERSTEER_LIMIT_NOTE),
    ):
        ss = [s for s in scores if s.scenario == name and s.unstable_drive]
        d = [s.detection_delay for s in ss if s.detection_delay is not None]
        miss = len(ss) - len(d)
        fig = f"{len(ss)} drives: {_fmt_ms(d)}" + (f", {miss} missed" if miss else "")
        ok = bool(ss) and not miss and _whole_ms(max(d)) <= _whole_ms(target)
        label = (
            "µ-split flagged after the µ-split yaw (abs(ψ̇) ≥ ψ̇_thr)"
            if name == "mu-split"
            else "oversteer-vehicle flagged after its critical speed (q_true < −1)"
        )
        status = "no data" if not ss else ("met" if ok else ("known limit" if note else "not met"))
        out.append(Criterion(label, f"<= {target * 1000:.0f} ms", fig, status, note if status == "known limit" else ""))
    fm = [s for s in scores if s.fmvss is not None]
    fail_flag = sum(1 for s in fm if s.fmvss is not None and not s.fmvss.stable and s.flagged)
    fail_miss = sum(1 for s in fm if s.fmvss is not None and not s.fmvss.stable and not s.flagged)
    pass_flag = sum(1 for s in fm if s.fmvss is not None and s.fmvss.stable and s.flagged)
    pass_quiet = sum(1 for s in fm if s.fmvss is not None and s.fmvss.stable and not s.flagged)
    out.append(
        Criterion(
            "FMVSS 126 (lateral stability): flagged runs = failing runs",
            "0 off the diagonal",
            f"failing {fail_flag + fail_miss} (flagged {fail_flag}, missed {fail_miss}); "
            f"passing {pass_flag + pass_quiet} (flagged {pass_flag}, quiet {pass_quiet})",
            "no data" if not fm else ("met" if not fail_miss and not pass_flag else "not met"),
        )
    )
    qs_ticks = sum(s.quasi_steady_ticks for s in scores)
    pooled = (
        sum(s.quasi_steady_agreement_tolerant * s.quasi_steady_ticks for s in scores if s.quasi_steady_ticks) / qs_ticks
        if qs_ticks
        else math.nan
    )
    worst_qs = min(
        (s for s in scores if s.quasi_steady_ticks >= 50),
        key=lambda s: s.quasi_steady_agreement_tolerant,
        default=None,
    )
    fig = f"{100 * pooled:.1f} % of {qs_ticks} ticks" if qs_ticks else "–"
    if worst_qs is not None:
        worst_pct = 100 * worst_qs.quasi_steady_agreement_tolerant
        fig += f" (worst drive {worst_qs.scenario} seed {worst_qs.seed}: {worst_pct:.1f} %)"
    out.append(
        Criterion(
            "quasi-steady agreement (within tolerance)",
            f">= {quasi_steady * 100:.0f} %",
            fig,
            "no data" if not qs_ticks else ("met" if pooled >= quasi_steady else "not met"),
        )
    )
    return out


def criteria_table(crits: Sequence[Criterion]) -> str:
    lines = ["| criterion | target | measured | status |", "|---|---|---|---|"]
    for c in crits:
        status = c.status + (f" ({c.note})" if c.note else "")
        lines.append(f"| {c.name} | {c.target} | {c.figure} | {status} |")
    return "\n".join(lines)


def fmvss_table(scores: Sequence[Score]) -> str:
    """Every sine-with-dwell run against FMVSS 126 (markdown)."""
    lines = [
        "| seed | amplitude × A | yaw ratio 1.0 s % | yaw ratio 1.75 s % | displacement m | passes | flagged |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in scores:
        f = s.fmvss
        if f is None:
            continue
        lines.append(
            f"| {s.seed} | {f.factor:g} | {100 * f.ratio_1s:.0f} | {100 * f.ratio_175:.0f} | {f.displacement:.2f}"
            f"{'' if f.displacement_applies else ' (n/a)'} | {'yes' if f.passed else 'no'}"
            f"{'' if f.stable == f.passed else (' (stable)' if f.stable else '')} | {'yes' if s.flagged else 'no'} |"
        )
    return "\n".join(lines)


def _median_max(values: Sequence[float]) -> str:
    if not values:
        return "–"
    v = sorted(values)
    return f"{1000 * float(np.median(v)):.0f} / {1000 * v[-1]:.0f}"


def trust_table(scores: Sequence[Score]) -> str:
    """One row per scenario (markdown): hours, the drives where the car really went unstable,
    false unstable ticks on the stable ones, the delays, and the bare Eq. 12 on the raw signals."""
    groups: dict[str, list[Score]] = {}
    for s in scores:
        groups.setdefault(s.scenario, []).append(s)
    head = [
        "scenario",
        "drives (unstable)",
        "min",
        "false unstable ticks (events), stable drives",
        "false ticks, unstable drives",
        "delay after onset ms median / max",
        "delay after abs(β) > 5° ms median / max",
        "flagged before 10°",
        "quasi-steady agree % (±5 %)",
        "Eq. 12 raw: false ticks",
        "Eq. 12 raw: delay after 5° ms median / max",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for name, ss in groups.items():
        stable = [s for s in ss if not s.unstable_drive]
        unstable = [s for s in ss if s.unstable_drive]
        diverged = [s for s in unstable if s.onset is not None]  # an FMVSS failure alone has no onset
        onset_d = [s.detection_delay for s in diverged if s.detection_delay is not None]
        missed = len(diverged) - len(onset_d)
        beta = [s for s in unstable if s.beta_flag_time is not None and s.scenario in SPIN_SCENARIOS]
        beta_d = [s.beta_delay for s in beta if s.beta_delay is not None]
        ref_d = [s.reference_beta_delay for s in beta if s.reference_beta_delay is not None]
        qt = sum(s.quasi_steady_ticks for s in ss)
        qa = sum(s.quasi_steady_agreement_tolerant * s.quasi_steady_ticks for s in ss if s.quasi_steady_ticks)
        row = [
            name,
            f"{len(ss)} ({len(unstable)})",
            f"{sum(s.hours for s in ss) * 60:.1f}",
            f"{sum(s.false_alarm_ticks for s in stable)} ({sum(s.false_alarm_events for s in stable)})"
            if stable
            else "–",
            str(sum(s.false_alarm_ticks for s in unstable)) if unstable else "–",
            (_median_max(onset_d) + (f", {missed} missed" if missed else "")) if diverged else "–",
            (_median_max(beta_d) + (f", {len(beta) - len(beta_d)} missed" if len(beta_d) < len(beta) else ""))
            if beta
            else "–",
            f"{sum(1 for s in beta if s.flagged_before_spin)} of {len(beta)}" if beta else "–",
            f"{100 * qa / qt:.1f} [{qt}]" if qt else "–",
            str(sum(s.reference_false_alarm_ticks for s in ss)),
            _median_max(ref_d) if beta else "–",
        ]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def tradeoff_row(label: str, scores: Sequence[Score]) -> list[str]:
    """False alarms per hour of stable driving against the delays, for one threshold setting."""
    stable = [s for s in scores if not s.unstable_drive]
    hours = sum(s.hours for s in stable)
    spins = [s for s in scores if s.scenario in SPIN_SCENARIOS and s.unstable_drive and s.beta_flag_time is not None]
    spin_d = [s.beta_delay for s in spins if s.beta_delay is not None]
    mu = [s.detection_delay for s in scores if s.scenario == "mu-split" and s.detection_delay is not None]
    ov = [s.detection_delay for s in scores if s.scenario == "oversteer-vehicle" and s.detection_delay is not None]
    events_ = sum(s.false_alarm_events for s in stable)
    return [
        label,
        f"{events_ / hours:.1f}" if hours else "–",
        f"{sum(s.false_alarm_ticks for s in stable)} ({events_})",
        _median_max(spin_d) + (f", {len(spins) - len(spin_d)} missed" if len(spin_d) < len(spins) else ""),
        f"{sum(1 for s in spins if s.flagged_before_spin)} of {len(spins)}",
        _median_max(mu),
        _median_max(ov),
    ]


def tradeoff_table(rows: Sequence[list[str]]) -> str:
    head = [
        "setting",
        "false alarms per hour (stable drives)",
        "false unstable ticks (events)",
        "spin delay after abs(β) > 5° ms median / max",
        "flagged before 10°",
        "µ-split delay ms median / max",
        "oversteer-vehicle delay ms median / max",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)
