"""Offline replay of CAN logs through :class:`~cvsi_can.core.MonitorCore` (docs/replay.md).

Deterministic: the log's own timestamps drive everything, so the same log and config give
byte-identical outputs.  Two readers give the same result (tested):

* the **per-frame path** — every frame goes to ``MonitorCore.feed`` in file order, with the
  ticks interleaved (any python-can format, and ``--ticks-from-log``);
* the **vectorized path** (candump text) — blocks of lines are parsed with numpy
  (:func:`~cvsi_can.io.candump.iter_chunks`), only the profile's frames are kept, they are
  decoded per CAN ID with :meth:`Decoder.decode_words`, and before each tick the core is
  given every sample at or before the tick, in time order per quantity (``MonitorCore.hold``):
  the same as feeding every frame (the decoder's per-frame checks ran in ``decode_words``).

**Timeline** (integer microseconds, docs/ARCHITECTURE.md "Timeline rule").  Ticks are at
``t0 + round(k * 1e6 / rate)`` µs, ``t0`` = the first frame's timestamp; every frame with
timestamp <= the tick time is fed before that tick; the last tick is the last one at or
before the last frame.  Timestamps are made monotonic first:

* a frame up to ``max_gap`` *earlier* than the latest one so far is fed in file order at the
  latest time (counted as ``backwards``);
* a step of more than ``max_gap`` (either way) between consecutive frames is a **gap**: the
  replay clock advances by exactly ``max_gap`` across it (so the inputs go stale and the
  output shows it for ``max_gap * rate`` ticks, instead of ticking through hours), then the
  log continues; output timestamps stay on the log's own clock (each stretch is shifted back).

``--ticks-from-log`` (a daemon's ``--record``): the frames with the output message's ID are
not fed; each is a tick instant, and all lines before it in the file are fed before it, which
reproduces the live output byte for byte.  Frames on the output IDs that the monitor cannot
have sent (io/output_id.py: another ECU on CVSI_Status's or CVSI_Diag's ID) are counted per ID
in the summary, and are never ticks.
"""

from __future__ import annotations

import collections
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np

from .config import Config
from .core import MonitorCore
from .io.candump import (
    CAN_SFF_MASK,
    DEFAULT_CHUNK_BYTES,
    F_ERR,
    F_EXT,
    F_RTR,
    BadLines,
    CandumpError,
    Frame,
    FrameChunk,
    LogError,
    display_name,
    format_frame,
    iter_chunks,
    iter_frames,
    timestamp_to_us,
)
from .io.logs import FOREIGN_FORMATS, foreign_frames, foreign_suffix
from .io.output_id import OutputIdWatch
from .io.outputs import STDIO, printable
from .learner import learned_vch2
from .replay_outputs import CSV_EXTRA, CSV_HEADER, ReplayOutputs
from .types import Cvsi, TickOutput

__all__ = [
    "CSV_EXTRA",
    "CSV_HEADER",
    "MAX_MAX_GAP",
    "ReplayOptions",
    "ReplaySummary",
    "Timeline",
    "is_candump",
    "replay_file",
    "replay_frames",
]

CANDUMP_SUFFIXES = (".log", ".candump", ".txt")
DEFAULT_MAX_GAP = 2.0  # s
MAX_MAX_GAP = 3600.0  # s: a larger "gap" would tick through hours of a paused logger one by one
MAX_IDS_SEEN = 4096  # distinct CAN IDs remembered per input (to name the profile a log is for)


def check_max_gap(max_gap: float, rate: float) -> None:
    """``max_gap`` must be finite, at least one tick period (1/rate) and at most an hour.

    Below one tick period every ordinary frame step would count as a gap (``1e-7`` rounded to
    0 µs squeezed a 12 s drive into one tick); ``inf`` has no microsecond value.
    """
    if not (isinstance(max_gap, int | float) and math.isfinite(max_gap)):
        raise ValueError(f"--max-gap {max_gap!r}: expected a finite number of seconds")
    lo = 1.0 / rate
    if not lo <= max_gap <= MAX_MAX_GAP:
        raise ValueError(
            f"--max-gap {max_gap:g}: expected seconds in [{lo:g}, {MAX_MAX_GAP:g}]"
            " (at least one tick period, 1/loop.rate)"
        )


@dataclass(frozen=True)
class ReplayOptions:
    """How to replay (everything else comes from the :class:`Config`)."""

    max_gap: float = DEFAULT_MAX_GAP  # s; see the module doc
    ticks_from_log: bool = False
    skip_bad: bool = False
    merge: bool = False  # -o carries the input frames too
    vectorized: bool = True  # use the numpy reader for candump text (ticks_from_log: never)
    chunk_bytes: int = DEFAULT_CHUNK_BYTES


# --------------------------------------------------------------------------- timeline


