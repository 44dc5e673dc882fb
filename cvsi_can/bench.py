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
* **false unstable alarm** — an output of −1, 4 or 5 while the truth class is none of them,
  except within ``grace_before`` before a truly unstable tick or ``grace_after`` after one
  (the output may lead the onset a little and lags the recovery by its filters).  Counted in
  ticks and in events (runs of consecutive alarm ticks).
* **detection delay** — from the onset (the truth's first *diverging* tick: past the
  effective critical speed, rear axle sliding, or a µ-split yaw) to the first unstable
  output at or after ``onset − grace_before``; missed if none within ``detect_window``.
* **Eq. 12 reference** — the classes a perfect sensor would give with the bare steady-state
  formula (q = ψ̇_kin/ψ̇ − 1 on the noise-free signals, Table 2 bands, no guards): its false
  unstable ticks show what the monitor's guards must remove, its delay what the car's own
  dynamics allow.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from .config import Config
from .sim import NOT_AVAILABLE, UNSTABLE_CLASSES, Drive, Frame, Truth
from .sim.truth import classify_q

__all__ = [
    "CLASSES",
    "Outputs",
    "RealtimeStats",
    "Score",
    "acceptable",
    "class_table",
    "eq12_reference",
    "format_table",
    "run_offline",
    "run_realtime",
    "score",
    "summary_table",
    "write_text_atomic",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

CLASSES: tuple[int, ...] = (-1, 0, 1, 2, 3, 4, 5)
YAW_TOLERANCE = 0.05  # relative, on 1 + q (see acceptable)
STEERING_TOLERANCE = math.radians(0.5)  # rad at the steering wheel
_UNSTABLE = sorted(UNSTABLE_CLASSES)


@dataclass(frozen=True)
class Outputs:
    """The monitor's outputs on the drive clock; ``cvsi`` = NOT_AVAILABLE where not valid."""

    time: FloatArray
    cvsi: IntArray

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
) -> Score:
    """Score ``outputs`` against ``truth`` (pure; definitions in the module docstring)."""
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
    # near a truly unstable tick an unstable output is not false: dilate the truth in time
    near = true_u.copy()
    for a, b in _runs(true_u):
        lo = max(0, a - math.ceil(grace_before * rate))
        hi = min(len(truth), b + math.ceil(grace_after * rate))
        near[lo:hi] = True
    out_u = np.isin(out, _UNSTABLE)
    false = out_u & ~np.isin(tc, _UNSTABLE) & ~near[j]
    div = truth.diverging
    onset = float(truth.time[np.flatnonzero(div)[0]]) if div.any() else None
    delay = _first_detection(onset, t, out_u, grace_before, detect_window) if onset is not None else None

    ref = eq12_reference(truth, config)
    ref_u = np.isin(ref, _UNSTABLE)
    ref_false = int(np.sum(ref_u & ~true_u & ~near))
    ref_delay = _first_detection(onset, truth.time, ref_u, grace_before, detect_window) if onset is not None else None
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
    )


# --------------------------------------------------------------------------- runners (shell)


def run_offline(drive: Drive, config: Config) -> Outputs:
    """MonitorCore on the drive's clock, replay timeline rule (integer µs)."""
    from .core import MonitorCore

    core = MonitorCore(config)
    frames = drive.frames
    if not frames:
        return Outputs(np.zeros(0), np.zeros(0, dtype=np.int64))
    us = [round(f.timestamp * 1e6) for f in frames]
    t0 = us[0]
    end = us[-1]
    times: list[float] = []
    classes: list[int | None] = []
    i, k, n = 0, 0, len(frames)
    feed = core.feed
    while True:
        tick = t0 + round(k * 1e6 / config.loop.rate)
        if tick > end:
            break
        while i < n and us[i] <= tick:
            f = frames[i]
            feed(us[i] / 1e6, f.arbitration_id, f.data, is_extended_id=f.is_extended_id)
            i += 1
        out, _ = core.tick(tick / 1e6)
        times.append(tick / 1e6)
        classes.append(int(out.cvsi) if out.valid and out.cvsi is not None else None)
        k += 1
    return Outputs.from_lists(times, classes)


class _OutputDecoder:
    """CVSI_Status from the bus, decoded with the output DBC; CRC and counter checked."""

    def __init__(self, config: Config) -> None:
        from .crc import e2e_crc
        from .io.dbc import Encoder, load_dbc

        enc = Encoder(config)
        self.can_id = enc.can_id
        self.is_extended_id = enc.is_extended_id
        db = load_dbc(config.output.dbc, key="output.dbc")
        self.message = db.get_message_by_name(config.output.message)
        self.data_id = config.output.data_id if config.output.data_id >= 0 else self.can_id & 0xFFFF
        self._crc = e2e_crc
        self.crc_errors = 0
        self.counter_errors = 0
        self._last_counter: int | None = None

    def decode(self, data: bytes) -> int | None:
        if data[0] != self._crc(self.data_id, data):
            self.crc_errors += 1
        sig = self.message.decode(data, decode_choices=False, scaling=True)
        counter = int(sig.get("Counter", 0))
        if self._last_counter is not None and counter != (self._last_counter + 1) % 16:
            self.counter_errors += 1
        self._last_counter = counter
        if not int(sig.get("Valid", 0)):
            return None
        return round(float(sig["CVSI"]))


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

    channel = channel or f"cvsi-bench-{id(drive):x}"
    dec = _OutputDecoder(config)
    bus = can.Bus(
        interface=interface,
        channel=channel,
        receive_own_messages=False,
        can_filters=[
            {
                "can_id": dec.can_id,
                "can_mask": 0x1FFFFFFF if dec.is_extended_id else 0x7FF,
                "extended": dec.is_extended_id,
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
            rx_c.append(dec.decode(bytes(msg.data)))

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
    outputs = Outputs.from_lists((rx - t_start).tolist(), rx_c)
    return outputs, stats


# --------------------------------------------------------------------------- tables


def write_text_atomic(path: str, text: str) -> None:
    """UTF-8 text that appears complete or not at all (temp file in the same directory + rename)."""
    import os
    import tempfile

    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".part", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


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
