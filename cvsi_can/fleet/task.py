"""One log: replay it, summarise it, write its rows (what a Dask worker runs).

:func:`process_log` (and :func:`process_logs`, several small logs in one task) is
self-contained and picklable by reference, so any Dask worker with cvsi-can installed can
run it; it reads the log and writes the output files itself (both on a file system the
workers share).  The replay is :func:`cvsi_can.replay.replay_file` — the
same code and the same per-tick values as ``cvsi-can replay`` — with an ``on_tick`` hook
that collects the ticks (:class:`~cvsi_can.fleet.episodes.TickLog`) and the episodes
(:class:`cvsi_can.events.EpisodeBuilder`, every kind).

Every failure becomes an ``errors`` row and a ``status = "error"`` result; the task itself
never raises for a bad log (a raised exception would be a bug, or a dying worker).
"""

from __future__ import annotations

import datetime as _dt
import functools
import math
import os
import time
from dataclasses import dataclass

import pyarrow as pa

from ..config import Config, ConfigError, load_config
from ..events import KINDS, Episode, EpisodeBuilder
from ..io.candump import LogError
from ..replay import DEFAULT_MAX_GAP, ReplayOptions, ReplaySummary, is_candump, no_usable_data, replay_file
from ..types import TickOutput
from .dataset import partition_dir, remove_ids, write_atomic
from .episodes import TickLog, episode_row
from .inputs import LogSpec, content_hash, log_format, path_id
from .matching import NoProfileMatchError, match_profile, sample_ids
from .schema import CLASS_KEYS, REJECTION_REASONS, class_key, columns_table, table


@dataclass(frozen=True)
class TaskOptions:
    out: str
    ticks: bool = False  # write DIR/ticks
    skip_bad: bool = False
    max_gap: float = DEFAULT_MAX_GAP


@dataclass(frozen=True)
class TaskResult:
    path: str
    status: str  # done | skipped | error
    log_hash: str | None
    vehicle: str
    bytes: int
    events: int = 0
    message: str = ""
    seconds: float = 0.0  # wall time of the task


@functools.lru_cache(maxsize=32)
def _config(config: str | None, profile: str | None) -> Config:
    return load_config(config, profile)


def _date(us: int) -> str:
    return (_dt.datetime(1970, 1, 1, tzinfo=_dt.UTC) + _dt.timedelta(microseconds=us)).strftime("%Y-%m-%d")


def _mtime_date(path: str) -> str:
    try:
        return _date(int(os.path.getmtime(path) * 1e6))
    except OSError:
        return "unknown"


@dataclass(frozen=True)
class _Ctx:
    """What an errors row needs to know about the task."""

    options: TaskOptions
    spec: LogSpec
    started: float
    log_hash: str | None = None
    size: int = 0

    def error(self, kind: str, message: str, *, file: str | None = None, line: int | None = None) -> TaskResult:
        """Write the log's ``errors`` row (replacing an earlier one) and return the error result."""
        s, h = self.spec, self.log_hash
        row: dict[str, object] = {
            "path": s.path,
            "log_hash": h,
            "kind": kind,
            "file": file or s.path,
            "line": line,
            "message": message,
        }
        file_id = h or path_id(s.path)
        remove_ids(self.options.out, "errors", file_id)
        where = partition_dir(self.options.out, "errors", s.vehicle, _mtime_date(s.path))
        write_atomic(table("errors", [row]), os.path.join(where, f"{file_id}.parquet"))
        return TaskResult(
            s.path, "error", h, s.vehicle, self.size, message=message, seconds=time.perf_counter() - self.started
        )


