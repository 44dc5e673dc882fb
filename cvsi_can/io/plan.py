"""The DBC plans of a configuration, cached on disk: start-up without cantools.

Building a :class:`~cvsi_can.io.dbc.Decoder` or :class:`~cvsi_can.io.dbc.Encoder` parses
the DBCs with cantools, and importing cantools imports python-can, which imports asammdf and
pandas: 0.4 s of CPU and 60 MB of memory before the first frame of a candump log, which
needs none of them.  So the *plan* — the Decoder (or Encoder) exactly as built from the
DBC, with whatever per-signal spec it holds (codecs, SNA and invalid raw values, counters,
CRCs, quality signals: the decoding rules live in ``io/dbc.py`` only) — is serialized once
and restored on the next run.  Restoring is not a second decoder: it is the same object,
running the same methods.

The cache is a directory of pickles under ``$XDG_CACHE_HOME/cvsi-can`` (else
``~/.cache/cvsi-can``), one file per key: the SHA-256 of the plan kind, the Python version,
which modules run compiled, the source of ``io/dbc.py``, ``status_pack.py`` and of this
module (a new decoding rule invalidates every plan), the configuration (``repr``) and the bytes of every DBC it
names.  A changed DBC is a new key: the plan is rebuilt.  Files are written atomically
(temp file + rename); the least recently used beyond :data:`MAX_ENTRIES` are removed.  Loading goes
through a restricted unpickler that admits only this package's classes and a few plain
containers, so a foreign file in the cache cannot run code; anything unreadable, stale or
refused is rebuilt.  Only the offline commands write plans (:func:`store_plans`: replay);
every process reads them.  ``CVSI_CAN_NO_PLAN_CACHE=1`` turns the cache off; an unwritable
cache directory only costs the start-up time.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import pickle
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from ..config import Config
    from .dbc import Decoder, Encoder

__all__ = ["MAX_ENTRIES", "cache_dir", "cached", "check_output_id", "decoder", "encoder", "plan_key", "store_plans"]

FORMAT = 2  # bump when the file layout changes
MAX_ENTRIES = 128  # least recently used beyond this are removed (a test suite makes many configs)
_HERE = Path(__file__).resolve().parent
# the plans' code: the Encoder's per-tick packing (status_pack.py) is made from its plan, and
# the CVSI_Diag encoder (diag.py) is pickled as a plan too
_SOURCES = (_HERE / "dbc.py", _HERE.parent / "status_pack.py", _HERE / "diag.py", Path(__file__).resolve())
_SAFE_BUILTINS = frozenset(("set", "frozenset", "dict", "list", "tuple", "bytearray", "complex", "slice", "range"))
_SAFE_COLLECTIONS = frozenset(("Counter", "deque", "OrderedDict", "defaultdict"))
_memo: dict[str, bytes] = {}  # key -> pickle, for the process (a bench builds many cores)
_store = False  # whether this process writes plans (store_plans): replay does, the daemon does not
T = TypeVar("T")


def store_plans(on: bool = True) -> None:
    """Let this process write the plans it builds (``cvsi-can replay`` and :func:`replay_file`
    do).  Every process reads them; only an offline command writes: the daemon, least
    privileged, opens no file for writing (tests/test_faults.py), and its start-up is once."""
    global _store
    _store = on


def cache_dir() -> Path | None:
    """Where the plans live (``None``: caching is off)."""
    if os.environ.get("CVSI_CAN_NO_PLAN_CACHE", "").strip() not in ("", "0"):
        return None
    base = os.environ.get("XDG_CACHE_HOME") or ""
    if not os.path.isabs(base):  # the XDG rule: a relative value is ignored
        base = os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "cvsi-can"


def _dbc_paths(config: Config) -> list[str]:
    sig = config.signals
    paths = {sig.dbc, config.output.dbc, *(src.dbc for src in sig.sources.values())}
    return sorted(p for p in paths if p)


def plan_key(kind: str, config: Config) -> str | None:
    """The cache key of ``kind`` for ``config`` (``None`` if a DBC cannot be read: the build
    reports that properly)."""
    from .. import compiled

    h = hashlib.sha256()
    h.update(f"{FORMAT}\0{kind}\0{sys.version}\0{','.join(compiled.compiled())}\0".encode())
    try:
        for src in _SOURCES:
            h.update(src.read_bytes())
        h.update(repr(config.replace(files=())).encode())
        for p in _dbc_paths(config):
            with open(p, "rb") as fh:
                # hashed as it is read: read(n) allocates n bytes up front, and a 64 MB buffer per
                # replay showed as the peak of the bounded-memory test (tests/test_faults_io F6)
                digest = hashlib.file_digest(fh, "sha256").hexdigest()
            h.update(f"\0{os.path.realpath(p)}\0{digest}\0".encode())
    except OSError:
        return None
    return h.hexdigest()


class _Restricted(pickle.Unpickler):
    """Only this package's classes and plain containers: a plan file cannot run code."""

    def find_class(self, module: str, name: str) -> Any:
        if (
            module.startswith("cvsi_can.")
            or (module == "builtins" and name in _SAFE_BUILTINS)
            or (module == "collections" and name in _SAFE_COLLECTIONS)
        ):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"plan cache: {module}.{name} is not allowed")


