"""The daemon's ``--record`` log: candump ``-L`` lines, written without ever destroying a file.

Opening, for a service that systemd restarts (``Restart=always``) with the same command line:

- the path is free: the recording is created there (``O_CREAT|O_EXCL``, mode 0644 less umask);
- a regular file is already there (the previous run's recording): it is **kept untouched**,
  and this run records to the same name with its start time (UTC) before the suffix,
  ``can0.log`` -> ``can0.20261215T052301Z.log`` (``-1``, ``-2`` … on a clash), so every
  restart leaves its own recording and none is truncated;
- a symbolic link is there (dangling or not): refused; ``O_NOFOLLOW`` and ``O_EXCL`` mean a
  link planted at the path can never make the daemon truncate or write its target;
- anything else (a directory, a FIFO, a device): refused — a FIFO or a terminal would let a
  slow reader block the tick loop.

This departs on purpose from the product's output policy (:mod:`cvsi_can.io.outputs`), which
replaces a file atomically when the output is complete and writes through symlinks: a
recording must reach the disk while it is made (a crash keeps what was recorded), and the
previous run's recording is data to keep, not an old version to replace.

Writing: lines are buffered and written with :func:`os.write` at least once a second
(:meth:`Recorder.flush`) or when 64 KiB are pending. A write that fails (``ENOSPC`` on a
full disk, ``EIO``, ``EFBIG``…) stops the recording for good — the file is closed and keeps
every whole line written before (a partly written chunk is cut off again) — and
:attr:`Recorder.error` says why; the caller keeps
broadcasting and reports it. A recording is never resumed after a failure: a log with a
hole would not replay to the live frames.
"""

from __future__ import annotations

import os
import stat
import time
from pathlib import Path

from .io.outputs import printable

__all__ = ["RecordError", "Recorder", "rotated_name"]

FLUSH_BYTES = 1 << 16


class RecordError(Exception):
    """The recording cannot be opened; the message names the path and the reason."""


def rotated_name(path: Path, started: float) -> Path:
    """``dir/name.STAMP.suffix``: the name a recording takes when ``path`` is already taken."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(started))
    return path.with_name(f"{path.stem}.{stamp}{path.suffix}")


def _create(path: Path) -> int:
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)


class Recorder:
    """An open recording. ``path`` is where it goes; ``kept`` the file found at the requested path."""

    def __init__(self, fd: int, path: Path, kept: Path | None = None) -> None:
        self._fd: int | None = fd
        self.path = path
        self.kept = kept
        self.error = ""  # why recording stopped, once it has
        self.written = 0  # bytes on disk
        self._pending: list[str] = []
        self._pending_bytes = 0

    @classmethod
    def open(cls, requested: str | Path, started: float | None = None) -> Recorder:
        """Create the recording for ``requested`` (see the module docstring); raises :class:`RecordError`."""
        path = Path(requested)
        when = time.time() if started is None else started
        try:
            return cls(_create(path), path)
        except FileExistsError:
            pass
        except OSError as exc:
            raise RecordError(f"--record {printable(str(path))}: {exc.strerror}") from None
        try:
            st = os.lstat(path)
        except OSError as exc:
            raise RecordError(f"--record {printable(str(path))}: {exc.strerror}") from None
        if stat.S_ISLNK(st.st_mode):
            raise RecordError(
                f"--record {printable(str(path))}: is a symbolic link; it is not followed (name the file itself)"
            )
        if not stat.S_ISREG(st.st_mode):
            raise RecordError(f"--record {printable(str(path))}: exists and is not a regular file")
        base = rotated_name(path, when)
        for n in range(1000):
            candidate = base if n == 0 else base.with_name(f"{base.stem}-{n}{base.suffix}")
            try:
                return cls(_create(candidate), candidate, kept=path)
            except FileExistsError:
                continue
            except OSError as exc:
                raise RecordError(f"--record {printable(str(candidate))}: {exc.strerror}") from None
        raise RecordError(f"--record {printable(str(path))}: no free name next to it ({base} and 999 more exist)")

    @property
    def active(self) -> bool:
        return self._fd is not None

    def write(self, line: str) -> None:
        """Queue one line (with its newline); writes once enough is pending."""
        if self._fd is None:
            return
        self._pending.append(line)
        self._pending_bytes += len(line)
        if self._pending_bytes >= FLUSH_BYTES:
            self.flush()

    def flush(self) -> None:
        """Write what is pending; on a failure stop recording (see :attr:`error`)."""
        fd = self._fd
        if fd is None or not self._pending:
            return
        data = "".join(self._pending).encode("ascii")
        self._pending.clear()
        self._pending_bytes = 0
        view = memoryview(data)
        start = self.written
        try:
            while view:
                n = os.write(fd, view)
                view = view[n:]
                self.written += n
        except OSError as exc:
            if self.written > start:
                # part of the chunk went out: cut it off again, so the file ends with a whole line
                try:
                    os.ftruncate(fd, start)
                    self.written = start
                except OSError:
                    pass
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        self.error = f"{exc.strerror or exc} writing {self.path}; recording stopped after {self.written} bytes"
        self._close_fd()

    def _close_fd(self) -> None:
        fd, self._fd = self._fd, None
        self._pending.clear()
        if fd is not None:
            try:
                os.close(fd)
            except OSError as exc:  # a delayed write error (NFS, EIO): reported, never raised
                if not self.error:
                    self.error = f"{exc.strerror or exc} closing {self.path}"

    def close(self) -> None:
        self.flush()
        self._close_fd()