def process_log(spec: LogSpec, options: TaskOptions, done: frozenset[str] = frozenset()) -> TaskResult:
    """Replay ``spec.path`` and write its ``logs``/``events`` (``ticks``) rows, or an ``errors`` row."""
    started = time.perf_counter()
    path = spec.path
    ctx = _Ctx(options, spec, started)
    if spec.missing:
        return ctx.error("io", f"{path}: no such file")
    try:
        size = os.path.getsize(path)
        h = content_hash(path)
    except OSError as exc:
        return ctx.error("io", f"{path}: {exc.strerror or exc}")
    ctx = _Ctx(options, spec, started, h, size)
    if h in done:
        return TaskResult(path, "skipped", h, spec.vehicle, size, seconds=time.perf_counter() - started)
    candump = is_candump(path)
    try:
        profile: str | None
        if spec.profile is None and spec.config is None:
            profile = match_profile(sample_ids(path, candump=candump))
            source = "matched"
        else:
            profile = spec.profile
            source = "config" if spec.config is not None and spec.profile is None else "manifest"
        config = _config(spec.config, profile)
        rate = float(config.loop.rate)
        ticks = TickLog()
        builder = EpisodeBuilder(KINDS, rate=rate)
        add_tick, add_episode = ticks.add, builder.add

        def on_tick(log_us: int, out: TickOutput, payload: bytes) -> None:
            add_tick(log_us, out, payload)
            add_episode(out)

        ropts = ReplayOptions(skip_bad=options.skip_bad, max_gap=options.max_gap)
        summary = replay_file(path, config, options=ropts, on_tick=on_tick)
    except NoProfileMatchError as exc:
        return ctx.error("profile", f"{path}: {exc}")
    except ConfigError as exc:
        return ctx.error("config", f"{path}: config error: {exc}", file=str(exc.file) if exc.file else spec.config)
    except LogError as exc:  # a malformed line (CandumpError) or an unreadable log of any format
        return ctx.error("read", str(exc), file=exc.path, line=exc.line_no)
    except ImportError as exc:
        extra = " (pip install 'cvsi-can[mdf]')" if log_format(path).startswith("mf4") else ""
        return ctx.error("read", f"{path}: cannot read {log_format(path)}: {exc}{extra}")
    except Exception as exc:  # any reader's failure on a bad file: that file's error row
        return ctx.error("read", f"{path}: cannot read as {log_format(path)}: {type(exc).__name__}: {exc}")
    why = no_usable_data(summary, ropts, config)  # the replay's own verdict (e.g. no frame of the profile)
    if why is not None:
        return ctx.error("profile" if summary.frames else "read", f"{path}: {why}")
    builder.finish()
    episodes = builder.done
    first_us = summary.first_us if summary.first_us is not None else 0
    date = _date(first_us)
    ev_rows = []
    for i, ep in enumerate(episodes):
        r = episode_row(ticks, ep, rate)
        r["log_hash"] = h
        r["seq"] = i
        ev_rows.append(r)
    row = _log_row(spec, h, size, profile or config.profile, source, summary, ticks, rate, episodes)
    # ticks and events first, logs last: the logs file marks the log done (dataset.py)
    if options.ticks:
        write_atomic(_ticks_table(h, ticks), _where(options.out, "ticks", spec.vehicle, date, h), dictionary=True)
    write_atomic(table("events", ev_rows), _where(options.out, "events", spec.vehicle, date, h))
    write_atomic(table("logs", [row]), _where(options.out, "logs", spec.vehicle, date, h))
    remove_ids(options.out, "errors", h)
    return TaskResult(path, "done", h, spec.vehicle, size, len(ev_rows), seconds=time.perf_counter() - started)


def process_logs(
    specs: tuple[LogSpec, ...], options: TaskOptions, done: frozenset[str] = frozenset()
) -> list[TaskResult]:
    """:func:`process_log` on each of ``specs`` in turn: one Dask task for several small logs
    (:func:`cvsi_can.fleet.job.batches`), so that the scheduling round trip is paid once."""
    return [process_log(s, options, done) for s in specs]


def _where(out: str, name: str, vehicle: str, date: str, h: str) -> str:
    return os.path.join(partition_dir(out, name, vehicle, date), f"{h}.parquet")


