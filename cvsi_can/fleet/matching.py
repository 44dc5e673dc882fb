"""Which shipped profile a log needs, from the CAN IDs it carries (no manifest given).

A profile *matches* a log when every input message ID of its decoder appears among the
log's first frames (:data:`SAMPLE_S` of log time, at most :data:`SAMPLE_FRAMES` frames).
Of several matches the one needing the most IDs wins (it explains more of the log); a tie
is ambiguous.  No match, or a tie, is an error naming the log's IDs and what each profile
lacks — never a silent replay with no relevant frame.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterable

from ..config import load_config, profile_names

SAMPLE_S = 5.0  # s of log time looked at
SAMPLE_FRAMES = 200_000


class NoProfileMatchError(ValueError):
    """No shipped profile, or more than one, fits the log's CAN IDs."""


@functools.cache
def profile_ids() -> dict[str, frozenset[int]]:
    """The input message IDs of every shipped profile."""
    from ..io.dbc import Decoder

    return {name: Decoder(load_config(None, name)).frame_ids for name in profile_names()}


def _hexes(ids: Iterable[int]) -> str:
    return " ".join(f"0x{i:03X}" for i in sorted(ids))


def sample_ids(path: str | os.PathLike[str], *, candump: bool) -> set[int]:
    """The data-frame IDs among the log's first frames (raises what the log's reader raises)."""
    ids: set[int] = set()
    first: int | None = None
    seen = 0
    limit_us = int(SAMPLE_S * 1e6)
    if candump:
        import numpy as np

        from ..io.candump import F_ERR, F_RTR, iter_chunks

        for ch in iter_chunks(path, chunk_bytes=1 << 18):
            if len(ch) == 0:
                continue
            if first is None:
                first = int(ch.ts_us[0])
            keep = (ch.flags & (F_ERR | F_RTR)) == 0
            ids.update(np.unique(ch.can_id[keep]).tolist())
            seen += len(ch)
            if int(ch.ts_us[-1]) - first > limit_us or seen >= SAMPLE_FRAMES:
                break
        return ids
    import can

    with can.LogReader(os.fspath(path)) as reader:
        for msg in reader:
            ts = round(float(msg.timestamp) * 1e6)
            if first is None:
                first = ts
            if not (msg.is_error_frame or msg.is_remote_frame):
                ids.add(int(msg.arbitration_id))
            seen += 1
            if ts - first > limit_us or seen >= SAMPLE_FRAMES:
                break
    return ids


def match_profile(ids: set[int]) -> str:
    """The shipped profile whose input IDs the log carries (see the module doc)."""
    table = profile_ids()
    full = [name for name, need in table.items() if need and need <= ids]
    if full:
        best = max(len(table[n]) for n in full)
        top = sorted(n for n in full if len(table[n]) == best)
        if len(top) == 1:
            return top[0]
        raise NoProfileMatchError(
            f"the log's IDs fit several profiles equally ({', '.join(top)}); name one in a manifest"
        )
    near = sorted(table.items(), key=lambda kv: len(kv[1] - ids))
    lacks = "; ".join(f"{name} needs {_hexes(need - ids)}" for name, need in near)
    carried = _hexes(ids) if len(ids) <= 24 else _hexes(sorted(ids)[:24]) + " ..."
    raise NoProfileMatchError(
        f"no shipped profile matches the CAN IDs of its first {SAMPLE_S:g} s ({carried or 'no data frames'}): {lacks}"
    )