class Timeline:
    """Maps log timestamps (µs) to the monotonic replay clock (module doc: backwards, gaps)."""

    def __init__(self, max_gap_us: int) -> None:
        self.max_gap_us = max_gap_us
        self.offset = 0  # replay clock - log clock of the current stretch
        self.last: int | None = None  # replay time of the latest frame
        self.backwards = 0
        self.max_backwards_us = 0
        self.gaps = 0
        self.gap_skipped_us = 0  # |jump| - max_gap, summed

    def map(self, ts_us: int) -> int:
        last = self.last
        if last is None:
            self.last = ts_us
            return ts_us
        cand = ts_us + self.offset
        d = cand - last
        j = self.max_gap_us
        if d > j or d < -j:
            self.gaps += 1
            self.gap_skipped_us += abs(d) - j
            eff = last + j
            self.offset += eff - cand
        elif d < 0:
            self.backwards += 1
            self.max_backwards_us = max(self.max_backwards_us, -d)
            eff = last
        else:
            eff = cand
        self.last = eff
        return eff

    def map_array(self, ts_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorized :meth:`map`: (replay times, offset in force before each frame)."""
        n = ts_us.shape[0]
        if n and self.last is None:
            self.last = int(ts_us[0])  # (as map() takes the first frame)
        if n and self.last is not None and 0 <= int(ts_us[0]) + self.offset - self.last <= self.max_gap_us:
            # the usual block: in time order and without a gap, each frame at its own time in
            # the current stretch (4 passes over the block instead of ~12)
            step = ts_us[1:] - ts_us[:-1]
            if n == 1 or (int(step.min()) >= 0 and int(step.max()) <= self.max_gap_us):
                eff = ts_us + self.offset
                self.last = int(eff[-1])
                return eff, np.broadcast_to(np.int64(self.offset), (n,))
        eff = np.empty(n, dtype=np.int64)
        off = np.empty(n, dtype=np.int64)
        j = self.max_gap_us
        i = 0
        while i < n:
            if self.last is None:
                off[i] = self.offset
                eff[i] = self.map(int(ts_us[i]))
                i += 1
                continue
            cand = ts_us[i:] + self.offset
            prev = np.empty_like(cand)
            prev[0] = self.last
            if cand.shape[0] > 1:
                np.maximum(np.maximum.accumulate(cand[:-1]), self.last, out=prev[1:])
            d = cand - prev
            jumps = np.flatnonzero((d > j) | (d < -j))
            m = int(jumps[0]) if jumps.size else cand.shape[0]
            if m:
                seg = np.maximum(cand[:m], prev[:m])
                eff[i : i + m] = seg
                off[i : i + m] = self.offset
                back = d[:m] < 0
                nb = int(back.sum())
                if nb:
                    self.backwards += nb
                    self.max_backwards_us = max(self.max_backwards_us, int(-(d[:m][back]).min()))
                self.last = int(seg[-1])
                i += m
            if jumps.size:
                off[i] = self.offset
                eff[i] = self.map(int(ts_us[i]))
                i += 1
        return eff, off


# --------------------------------------------------------------------------- summary


@dataclass
class ReplaySummary:
    """What a replay saw and did (printed to stderr by the CLI)."""

    path: str
    channel: str = ""
    frames: int = 0
    relevant: int = 0  # frames with one of the profile's IDs (data frames)
    error_frames: int = 0
    remote_frames: int = 0
    blank_lines: int = 0
    bad: BadLines = field(default_factory=BadLines)
    rejections: collections.Counter[tuple[str, str]] = field(default_factory=collections.Counter)
    ticks: int = 0
    log_ticks: int = 0  # --ticks-from-log: output frames found in the log
    stale_ticks: int = 0
    stale_by_quantity: dict[str, int] = field(default_factory=dict)
    invalid_ticks: int = 0
    output_frames: int = 0  # frames with the output message's ID fed as inputs (no --ticks-from-log)
    foreign_output: int = 0  # ... of which no CVSI_Status (length/CRC): another ECU on the output ID
    first_foreign_us: int | None = None  # log clock of the first of them
    output_label: str = ""  # the output ID as text
    diag_frames: int = 0  # frames on CVSI_Diag's ID (io/diag.py; 0x3E1 by default) fed as inputs
    foreign_diag: int = 0  # ... of which no CVSI_Diag (length/CRC): another ECU on that ID
    first_foreign_diag_us: int | None = None  # log clock of the first of them
    diag_label: str = ""  # CVSI_Diag's ID as text ("" when the output DBC has no CVSI_Diag)
    diag_advice: str = ""  # how to move CVSI_Diag (OutputIdWatch.advice)
    cycle_times: list[Any] = field(default_factory=list)  # Decoder.cycle_times(): measured vs DBC
    jump_rejections: dict[str, int] = field(default_factory=dict)  # the core's rate-of-change check
    classes: collections.Counter[str] = field(default_factory=collections.Counter)
    backwards: int = 0
    max_backwards_us: int = 0
    gaps: int = 0
    gap_skipped_us: int = 0
    first_us: int | None = None  # log clock
    last_us: int | None = None
    span_us: int = 0  # first to last frame on the replay clock (gaps count max_gap)
    rate: float = 0.0
    vectorized: bool = False
    seconds: float = 0.0  # wall time of the run
    learned: tuple[float, float] | None = None  # the online learner at the end: (K = 1/vch², σ_K), s²/m²
    outputs: tuple[str, ...] = ()
    ids: set[int] = field(default_factory=set)  # data-frame keys seen (ID | 1 << 32 if extended), capped

    def see_ids(self, keys: Iterable[int]) -> None:
        if len(self.ids) < MAX_IDS_SEEN:
            self.ids.update(keys)

    @property
    def unstable_ticks(self) -> int:
        return sum(n for c, n in self.classes.items() if c in ("-1", "4", "5"))

    def format(self) -> str:
        dur = self.span_us / 1e6
        lines = [
            f"{printable(self.path)}: {self.frames} frames over {dur:.3f} s on {printable(self.channel) or '-'}"
            f" ({self.relevant} relevant, {self.error_frames} error, {self.remote_frames} remote)",
        ]
        if self.bad.total:
            kinds = ", ".join(f"{k} {n}" for k, n in sorted(self.bad.counts.items()))
            lines.append(
                f"  skipped {self.bad.total} malformed lines ({kinds}); first: {printable(self.bad.examples[0])}"
            )
        if self.blank_lines:
            lines.append(f"  {self.blank_lines} blank lines ignored")
        if self.rejections:
            by_reason: collections.Counter[str] = collections.Counter()
            for (_, reason), n in self.rejections.items():
                by_reason[reason] += n
            detail = ", ".join(f"{q}:{r} {n}" for (q, r), n in sorted(self.rejections.items()))
            lines.append(
                "  rejected samples: " + ", ".join(f"{r} {n}" for r, n in sorted(by_reason.items())) + f" ({detail})"
            )
        else:
            lines.append("  rejected samples: none")
        if self.jump_rejections:
            lines.append(
                "  implausible jumps (core): " + ", ".join(f"{q} {n}" for q, n in sorted(self.jump_rejections.items()))
            )
        tick_src = f"{self.log_ticks} from the log" if self.log_ticks else f"at {self.rate:g} Hz"
        lines.append(f"  ticks: {self.ticks} ({tick_src}), stale {self.stale_ticks}, not valid {self.invalid_ticks}")
        if self.stale_by_quantity:
            lines.append(
                "  stale ticks by input: " + ", ".join(f"{q} {n}" for q, n in sorted(self.stale_by_quantity.items()))
            )
        if self.foreign_output and self.first_foreign_us is not None:
            first = f"{self.first_foreign_us // 1_000_000}.{self.first_foreign_us % 1_000_000:06d}"
            lines.append(
                f"  WARNING: {self.foreign_output} frames on the output ID {self.output_label} are no CVSI_Status"
                f" (first at {first}): another ECU sends on this ID; choose a free output.can_id"
            )
        if self.foreign_diag and self.first_foreign_diag_us is not None:
            first = f"{self.first_foreign_diag_us // 1_000_000}.{self.first_foreign_diag_us % 1_000_000:06d}"
            lines.append(
                f"  WARNING: {self.foreign_diag} frames on the output ID {self.diag_label} are no CVSI_Diag"
                f" (first at {first}): another ECU sends on this ID; {self.diag_advice}"
            )
        if self.output_frames > self.foreign_output:
            lines.append(
                f"  note: the log already carries {self.output_frames - self.foreign_output} output frames"
                " (a daemon --record?); --ticks-from-log replays them as the tick instants"
            )
        if self.cycle_times:
            lines.append("  cycle times (measured/DBC): " + ", ".join(c.describe() for c in self.cycle_times))
        names = {str(int(c)): c.label for c in Cvsi}
        hist = ", ".join(
            (f"not available: {n}" if c == "sna" else f"{c} {names.get(c, '?')}: {n}")
            for c, n in sorted(self.classes.items(), key=lambda kv: (kv[0] == "sna", kv[0]))
        )
        lines.append(f"  classes: {hist or 'none'}")
        if self.backwards or self.gaps:
            lines.append(
                f"  timeline: {self.backwards} frames earlier than their predecessor"
                f" (fed at the latest time; largest step back {self.max_backwards_us / 1e6:.6f} s),"
                f" {self.gaps} gaps > max-gap ({self.gap_skipped_us / 1e6:.3f} s skipped)"
            )
        if self.seconds > 0:
            lines.append(
                f"  {self.frames / self.seconds:,.0f} frames/s ({'vectorized' if self.vectorized else 'per-frame'})"
            )
        return "\n".join(lines)


# --------------------------------------------------------------------------- engine


class _Engine:
    """Shared tick bookkeeping of both paths."""

    def __init__(self, config: Config, options: ReplayOptions, outputs: ReplayOutputs, summary: ReplaySummary) -> None:
        self.core = MonitorCore(config)
        self.options = options
        self.outputs = outputs
        self.summary = summary
        self.rate = float(config.loop.rate)
        self.period_us = 1e6 / self.rate
        self.timeline = Timeline(timestamp_to_us(options.max_gap))
        self.t0: int | None = None
        self.k = 0
        self.out_id = self.core.encoder.can_id
        if self.core.diag.enabled and outputs.log is not None:
            outputs.diag = self.core.diag
            self.core.diag.collect = True
        self.out_ext = self.core.encoder.is_extended_id
        self.watch = OutputIdWatch.for_encoder(self.core.encoder)  # other ECUs on the output ID
        summary.output_label = self.watch.label
        # ... and on CVSI_Diag's ID: counted, never a --ticks-from-log tick (None: no CVSI_Diag)
        self.diag_watch = OutputIdWatch.for_diag(self.core.diag)
        if self.diag_watch is not None:
            summary.diag_label = self.diag_watch.label
            summary.diag_advice = self.diag_watch.advice
        self.frame_ids = self.core.decoder.frame_ids
        # (ID, extended) of the profile's messages: what counts as "relevant"
        self.relevant_keys = frozenset(
            int(f["can_id"]) | (1 << 32 if f.get("extended") else 0) for f in self.core.decoder.can_filters()
        )
        summary.rate = self.rate

    def tick_us(self, k: int) -> int:
        assert self.t0 is not None
        return self.t0 + round(k * self.period_us)

    def do_tick(self, now_us: int, log_us: int) -> None:
        out, payload = self.core.tick(now_us / 1_000_000)
        self.outputs.tick(log_us, out, payload)

    def run_ticks_before(self, eff: int, offset: int) -> None:
        """Every tick strictly before ``eff`` (replay clock); output on the log clock."""
        if self.t0 is None:
            return
        while True:
            t = self.tick_us(self.k)
            if t >= eff:
                return
            self.do_tick(t, t - offset)
            self.k += 1

    def run_ticks_through(self, eff: int, offset: int) -> None:
        if self.t0 is None:
            return
        while True:
            t = self.tick_us(self.k)
            if t > eff:
                return
            self.do_tick(t, t - offset)
            self.k += 1

    def finish(self) -> None:
        s = self.summary
        st = self.core.stats
        s.ticks = st["ticks"]
        s.stale_ticks = st["stale_ticks"]
        s.stale_by_quantity = dict(st.get("stale_by_quantity", {}))
        s.jump_rejections = {q: n for q, n in dict(st.get("jump_rejections", {})).items() if n}
        s.invalid_ticks = st["invalid_ticks"]
        s.classes = collections.Counter(st["classes"])
        s.rejections = collections.Counter(self.core.decoder.rejections)
        s.cycle_times = self.core.decoder.cycle_times()
        s.learned = learned_vch2(self.core.diag.state)
        tl = self.timeline
        if self.t0 is not None and tl.last is not None:
            s.span_us = tl.last - self.t0
        s.backwards, s.max_backwards_us, s.gaps, s.gap_skipped_us = (
            tl.backwards,
            tl.max_backwards_us,
            tl.gaps,
            tl.gap_skipped_us,
        )


def _frame_text(raw: bytes | None, frame: Frame) -> str:
    return raw.decode("ascii") + "\n" if raw is not None else format_frame(frame)


def _run_per_frame(eng: _Engine, frames: Iterable[tuple[bytes | None, Frame]]) -> None:
    s = eng.summary
    core = eng.core
    tl = eng.timeline
    outputs = eng.outputs
    from_log = eng.options.ticks_from_log
    relevant_keys = eng.relevant_keys
    diag_watch = eng.diag_watch
    offset = 0
    for raw, fr in frames:
        if s.first_us is None:
            s.first_us = fr.timestamp_us
            s.channel = fr.channel
            outputs.channel = fr.channel
        s.last_us = fr.timestamp_us
        offset_before = tl.offset
        eff = tl.map(fr.timestamp_us)
        offset = tl.offset
        if eng.t0 is None:
            eng.t0 = eff
        if (
            from_log
            and fr.arbitration_id == eng.out_id
            and fr.is_extended_id == eng.out_ext
            and not (fr.is_error_frame or fr.is_remote_frame)
            and eng.watch.is_status(fr.data)  # another ECU's frame on the ID is no tick
        ):
            s.log_ticks += 1
            eng.do_tick(eff, fr.timestamp_us)
            continue
        if not from_log:
            eng.run_ticks_before(eff, offset_before)
        s.frames += 1
        if fr.is_error_frame:
            s.error_frames += 1
        elif fr.is_remote_frame:
            s.remote_frames += 1
        else:
            key = fr.arbitration_id | (1 << 32 if fr.is_extended_id else 0)
            if len(s.ids) < MAX_IDS_SEEN:
                s.ids.add(key)
            if key in relevant_keys:
                s.relevant += 1
            elif fr.arbitration_id == eng.out_id and fr.is_extended_id == eng.out_ext:
                s.output_frames += 1
                if not eng.watch.is_status(fr.data):
                    s.first_foreign_us = fr.timestamp_us if s.first_foreign_us is None else s.first_foreign_us
                    s.foreign_output += 1
            elif diag_watch is not None and diag_watch.matches(fr.arbitration_id, fr.is_extended_id):
                s.diag_frames += 1
                if not diag_watch.is_status(fr.data):
                    if s.first_foreign_diag_us is None:
                        s.first_foreign_diag_us = fr.timestamp_us
                    s.foreign_diag += 1
        core.feed(
            eff / 1_000_000,
            fr.arbitration_id,
            fr.data,
            is_extended_id=fr.is_extended_id,
            is_error_frame=fr.is_error_frame,
            is_remote_frame=fr.is_remote_frame,
        )
        if outputs.merge:
            outputs.input_text(_frame_text(raw, fr))
    if not from_log and tl.last is not None:
        eng.run_ticks_through(tl.last, offset)


@dataclass
class _Held:
    """Accepted samples of one quantity from one block, in time order."""

    t_us: np.ndarray  # to place the samples among the ticks (replay clock, as the frames')
    t: list[float]  # as lists, converted once: MonitorCore.hold_values takes them per tick
    v: list[float]
    done: int = -1  # index of the latest sample already given to the core


def _run_vectorized(eng: _Engine, chunks: Iterator[FrameChunk]) -> None:
    s = eng.summary
    core = eng.core
    dec = core.decoder
    tl = eng.timeline
    outputs = eng.outputs
    relevant = sorted(eng.relevant_keys)
    out_key = eng.out_id | (1 << 32 if eng.out_ext else 0)
    diag_watch = eng.diag_watch
    diag_key = -1 if diag_watch is None else diag_watch.can_id | (1 << 32 if diag_watch.extended else 0)
    # the rows of the profile's keys, then of the output ID, then of CVSI_Diag's, in one look-up
    # per block (each its own look-up where they share a key)
    watched = [out_key] + ([diag_key] if diag_watch is not None else [])
    one_lookup = len(set(relevant + watched)) == len(relevant) + len(watched) and len(relevant) + 2 < 255
    n_rel = len(relevant)
    keys = np.asarray(relevant + watched if one_lookup else relevant, dtype=np.int64)
    rel_keys = keys[:n_rel]
    known = np.zeros(CAN_SFF_MASK + 1, dtype=bool)  # the standard IDs already in s.ids
    offset = 0
    for ch in chunks:
        s.blank_lines += ch.blank_lines
        n = len(ch)
        if n == 0:
            continue
        if s.first_us is None:
            s.first_us = int(ch.ts_us[0])
            s.channel = ch.channels[int(ch.channel_idx[0])]
            outputs.channel = s.channel
        s.last_us = int(ch.ts_us[-1])
        eff, off = tl.map_array(ch.ts_us)
        offset = tl.offset
        if eng.t0 is None:
            eng.t0 = int(eff[0])
        s.frames += n
        rows, group = ch.key_groups(keys)
        if one_lookup:
            of_rel = group < n_rel
            rel, rel_group = rows[of_rel], group[of_rel]
            on_out = rows[group == n_rel]
            on_diag = rows[group == n_rel + 1] if diag_watch is not None else rows[:0]
        else:
            rel, rel_group = rows, group
            on_out = ch.key_groups(np.array([out_key], dtype=np.int64))[0]
            on_diag = ch.key_groups(np.array([diag_key], dtype=np.int64))[0] if diag_watch is not None else rows[:0]
        s.relevant += int(rel.size)
        if len(s.ids) < MAX_IDS_SEEN and not ch.knows_data_keys(known):
            seen = ch.data_keys().tolist()
            s.see_ids(seen)
            known[[k for k in seen if 0 <= k <= CAN_SFF_MASK]] = True
        s.output_frames += int(on_out.size)
        if on_out.size:
            foreign = on_out[~eng.watch.status_rows(ch.payload_rows(on_out), ch.length[on_out])]
            if foreign.size:
                s.foreign_output += int(foreign.size)
                if s.first_foreign_us is None:
                    s.first_foreign_us = int(ch.ts_us[foreign[0]])
        if diag_watch is not None:
            s.diag_frames += int(on_diag.size)
            if on_diag.size:
                foreign = on_diag[~diag_watch.status_rows(ch.payload_rows(on_diag), ch.length[on_diag])]
                if foreign.size:
                    s.foreign_diag += int(foreign.size)
                    if s.first_foreign_diag_us is None:
                        s.first_foreign_diag_us = int(ch.ts_us[foreign[0]])
        if ch.plain:  # a uniform block: data frames only
            spec_rows = rows[:0]
        else:
            flags = ch.flags
            s.error_frames += int(np.count_nonzero(flags & F_ERR))
            s.remote_frames += int(np.count_nonzero(flags & F_RTR))
            spec_rows = np.flatnonzero((flags & (F_ERR | F_RTR)) != 0)

        # decode the profile's frames per (ID, extended), in time order within each; a
        # quantity's samples keep the replay times of their frames (integers: placed among the
        # ticks as the per-frame path feeds them), and the quantities of one message that kept
        # every frame share one list of their times
        held: list[tuple[str, _Held]] = []
        if rel.size:
            words = ch.payload_words(rel)  # only the profile's rows are decoded from hex
            one_length = ch.plain  # (a uniform block: every frame of one length)
            for i, k in enumerate(rel_keys.tolist()):
                at = np.flatnonzero(rel_group == i)
                if not at.size:
                    continue
                rows_k = rel[at]
                eff_k = eff[rows_k]
                t_k = eff_k / 1e6
                res = dec.decode_words(
                    k & 0xFFFFFFFF,
                    t_k,
                    words[at],
                    bool(k >> 32),
                    lengths=int(ch.length[0]) if one_length else ch.length[rows_k],
                )
                t_list: list[float] | None = None
                for q, kept, vq in res:
                    if kept is None:
                        if t_list is None:
                            t_list = t_k.tolist()
                        held.append((q, _Held(eff_k, t_list, vq.tolist())))
                    elif vq.size:
                        held.append((q, _Held(eff_k[kept], t_k[kept].tolist(), vq.tolist())))

        # ticks strictly before the block's last frame: all their frames are in this block or earlier
        last_eff = int(eff[-1])
        k0 = eng.k
        k1 = max(k0, int((last_eff - eng.t0) / eng.period_us) - 1)
        while eng.tick_us(k1) < last_eff:
            k1 += 1
        while k1 > k0 and eng.tick_us(k1 - 1) >= last_eff:
            k1 -= 1
        ticks = eng.t0 + np.rint(np.arange(k0, k1, dtype=np.float64) * eng.period_us).astype(np.int64)
        _tick_block(eng, ch, ticks, eff, off, held, spec_rows)
        eng.k = k1
        # the rest of the block's samples precede every later tick
        for q, h in held:
            first = h.done + 1
            core.hold_values(q, h.v, h.t, first, len(h.t))
            h.done = len(h.t) - 1
        if outputs.merge:
            _merge_lines(outputs, ch, int(np.searchsorted(eff, ticks[-1], "right")) if ticks.size else 0, n)
        _feed_special(core, ch, spec_rows, eff, ticks)
    if tl.last is not None:
        eng.run_ticks_through(tl.last, offset)


def _feed_special(core: MonitorCore, ch: FrameChunk, rows: np.ndarray, eff: np.ndarray, ticks: np.ndarray) -> None:
    """Error and remote frames after the block's last tick (the others were fed in _tick_block)."""
    if not rows.size:
        return
    last = int(ticks[-1]) if ticks.size else None
    for i in rows.tolist():
        if last is not None and int(eff[i]) <= last:
            continue
        fl = int(ch.flags[i])
        core.feed(
            int(eff[i]) / 1_000_000,
            int(ch.can_id[i]),
            ch.data(i),
            is_extended_id=bool(fl & F_EXT),
            is_error_frame=bool(fl & F_ERR),
            is_remote_frame=bool(fl & F_RTR),
        )


def _merge_lines(outputs: ReplayOutputs, ch: FrameChunk, lo: int, hi: int) -> None:
    if hi > lo:
        outputs.input_text("".join(ch.raw(i).decode("ascii") + "\n" for i in range(lo, hi)))


def _tick_block(
    eng: _Engine,
    ch: FrameChunk,
    ticks: np.ndarray,
    eff: np.ndarray,
    off: np.ndarray,
    held: list[tuple[str, _Held]],
    spec_rows: np.ndarray,
) -> None:
    if not ticks.size:
        return
    core = eng.core
    outputs = eng.outputs
    hold = core.hold_values
    m = ticks.shape[0]
    # per tick, every sample since the previous tick, in time order per quantity (the core's
    # per-sample checks, e.g. its rate-of-change limit, see each one as feed() would; the
    # order across quantities does not matter, their states are separate)
    # per quantity, the index range of its samples held before each tick (those at or before it)
    # (the quantities of one message share their times: one search for them all, ~5 % of the
    # mix log's warm replay)
    todo: list[tuple[str, list[float], list[float], list[int]]] = []
    shared: dict[tuple[int, int], list[int]] = {}
    for q, h in held:
        first = h.done + 1
        bounds = shared.get((id(h.t_us), first))
        if bounds is None:
            ends = np.searchsorted(h.t_us[first:], ticks, "right") + first
            bounds = shared[(id(h.t_us), first)] = [first, *ends.tolist()]
        if bounds[-1] > first:
            todo.append((q, h.v, h.t, bounds))
            h.done = bounds[-1] - 1
    # offset of the stretch each tick belongs to: that of the first frame after it
    nxt = np.searchsorted(eff, ticks, "right")
    log_us = ticks - off[np.minimum(nxt, eff.shape[0] - 1)]
    # per tick, the error and remote frames fed before it (only where there are any: a list per
    # tick of every block was ~2 µs a tick, mostly the garbage collector's)
    spec: list[list[int]] = []
    n_spec = 0
    if spec_rows.size:
        spec = [[] for _ in range(m)]
        for r, j in zip(spec_rows.tolist(), np.searchsorted(ticks, eff[spec_rows], "left").tolist(), strict=True):
            if j < m:
                spec[j].append(r)
                n_spec += 1
    merge = outputs.merge
    if not merge and not n_spec:
        # the usual block: every hold and tick in one call of the core, the outputs formatted per block
        # (-o alone: payloads only; the CSV: the kernel's columns; a TickOutput a tick only for on_tick)
        outs: list[TickOutput] | None = [] if outputs.on_tick is not None else None
        columns = outputs.csv_columns() if outputs.csv is not None else None
        payloads = core.tick_block((ticks / 1_000_000).tolist(), todo, outs, columns)
        outputs.ticks(log_us, outs, payloads, columns)
        return
    log_l = log_us.tolist()
    nxt_l = nxt.tolist() if merge else []
    merge_from = 0
    tick = core.tick
    out_tick = outputs.tick
    for j, t in enumerate(ticks.tolist()):
        for q, values, times, bounds in todo:
            if bounds[j + 1] > bounds[j]:
                hold(q, values, times, bounds[j], bounds[j + 1])
        for r in spec[j] if spec else ():
            fl = int(ch.flags[r])
            core.feed(
                int(eff[r]) / 1_000_000,
                int(ch.can_id[r]),
                ch.data(r),
                is_extended_id=bool(fl & F_EXT),
                is_error_frame=bool(fl & F_ERR),
                is_remote_frame=bool(fl & F_RTR),
            )
        if merge:
            _merge_lines(outputs, ch, merge_from, nxt_l[j])
            merge_from = nxt_l[j]
        out, payload = tick(t / 1_000_000)
        out_tick(log_l[j], out, payload)


# --------------------------------------------------------------------------- sources


def is_candump(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is read as candump text (by suffix; ``.gz`` allowed)."""
    p = os.fspath(path).lower()
    if p.endswith((".gz", ".zst")):  # .zst: cvsi_can/io/zstd.py
        p = p[: p.rfind(".")]
    return p.endswith(CANDUMP_SUFFIXES)


def _candump_frames(
    path: str, options: ReplayOptions, summary: ReplaySummary, progress: Callable[[int], None] | None
) -> Iterator[tuple[bytes | None, Frame]]:
    blank = [0]
    try:
        for _, raw, fr in iter_frames(path, skip_bad=options.skip_bad, bad=summary.bad, blank=blank, progress=progress):
            yield raw, fr
    finally:
        summary.blank_lines += blank[0]


# --------------------------------------------------------------------------- entry points


def replay_file(
    path: str | os.PathLike[str],
    config: Config,
    *,
    options: ReplayOptions | None = None,
    log_out: str | os.PathLike[str] | None = None,
    csv_out: str | os.PathLike[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_tick: Callable[[int, TickOutput, bytes], None] | None = None,
) -> ReplaySummary:
    """Replay one log; write ``log_out`` / ``csv_out`` atomically; return the summary.

    Raises :class:`~cvsi_can.io.candump.CandumpError` on a malformed line (unless
    ``options.skip_bad``); no output file is then created.  ``progress(done, total)`` is
    called with the bytes of the file read so far (candump text).
    """
    opts = options or ReplayOptions()
    check_max_gap(opts.max_gap, float(config.loop.rate))
    name = os.fspath(path)
    summary = ReplaySummary(display_name(name))
    started = time.perf_counter()
    core_probe = _probe_output(config)
    outputs = ReplayOutputs(
        os.fspath(log_out) if log_out else None,
        os.fspath(csv_out) if csv_out else None,
        opts.merge,
        *core_probe,
    )
    outputs.on_tick = on_tick  # ``on_tick(log_us, out, payload)`` after each tick's outputs (cvsi_can.fleet)
    try:
        eng = _Engine(config, opts, outputs, summary)
        total = _size(name)
        cb = (lambda done: progress(done, total)) if progress is not None else None
        _dispatch(eng, name, opts, summary, cb)
        eng.finish()
        summary.seconds = time.perf_counter() - started
        summary.outputs = tuple(outputs.commit())
    except BaseException:
        outputs.abort()
        raise
    return summary


def replay_frames(
    frames: Iterable[Frame],
    config: Config,
    *,
    options: ReplayOptions | None = None,
    log_out: str | os.PathLike[str] | None = None,
    csv_out: str | os.PathLike[str] | None = None,
    on_tick: Callable[[int, TickOutput, bytes], None] | None = None,
) -> ReplaySummary:
    """Per-frame replay of in-memory frames (tests, tools); ``on_tick(log_us, out, payload)``."""
    opts = options or ReplayOptions()
    summary = ReplaySummary("<frames>")
    outputs = ReplayOutputs(
        os.fspath(log_out) if log_out else None,
        os.fspath(csv_out) if csv_out else None,
        opts.merge,
        *_probe_output(config),
    )
    outputs.on_tick = on_tick
    try:
        eng = _Engine(config, opts, outputs, summary)
        _run_per_frame(eng, ((None, f) for f in frames))
        eng.finish()
        summary.outputs = tuple(outputs.commit())
    except BaseException:
        outputs.abort()
        raise
    return summary


def _dispatch(
    eng: _Engine, name: str, opts: ReplayOptions, summary: ReplaySummary, cb: Callable[[int], None] | None
) -> None:
    """The one place an input's format picks its reader (candump text, vectorized or per frame,
    or the other formats of :mod:`cvsi_can.io.logs`).  ``-`` (stdin) and FIFOs are candump text."""
    # a FIFO, /dev/stdin, /dev/fd/N (a stream, or whatever file the shell redirected) without a
    # suffix naming another format: candump text
    stream = _is_stream(name) or name.startswith(("/dev/", "/proc/self/fd/"))
    candump = name == STDIO or is_candump(name) or (stream and foreign_suffix(name)[0] not in FOREIGN_FORMATS)
    if candump and opts.vectorized and not opts.ticks_from_log:
        summary.vectorized = True
        chunks = iter_chunks(name, chunk_bytes=opts.chunk_bytes, skip_bad=opts.skip_bad, bad=summary.bad, progress=cb)
        _run_vectorized(eng, chunks)
    elif candump:
        _run_per_frame(eng, _candump_frames(name, opts, summary, cb))
    else:
        _run_per_frame(eng, foreign_frames(name))


def _is_stream(path: str) -> bool:
    import stat

    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return False
    return stat.S_ISFIFO(mode) or stat.S_ISCHR(mode)


def _probe_output(config: Config) -> tuple[int, bool]:
    from .io.plan import encoder

    enc = encoder(config)
    return enc.can_id, enc.is_extended_id


def _size(path: str) -> int:
    if path == STDIO:
        return 0
    try:
        return os.path.getsize(path)
    except (OSError, ValueError):
        return 0


# --------------------------------------------------------------------------- progress bar


class ProgressBar:
    """A one-line progress bar on a terminal's stderr; silent when stderr is not a tty."""

    def __init__(self, label: str, stream: IO[str] | None = None, interval: float = 0.2) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.label = printable(label)  # a file name with an escape sequence must not reach the terminal
        self.interval = interval
        self._last = 0.0
        self._start = time.monotonic()
        self._shown = False

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < self.interval and done < total:
            return
        self._last = now
        frac = min(1.0, done / total) if total > 0 else 0.0
        width = 30
        fill = int(frac * width)
        rate = done / max(now - self._start, 1e-9) / 1e6
        label = self.label if len(self.label) <= 30 else "..." + self.label[-27:]
        self.stream.write(f"\r{label} [{'#' * fill}{'.' * (width - fill)}] {frac * 100:5.1f}% {rate:6.1f} MB/s")
        self.stream.flush()
        self._shown = True

    def close(self) -> None:
        if self.enabled and self._shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()


__all__ += ["CandumpError", "LogError", "ProgressBar", "check_max_gap", "no_usable_data", "profiles_matching"]


# --------------------------------------------------------------------------- no usable data


def profiles_matching(ids: Iterable[int]) -> list[tuple[str, int, int]]:
    """Shipped profiles whose input messages appear among ``ids`` (data-frame keys, as in
    :attr:`ReplaySummary.ids`): ``(name, IDs of the profile seen, IDs of the profile)``, best first."""
    from .config import ConfigError, load_config, profile_names
    from .io.dbc import Decoder

    seen = set(ids)
    found = []
    for name in profile_names():
        try:
            dec = Decoder(load_config(None, name))
        except ConfigError:
            continue
        keys = {int(f["can_id"]) | (1 << 32 if f.get("extended") else 0) for f in dec.can_filters()}
        hit = len(keys & seen)
        if hit:
            found.append((name, hit, len(keys)))
    return sorted(found, key=lambda t: (-t[1] / t[2], t[0]))


def no_usable_data(summary: ReplaySummary, options: ReplayOptions, config: Config) -> str | None:
    """Why a finished replay produced nothing worth having, in one line; ``None`` if it did.

    No frames at all (an empty log, every line skipped by ``--skip-bad``), no frame of the
    profile (a log from another bus, or the wrong ``--profile``: the shipped profiles whose IDs
    the log does carry are named), or ``--ticks-from-log`` with no output frame in the log.
    """
    if summary.frames == 0 and summary.log_ticks == 0:
        if summary.bad.total:
            return f"no usable data: all {summary.bad.total} non-blank lines were malformed (skipped by --skip-bad)"
        return "no usable data: the log holds no frames"
    if options.ticks_from_log and summary.log_ticks == 0:
        return "no usable data: --ticks-from-log but the log holds no output frames (not a daemon --record?)"
    if summary.relevant == 0:
        ids = sorted(summary.ids)
        shown = ", ".join(f"0x{k & 0xFFFFFFFF:X}" for k in ids[:8]) + (" ..." if len(ids) > 8 else "")
        what = f"none of its {summary.frames} frames carries a message of profile {config.profile!r}"
        if not ids:
            return f"no usable data: {what} (only error/remote frames)"
        matches = [m for m in profiles_matching(ids) if m[0] != config.profile]
        if matches:
            name, hit, total = matches[0]
            hint = f"; the IDs match shipped profile {name!r} ({hit} of its {total} messages): try --profile {name}"
        else:
            hint = "; no shipped profile matches them: write one for this vehicle (docs/replay.md)"
        return f"no usable data: {what} (IDs seen: {shown}){hint}"
    return None
