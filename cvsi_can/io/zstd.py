"""Zstandard-compressed logs (``drive.log.zst``): opened as a stream, decompressed on the fly.

Needs the ``zstandard`` package (installed with cvsi-can); without it, opening a ``.zst``
file is a clear error naming the file and the package, never a garbled read.
"""

from __future__ import annotations

import io
import os
from typing import BinaryIO

ZSTD_SUFFIX = ".zst"


def is_zstd(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a Zstandard file (by suffix)."""
    return os.fspath(path).lower().endswith(ZSTD_SUFFIX)


def open_zstd(path: str | os.PathLike[str]) -> BinaryIO:
    """A binary reader of the decompressed content of ``path`` (a ``.zst`` file).

    Multi-frame files (``zstd`` run on concatenated inputs, ``pzstd``) are read through.
    """
    name = os.fspath(path)
    try:
        import zstandard
    except ImportError:  # pragma: no cover - zstandard is a dependency
        raise OSError(f"{name}: reading .zst needs the 'zstandard' package (pip install zstandard)") from None
    raw = open(name, "rb")  # noqa: SIM115 - closed with the returned reader (closefd)
    try:
        reader = zstandard.ZstdDecompressor().stream_reader(raw, read_across_frames=True, closefd=True)
    except BaseException:
        raw.close()
        raise
    return io.BufferedReader(reader)
