"""The fleet report: one row per vehicle from ``DIR/logs``, and three plots.

Per vehicle: logs, hours, km, valid %, the share of the time in each class, unstable
episodes (alarms), alarms per 1,000 km, the latest learned vch² (where the monitor learns
one), errors.  Plots (matplotlib, PNG): class occupancy per vehicle, alarms per 1,000 km,
learned vch² per vehicle over time.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import TextIO

from .dataset import read_dataset
from .schema import CLASS_KEYS

_CLASS_LABEL = {"m1": "-1", "na": "n/a"}


@dataclass
class VehicleRow:
    vehicle: str
    logs: int = 0
    seconds: float = 0.0
    metres: float = 0.0
    ticks: int = 0
    valid_ticks: float = 0.0
    time_by_class: dict[str, float] = field(default_factory=lambda: dict.fromkeys(CLASS_KEYS, 0.0))
    alarms: int = 0
    errors: int = 0
    vch2: list[tuple[int, float]] = field(default_factory=list)  # (start µs, learned vch²)

    @property
    def alarms_per_1000km(self) -> float | None:
        return self.alarms / (self.metres / 1e6) if self.metres >= 1.0 else None

    def class_share(self, k: str) -> float:
        total = sum(self.time_by_class.values())
        return 100.0 * self.time_by_class[k] / total if total > 0 else 0.0


def vehicle_rows(out: str) -> list[VehicleRow]:
    """The per-vehicle aggregates of ``DIR/logs`` (and the error count of ``DIR/errors``)."""
    rows: dict[str, VehicleRow] = {}
    for r in read_dataset(out, "logs").to_pylist():
        v = rows.setdefault(r["vehicle"], VehicleRow(r["vehicle"]))
        v.logs += 1
        v.seconds += r["duration_s"] or 0.0
        v.metres += r["distance_m"] or 0.0
        v.ticks += r["ticks"] or 0
        v.valid_ticks += (r["valid_pct"] or 0.0) * (r["ticks"] or 0) / 100.0
        for k in CLASS_KEYS:
            v.time_by_class[k] += r[f"time_class_{k}_s"] or 0.0
        v.alarms += r["unstable_episodes"] or 0
        if r["vch2_learned"] is not None and r["start"] is not None:
            start = r["start"]
            us = int(start.timestamp() * 1e6) if hasattr(start, "timestamp") else int(start)
            v.vch2.append((us, float(r["vch2_learned"])))
    for r in read_dataset(out, "errors").to_pylist():
        rows.setdefault(r["vehicle"], VehicleRow(r["vehicle"])).errors += 1
    return [rows[k] for k in sorted(rows)]


def format_table(rows: list[VehicleRow]) -> str:
    cls = [k for k in CLASS_KEYS]
    head = ["vehicle", "logs", "hours", "km", "valid %", *(f"{_CLASS_LABEL.get(k, k)} %" for k in cls)]
    head += ["alarms", "/1000 km", "vch² m²/s²", "errors"]
    body = []
    for v in rows:
        a = v.alarms_per_1000km
        latest = max(v.vch2)[1] if v.vch2 else None
        body.append(
            [
                v.vehicle,
                str(v.logs),
                f"{v.seconds / 3600:.2f}",
                f"{v.metres / 1000:.1f}",
                f"{100.0 * v.valid_ticks / v.ticks:.1f}" if v.ticks else "-",
                *(f"{v.class_share(k):.1f}" for k in cls),
                str(v.alarms),
                f"{a:.1f}" if a is not None else "-",
                f"{latest:.0f}" if latest is not None and math.isfinite(latest) else "-",
                str(v.errors),
            ]
        )
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.rjust(w) if i else h.ljust(w) for i, (h, w) in enumerate(zip(head, widths, strict=True)))]
    for b in body:
        lines.append("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(b, widths, strict=True))))
    return "\n".join(lines)


def print_report(out: str, stream: TextIO) -> list[VehicleRow]:
    rows = vehicle_rows(out)
    if not rows:
        stream.write(f"{out}: no logs yet\n")
    else:
        stream.write(format_table(rows) + "\n")
    return rows


def write_plots(rows: list[VehicleRow], plot_dir: str) -> list[str]:
    """class_occupancy.png, alarms_per_1000km.png and vch2_learned.png in ``plot_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(plot_dir, exist_ok=True)
    names = [v.vehicle for v in rows]
    written = []

    fig, ax = plt.subplots(figsize=(8, 0.5 * len(rows) + 1.5))
    left = [0.0] * len(rows)
    for k in CLASS_KEYS:
        share = [v.class_share(k) for v in rows]
        ax.barh(names, share, left=left, label=f"class {_CLASS_LABEL.get(k, k)}")
        left = [a + b for a, b in zip(left, share, strict=True)]
    ax.set_xlabel("share of the time (%)")
    ax.set_title("CVSI class occupancy per vehicle")
    ax.legend(ncol=4, fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.25))
    fig.tight_layout()
    written.append(_save(fig, plot_dir, "class_occupancy.png"))

    fig, ax = plt.subplots(figsize=(8, 0.5 * len(rows) + 1.5))
    ax.barh(names, [v.alarms_per_1000km or 0.0 for v in rows], color="tab:red")
    ax.set_xlabel("unstable episodes per 1,000 km")
    ax.set_title("Alarms per 1,000 km")
    fig.tight_layout()
    written.append(_save(fig, plot_dir, "alarms_per_1000km.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    import datetime as dt

    import matplotlib.dates as mdates

    any_vch2 = False
    for v in rows:
        if v.vch2:
            pts = sorted(v.vch2)
            t = mdates.date2num([dt.datetime.fromtimestamp(u / 1e6, tz=dt.UTC) for u, _ in pts])
            ax.plot(t, [x for _, x in pts], marker="o", label=v.vehicle)
            ax.xaxis_date()
            any_vch2 = True
    if any_vch2:
        ax.legend(fontsize="small")
    else:
        ax.text(0.5, 0.5, "no learned vch² in these logs", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel("learned vch² (m²/s²)")
    ax.set_title("Learned vch² per vehicle over time")
    fig.autofmt_xdate()
    fig.tight_layout()
    written.append(_save(fig, plot_dir, "vch2_learned.png"))
    return written


def _save(fig: object, plot_dir: str, name: str) -> str:
    import matplotlib.pyplot as plt

    path = os.path.join(plot_dir, name)
    fig.savefig(path, dpi=100)  # type: ignore[attr-defined]
    plt.close(fig)  # type: ignore[arg-type]
    return path