def _nan_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _ticks_table(h: str, t: TickLog) -> pa.Table:
    n = len(t)
    data = {
        "log_hash": [h] * n,
        "time": [u / 1e6 for u in t.time_us],
        "speed": [_nan_none(v) for v in t.speed],
        "steering_wheel_angle": [_nan_none(v) for v in t.steering_wheel_angle],
        "yaw_rate": [_nan_none(v) for v in t.yaw_rate],
        "lateral_accel": [_nan_none(v) for v in t.lateral_accel],
        "vch2": [_nan_none(v) for v in t.vch2],
        "cvsi": t.cvsi,
        "valid": t.valid,
        "sideslip_rate": [_nan_none(v) for v in t.sideslip_rate],
        "evidence": t.evidence,
    }
    return columns_table("ticks", data, n)


def _learned_vch2(learned: tuple[float, float] | None) -> tuple[float | None, float | None]:
    """The online learner's (K = 1/vch², σ_K) at the end of the log as (vch², σ) in m²/s²;
    (None, None) when it learned nothing (no quasi-steady cornering in the log) or K is 0
    (neutral steer: vch² infinite)."""
    if learned is None:
        return None, None
    k, sigma_k = learned
    if not (math.isfinite(k) and k != 0.0):
        return None, None
    sigma = sigma_k / (k * k)  # vch² = 1/K: σ = σ_K / K² (first order)
    return 1.0 / k, sigma if math.isfinite(sigma) else None


def _log_row(
    spec: LogSpec,
    h: str,
    size: int,
    profile: str,
    source: str,
    s: ReplaySummary,
    t: TickLog,
    rate: float,
    episodes: list[Episode],
) -> dict[str, object]:
    dt = 1.0 / rate
    time_by: dict[str, float] = dict.fromkeys(CLASS_KEYS, 0.0)
    dist_by: dict[str, float] = dict.fromkeys(CLASS_KEYS, 0.0)
    for c, v in zip(t.cvsi, t.speed, strict=True):
        k = class_key(c)
        time_by[k] += dt
        if math.isfinite(v):
            dist_by[k] += v * dt
    distance = sum(dist_by.values())
    n = len(t)
    by_reason = dict.fromkeys(REJECTION_REASONS, 0)
    other = 0
    for (_, reason), cnt in s.rejections.items():
        if reason in by_reason:
            by_reason[reason] += cnt
        else:
            other += cnt
    kinds = [e.kind for e in episodes]
    unstable = kinds.count("unstable")
    vch2_learned, vch2_sigma = _learned_vch2(s.learned)
    row: dict[str, object] = {
        "log_hash": h,
        "path": spec.path,
        "format": log_format(spec.path),
        "bytes": size,
        "profile": profile,
        "profile_source": source,
        "config": spec.config,
        "start": s.first_us,
        "end": s.last_us,
        "duration_s": s.span_us / 1e6,
        "distance_m": distance,
        "frames": s.frames,
        "relevant_frames": s.relevant,
        "ticks": n,
        "valid_pct": 100.0 * sum(t.valid) / n if n else None,
        "unstable_episodes": unstable,
        "stale_episodes": kinds.count("stale"),
        "implausible_episodes": kinds.count("implausible"),
        "alarms_per_1000km": unstable / (distance / 1e6) if distance >= 1.0 else None,
        "vch2_learned": vch2_learned,
        "vch2_learned_sigma": vch2_sigma,
        "stale_ticks": s.stale_ticks,
        "invalid_ticks": s.invalid_ticks,
        "rejected_other": other,
        "rejected_jump": sum(s.jump_rejections.values()),
        "bad_lines": s.bad.total,
        "gaps": s.gaps,
        "backwards": s.backwards,
        "meta": spec.meta,
    }
    for k in CLASS_KEYS:
        row[f"time_class_{k}_s"] = time_by[k]
        row[f"distance_class_{k}_m"] = dist_by[k]
    for r, cnt in by_reason.items():
        row[f"rejected_{r}"] = cnt
    return row
