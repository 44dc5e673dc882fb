"""Configuration: one TOML file (stdlib :mod:`tomllib`), layered over a shipped profile.

Resolution, lowest to highest precedence::

    built-in defaults  <  profile TOML (cvsi_can/profiles/NAME.toml)  <  user --config TOML

The profile is named by ``--profile`` (wins) or by the user file's top-level ``profile``
key; otherwise ``default``.  Every key has a default; an unknown key, a wrong type or an
out-of-range value raises :class:`ConfigError` naming the file, the key's dotted path,
the value and what was expected.  Relative ``dbc`` paths are resolved against the
directory of the file that set them, then against the shipped ``dbc/`` directory.
Config is data only: nothing in it is evaluated or imported.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import re
import stat
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, get_type_hints

from .io.outputs import file_kind
from .params import (
    QUANTITIES,
    BusParams,
    ClassifierParams,
    EstimatorParams,
    LoopParams,
    OutputParams,
    SignalSource,
    SignalsParams,
    VehicleParams,
    meta,
)

__all__ = [
    "Config",
    "ConfigError",
    "load_config",
    "profile_names",
    "profile_path",
    "read_regular_file",
    "resolve_dbc",
    "shipped_dbc_dir",
    "stat_regular_file",
    "store_parsed_tables",
]

MAX_CONFIG_BYTES = 1_000_000
# A DBC larger than this is refused before it is parsed.  cantools parses about 0.45 MB/s on
# the project's 2-core shared machine (synthetic DBC, 8 signals per message: 445 kB in 0.93 s;
# docs/hardening.md F17 has the snippet), so 512 KiB bounds a load, and a daemon's SIGHUP
# reload, to about a second; the shipped DBCs are 2-6 kB, opendbc's largest car DBCs ~300 kB.
MAX_DBC_BYTES = 512 * 1024


def _pseudo_filesystems() -> frozenset[int]:
    """Devices of /proc and /sys: their files are "regular" with size 0 yet never end
    (``/proc/kmsg`` blocks, ``/proc/self/environ`` holds secrets): never read as a config or DBC."""
    devs = set()
    for root in ("/proc", "/sys"):
        with contextlib.suppress(OSError):
            devs.add(os.stat(root).st_dev)
    return frozenset(devs)


_PSEUDO_DEVS = _pseudo_filesystems()


def _regular_file_problem(st: os.stat_result, path: str, limit: int) -> str | None:
    if not stat.S_ISREG(st.st_mode):
        return f"is {file_kind(st.st_mode)}; expected a regular file"
    if st.st_dev in _PSEUDO_DEVS or os.path.realpath(path).startswith(("/proc/", "/sys/")):
        return "is a kernel pseudo-file (/proc, /sys); expected a regular file"
    if st.st_size > limit:
        return f"is {st.st_size} bytes; at most {limit} are read"
    return None


def stat_regular_file(path: str, limit: int) -> tuple[os.stat_result | None, str | None]:
    """(stat, None) for a readable regular file of at most ``limit`` bytes, else (None, why).

    Never opens the file: a FIFO, a device, a directory, a /proc or /sys pseudo-file, a symlink
    loop or an over-long name is refused with a reason."""
    if not path:
        return None, "no file given"
    if "\x00" in path:
        return None, "a path cannot contain a NUL byte"
    try:
        st = os.stat(path)
    except OSError as exc:
        return None, f"cannot read: {exc.strerror or exc}"
    except ValueError as exc:
        return None, f"cannot read: {exc}"
    why = _regular_file_problem(st, path, limit)
    return (None, why) if why else (st, None)


def read_regular_file(path: str, limit: int) -> tuple[bytes | None, os.stat_result | None, str | None]:
    """(contents, stat, None), or (None, None, why): at most ``limit`` bytes of a regular file.

    Checked before it is opened (:func:`stat_regular_file`), opened non-blocking (a FIFO that
    took the file's place after the check cannot hang the open), checked again on the open
    descriptor (the same file, still regular), and read with a bound whatever its size says.
    """
    st, why = stat_regular_file(path, limit)
    if st is None:
        return None, None, why
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        return None, None, f"cannot read: {exc.strerror or exc}"
    try:
        fst = os.fstat(fd)
        if (fst.st_dev, fst.st_ino) != (st.st_dev, st.st_ino):
            return None, None, "changed while being opened; try again"
        why = _regular_file_problem(fst, path, limit)
        if why:
            return None, None, why
        parts: list[bytes] = []
        got = 0
        while True:
            chunk = os.read(fd, min(1 << 16, limit + 1 - got))
            if not chunk:
                break
            parts.append(chunk)
            got += len(chunk)
            if got > limit:
                return None, None, f"holds more than {limit} bytes; at most {limit} are read"
        return b"".join(parts), fst, None
    except OSError as exc:
        return None, None, f"cannot read: {exc.strerror or exc}"
    finally:
        os.close(fd)


class ConfigError(ValueError):
    """A configuration problem, with the file, the line that sets the key (where it can be
    found) and the key's dotted path: ``user.toml:12: signals.yaw_rate.invalid: ...``."""

    def __init__(self, message: str, *, key: str = "", file: str | Path | None = None, line: int | None = None) -> None:
        self.key = key
        self.message = message
        self.file = str(file) if file is not None else None
        self.line = line if self.file else None
        where = f"{self.file}:{line}: " if self.file and line else f"{self.file}: " if self.file else ""
        what = f"{key}: " if key else ""
        super().__init__(f"{where}{what}{message}")


# compiled on the first error message that needs them (~0.2 ms of every start-up otherwise)
_TABLE_HEADER = r"^\s*\[\[?\s*([A-Za-z0-9_.\-\s\"']+?)\s*\]\]?\s*(#.*)?$"
_KEY_LINE = r"^\s*([A-Za-z0-9_.\-\s\"']+?)\s*="


def _dotted(text: str) -> str:
    return ".".join(part.strip().strip("\"'") for part in text.split("."))


def key_line(path: str | Path, key: str) -> int | None:
    """1-based line of ``path`` that sets ``key`` (or the table holding it), if it can be found.

    A best-effort reading of the TOML text (table headers and ``key =`` lines, dotted keys
    and inline tables as one key), for error messages only; ``None`` when the key is not
    written in that file (a default, or set by another layer)."""
    if not key:
        return None
    data, _, _ = read_regular_file(str(path), MAX_CONFIG_BYTES)
    if data is None:
        return None
    table = ""
    header_line: int | None = None
    for n, line in enumerate(data.decode("utf-8", errors="replace").splitlines(), start=1):
        m = re.match(_TABLE_HEADER, line)
        if m:
            table = _dotted(m.group(1))
            if table == key and header_line is None:
                header_line = n
            continue
        m = re.match(_KEY_LINE, line)
        if m:
            full = f"{table}.{_dotted(m.group(1))}" if table else _dotted(m.group(1))
            if full == key or key.startswith(full + "."):
                return n
    return header_line


@dataclass(frozen=True)
class Config:
    """The whole configuration of one monitor."""

    profile: str = field(default="default", metadata=meta("shipped profile this config is based on"))
    description: str = field(default="", metadata=meta("free text describing the vehicle or set-up"))
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    signals: SignalsParams = field(default_factory=SignalsParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    classifier: ClassifierParams = field(default_factory=ClassifierParams)
    loop: LoopParams = field(default_factory=LoopParams)
    bus: BusParams = field(default_factory=BusParams)
    output: OutputParams = field(default_factory=OutputParams)
    files: tuple[str, ...] = field(default=(), metadata=meta("(internal) files this config was read from"))

    def replace(self, **changes: Any) -> Config:
        return dataclasses.replace(self, **changes)


# The package's directory, as ``importlib.resources.files("cvsi_can")`` gives it for a package
# on the file system (the directory of its ``__init__.py``, which is this file's): importing
# importlib.resources and its readers cost ~5 ms of every start-up (docs/performance.md).
_PACKAGE_DIR = os.path.dirname(__file__)


def shipped_dbc_dir() -> Path:
    return Path(_PACKAGE_DIR, "dbc")


def _profiles_dir() -> Path:
    return Path(_PACKAGE_DIR, "profiles")


def profile_names() -> list[str]:
    # the stems of Path.glob("*.toml") (every --help builds this list), without the glob machinery
    names = os.listdir(_profiles_dir())
    return sorted(n[: -len(".toml")] if len(n) > len(".toml") else n for n in names if n.endswith(".toml"))


_PROFILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def profile_path(name: str) -> Path:
    if not _PROFILE_NAME.fullmatch(name) or ".." in name:
        raise ConfigError(f"invalid profile name {name!r}; expected one of {profile_names()}", key="profile")
    path = _profiles_dir() / f"{name}.toml"
    if not path.is_file():
        raise ConfigError(f"unknown profile {name!r}; expected one of {profile_names()}", key="profile")
    return path


def resolve_dbc(value: str, base_dir: Path | None) -> str:
    """Absolute path of a DBC named in a config file at ``base_dir``."""
    if not value:
        return value
    if "\x00" in value:
        raise ConfigError(f"got {value!r}; a path cannot contain a NUL byte", key="dbc")
    try:
        p = Path(value).expanduser()
    except RuntimeError as exc:  # "~nosuchuser/..."
        raise ConfigError(f"got {value!r}: {exc}", key="dbc") from None
    if p.is_absolute():
        return str(p)
    try:
        if base_dir is not None and (base_dir / p).is_file():
            return os.path.realpath(base_dir / p)
        shipped = shipped_dbc_dir() / p
        if shipped.is_file():
            return str(shipped)
    except OSError as exc:  # ENAMETOOLONG and friends: Path.is_file() lets them through
        raise ConfigError(f"got a path that cannot be used: {exc.strerror or exc}", key="dbc") from None
    # keep it relative to the file so the error later names the place it was expected
    # (os.path.realpath, not Path.resolve(): a symlink loop is then reported when the DBC is
    # checked, as "Too many levels of symbolic links", not as a RuntimeError traceback)
    return os.path.realpath((base_dir or Path.cwd()) / p)


# The parsed tables of TOML files, cached beside the DBC plans (io/plan.py's directory, off
# with it by CVSI_CAN_NO_PLAN_CACHE=1): importing tomllib (and with it datetime) costs 3-5 ms
# of every start-up, reading a table back as JSON ~0.1 ms. Keyed by the SHA-256 of the file's
# bytes (an edited file is parsed again); written only by a process that asked for it
# (store_parsed_tables: replay, as it writes the plans), atomically, and only a table that
# JSON gives back equal (TOML dates and times are never cached); the least recently used
# beyond MAX_PARSED_TABLES are removed. A file that cannot be read back is parsed again.
MAX_PARSED_TABLES = 32
_PARSED_SUFFIX = ".toml.json"
_store_tables = False


def store_parsed_tables(on: bool = True) -> bool:
    """Let this process write the parsed TOML tables it makes (``cvsi-can replay`` does, while
    it loads its config); returns the previous setting, to put back."""
    global _store_tables
    previous, _store_tables = _store_tables, on
    return previous


def _parsed_table_path(data: bytes) -> Path | None:
    from .io.plan import cache_dir

    directory = cache_dir()
    if directory is None:
        return None
    try:  # the lean built-in SHA-256 first, as random.py does: hashlib loads OpenSSL (~4 ms)
        from _sha256 import sha256  # type: ignore[import-not-found]
    except ImportError:  # pragma: no cover - a Python without it (3.12 calls it _sha2)
        from hashlib import sha256

    return directory / f"{sha256(data).hexdigest()}{_PARSED_SUFFIX}"


def _cached_table(path: Path) -> dict[str, Any] | None:
    import json

    data, _, _ = read_regular_file(str(path), 4 * MAX_CONFIG_BYTES)  # never a FIFO or device put there
    if data is None:
        return None
    try:
        table = json.loads(data)
    except (ValueError, RecursionError):
        return None
    if not isinstance(table, dict):
        return None
    with contextlib.suppress(OSError):
        os.utime(path)  # used: the pruning removes the least recently used
    return table


def _store_table(path: Path, table: dict[str, Any]) -> None:
    import json
    import tempfile

    try:
        text = json.dumps(table)
        if json.loads(text) != table:  # e.g. a NaN: not cached
            return
    except (TypeError, ValueError, RecursionError):  # TOML dates and times have no JSON form
        return
    directory = path.parent
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=".toml-", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
        entries = sorted(directory.glob(f"*{_PARSED_SUFFIX}"), key=lambda p: p.stat().st_mtime)
        for old in entries[: max(0, len(entries) - MAX_PARSED_TABLES)]:
            old.unlink(missing_ok=True)
    except OSError:
        return  # a read-only or full cache: the next run parses again


def _read_toml(path: Path) -> dict[str, Any]:
    data, _, why = read_regular_file(str(path), MAX_CONFIG_BYTES)
    if data is None:
        shown = path if "\x00" not in str(path) else repr(str(path))
        raise ConfigError(f"config {why}", file=shown)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text: byte 0x{data[exc.start]:02X} at offset {exc.start}", file=path) from None
    cache = _parsed_table_path(data)
    if cache is not None:
        table = _cached_table(cache)
        if table is not None:
            return table
    import tomllib

    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        # tomllib's messages give the place ("at line 3, column 7"), never the file's content
        raise ConfigError(f"not valid TOML: {exc}", file=path) from None
    except RecursionError:
        raise ConfigError("not a config: arrays or tables nested too deep", file=path) from None
    except ValueError as exc:  # e.g. an integer beyond Python's int/str digit limit
        raise ConfigError(f"not valid TOML: {exc}", file=path) from None
    if cache is not None and _store_tables:
        _store_table(cache, table)
    return table


def _absolutise_dbc(table: dict[str, Any], base_dir: Path) -> None:
    """Resolve every ``dbc`` key of one layer against that layer's directory."""
    for section in ("signals", "output"):
        sec = table.get(section)
        if isinstance(sec, dict):
            if isinstance(sec.get("dbc"), str):
                sec["dbc"] = _resolve_at(sec["dbc"], base_dir, f"{section}.dbc")
            if section == "signals":
                for name, sub in sec.items():
                    if isinstance(sub, dict) and isinstance(sub.get("dbc"), str):
                        sub["dbc"] = _resolve_at(sub["dbc"], base_dir, f"signals.{name}.dbc")


def _resolve_at(value: str, base_dir: Path, key: str) -> str:
    try:
        return resolve_dbc(value, base_dir)
    except ConfigError as exc:
        raise ConfigError(exc.message, key=key) from None


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _type_name(tp: Any) -> str:
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(tp, str(tp))


def _coerce(value: Any, tp: Any, key: str, md: dict[str, Any]) -> Any:
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(
                f"got {value!r}; expected a number" + (f" in {md['unit']}" if md.get("unit") else ""), key=key
            )
        try:
            value = float(value)
        except OverflowError:
            bits = int(value).bit_length()
            raise ConfigError(f"got an integer of {bits} bits; expected a finite number", key=key) from None
        if not math.isfinite(value):
            raise ConfigError(f"got {value!r}; expected a finite number", key=key)
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"got {value!r}; expected an integer", key=key)
    elif tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"got {value!r}; expected true or false", key=key)
    elif tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"got {value!r}; expected a string", key=key)
    elif tp == tuple[int, ...]:
        if isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            value = tuple(value)
        else:
            raise ConfigError(f"got {value!r}; expected a list of integers (raw values, e.g. [255, 254])", key=key)
        if any(abs(v) >= 1 << 64 for v in value):
            raise ConfigError("got an integer wider than 64 bits; expected raw values of a CAN signal", key=key)
    elif tp == tuple[str, ...]:
        if isinstance(value, str):
            value = (value,)
        elif isinstance(value, list) and value and all(isinstance(v, str) for v in value):
            value = tuple(value)
        else:
            raise ConfigError(f"got {value!r}; expected a string or a non-empty list of strings", key=key)
    else:  # pragma: no cover - schema error, not user error
        raise TypeError(f"unsupported config type {tp} at {key}")
    choices = md.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"got {value!r}; expected one of {', '.join(map(repr, choices))}", key=key)
    rng = md.get("range")
    unit = f" {md['unit']}" if md.get("unit") else ""
    if rng is not None:
        lo, hi = rng
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            lo_s = "-inf" if lo is None else f"{lo:g}"
            hi_s = "inf" if hi is None else f"{hi:g}"
            raise ConfigError(f"got {value!r}; expected a value in [{lo_s}, {hi_s}]{unit}", key=key)
    if md.get("positive") and not value > 0:
        raise ConfigError(f"got {value!r}; expected a value > 0{unit}", key=key)
    return value


