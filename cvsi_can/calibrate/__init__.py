"""``cvsi-can calibrate``: check a vehicle profile against drives and estimate what it should say.

Pure estimation (``windows``, ``checks``, ``fit``, ``stats``, ``calibration``) apart from the
shell (``drive`` reads and decodes logs, ``report`` formats, ``cli/calibrate.py`` runs it);
``mixed`` is the simulator drive the accuracy tests use.  docs/calibrate.md explains the checks.
"""

from __future__ import annotations

from .calibration import Calibration, Finding, Quantity, calibrate
from .drive import DriveSignals, read_drive, signals_from_frames

__all__ = ["Calibration", "DriveSignals", "Finding", "Quantity", "calibrate", "read_drive", "signals_from_frames"]
