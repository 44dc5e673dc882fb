"""Which of the core's modules run compiled (mypyc), and whether they are current.

``setup.py`` compiles :data:`MODULES` and records :func:`source_digests` (the SHA-256 of each
source it compiled) in ``_compiled.json`` beside them; it loads this file by path for both, so
the build and the check share one list and one digest (stdlib only, for that reason).

A compiled module takes precedence over its ``.py``, so a source edited after the build would
silently not run: :func:`stale` names such modules, and importing the package warns about them
(``tests/test_compiled.py`` fails on them).
"""

from __future__ import annotations

import hashlib
import importlib.machinery
from pathlib import Path

__all__ = ["MODULES", "RECORD", "compiled", "describe", "source_digests", "stale"]

# the per-tick path; setup.py compiles exactly these (in dependency order).  ``learner`` runs
# every tick too (MonitorCore.tick -> learner.OnlineLearner.tick: 0.17-0.26 us compiled,
# benchmarks/core_shell.py);
# ``status_pack`` is the Encoder's per-tick packing (io/dbc.py itself is not compiled)
MODULES: tuple[str, ...] = (
    "record",
    "types",
    "estimator",
    "classifier",
    "learner",
    "step",
    "supervision",
    "status_pack",
    "core",
)

_HERE = Path(__file__).resolve().parent
RECORD = "_compiled.json"  # the build record, beside the modules


def _extension(name: str) -> Path | None:
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        p = _HERE / f"{name}{suffix}"
        if p.is_file():
            return p
    return None


def source_digests(names: tuple[str, ...] | list[str] = MODULES, package: Path | None = None) -> dict[str, str]:
    """SHA-256 of the source of each module in ``names`` that has one (an installed wheel may
    ship none)."""
    here = package if package is not None else _HERE
    out = {}
    for m in names:
        try:
            out[m] = hashlib.sha256((here / f"{m}.py").read_bytes()).hexdigest()
        except OSError:
            continue
    return out


def compiled() -> list[str]:
    """The modules of :data:`MODULES` present as compiled extensions."""
    return [m for m in MODULES if _extension(m) is not None]


def stale() -> list[str]:
    """Compiled modules whose source changed since the build (or with no build record)."""
    names = compiled()
    if not names:
        return []
    import json  # here: only a compiled build has a record to read (the package imports this module)

    try:
        recorded = json.loads((_HERE / RECORD).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return names
    # a module without a source has nothing to compare with
    return [m for m, digest in source_digests(names).items() if recorded.get(m) != digest]


def describe() -> str:
    """One line for ``cvsi-can --version``."""
    names = compiled()
    if not names:
        return "core: pure Python"
    if len(names) < len(MODULES):
        return f"core: partly compiled ({', '.join(names)}): rebuild with `pip install -e .`"
    old = stale()
    if old:
        changed = ", ".join(old)
        return f"core: compiled (mypyc), STALE ({changed} changed since the build): rebuild with `pip install -e .`"
    return "core: compiled (mypyc)"
