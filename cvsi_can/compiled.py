"""Which of the core's modules run compiled (mypyc), and whether they are current.

``setup.py`` compiles :data:`MODULES` and records the SHA-256 of each source it compiled in
``_compiled.json`` beside them.  A compiled module takes precedence over its ``.py``, so a
source edited after the build would silently not run: :func:`stale` names such modules, and
importing the package warns about them (``tests/test_compiled.py`` fails on them).
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import json
from pathlib import Path

__all__ = ["MODULES", "compiled", "describe", "stale"]

# the per-tick path; setup.py compiles exactly these (in dependency order)
MODULES: tuple[str, ...] = ("record", "types", "estimator", "classifier", "core")

_HERE = Path(__file__).resolve().parent
_RECORD = _HERE / "_compiled.json"


def _extension(name: str) -> Path | None:
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        p = _HERE / f"{name}{suffix}"
        if p.is_file():
            return p
    return None


def compiled() -> list[str]:
    """The modules of :data:`MODULES` present as compiled extensions."""
    return [m for m in MODULES if _extension(m) is not None]


def stale() -> list[str]:
    """Compiled modules whose source changed since the build (or with no build record)."""
    names = compiled()
    if not names:
        return []
    try:
        recorded = json.loads(_RECORD.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return names
    out = []
    for m in names:
        src = _HERE / f"{m}.py"
        try:
            digest = hashlib.sha256(src.read_bytes()).hexdigest()
        except OSError:
            continue  # an installed wheel may ship no sources: nothing to compare with
        if recorded.get(m) != digest:
            out.append(m)
    return out


def describe() -> str:
    """One line for ``--version`` and the daemon's start-up log."""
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
