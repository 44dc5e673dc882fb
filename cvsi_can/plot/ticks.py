"""A drive read back for plotting: the replay CSV, the simulator's truth CSV, or a log replayed.

The CSV columns are the contracts of docs/method.md §7, taken from the modules that write them.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..replay import CSV_HEADER
from ..sim.truth import TRUTH_COLUMNS as _TRUTH_COLUMNS
from ..types import Cvsi
from .backend import PlotError

if TYPE_CHECKING:
    from ..config import Config

# The CSV contracts of docs/method.md §7, from the modules that write them (one definition each).
REPLAY_COLUMNS: tuple[str, ...] = tuple(CSV_HEADER.split(","))
TRUTH_COLUMNS: tuple[str, ...] = _TRUTH_COLUMNS


@dataclass(frozen=True)
class TickTable:
    """One row per tick (docs/method.md §7 replay CSV columns), SI; NaN where undefined."""

    time: np.ndarray
    speed: np.ndarray
    steering_wheel_angle: np.ndarray
    yaw_rate: np.ndarray
    lateral_accel: np.ndarray
    vch2: np.ndarray
    cvsi: np.ndarray  # float: class -1..5, NaN when not available
    valid: np.ndarray  # bool
    source: str = ""


@dataclass(frozen=True)
class TruthTable:
    """The simulator's truth (docs/method.md §7 truth CSV), SI; NaN where undefined."""

    time: np.ndarray
    cvsi_true: np.ndarray
    vch2_true: np.ndarray
    speed: np.ndarray
    steering_wheel_angle: np.ndarray
    yaw_rate: np.ndarray
    lateral_accel: np.ndarray
    beta: np.ndarray
    source: str = ""


def _read_csv(
    path: Path, required: Sequence[str], empty_ok: Sequence[str], inf_ok: Sequence[str] = ()
) -> dict[str, np.ndarray]:
    """Columns of a CSV as float arrays; empty cells allowed only in ``empty_ok`` (NaN), ±inf only in ``inf_ok``."""
    try:
        fh = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise PlotError(f"{path}: cannot read: {exc.strerror or exc}") from None
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise PlotError(f"{path}: empty file; expected a header row {','.join(required)}") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise PlotError(f"{path}:1: not a CSV file ({exc})") from None
        header = [h.strip() for h in header]
        missing = [c for c in required if c not in header]
        if missing:
            raise PlotError(
                f"{path}:1: missing column(s) {', '.join(missing)}; expected a header with {','.join(required)}"
            )
        index = {c: header.index(c) for c in required}
        cols: dict[str, list[float]] = {c: [] for c in required}
        try:
            for lineno, row in enumerate(reader, start=2):
                if not row or all(not cell.strip() for cell in row):
                    continue
                if len(row) != len(header):
                    raise PlotError(f"{path}:{lineno}: {len(row)} fields, expected {len(header)}")
                for c in required:
                    cell = row[index[c]].strip()
                    if cell == "":
                        if c not in empty_ok:
                            raise PlotError(f"{path}:{lineno}: column {c!r} is empty; expected a number")
                        cols[c].append(math.nan)
                        continue
                    try:
                        value = float(cell)
                    except ValueError:
                        raise PlotError(f"{path}:{lineno}: column {c!r}: {cell!r} is not a number") from None
                    if not math.isfinite(value) and not (c in inf_ok and math.isinf(value)):
                        raise PlotError(f"{path}:{lineno}: column {c!r}: {cell!r} is not a finite number")
                    cols[c].append(value)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise PlotError(f"{path}: not a valid CSV file ({exc})") from None
    if not cols[required[0]]:
        raise PlotError(f"{path}: no data rows after the header")
    arrays = {c: np.asarray(v, dtype=float) for c, v in cols.items()}
    if np.any(np.diff(arrays["time"]) < 0):
        bad = int(np.argmax(np.diff(arrays["time"]) < 0)) + 3
        raise PlotError(f"{path}: time goes backwards at data row {bad - 1} (line {bad})")
    return arrays


