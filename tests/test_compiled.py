"""The compiled core (mypyc, setup.py) is current and gives what the pure-Python sources give.

``tests/test_core_golden.py`` pins every CVSI_Status payload and TickOutput field of 38
drives; it runs here on whatever this interpreter imports (compiled after ``pip install -e .``),
and once more below in a child interpreter on a copy of the sources without the compiled
modules.  Both must match the same golden file, so compiled and pure Python agree bit for bit.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cvsi_can import compiled

ROOT = Path(__file__).resolve().parents[1]


def test_setup_compiles_the_modules_the_package_lists() -> None:
    spec = importlib.util.spec_from_file_location("_cvsi_can_setup", ROOT / "setup.py")
    assert spec is not None and spec.loader is not None
    setup = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(setup)  # not as __main__: defines, does not build
    built = setup._compiled_module()
    assert built.MODULES == compiled.MODULES
    assert built.source_digests(package=setup.PACKAGE) == compiled.source_digests()


def test_compiled_modules_are_current() -> None:
    if os.environ.get("CVSI_CAN_REQUIRE_COMPILED", "") not in ("", "0"):
        assert compiled.compiled() == list(compiled.MODULES), compiled.describe()
    assert compiled.stale() == [], compiled.describe()


def test_a_stale_module_is_named(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The check itself can fail: a source that differs from the recorded build is reported."""
    for m in compiled.MODULES:
        (tmp_path / f"{m}.py").write_text("x = 1\n")
    (tmp_path / f"core{compiled.importlib.machinery.EXTENSION_SUFFIXES[0]}").write_bytes(b"")
    (tmp_path / compiled.RECORD).write_text('{"core": "0000"}')
    monkeypatch.setattr(compiled, "_HERE", tmp_path)
    assert compiled.compiled() == ["core"]
    assert compiled.stale() == ["core"]
    assert "partly compiled (core)" in compiled.describe()


def test_pure_python_sources_give_the_golden_outputs(tmp_path: Path) -> None:
    if not compiled.compiled():
        pytest.skip("this interpreter already runs the pure-Python core (tests/test_core_golden.py covers it)")
    pkg = ROOT / "cvsi_can"
    shutil.copytree(
        pkg, tmp_path / "cvsi_can", ignore=shutil.ignore_patterns("*.so", "*.pyd", "_compiled.json", "__pycache__")
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "PYTHONDONTWRITEBYTECODE": "1"}
    check = "import cvsi_can.core as c, cvsi_can.compiled as k; assert c.__file__.endswith('.py') and not k.compiled()"
    subprocess.run([sys.executable, "-c", check], cwd=tmp_path, env=env, check=True)
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(ROOT / "tests" / "test_core_golden.py")],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