# A class's resolved field types: get_type_hints evaluates every annotation string again on
# each call, and a load builds each parameter class several times (~40 % of load_config's CPU)
_type_hints = functools.cache(get_type_hints)


def _build(cls: type, table: Any, prefix: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"got {table!r}; expected a table", key=prefix.rstrip("."))
    hints = _type_hints(cls)
    known = {f.name: f for f in fields(cls) if f.name != "files"}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if cls is SignalsParams and key in QUANTITIES:
            continue
        if key not in known or key == "sources":
            allowed = sorted(k for k in known if k != "sources")
            if cls is SignalsParams:
                allowed += list(QUANTITIES)
            raise ConfigError(f"unknown key; expected one of {', '.join(allowed)}", key=path)
        f = known[key]
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            kwargs[key] = _build(tp, value, f"{path}.")  # type: ignore[arg-type]
        else:
            kwargs[key] = _coerce(value, tp, path, dict(f.metadata))
    if cls is SignalsParams:
        sources = {}
        for q in QUANTITIES:
            if q in table:
                src = _build(SignalSource, table[q], f"{prefix}{q}.")
                if src.enabled:
                    sources[q] = src
        kwargs["sources"] = sources
    return cls(**kwargs)


def check_dbc_path(path: str, key: str) -> None:
    """A DBC named in config must be a readable regular file of at most :data:`MAX_DBC_BYTES`
    (not a FIFO, a device, a directory or a /proc file: reading those blocks or never ends)."""
    if not path:
        raise ConfigError("no DBC file given", key=key)
    st, why = stat_regular_file(path, MAX_DBC_BYTES)
    if st is None:
        raise ConfigError(dbc_problem(path, why or ""), key=key)