def read_replay_csv(path: str | Path) -> TickTable:
    """A replay CSV (docs/method.md §7): ``cvsi`` empty when ``valid`` is 0, ``vch2`` (and unknown inputs) empty."""
    p = Path(path)
    # an input not yet received (or stale) is written as an empty cell: NaN, a gap in the plot
    # vch2 = v²/q is ±inf when q is exactly 0 (neutral steer); the replay writes it as 'inf'
    c = _read_csv(p, REPLAY_COLUMNS, empty_ok=(*REPLAY_COLUMNS[1:6], "cvsi"), inf_ok=("vch2",))
    valid = c["valid"] != 0
    bad_class = valid & ~np.isin(c["cvsi"], [int(k) for k in Cvsi])
    if np.any(bad_class):
        row = int(np.argmax(bad_class))
        raise PlotError(f"{p}:{row + 2}: column 'cvsi': {c['cvsi'][row]!r} with valid=1; expected a class -1..5")
    cvsi = np.where(valid, c["cvsi"], np.nan)
    return TickTable(
        c["time"],
        c["speed"],
        c["steering_wheel_angle"],
        c["yaw_rate"],
        c["lateral_accel"],
        c["vch2"],
        cvsi,
        valid,
        str(p),
    )


def read_truth_csv(path: str | Path) -> TruthTable:
    """A simulation truth CSV (docs/method.md §7)."""
    p = Path(path)
    c = _read_csv(p, TRUTH_COLUMNS, empty_ok=TRUTH_COLUMNS[1:], inf_ok=("vch2_true",))
    return TruthTable(
        time=c["time"],
        cvsi_true=c["cvsi_true"],
        vch2_true=c["vch2_true"],
        speed=c["speed"],
        steering_wheel_angle=c["steering_wheel_angle"],
        yaw_rate=c["yaw_rate"],
        lateral_accel=c["lateral_accel"],
        beta=c["beta"],
        source=str(p),
    )


def _looks_like_csv(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            head = fh.read(256)
    except OSError as exc:
        raise PlotError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return head.lstrip().startswith(b"time,") or path.suffix.lower() == ".csv"


def ticks_from_log(path: str | Path, config: Config) -> TickTable:
    """Replay a CAN log through the profile (:func:`cvsi_can.replay.replay_file`) into a :class:`TickTable`.

    The rows are exactly those ``cvsi-can replay IN --csv`` writes (same timeline rule, gaps
    and decoding), read back through the docs/method.md §7 CSV contract.
    """
    import tempfile

    from ..io.candump import CandumpError
    from ..replay import replay_file

    p = Path(path)
    if not p.is_file():
        raise PlotError(f"{p}: no such file")
    with tempfile.TemporaryDirectory(prefix="cvsi-plot-") as tmp:
        csv_path = Path(tmp) / "replay.csv"
        try:
            summary = replay_file(p, config, csv_out=csv_path)
        except CandumpError as exc:
            raise PlotError(str(exc)) from None
        except OSError as exc:
            raise PlotError(f"{p}: cannot read: {exc.strerror or exc}") from None
        except ValueError as exc:  # python-can readers of other log formats
            raise PlotError(f"{p}: {exc}") from None
        if summary.relevant == 0:
            from ..io.dbc import Decoder

            ids = ", ".join(f"0x{i:X}" for i in sorted(Decoder(config).frame_ids))
            raise PlotError(f"{p}: no input message of profile {config.profile!r} is in the log (expected IDs {ids})")
        if summary.ticks == 0:
            raise PlotError(f"{p}: the replay produced no ticks")
        tl = read_replay_csv(csv_path)
    return dataclasses.replace(tl, source=str(p))


def load_ticks(path: str | Path, config: Config) -> TickTable:
    """A replay CSV (header ``time,...``) or a candump log decoded through ``config``'s profile."""
    p = Path(path)
    if _looks_like_csv(p):
        return read_replay_csv(p)
    return ticks_from_log(p, config)
