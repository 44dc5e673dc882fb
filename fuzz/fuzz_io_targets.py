"""Fuzz targets for the product's file boundary: DBC paths, the log formats, the replay CLI.

Same conventions as :mod:`fuzz_targets` (one input -> a short outcome label, a broken
contract -> :class:`fuzz_targets.Defect`).  Each target works in a per-process scratch
directory (:func:`scratch`), so a campaign does not create a directory per input.

* :func:`dbcpath_one` — a config naming a DBC that is a regular file with fuzzed content, a
  FIFO, a directory, a symlink loop, an over-long name, a /proc file, /dev/zero, a NUL name:
  ``Config`` or one ``ConfigError`` naming ``signals.dbc``, within a time bound (a FIFO must not
  block), and a "not a valid DBC" error never quotes the file (F13).
* :func:`logs_one` — fuzzed bytes as ASC/CSV/TRC/BLF/MF4/candump(.gz, any case)/unknown-suffix
  logs through :func:`cvsi_can.replay.replay_file`: a summary or one ``LogError`` naming the
  file; for candump text the vectorized and the per-frame readers agree.
* :func:`cli_one` — ``cvsi-can replay`` with fuzzed options (max-gap, jobs, outputs that are
  the input, a directory, a device, ``-``, flags): an exit status in {0, 1, 2, 3}, never a
  traceback; the documented usage errors exit 2; no input is modified, no device replaced, no
  ``.part`` file left.
"""

from __future__ import annotations

import contextlib
import gzip
import hashlib
import io
import math
import os
import signal
import stat
import tempfile
from pathlib import Path
from typing import Any

from fuzz_targets import ROOT, Defect, profile_config

__all__ = ["cli_one", "dbcpath_one", "io_seed_corpus", "logs_one", "scratch"]

TIME_BOUND = 20  # s: one input taking longer is a hang (a FIFO opened blocking, an unbounded read)
MARKER = b"ZQXJ_SECRET_TOKEN=hunter2"
_SCRATCH: dict[str, Path] = {}


def scratch(name: str) -> Path:
    """A scratch directory of this process for target ``name`` (emptied by each input)."""
    d = _SCRATCH.get(name)
    if d is None or not d.is_dir():
        d = Path(tempfile.mkdtemp(prefix=f"cvsi-fuzz-{name}-"))
        _SCRATCH[name] = d
    return d


def _clear(d: Path) -> None:
    for p in list(d.iterdir()):
        if p.is_dir() and not p.is_symlink():
            _clear(p)
            p.rmdir()
        else:
            p.unlink()


