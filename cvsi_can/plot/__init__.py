"""Figures: the model's root loci and step responses (paper Fig. 2–5) and drive plots (Fig. 9–11).

matplotlib is an optional extra (``pip install 'cvsi-can[plot]'``).  It is imported lazily,
on the headless ``Agg`` backend, so the rest of the package never needs it and a server
without a display can render figures.  Every figure is built by a pure ``*_figure``
function returning the :class:`matplotlib.figure.Figure` (tests read the axes back from it);
:func:`save_figure` writes it with a fixed pixel size (no tight bounding box).

Units on the axes are engineer-friendly and say so: deg at the steering wheel, deg/s,
km/h for the vehicle speed, m/s for the characteristic velocity (as the paper quotes it).

``backend`` (matplotlib, errors, colours), ``single_track`` (Fig. 2–5), ``ticks`` (a drive
read back from CSV or replayed from a log), ``drive`` (the drive figure).
"""

from __future__ import annotations

from .backend import CLASS_COLOURS, DEFAULT_DPI, MissingDependencyError, PlotError, _pyplot, save_figure
from .drive import (
    CORNERING_CLASSES,
    DRIVE_FIGSIZE,
    drive_figure,
    not_evaluated_note,
    plot_drive,
    signed_vch,
    vch_evaluated,
    vch_trace,
)
from .single_track import (
    MODEL_FIGURES,
    branch_speed,
    model_figures,
    root_locus_speed_figure,
    root_locus_stiffness_figure,
    step_response_speed_figure,
    step_response_stiffness_figure,
)
from .ticks import (
    REPLAY_COLUMNS,
    TRUTH_COLUMNS,
    TickTable,
    TruthTable,
    load_ticks,
    read_replay_csv,
    read_truth_csv,
    ticks_from_log,
)

__all__ = [
    "CLASS_COLOURS",
    "CORNERING_CLASSES",
    "DEFAULT_DPI",
    "DRIVE_FIGSIZE",
    "MODEL_FIGURES",
    "REPLAY_COLUMNS",
    "TRUTH_COLUMNS",
    "MissingDependencyError",
    "PlotError",
    "TickTable",
    "TruthTable",
    "_pyplot",
    "branch_speed",
    "drive_figure",
    "load_ticks",
    "model_figures",
    "not_evaluated_note",
    "plot_drive",
    "read_replay_csv",
    "read_truth_csv",
    "root_locus_speed_figure",
    "root_locus_stiffness_figure",
    "save_figure",
    "signed_vch",
    "step_response_speed_figure",
    "step_response_stiffness_figure",
    "ticks_from_log",
    "vch_evaluated",
    "vch_trace",
]
