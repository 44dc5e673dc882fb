"""What a candump replay imports at start-up (docs/performance.md, start-up): checked by the
modules a child process imports, never by timing."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cvsi_can.cli import COMMAND_MODULES, _command_of, build_parser

ROOT = Path(__file__).resolve().parent.parent
RAV4_LOG = ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log"

# packages a candump replay has no use for: python-can and cantools (the DBC plans are
# cached), the analysis/plot stacks they or the fleet report pull in, and the simulator
NOT_ON_THE_REPLAY_PATH = ("can", "cantools", "pandas", "matplotlib", "dask", "pyarrow", "asammdf", "cvsi_can.sim")
# ... and what the start-up no longer needs: config finds the shipped profiles and DBCs by the
# package's directory (importlib.resources and its readers cost ~5 ms), and reads the parsed
# tables of its TOML files from the cache the first run wrote (tomllib: ~3 ms)
NOT_ON_THE_REPLAY_PATH += ("importlib.resources", "importlib.readers", "tomllib")

BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def _imported(importtime_stderr: str) -> set[str]:
    """The modules named by ``-X importtime`` (one line per module the process imported)."""
    out = set()
    for line in importtime_stderr.splitlines():
        parts = line.split("|")
        if line.startswith("import time:") and len(parts) == 3 and parts[1].strip().isdigit():
            out.add(parts[2].strip())
    return out


def test_candump_replay_imports_no_can_stack_and_no_simulator(tmp_path: Path) -> None:
    log = tmp_path / "tiny.log"
    log.write_bytes(b"".join(RAV4_LOG.read_bytes().splitlines(keepends=True)[:200]))
    out = tmp_path / "out.log"
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    env.pop("CVSI_CAN_NO_PLAN_CACHE", None)
    args = [sys.executable, "-X", "importtime", "-m", "cvsi_can", "replay", str(log), "--profile", "toyota-rav4"]
    args += ["-o", str(out)]
    # tmp_path as the working directory: -m puts it first on sys.path, the package comes from the install
    first = subprocess.run(args, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "cantools" in _imported(first.stderr)  # the probe sees imports: the first run builds the plans with it
    built = out.read_bytes()
    assert built
    again = subprocess.run(args, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-2000:]
    imported = _imported(again.stderr)
    assert "cvsi_can.replay" in imported and "numpy" in imported
    assert not any(m.startswith("cvsi_can.cli.") for m in imported - {"cvsi_can.cli.replay", "cvsi_can.cli.common"})
    unwanted = sorted(m for m in imported for top in NOT_ON_THE_REPLAY_PATH if m == top or m.startswith(top + "."))
    assert unwanted == []
    assert out.read_bytes() == built  # the lean start writes what the first run wrote


GC_PROBE = (
    "import atexit, gc, sys\n"
    "atexit.register(lambda: print(gc.isenabled(), gc.get_freeze_count() > 0, file=sys.stderr))\n"
    "from cvsi_can.cli import main\n"
    "sys.argv = ['cvsi-can', *sys.argv[1:]]\n"
    "sys.exit(main({}))\n"
)


@pytest.mark.parametrize(("argv", "frozen"), [("", "True"), ("sys.argv[1:]", "False")])
def test_the_entry_point_freezes_what_start_up_made_and_collects_again(tmp_path: Path, argv: str, frozen: str) -> None:
    """main() as the process's entry point keeps the cyclic GC off while the command's modules
    are imported, freezes what exists then and turns it back on; called with argv (the tests,
    in-process) it leaves the collector alone."""
    log = tmp_path / "tiny.log"
    log.write_bytes(b"".join(RAV4_LOG.read_bytes().splitlines(keepends=True)[:50]))
    args = [sys.executable, "-c", GC_PROBE.format(argv), "replay", str(log), "--profile", "toyota-rav4"]
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    r = subprocess.run([*args, "-o", str(tmp_path / "out.log")], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stderr.splitlines()[-1].split() == ["True", frozen]


def test_scenario_names_of_the_cli_are_the_simulators() -> None:
    """``simulate --scenario`` and ``bench --scenario`` offer the names without importing the simulator."""
    from cvsi_can.cli.common import SCENARIO_NAMES
    from cvsi_can.sim.scenarios import SCENARIOS

    assert tuple(SCENARIOS) == SCENARIO_NAMES


@pytest.mark.parametrize(
    ("preset", "expected"),
    [({}, "1"), ({"OPENBLAS_NUM_THREADS": "2"}, "2"), ({"OMP_NUM_THREADS": "3"}, None)],
)
def test_one_blas_thread_unless_asked_and_set_before_numpy(preset: dict[str, str], expected: str | None) -> None:
    env = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARS} | preset
    probe = "import os, sys; import cvsi_can.cli; print('numpy' in sys.modules, os.environ.get('OPENBLAS_NUM_THREADS'))"
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, check=True)
    # numpy not yet imported: OpenBLAS reads the variable when numpy loads it, later would be too late
    assert r.stdout.split() == ["False", str(expected)]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert len(actions) == 1
    return dict(actions[0].choices)


def test_a_command_line_naming_a_command_builds_the_same_parser_of_it_alone() -> None:
    whole = _subparsers(build_parser())
    assert sorted(whole) == sorted(COMMAND_MODULES)
    for name in COMMAND_MODULES:
        alone = build_parser(name)
        assert list(_subparsers(alone)) == [name]
        assert _subparsers(alone)[name].format_help() == whole[name].format_help()
        assert alone.format_usage() == build_parser().format_usage()  # what a top-level error prints


@pytest.mark.parametrize(
    ("argv", "command"),
    [
        (["replay", "x.log"], "replay"),
        (["-v", "--verbose", "-vv", "fleet-report", "-h"], "fleet-report"),
        (["fleet_report"], None),  # a module's name is not a command: the whole parser reports it
        (["--help", "replay"], None),
        (["--version"], None),
        (["--verb", "replay"], None),  # an abbreviation: argparse's business
        (["-x", "replay"], None),
        (["--", "replay"], None),
        ([], None),
    ],
)
def test_only_a_plain_command_line_takes_the_short_way(argv: list[str], command: str | None) -> None:
    assert _command_of(argv) == command


def test_an_in_process_replay_writes_parsed_tables_only_while_it_loads_its_config(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``cvsi-can replay`` caches its config files' parsed tables (the next start needs no
    tomllib) and leaves the setting as it found it: a caller in the same process writes none."""
    from cvsi_can import config
    from cvsi_can.cli import main

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("CVSI_CAN_NO_PLAN_CACHE", raising=False)
    log = tmp_path / "tiny.log"
    log.write_bytes(b"".join(RAV4_LOG.read_bytes().splitlines(keepends=True)[:50]))
    assert main(["replay", str(log), "--profile", "toyota-rav4", "-o", str(tmp_path / "out.log")]) == 0
    assert len(list((tmp_path / "cache" / "cvsi-can").glob("*.toml.json"))) == 1  # the profile's
    assert config._store_tables is False