class _Bound:
    """SIGALRM after TIME_BOUND seconds -> Defect (main thread only; a no-op elsewhere)."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.armed = False

    def _fire(self, signum: int, frame: Any) -> None:
        raise Defect(f"{self.what}: still running after {TIME_BOUND} s (hang or unbounded read)")

    def __enter__(self) -> _Bound:
        with contextlib.suppress(ValueError):  # not the main thread
            self.old = signal.signal(signal.SIGALRM, self._fire)
            signal.alarm(TIME_BOUND)
            self.armed = True
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.armed:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, self.old)


def _toml_str(s: str) -> str:
    return '"' + "".join(c if c.isalnum() or c in "/._-~ " else f"\\u{ord(c):04x}" for c in s) + '"'


# --------------------------------------------------------------------------- DBC paths


def dbcpath_one(data: bytes) -> str:
    from cvsi_can.config import Config, ConfigError, load_config

    d = scratch("dbcpath")
    _clear(d)
    kind = data[0] % 11 if data else 0
    body = data[1:]
    target = str(d / "in.dbc")
    if kind in (0, 9):  # fuzzed content (9: through a symlink)
        (d / "in.dbc").write_bytes(body)
        if kind == 9:
            os.symlink(d / "in.dbc", d / "link.dbc")
            target = str(d / "link.dbc")
    elif kind == 1:
        os.mkfifo(target)
    elif kind == 2:
        os.mkdir(target)
    elif kind == 3:
        os.symlink(d / "b.dbc", d / "in.dbc")
        os.symlink(d / "in.dbc", d / "b.dbc")
    elif kind == 4:
        target = str(d / ("n" * (250 + (body[0] if body else 0) * 2) + ".dbc"))
    elif kind == 5:
        target = "/proc/self/environ"
    elif kind == 6:
        target = "/proc/self/status"
    elif kind == 7:
        target = "/dev/zero"
    elif kind == 8:
        target = body[:60].decode("latin-1") or "x"
    else:
        target = str(d / "missing" / "x.dbc")
    cfg = d / "c.toml"
    cfg.write_text(f'profile = "default"\n[signals]\ndbc = {_toml_str(target)}\n', encoding="utf-8")
    with _Bound(f"DBC path kind {kind}"):
        try:
            got = load_config(cfg)
        except ConfigError as exc:
            text = str(exc)
            if "signals" not in text and "output" not in text:
                raise Defect(f"DBC kind {kind}: ConfigError without the key: {text[:200]!r}") from exc
            if MARKER.decode() in text or "hunter2" in text:
                raise Defect(f"DBC kind {kind}: the error quotes the file's content: {text[:200]!r}") from exc
            if any(not c.isprintable() for c in text):
                raise Defect(f"DBC kind {kind}: unescaped control character in {text[:200]!r}") from exc
            return "ConfigError"
        except Defect:
            raise
        except Exception as exc:
            raise Defect(f"DBC kind {kind}: load_config raised {type(exc).__name__}: {exc}"[:300]) from exc
    if not isinstance(got, Config):
        raise Defect(f"load_config returned {type(got).__name__}")
    if kind not in (0, 9):
        raise Defect(f"DBC kind {kind} ({target[:60]!r}) accepted")
    return "Config"


# --------------------------------------------------------------------------- log formats

LOG_SUFFIXES = (".asc", ".csv", ".trc", ".blf", ".mf4", ".log.gz", ".LOG.GZ", ".asc.gz", ".csv.gz", ".weird", ".log")


def logs_one(data: bytes) -> str:
    from cvsi_can.io.candump import LogError
    from cvsi_can.replay import ReplayOptions, is_candump, replay_file

    d = scratch("logs")
    _clear(d)
    suffix = LOG_SUFFIXES[data[0] % len(LOG_SUFFIXES)] if data else ".log"
    skip_bad = bool(data[:1]) and data[0] >= 128
    path = d / f"in{suffix}"
    path.write_bytes(data[1:])
    cfg = profile_config("default")
    readers = (True, False) if is_candump(str(path)) else (False,)
    results = []
    for vectorized in readers:
        with _Bound(f"{suffix} log"):
            try:
                s = replay_file(path, cfg, options=ReplayOptions(vectorized=vectorized, skip_bad=skip_bad))
                results.append(("ok", s.frames, s.relevant, s.ticks, s.bad.total, dict(s.classes)))
            except LogError as exc:
                text = str(exc)
                if not text.startswith(f"{path}"):
                    raise Defect(f"{suffix}: LogError not naming the file: {text[:200]!r}") from exc
                if "\n" in text or any(not c.isprintable() for c in text):
                    raise Defect(f"{suffix}: LogError is not one printable line: {text[:200]!r}") from exc
                results.append(("error", exc.line_no))
            except Defect:
                raise
            except Exception as exc:
                raise Defect(f"{suffix}: replay_file raised {type(exc).__name__}: {exc}"[:300]) from exc
    if len(results) == 2 and results[0] != results[1]:
        raise Defect(f"{suffix}: vectorized {results[0]} != per-frame {results[1]}")
    return "error" if results[0][0] == "error" else ("frames" if results[0][1] else "empty")


# --------------------------------------------------------------------------- the replay CLI

_MAX_GAPS = ("inf", "-inf", "nan", "1e-7", "0", "-1", "0.001", "0.01", "2", "3600", "3601", "1e308", "abc", "0x10")
_JOBS = ("1", "2", "0", "-1", "x")
_PROFILES = ("default", "toyota-rav4", "../default", "nope", "")
_FLAGS = ("--skip-bad", "--per-frame", "--merge", "--ticks-from-log", "--allow-empty", "--no-progress")


def _cli_fixture(d: Path) -> dict[str, Path]:
    """Inputs and outputs of the CLI target, made once per scratch directory."""
    lines = (ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log").read_bytes().splitlines(True)[:400]
    good = b"".join(lines)
    f = {
        "good": d / "good.log",
        "gz": d / "good.log.gz",
        "badgz": d / "bad.log.gz",
        "empty": d / "empty.log",
        "junk": d / "junk.asc",
        "dir": d / "adir",
        "missing": d / "missing.log",
        "cfg": d / "c.toml",
        "badcfg": d / "bad.toml",
    }
    f["good"].write_bytes(good)
    f["gz"].write_bytes(gzip.compress(good))
    f["badgz"].write_bytes(gzip.compress(good)[:100])
    f["empty"].write_bytes(b"")
    f["junk"].write_bytes(bytes(range(256)) * 4)
    f["dir"].mkdir()
    f["cfg"].write_text('profile = "toyota-rav4"\n')
    f["badcfg"].write_text("[vehicle\nmass = 'x'\n")
    if os.geteuid() == 0:
        f["null"] = d / "null"
        os.mknod(f["null"], 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    f["outdir"] = d / "out"
    f["outdir"].mkdir()
    return f


_CLI: dict[str, Any] = {}


def _hashes(f: dict[str, Path]) -> dict[str, str]:
    return {k: hashlib.sha1(p.read_bytes()).hexdigest() for k, p in f.items() if p.is_file() and not p.is_symlink()}


def cli_one(data: bytes) -> str:
    from cvsi_can.cli import main

    if "fixture" not in _CLI:
        d = scratch("cli")
        _clear(d)
        _CLI["fixture"] = f = _cli_fixture(d)
        _CLI["hashes"] = _hashes(f)
    f = _CLI["fixture"]
    out = f["outdir"]
    _clear(out)
    b = list(data[:16].ljust(16, b"\0"))
    inputs_pool = ["good", "gz", "badgz", "empty", "junk", "dir", "missing"]
    inputs = [str(f[inputs_pool[b[0] % len(inputs_pool)]])]
    if b[1] % 4 == 0:
        inputs.append(str(f[inputs_pool[b[2] % len(inputs_pool)]]))
    argv = ["replay", *inputs]
    max_gap = None
    if b[3] % 3 == 0:
        max_gap = _MAX_GAPS[b[4] % len(_MAX_GAPS)]
        argv += ["--max-gap", max_gap]
    jobs = None
    if b[5] % 5 == 0:
        jobs = _JOBS[b[6] % len(_JOBS)]
        argv += ["-j", jobs]
    for i, flag in enumerate(_FLAGS):
        if b[7] >> i & 1:
            argv.append(flag)
    if b[8] % 3 == 0:
        argv += ["--profile", _PROFILES[b[9] % len(_PROFILES)]]
    elif b[8] % 3 == 1:
        argv += ["--config", str(f["cfg" if b[9] & 1 else "badcfg"])]
    outs = [str(out / "o.log"), f"{out}/", str(out / "{stem}.x"), "-", str(f["good"]), str(f["dir"])]
    if "null" in f:
        outs.append(str(f["null"]))
    self_link = out / "self.log"
    if b[10] % 7 == 6:
        os.symlink(f["good"], self_link)
        outs.append(str(self_link))
    o_spec = None
    if b[11] % 3:
        o_spec = outs[b[12] % len(outs)] if b[10] % 7 != 6 else str(self_link)
        argv += ["-o", o_spec]
    csv_spec = None
    if b[13] % 3 == 0:
        csv_spec = outs[b[14] % len(outs)]
        argv += ["--csv", csv_spec]
    stdout, stderr = io.StringIO(), io.StringIO()
    with _Bound(" ".join(argv)[:200]):
        try:
            with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
                rc: Any = main(argv)
        except SystemExit as exc:
            rc = exc.code
        except Defect:
            raise
        except Exception as exc:
            raise Defect(f"replay {argv[1:]} raised {type(exc).__name__}: {exc}"[:300]) from exc
    err = stderr.getvalue()
    where = f"replay {' '.join(argv[1:])}"[:300]
    if rc not in (0, 1, 2, 3):
        raise Defect(f"{where}: exit status {rc!r}")
    if "Traceback" in err:
        raise Defect(f"{where}: traceback on stderr")
    written = {os.path.realpath(x) for x in (o_spec, csv_spec) if x and x != "-"}
    changed = {k for k, h in _hashes(f).items() if _CLI["hashes"].get(k) != h}
    if changed:
        _CLI.pop("fixture")  # rebuilt for the next input
    for k in changed:
        if str(f[k]) in inputs or os.path.realpath(f[k]) not in written:
            raise Defect(f"{where}: {k} ({'an input' if str(f[k]) in inputs else 'not an output'}) was modified")
    if "null" in f and not stat.S_ISCHR(f["null"].lstat().st_mode):
        _CLI.pop("fixture")
        raise Defect(f"{where}: the device node was replaced")
    if any(p.name.endswith(".part") for p in out.iterdir()) or any(
        p.name.endswith(".part") for p in f["good"].parent.iterdir()
    ):
        raise Defect(f"{where}: a .part file was left")
    # the documented usage errors (docs/replay.md, exit 2)
    if max_gap is not None:
        try:
            v = float(max_gap)
        except ValueError:
            v = math.nan
        rate = profile_config("default").loop.rate
        if not (math.isfinite(v) and 1.0 / rate <= v <= 3600.0) and rc != 2:
            # toyota-rav4 has the same rate; a --config naming it too
            raise Defect(f"{where}: --max-gap {max_gap} accepted (exit {rc})")
    if jobs is not None and jobs in ("0", "-1", "x") and rc != 2:
        raise Defect(f"{where}: -j {jobs} accepted (exit {rc})")
    if o_spec in (str(f["good"]), str(self_link)) and str(f["good"]) in inputs and rc != 2:
        raise Defect(f"{where}: an output that is the input was not refused (exit {rc})")
    if any(i in (str(f["missing"]), str(f["dir"])) for i in inputs) and rc != 2:
        raise Defect(f"{where}: a missing or directory input gave exit {rc}, not 2")
    return f"rc{rc}"


# --------------------------------------------------------------------------- seeds


def io_seed_corpus(target: str) -> list[bytes]:
    dbc = (ROOT / "dbc" / "cvsi.dbc").read_bytes()
    if target == "dbcpath":
        return [bytes([k]) + dbc for k in range(11)] + [b"\x00" + MARKER + b"\n" + dbc[:200]]
    if target == "logs":
        rav4 = ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log"
        log = b"".join(rav4.read_bytes().splitlines(True)[:60])
        asc = (
            b"date Mon Jan 1 00:00:00.000 am 2024\nbase hex  timestamps absolute\nno internal events logged\n"
            b"   0.010000 1  025             Rx   d 8 00 11 22 33 44 55 66 77\nEnd TriggerBlock\n"
        )
        csv = b"timestamp,arbitration_id,extended,remote,error,dlc,data\n1.0,0x25,0,0,0,8,AAAAAAAAAAA=\n"
        seeds = []
        for i, suffix in enumerate(LOG_SUFFIXES):
            if suffix.lower() == ".log.gz":
                body = gzip.compress(log)
            elif suffix == ".asc.gz":
                body = gzip.compress(asc)
            elif suffix == ".csv.gz":
                body = gzip.compress(csv)
            else:
                body = {".asc": asc, ".csv": csv, ".log": log}.get(suffix, log[:300])
            seeds.append(bytes([i]) + body)
        return seeds
    if target == "cli":
        return [bytes([i, 1, 0, i, i, 5, i, 1 << (i % 6), i, i, 0, 1 + i % 2, i, 0, i, 0]) for i in range(16)]
    raise ValueError(target)
