"""Build hook: compile the functional core with mypyc (everything else is in pyproject.toml).

The core's per-tick path (``compiled.MODULES``: ``record``, ``types``, ``estimator``,
``classifier``, ``learner``, ``step``, ``supervision``, ``status_pack``, ``core``) is compiled to C
extension modules from the same typed sources; the daemon, replay and bench all run the
compiled modules, and the pure-Python sources give bit-for-bit the same outputs
(tests/test_compiled.py).  Why: a replay runs the tick ~100k times per 15 min of driving
(docs/ARCHITECTURE.md, "Compiled core", for the figures).

``CVSI_CAN_PURE_PYTHON=1`` skips the compilation (a machine without a C compiler, or while
editing the core: a compiled module takes precedence over its ``.py``).  Without a compiler
the build falls back to pure Python with a warning, unless ``CVSI_CAN_REQUIRE_COMPILED=1``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path
from typing import Any

from setuptools import setup
from setuptools.command.build_ext import build_ext

PACKAGE = Path(__file__).resolve().parent / "cvsi_can"


def _compiled_module() -> Any:
    """cvsi_can/compiled.py by path: its module list and digests, without importing the package
    (whose dependencies the build environment lacks)."""
    spec = importlib.util.spec_from_file_location("_cvsi_can_compiled", PACKAGE / "compiled.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _flag(name: str) -> bool:
    return os.environ.get(name, "").strip() not in ("", "0")


class OptionalBuildExt(build_ext):
    """A failed compilation leaves the pure-Python modules in place (unless required)."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as exc:  # a missing compiler or Python headers
            self._fallback(exc)

    def build_extension(self, ext: Any) -> None:
        try:
            super().build_extension(ext)
        except Exception as exc:
            self._fallback(exc)

    def _fallback(self, exc: Exception) -> None:
        if _flag("CVSI_CAN_REQUIRE_COMPILED"):
            raise exc
        print(f"warning: cvsi-can: compiling the core failed ({exc}); installing pure Python", file=sys.stderr)


def ext_modules() -> list[Any]:
    if _flag("CVSI_CAN_PURE_PYTHON"):
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        if _flag("CVSI_CAN_REQUIRE_COMPILED"):
            raise
        print("warning: cvsi-can: mypyc not available; installing pure Python", file=sys.stderr)
        return []
    compiled = _compiled_module()
    record = compiled.source_digests(package=PACKAGE)
    (PACKAGE / compiled.RECORD).write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    return list(mypycify([f"cvsi_can/{m}.py" for m in compiled.MODULES], opt_level="3", group_name="cvsi_can_core"))


if __name__ == "__main__":  # as setuptools runs it; tests/test_compiled.py imports it
    setup(ext_modules=ext_modules(), cmdclass={"build_ext": OptionalBuildExt})
