"""matplotlib for the figures: imported lazily on the headless Agg backend; errors, colours, units.

matplotlib is an optional extra (``pip install 'cvsi-can[plot]'``): importing :mod:`cvsi_can.plot`
without it raises :class:`MissingDependencyError` naming the extra, and matplotlib itself is
imported only when a figure is drawn.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..types import Cvsi

if TYPE_CHECKING:
    from matplotlib.figure import Figure

DEFAULT_DPI = 100
RAD2DEG = 180.0 / math.pi
MS2KMH = 3.6

# Stable classes in blues/greens, the unstable ones (Cvsi.unstable) in red hues.
CLASS_COLOURS: dict[Cvsi, str] = {
    Cvsi.STRAIGHT_UNSTABLE: "#fb6a4a",
    Cvsi.STRAIGHT_STABLE: "#a1d99b",
    Cvsi.UNDERSTEER: "#6baed6",
    Cvsi.NEUTRAL: "#9ecae1",
    Cvsi.OVERSTEER: "#fdd49e",
    Cvsi.HIGH_OVERSTEER: "#ef3b2c",
    Cvsi.BREAK_AWAY: "#a50f15",
}


class MissingDependencyError(ImportError):
    """The ``[plot]`` extra (matplotlib) is not installed."""


_MISSING = "plotting needs matplotlib: pip install 'cvsi-can[plot]'"
# Fail at import (an ImportError naming the extra) so `from cvsi_can.plot import ...` is the one
# place a caller has to guard; matplotlib itself is still imported only when a figure is drawn.
if importlib.util.find_spec("matplotlib") is None:  # pragma: no cover - exercised only without the extra
    raise MissingDependencyError(_MISSING)


class PlotError(ValueError):
    """An input file cannot be plotted; the message names the file, line and column."""


def _pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend, or a clear error naming the extra to install."""
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise MissingDependencyError(_MISSING) from exc
    # Headless by default: a daemon host or CI runner has no display.
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Figure, path: str | Path, dpi: int = DEFAULT_DPI) -> Path:
    """Write ``fig`` as PNG of exactly figsize × dpi pixels and close it."""
    import io

    plt = _pyplot()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    plt.close(fig)
    from ..io.outputs import write_atomic  # the product's one output policy (atomic, devices kept)

    try:
        from PIL import Image  # matplotlib's own dependency
    except ImportError:  # pragma: no cover
        write_atomic(out, buf.getvalue())
        return out
    # A 256-colour palette keeps line plots sharp at a third of the RGBA size (README-friendly).
    buf.seek(0)
    png = io.BytesIO()
    with Image.open(buf) as img:
        img.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(png, format="png", optimize=True)
    write_atomic(out, png.getvalue())
    return out
