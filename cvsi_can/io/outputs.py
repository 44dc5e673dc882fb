"""The output-path policy: how every file the product writes reaches its destination.

One rule for ``replay -o/--csv``, ``simulate -o/--truth``, ``plot``, ``bench --markdown``,
the daemon's ``--record`` and whatever writes next (docs/hardening.md, F1/F2/F12):

* ``-`` is standard output (written as produced, never closed).
* A **FIFO, a character device or a terminal** (``/dev/null``, ``/dev/full``, a pty,
  ``/dev/stdout`` when it is one of those) is opened and written to directly, streaming; it is
  never replaced, removed or truncated into a regular file.
* A **symlink** is resolved; the write happens at its target (the link stays a link).
* A **regular file** (or a new name) is written atomically: a hidden ``.NAME.*.part`` temp file
  in the target's directory, fsync, rename over the target, fsync of the directory.  The
  replaced file's permission bits (and, as root, its owner) are kept; a new file gets
  ``0666 & ~umask``.  An error, or leaving the ``with`` block by an exception, removes the
  temp file: a failed write (disk full) leaves neither a ``.part`` file nor a truncated
  target.  A ``kill -9`` can leave only the ``.part`` file.
* A directory, a block device or a socket is refused (:class:`OutputError`).
* Several outputs of one run commit together (:class:`OutputSet`): every temp file is written
  and fsynced first; only when all of them are, are they renamed.  If any fails, none is
  renamed.  (Streams cannot be taken back: what went to a pipe has gone.)
* An output that is one of the run's inputs (same path, a symlink to it, or a hard link: the
  same device and inode) is refused before anything is read (:func:`check_not_inputs`).

Every error is an :class:`OutputError` naming the *output* path and what failed.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import sys
import tempfile
from collections.abc import Iterable
from typing import IO, Any

__all__ = [
    "STDIO",
    "OutputError",
    "OutputFile",
    "OutputSet",
    "check_not_inputs",
    "file_kind",
    "printable",
    "write_atomic",
]

STDIO = "-"


class OutputError(OSError):
    """An output that could not be written, named: ``OUT: what failed``."""

    def __init__(self, path: str, message: str, err: int | None = None) -> None:
        self.path = path
        self.message = message
        # OSError's own fields, for callers that print "cannot write {filename}: {strerror}"
        super().__init__(err or 0, message, printable(path))

    def __str__(self) -> str:
        return f"{printable(self.path)}: {self.message}"


def printable(text: str) -> str:
    """``text`` with every control or non-printable character escaped (``\\x1b``, ``\\n`` ...).

    For anything user-controlled (file names, interface names, messages quoting input) that
    is printed to a terminal or written into an output: an escape sequence in a log must not
    recolour, move or clear the user's terminal.
    """
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def file_kind(mode: int) -> str:
    """What a non-regular file is, for an error message ("is a FIFO; expected ...")."""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


class OutputFile:
    """One output under the policy (module doc); text, written with :meth:`write` or ``.fh``.

    ``path`` is the name as given; ``target`` where the data lands (the symlink's target);
    ``streaming`` is true for ``-``, FIFOs, character devices and terminals.
    :meth:`commit` = :meth:`prepare` (flush, fsync, close the temp file) then :meth:`publish`
    (rename, fsync the directory); :meth:`abort` removes the temp file.
    """

    def __init__(self, path: str | os.PathLike[str], *, encoding: str = "ascii", binary: bool = False) -> None:
        self.path = os.fspath(path)
        self.target = self.path
        self.streaming = False
        self.tmp: str | None = None
        self._mode: int | None = None
        self._owner: tuple[int, int] | None = None
        self._state = "open"
        self._binary = binary
        self._own_fh = True
        try:
            self.fh: Any = self._open(encoding)
        except OSError as exc:
            if isinstance(exc, OutputError):
                raise
            raise OutputError(self.path, f"cannot write: {_why(exc)}", exc.errno) from None

    def _open(self, encoding: str) -> IO[Any]:
        if self.path == STDIO:
            self.streaming = True
            self._own_fh = False
            return sys.stdout.buffer if self._binary else sys.stdout
        try:
            target = os.path.realpath(self.path)
        except (OSError, RuntimeError, ValueError) as exc:
            raise OutputError(self.path, f"cannot resolve: {exc}") from None
        self.target = target
        try:
            st: os.stat_result | None = os.stat(target)
        except FileNotFoundError:
            st = None
        except OSError as exc:
            raise OutputError(self.path, f"cannot write: {_why(exc)}", exc.errno) from None
        if st is not None and (stat.S_ISFIFO(st.st_mode) or stat.S_ISCHR(st.st_mode)):
            self.streaming = True
            # no O_TRUNC, no O_CREAT: a device stays the device it is (a FIFO blocks for a reader)
            fd = os.open(target, os.O_WRONLY | os.O_NOCTTY | os.O_CLOEXEC)
            return self._fdopen(fd, encoding)
        if st is not None and not stat.S_ISREG(st.st_mode):
            raise OutputError(self.path, f"is {file_kind(st.st_mode)}; expected a file, a FIFO, a device or '-'")
        if st is not None:
            self._mode = stat.S_IMODE(st.st_mode)
            self._owner = (st.st_uid, st.st_gid)
        directory = os.path.dirname(target) or "."
        if not os.path.isdir(directory):
            raise OutputError(self.path, f"directory {directory} does not exist")
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(target)}.", suffix=".part", dir=directory)
        self.tmp = tmp
        return self._fdopen(fd, encoding)

    def _fdopen(self, fd: int, encoding: str) -> IO[Any]:
        if self._binary:
            return os.fdopen(fd, "wb", buffering=1 << 20)
        return os.fdopen(fd, "w", encoding=encoding, newline="\n", buffering=1 << 20)

    # -- writing -----------------------------------------------------------------
    def write(self, data: Any) -> None:
        try:
            self.fh.write(data)
        except OSError as exc:
            raise OutputError(self.path, f"write failed: {_why(exc)}", exc.errno) from None

    def writelines(self, lines: Iterable[Any]) -> None:
        for line in lines:
            self.write(line)

    # -- committing --------------------------------------------------------------
    def prepare(self) -> None:
        """Phase 1: every byte on disk in the temp file (or flushed to the stream)."""
        if self._state != "open":
            return
        try:
            self.fh.flush()
            if self.tmp is not None:
                os.fsync(self.fh.fileno())
                os.chmod(self.tmp, self._mode if self._mode is not None else 0o666 & ~_umask())
                if self._owner is not None and os.geteuid() == 0:
                    with contextlib.suppress(OSError):
                        os.chown(self.tmp, *self._owner)
            if self._own_fh:
                self.fh.close()
        except OSError as exc:
            self.abort()
            raise OutputError(self.path, f"write failed: {_why(exc)}", exc.errno) from None
        except BaseException:
            self.abort()
            raise
        self._state = "prepared"

    def publish(self) -> None:
        """Phase 2: rename the temp file over the target and fsync the directory."""
        if self._state == "open":
            self.prepare()
        if self._state != "prepared":
            return
        self._state = "done"
        if self.tmp is None:
            return
        try:
            os.replace(self.tmp, self.target)
        except OSError as exc:
            with contextlib.suppress(OSError):
                os.unlink(self.tmp)
            raise OutputError(self.path, f"cannot rename into place: {_why(exc)}", exc.errno) from None
        self.tmp = None
        with contextlib.suppress(OSError):
            dfd = os.open(os.path.dirname(self.target) or ".", os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)

    def commit(self) -> None:
        self.prepare()
        self.publish()

    def abort(self) -> None:
        if self._state == "done":
            return
        self._state = "done"
        if self._own_fh:
            with contextlib.suppress(OSError, ValueError):
                self.fh.close()
        else:
            with contextlib.suppress(OSError, ValueError):
                self.fh.flush()
        if self.tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(self.tmp)
            self.tmp = None

    def __enter__(self) -> OutputFile:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


class OutputSet:
    """The outputs of one run: :meth:`commit` renames all of them or none (module doc)."""

    def __init__(self) -> None:
        self.files: list[OutputFile] = []

    def open(self, path: str | os.PathLike[str], **kwargs: Any) -> OutputFile:
        try:
            f = OutputFile(path, **kwargs)
        except BaseException:
            self.abort()
            raise
        self.files.append(f)
        return f

    def commit(self) -> list[str]:
        try:
            for f in self.files:
                f.prepare()
        except BaseException:
            self.abort()
            raise
        for f in self.files:
            f.publish()
        return [f.path for f in self.files]

    def abort(self) -> None:
        for f in self.files:
            f.abort()


def write_atomic(path: str | os.PathLike[str], data: str | bytes, *, encoding: str = "utf-8") -> None:
    """Write a whole text or bytes output under the policy (a file appears complete or not at all)."""
    with OutputFile(path, encoding=encoding, binary=isinstance(data, bytes)) as f:
        f.write(data)


def _identity(path: str) -> tuple[int, int, int] | None:
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino, st.st_mode


def check_not_inputs(outputs: Iterable[str | None], inputs: Iterable[str]) -> None:
    """Refuse an output that is one of the inputs: same path, via a symlink, or a hard link.

    Compared by device and inode for regular files and FIFOs (a character device may be both
    a run's input and its output: a terminal); a new output is compared by its resolved path.
    """
    ins: dict[tuple[int, int], str] = {}
    in_paths: dict[str, str] = {}
    for i in inputs:
        if i == STDIO:
            continue
        ident = _identity(i)
        if ident is not None and not (stat.S_ISREG(ident[2]) or stat.S_ISFIFO(ident[2])):
            continue
        if ident is not None:
            ins[(ident[0], ident[1])] = i
        with contextlib.suppress(OSError, RuntimeError, ValueError):
            in_paths[os.path.realpath(i)] = i
    for out in outputs:
        if out is None or out == STDIO:
            continue
        ident = _identity(out)
        hit = ins.get((ident[0], ident[1])) if ident is not None else None
        if hit is None:
            with contextlib.suppress(OSError, RuntimeError, ValueError):
                hit = in_paths.get(os.path.realpath(out))
        if hit is not None:
            raise OutputError(out, f"is the input {printable(hit)}; refusing to overwrite an input", errno.EEXIST)