def dbc_problem(path: str, why: str) -> str:
    """One line for a DBC that cannot be used (``why`` from :func:`stat_regular_file`)."""
    shown = path if path.isprintable() else repr(path)
    if why.startswith("cannot read: "):
        return f"cannot read DBC {shown}: {why.removeprefix('cannot read: ')}"
    return f"DBC {shown} {why}"


def _validate(cfg: Config) -> None:
    check_dbc_path(cfg.output.dbc, "output.dbc")
    for q, src in cfg.signals.sources.items():
        if src.dbc:
            check_dbc_path(src.dbc, f"signals.{q}.dbc")
        else:
            check_dbc_path(cfg.signals.dbc, "signals.dbc")
    for q, src in cfg.signals.sources.items():
        if not src.message:
            raise ConfigError("missing; expected the DBC message name", key=f"signals.{q}.message")
        if not src.signal:
            raise ConfigError("missing; expected the DBC signal name(s)", key=f"signals.{q}.signal")
        from .params import UNITS, group_of

        family = group_of(q)
        if src.unit not in UNITS[family]:
            raise ConfigError(f"got {src.unit!r}; expected one of {', '.join(UNITS[family])}", key=f"signals.{q}.unit")
    for q, src in cfg.signals.sources.items():
        qs = src.quality
        if qs.signal and not qs.ok:
            raise ConfigError(
                f"quality signal {qs.signal!r} given but no accepted raw values; expected e.g. "
                f'quality = {{ signal = "{qs.signal}", ok = [3] }}',
                key=f"signals.{q}.quality.ok",
            )
        if qs.ok and not qs.signal:
            raise ConfigError("accepted values given but no quality signal", key=f"signals.{q}.quality.signal")
        if any(v < 0 for v in qs.ok):
            raise ConfigError(f"got {list(qs.ok)}; expected unsigned raw values", key=f"signals.{q}.quality.ok")
    missing = [q for q in QUANTITIES[:5] if q not in cfg.signals.sources]
    if missing:
        raise ConfigError(f"the profile gives no source for {', '.join(missing)}", key="signals")
    if "yaw_rate" not in cfg.signals.sources and "lateral_accel" not in cfg.signals.sources:
        raise ConfigError("the profile needs yaw_rate or lateral_accel", key="signals")
    need = {"yaw_rate": ("yaw_rate",), "lateral_accel": ("lateral_accel",), "auto": ()}[cfg.estimator.source]
    for q in need:
        if q not in cfg.signals.sources:
            raise ConfigError(
                f"estimator.source is {cfg.estimator.source!r} but signals.{q} is not configured",
                key="estimator.source",
            )