def _restore(data: bytes) -> Any:
    return _Restricted(io.BytesIO(data)).load()


def _read(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except OSError:
        return None


def _touch(path: Path) -> None:
    """Mark a plan as used (the pruning removes the least recently used)."""
    with contextlib.suppress(OSError):
        os.utime(path)


def _write(directory: Path, path: Path, data: bytes) -> None:
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=".plan-", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
        entries = sorted(directory.glob("*.plan"), key=lambda p: p.stat().st_mtime)
        for old in entries[: max(0, len(entries) - MAX_ENTRIES)]:
            old.unlink(missing_ok=True)
    except OSError:
        return  # a read-only or full cache: the next run builds again


def cached(kind: str, config: Config, build: Callable[[], T]) -> T:
    """The plan ``kind`` of ``config``: restored from the cache, else ``build()`` and stored.

    ``build`` must give a fresh object made from ``config`` and its DBCs only (its result may
    be ``None``); what it returns is restored as a fresh copy on every later call.
    """
    directory = cache_dir()
    key = plan_key(kind, config) if directory is not None else None
    if directory is None or key is None:
        return build()
    data = _memo.get(key)
    path = directory / f"{key}.plan"
    if data is None:
        data = _read(path)
    if data is not None:
        try:
            box = _restore(data)
        except Exception:  # a truncated, foreign or outdated file: rebuilt below
            box = None
        if isinstance(box, tuple) and len(box) == 2 and box[0] == kind:
            if key not in _memo:
                _touch(path)
            _memo[key] = data
            return box[1]
    obj = build()
    try:
        data = pickle.dumps((kind, obj), protocol=pickle.HIGHEST_PROTOCOL)
        _restore(data)  # it must come back through the restricted unpickler, or it is not cached
    except Exception:
        return obj
    _memo[key] = data
    if _store:
        _write(directory, path, data)
    return obj


def decoder(config: Config) -> Decoder:
    """A fresh :class:`~cvsi_can.io.dbc.Decoder` of ``config`` (its own counter history and
    rejection counts), without cantools when the plan is cached."""

    def build() -> Decoder:
        from .dbc import Decoder

        return Decoder(config)

    dec = cached("decoder", config, build)
    dec.config = config
    _log_warnings(dec)
    return dec


def _log_warnings(dec: Decoder) -> None:
    """A restored Decoder's :attr:`~cvsi_can.io.dbc.Decoder.warnings`, logged once per process
    as its construction logs them."""
    from . import dbc

    for text in getattr(dec, "warnings", ()):
        if text not in dbc.Decoder._warned:
            dbc.Decoder._warned.add(text)
            dbc.log.warning("%s", text)


def encoder(config: Config) -> Encoder:
    """A fresh :class:`~cvsi_can.io.dbc.Encoder` of ``config`` (alive counter at 0)."""

    def build() -> Encoder:
        from .dbc import Encoder

        return Encoder(config)

    return cached("encoder", config, build)


def check_output_id(config: Config) -> None:
    """:func:`cvsi_can.io.dbc.check_output_id`, remembered when it passed (it raises
    ConfigError otherwise, and nothing is stored)."""

    def build() -> bool:
        from .dbc import check_output_id as check

        check(config)
        return True

    cached("output-id", config, build)
