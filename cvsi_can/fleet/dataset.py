"""The fleet output directory: atomic per-log Parquet files, what is done, reading back.

Layout (hive partitioning): ``DIR/NAME/vehicle=V/date=YYYY-MM-DD/ID.parquet`` for NAME in
``logs``, ``events``, ``ticks``, ``errors``; ``V`` percent-encoded where it is not a plain
file-name character; ``ID`` the log's content hash.  Each file is written to a hidden
``.ID.parquet.*.part`` beside it, fsynced and renamed, so a killed job leaves whole files
only (readers skip hidden files).  A log's ``logs`` file is written last: it is the mark that
the log is done, and a resumed job skips every log whose hash has one.
"""

from __future__ import annotations

import contextlib
import glob
import os
import tempfile
from urllib.parse import quote

import pyarrow as pa
import pyarrow.parquet as pq

from .schema import DATASETS

DATASET_NAMES = tuple(DATASETS)


def partition_dir(out: str, name: str, vehicle: str, date: str) -> str:
    return os.path.join(out, name, f"vehicle={quote(vehicle, safe='')}", f"date={date}")


def write_atomic(table: pa.Table, path: str, *, dictionary: bool = False) -> None:
    """Write ``table`` to ``path`` as Parquet: temp file, fsync, rename.

    ``dictionary``: dictionary-encode the columns (worth it for the many rows of ``ticks``;
    in a file of one or a few rows it only adds pages)."""
    d = os.path.dirname(path)
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".part", dir=d)
    try:
        with os.fdopen(fd, "wb") as fh:
            pq.write_table(table, fh, compression="zstd", use_dictionary=dictionary)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def remove_ids(out: str, name: str, file_id: str) -> None:
    """Remove ``ID.parquet`` from every partition of dataset ``name`` (e.g. a stale errors row)."""
    for p in glob.glob(os.path.join(glob.escape(out), name, "*", "*", f"{file_id}.parquet")):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(p)


def done_hashes(out: str) -> frozenset[str]:
    """Content hashes of the logs already in ``DIR/logs`` (their file names)."""
    pattern = os.path.join(glob.escape(out), "logs", "*", "*", "*.parquet")
    return frozenset(os.path.basename(p)[: -len(".parquet")] for p in glob.glob(pattern))


def read_dataset(out: str, name: str) -> pa.Table:
    """Dataset ``name`` of ``DIR`` as one table, with ``vehicle`` and ``date`` columns (empty
    table with the schema when nothing was written)."""
    import pyarrow.dataset as ds

    from .schema import arrow_schema

    root = os.path.join(out, name)
    part = ds.partitioning(pa.schema([("vehicle", pa.string()), ("date", pa.string())]), flavor="hive")
    schema = arrow_schema(name)
    full = schema.append(pa.field("vehicle", pa.string())).append(pa.field("date", pa.string()))
    if not os.path.isdir(root):
        return full.empty_table()
    return ds.dataset(root, format="parquet", partitioning=part, schema=full).to_table()