def load_config(path: str | Path | None = None, profile: str | None = None) -> Config:
    """Load a configuration: defaults < profile < ``path``; ``profile`` wins over the file's key."""
    user: dict[str, Any] = {}
    user_path: Path | None = None
    try:
        if path is not None:
            user_path = Path(path)
            user = _read_toml(user_path)
            _absolutise_dbc(user, Path(os.path.realpath(user_path)).parent)
        name = profile
        if name is None:
            name = user.get("profile", "default")
            if not isinstance(name, str):
                raise ConfigError(f"got {name!r}; expected a profile name", key="profile")
        ppath = profile_path(name)
    except ConfigError as exc:
        if exc.file is None and user_path is not None:
            raise ConfigError(exc.message, key=exc.key, file=user_path, line=key_line(user_path, exc.key)) from None
        raise
    base = _read_toml(ppath)
    _absolutise_dbc(base, ppath.parent)
    if "profile" in base:
        raise ConfigError("a shipped profile must not name another profile", key="profile", file=ppath)
    merged = _merge(base, user)
    merged["profile"] = name
    try:
        # a profile's own mistakes must be reported against the profile file
        profile_cfg: Config = _build(Config, base | {"profile": name}, "")
    except ConfigError as exc:
        raise ConfigError(exc.message, key=exc.key, file=ppath, line=key_line(ppath, exc.key)) from None
    try:
        # with no user keys the merged table is the profile's: the same Config, not built twice
        cfg: Config = _build(Config, merged, "") if user else profile_cfg
        _validate(cfg)
        # through the plan cache (io/plan.py): a cached configuration loads without cantools
        from .io.plan import check_output_id, decoder

        check_output_id(cfg)
        # the signal map against its DBCs, here so that its mistakes name the file (and the
        # load warns about what falls back: Decoder.warnings)
        decoder(cfg).log_warnings()
    except ConfigError as exc:
        where = user_path or ppath
        # a key the user file does not set was set by the profile
        line = key_line(where, exc.key)
        if line is None and user_path is not None and key_line(ppath, exc.key) is not None:
            where, line = ppath, key_line(ppath, exc.key)
        raise ConfigError(exc.message, key=exc.key, file=where, line=line) from None
    files = tuple(str(p) for p in (ppath, user_path) if p is not None)
    return cfg.replace(files=files)


