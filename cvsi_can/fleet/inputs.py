"""What a fleet job reads: INPUT files, directories and globs, and the manifest.

A **manifest** (CSV with a header row, or Parquet) has one row per log: ``path``
(required; relative to the manifest's directory), and optionally ``vehicle``, ``profile``
(a shipped profile's name), ``config`` (a TOML config file, relative likewise); every other
column is kept as the log's metadata (``logs.meta``, JSON).  Without a manifest the vehicle
is the name of the log's directory and the profile is matched by CAN IDs
(:mod:`cvsi_can.fleet.matching`).
"""

from __future__ import annotations

import csv
import glob
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

# suffixes a directory INPUT is searched for (compressed candump: .gz, .zst)
LOG_SUFFIXES = (".log", ".candump", ".txt", ".blf", ".asc", ".trc", ".mf4")
COMPRESSED = (".gz", ".zst")


class ManifestError(ValueError):
    """A manifest that cannot be used: ``FILE:LINE: what was expected``."""


@dataclass(frozen=True)
class LogSpec:
    """One log to process, and how."""

    path: str
    vehicle: str
    profile: str | None = None  # a shipped profile; None with config None: match by IDs
    config: str | None = None  # a TOML config file
    meta: str | None = None  # JSON object of the manifest's other columns
    missing: bool = False  # named explicitly but not found: becomes an errors row


def log_format(path: str) -> str:
    """``candump``, ``candump.gz``, ``candump.zst``, ``blf``, ``asc``, ``trc``, ``mf4``, ... (by suffix)."""
    p = path.lower()
    comp = ""
    for c in COMPRESSED:
        if p.endswith(c):
            comp, p = c, p[: -len(c)]
    ext = os.path.splitext(p)[1].lstrip(".")
    base = "candump" if f".{ext}" in (".log", ".candump", ".txt") else ext or "unknown"
    return base + comp


def _is_log(name: str) -> bool:
    n = name.lower()
    for c in COMPRESSED:
        if n.endswith(c):
            n = n[: -len(c)]
    return n.endswith(LOG_SUFFIXES) and not n.endswith((".cvsi.log",))


def expand_inputs(inputs: list[str]) -> list[tuple[str, bool]]:
    """(path, exists) for every log named by ``inputs``: files, directories (searched
    recursively for log suffixes, hidden entries skipped), glob patterns; sorted, unique."""
    found: dict[str, bool] = {}
    for inp in inputs:
        if os.path.isdir(inp):
            for root, dirs, files in os.walk(inp):
                dirs[:] = sorted(d for d in dirs if not d.startswith("."))
                for f in sorted(files):
                    if not f.startswith(".") and _is_log(f):
                        found.setdefault(os.path.abspath(os.path.join(root, f)), True)
        elif any(c in inp for c in "*?["):
            for m in sorted(glob.glob(inp, recursive=True)):
                if os.path.isfile(m):
                    found.setdefault(os.path.abspath(m), True)
        else:
            found.setdefault(os.path.abspath(inp), os.path.isfile(inp))
    return sorted(found.items())


def default_vehicle(path: str) -> str:
    """A log's vehicle without a manifest: its directory's name."""
    return Path(path).parent.name or "unknown"


def read_manifest(path: str) -> list[LogSpec]:
    """The manifest's rows (see the module doc); :class:`ManifestError` naming FILE:LINE."""
    base = Path(path).resolve().parent
    rows: list[tuple[int, dict[str, object]]]
    try:
        if path.lower().endswith((".parquet", ".pq")):
            import pyarrow.parquet as pq

            rows = [(i + 1, r) for i, r in enumerate(pq.read_table(path).to_pylist())]
            where = "row"
        else:
            with open(path, newline="", encoding="utf-8") as fh:
                reader = csv.DictReader(fh)
                if reader.fieldnames is None or "path" not in reader.fieldnames:
                    raise ManifestError(f"{path}:1: expected a header row with a 'path' column")
                rows = [(reader.line_num, dict(r)) for r in reader]
            where = "line"
    except ManifestError:
        raise
    except (OSError, UnicodeDecodeError, csv.Error, ValueError) as exc:
        raise ManifestError(f"{path}: cannot read the manifest: {exc}") from None
    specs = []
    for n, row in rows:
        place = f"{path}:{n}" if where == "line" else f"{path}: row {n}"
        p = row.get("path")
        if not isinstance(p, str) or not p.strip():
            raise ManifestError(f"{place}: expected a log path in column 'path', got {p!r}")
        full = str((base / p.strip()).resolve()) if not os.path.isabs(p.strip()) else p.strip()
        vehicle = _opt(row.get("vehicle")) or default_vehicle(full)
        profile = _opt(row.get("profile"))
        config = _opt(row.get("config"))
        if config is not None and not os.path.isabs(config):
            config = str((base / config).resolve())
        if profile is not None:
            from ..config import profile_names

            if profile not in profile_names():
                raise ManifestError(
                    f"{place}: unknown profile {profile!r}; expected one of {', '.join(profile_names())}"
                )
        extra = {
            k: v for k, v in row.items() if k not in ("path", "vehicle", "profile", "config") and v not in ("", None)
        }
        meta = json.dumps(extra, sort_keys=True, default=str) if extra else None
        specs.append(LogSpec(full, vehicle, profile, config, meta, missing=not os.path.isfile(full)))
    return specs


def _opt(v: object) -> str | None:
    if v is None:
        return None
    s = str(v).strip()
    return s or None


def content_hash(path: str, block: int = 1 << 20) -> str:
    """SHA-256 of the file's bytes (hex): a log's identity in the datasets."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(block):
            h.update(chunk)
    return h.hexdigest()


def path_id(path: str) -> str:
    """An errors row's file name for a log that could not be read (hash of its path)."""
    return "path-" + hashlib.sha256(path.encode()).hexdigest()[:32]
