"""Start-up of ``cvsi-can replay`` on a 200-line candump log: CPU seconds and the top importers.

    python benchmarks/startup.py [-n 10] [--against DIR]

Writes the first 200 lines of the RAV4 recording to a temp dir, replays it once (so the DBC
plans are cached, in a private cache, as on any run after the first), then runs ``python -X
importtime -m cvsi_can replay tiny.log --profile toyota-rav4 -o out.log`` and the same
without ``-X importtime``, ``-n`` times each, and prints the median CPU (user + system of
the child, from ``getrusage(RUSAGE_CHILDREN)``) and, from the last run's ``-X importtime``,
the largest imports and who imports them. ``--against DIR`` runs a second source tree (a
directory holding a ``cvsi_can`` package, e.g. a ``git archive`` of an older commit, put
first on ``PYTHONPATH``; the children run in the temp dir, so the checkout does not shadow
it) interleaved with this one, so both see the same machine load. Children import from
byte code, as an installed package does (``PYTHONDONTWRITEBYTECODE`` is dropped, the cache
goes to a temp ``PYTHONPYCACHEPREFIX``). This tree is the checkout holding this script, put
first on ``PYTHONPATH`` as well, not whatever ``cvsi_can`` the interpreter has installed (a
venv may hold an older wheel; an editable install's import hook is not used, as in a wheel
install); each tree's package directory and its core (pure or compiled) are printed.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RAV4_LOG = ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log"


def _env(tree: Path | None, cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONDONTWRITEBYTECODE", "CVSI_CAN_NO_PLAN_CACHE")}
    env["XDG_CACHE_HOME"] = str(cache)  # the DBC plans: a private cache, warmed by the first run
    env["PYTHONPYCACHEPREFIX"] = os.path.join(tempfile.gettempdir(), "cvsi-startup-bench-pycache")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(tree or ROOT), env.get("PYTHONPATH", "")) if p)
    return env


def _which(env: dict[str, str], cwd: str) -> str:
    """The package a child imports and its core, e.g. ``/x/cvsi_can (core: compiled (mypyc))``."""
    probe = "import os, cvsi_can.compiled as c; print(os.path.dirname(c.__file__), f'({c.describe()})')"
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, cwd=cwd, check=True)
    return p.stdout.strip()


def run(argv: list[str], env: dict[str, str], cwd: str) -> tuple[float, str]:
    """(CPU seconds of the child, its stderr). ``cwd`` is not the checkout: ``-m`` puts the
    working directory first on sys.path, which would shadow ``--against``."""

    def cpu() -> float:
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        return ru.ru_utime + ru.ru_stime

    before = cpu()
    p = subprocess.run([sys.executable, *argv], capture_output=True, text=True, env=env, cwd=cwd)
    if p.returncode:
        raise RuntimeError(f"{argv} failed ({p.returncode}): {p.stderr[-2000:]}")
    return cpu() - before, p.stderr


def importers(importtime: str, top: int = 8) -> list[tuple[int, str, str]]:
    """The ``top`` largest imports by cumulative µs that are not inside a larger one listed:
    (µs, module, the module importing it, or '-' for the command itself)."""
    rows = []
    for line in importtime.splitlines():
        parts = line.removeprefix("import time:").split("|")
        if len(parts) == 3 and parts[1].strip().isdigit():
            name = parts[2].rstrip()
            rows.append((len(name) - len(name.lstrip()), int(parts[1]), name.strip()))
    # -X importtime prints a module after the ones it imported: the parent is the next row up a level
    out = []
    for i, (depth, cum, name) in enumerate(rows):
        if depth > 4:  # two levels: the command's imports and theirs
            continue
        parent = next((n for d, _, n in rows[i + 1 :] if d < depth), "-")
        out.append((cum, name, parent))
    out.sort(reverse=True)
    return out[:top]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=10, help="repetitions (default 10)")
    ap.add_argument("--against", type=Path, help="a second source tree to measure interleaved")
    a = ap.parse_args()
    trees: list[tuple[str, Path | None]] = [("this tree", None)]
    if a.against is not None:
        trees.insert(0, (str(a.against), a.against))
    with tempfile.TemporaryDirectory() as tmp:
        tiny = Path(tmp) / "tiny.log"
        tiny.write_bytes(b"".join(RAV4_LOG.read_bytes().splitlines(keepends=True)[:200]))
        cmd = ["-m", "cvsi_can", "replay", str(tiny), "--profile", "toyota-rav4", "-o", str(Path(tmp) / "out.log")]
        cache = Path(tmp) / "cache"
        cpu: dict[str, list[float]] = {label: [] for label, _ in trees}
        plain: dict[str, list[float]] = {label: [] for label, _ in trees}
        last: dict[str, str] = {}
        which = {}
        for label, tree in trees:  # warm: the plan cache and the byte code
            run(cmd, _env(tree, cache), tmp)
            which[label] = _which(_env(tree, cache), tmp)
        for _ in range(a.n):
            for label, tree in trees:
                t, err = run(["-X", "importtime", *cmd], _env(tree, cache), tmp)
                cpu[label].append(t)
                last[label] = err
                plain[label].append(run(cmd, _env(tree, cache), tmp)[0])
        print(f"start-up, {a.n} runs: python [-X importtime] -m cvsi_can replay TINY.log --profile toyota-rav4 -o OUT")
        for label, _ in trees:
            xs, ys = cpu[label], plain[label]
            print(f"  {label}: {which[label]}")
            print(
                f"    median {statistics.median(xs):.3f} s CPU with -X importtime (min {min(xs):.3f},"
                f" max {max(xs):.3f}), {statistics.median(ys):.3f} s without (min {min(ys):.3f}, max {max(ys):.3f})"
            )
            print("    largest imports (ms cumulative, imported by):")
            for us, name, parent in importers(last[label]):
                print(f"      {us / 1000:6.1f}  {name}  <- {parent}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