def iter_reference() -> list[tuple[str, str, str, str]]:
    """(key, default, unit, doc) of every config key, for the README reference."""
    rows: list[tuple[str, str, str, str]] = []

    def walk(cls: type, prefix: str) -> None:
        hints = get_type_hints(cls)
        inst = cls()
        for f in fields(cls):
            if f.name in ("files", "sources"):
                continue
            tp = hints[f.name]
            if dataclasses.is_dataclass(tp):
                walk(tp, f"{prefix}{f.name}.")  # type: ignore[arg-type]
                continue
            md = dict(f.metadata)
            doc = md.get("doc", "")
            if md.get("choices"):
                doc += " (" + " | ".join(map(str, md["choices"])) + ")"
            rows.append((f"{prefix}{f.name}", repr(getattr(inst, f.name)), md.get("unit", ""), doc))
        if cls is SignalsParams:
            walk(SignalSource, f"{prefix}<quantity>.")

    walk(Config, "")
    return rows


def reference_markdown() -> str:
    """docs/configuration.md's config reference table (kept in sync by tests/test_readme.py)."""
    lines = ["| key | default | unit | meaning |", "|---|---|---|---|"]
    for key, default, unit, doc in iter_reference():
        cell = doc.replace("|", "\\|")  # a literal | (as in |δst|) inside a Markdown table cell
        lines.append(f"| `{key}` | `{default}` | {unit} | {cell} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # python -m cvsi_can.config > reference.md
    print(reference_markdown(), end="")
