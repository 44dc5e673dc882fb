"""The fleet datasets' schemas: ``logs``, ``events``, ``ticks``, ``errors`` (docs/fleet.md).

One definition per column — name, Arrow type, unit and meaning — from which the Arrow
schemas are built; docs/fleet.md lists the same columns (a test keeps the two in step).
Every Parquet file carries ``cvsi_can.dataset``, ``cvsi_can.schema_version`` and
``cvsi_can.version`` in its key-value metadata.  The version is bumped on any change a
reader could notice (a column renamed, retyped or re-meant); adding a column is a change too.

Partitioning (hive): ``DIR/NAME/vehicle=V/date=YYYY-MM-DD/HASH.parquet``; ``vehicle`` and
``date`` live in the directory names only (pyarrow, DuckDB and pandas read them back as
columns).  ``HASH`` is the log's content hash, so a log written twice is one file.
"""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa

# 2: logs.vch2_learned is filled from the online learner (cvsi_can.learner; null in version 1)
#    and logs.vch2_learned_sigma is new
SCHEMA_VERSION = 2

# CVSI classes as column-name parts: -1 → "m1"; "na" = not available (no class)
CLASS_KEYS: tuple[str, ...] = ("m1", "0", "1", "2", "3", "4", "5", "na")
REJECTION_REASONS: tuple[str, ...] = ("dlc", "crc", "counter", "sna", "range")

TS = pa.timestamp("us", tz="UTC")


@dataclass(frozen=True)
class Column:
    name: str
    type: pa.DataType
    unit: str
    doc: str


def class_key(cvsi: int | None) -> str:
    """The column-name part of a class (``None`` → ``"na"``)."""
    if cvsi is None:
        return "na"
    return "m1" if cvsi == -1 else str(cvsi)


_COMMON_TAIL = (
    Column("cvsi_can_version", pa.string(), "", "version of cvsi-can that wrote the row"),
    Column("schema_version", pa.int32(), "", f"this schema's version ({SCHEMA_VERSION})"),
)

LOGS: tuple[Column, ...] = (
    Column(
        "log_hash", pa.string(), "", "SHA-256 of the log file's bytes (as stored, e.g. compressed): the log's identity"
    ),
    Column("path", pa.string(), "", "the log's path as the job saw it"),
    Column("format", pa.string(), "", "candump, candump.gz, candump.zst, blf, asc, trc, mf4, ..."),
    Column("bytes", pa.int64(), "B", "size of the log file"),
    Column("profile", pa.string(), "", "the vehicle profile the log was replayed with"),
    Column("profile_source", pa.string(), "", "manifest, config (a manifest's config file) or matched (by CAN IDs)"),
    Column("config", pa.string(), "", "the manifest's config file, if any"),
    Column("start", TS, "", "the log's first frame (log clock, taken as UTC)"),
    Column("end", TS, "", "the log's last frame"),
    Column("duration_s", pa.float64(), "s", "first to last frame on the replay clock (a gap counts max-gap)"),
    Column("distance_m", pa.float64(), "m", "∑ speed · tick period over the ticks with a speed"),
    Column("frames", pa.int64(), "", "frames read"),
    Column("relevant_frames", pa.int64(), "", "frames with one of the profile's input IDs"),
    Column("ticks", pa.int64(), "", "monitor ticks"),
    Column("valid_pct", pa.float64(), "%", "share of the ticks with a class (CVSI_Status Valid = 1)"),
    *(
        Column(
            f"time_class_{k}_s",
            pa.float64(),
            "s",
            f"time with CVSI class {k.replace('m', '-')}" if k != "na" else "time with no class (not available)",
        )
        for k in CLASS_KEYS
    ),
    *(
        Column(
            f"distance_class_{k}_m",
            pa.float64(),
            "m",
            f"distance driven in CVSI class {k.replace('m', '-')}" if k != "na" else "distance driven with no class",
        )
        for k in CLASS_KEYS
    ),
    Column("unstable_episodes", pa.int64(), "", "events of kind 'unstable' (the alarms)"),
    Column("stale_episodes", pa.int64(), "", "events of kind 'stale'"),
    Column("implausible_episodes", pa.int64(), "", "events of kind 'implausible'"),
    Column("alarms_per_1000km", pa.float64(), "1/1000 km", "unstable episodes per 1,000 km; null below 1 m driven"),
    Column(
        "vch2_learned",
        pa.float64(),
        "m²/s²",
        "the online learner's vch² at the end of the log (1/K); null when it learned nothing",
    ),
    Column("vch2_learned_sigma", pa.float64(), "m²/s²", "its standard deviation (σ_K / K², first order)"),
    Column("stale_ticks", pa.int64(), "", "ticks with a stale input"),
    Column("invalid_ticks", pa.int64(), "", "ticks without a class"),
    *(
        Column(f"rejected_{r}", pa.int64(), "", f"input samples rejected by the decoder: {r}")
        for r in REJECTION_REASONS
    ),
    Column("rejected_other", pa.int64(), "", "input samples rejected by the decoder for any other reason"),
    Column("rejected_jump", pa.int64(), "", "input samples rejected by the core's rate-of-change check"),
    Column("bad_lines", pa.int64(), "", "malformed lines skipped (--skip-bad)"),
    Column("gaps", pa.int64(), "", "timestamp steps larger than max-gap"),
    Column("backwards", pa.int64(), "", "frames earlier than their predecessor"),
    Column("meta", pa.string(), "", "the manifest's other columns for this log, as a JSON object"),
    *_COMMON_TAIL,
)

EVENTS: tuple[Column, ...] = (
    Column("log_hash", pa.string(), "", "the log (logs.log_hash)"),
    Column("seq", pa.int32(), "", "the event's number within its log, in time order"),
    Column("kind", pa.string(), "", "unstable (a run of classes -1/4/5), stale or implausible (a run of such ticks)"),
    Column("start", TS, "", "first tick of the episode (log clock)"),
    Column("end", TS, "", "last tick of the episode"),
    Column("duration_s", pa.float64(), "s", "ticks in the episode / tick rate"),
    Column("ticks", pa.int64(), "", "ticks in the episode"),
    Column("cvsi", pa.int8(), "", "unstable: the most severe class in the run (5, then -1, then 4); else null"),
    Column("speed", pa.float64(), "m/s", "mean speed over the episode"),
    Column("steering_wheel_angle", pa.float64(), "rad", "steering wheel angle at its largest magnitude (signed)"),
    Column("yaw_rate", pa.float64(), "rad/s", "yaw rate at its largest magnitude (signed)"),
    Column("lateral_accel", pa.float64(), "m/s²", "lateral acceleration at its largest magnitude (signed)"),
    Column("vch2", pa.float64(), "m²/s²", "median measured vch² over the episode (null when never defined)"),
    Column("inputs", pa.string(), "", "stale/implausible: the inputs concerned, comma-separated"),
    Column("evidence", pa.string(), "", "what the episode rests on, in words (classes and tick counts, q, inputs)"),
    *_COMMON_TAIL,
)

TICKS: tuple[Column, ...] = (
    Column("log_hash", pa.string(), "", "the log (logs.log_hash)"),
    Column("time", pa.float64(), "s", "tick instant on the log's clock (the replay CSV's time)"),
    Column("speed", pa.float64(), "m/s", "vehicle speed (null when unknown)"),
    Column("steering_wheel_angle", pa.float64(), "rad", "steering wheel angle"),
    Column("yaw_rate", pa.float64(), "rad/s", "yaw rate"),
    Column("lateral_accel", pa.float64(), "m/s²", "lateral acceleration"),
    Column("vch2", pa.float64(), "m²/s²", "measured vch² (null when undefined)"),
    Column("cvsi", pa.int8(), "", "the class -1..5 (null when not valid)"),
    Column("valid", pa.bool_(), "", "the tick holds a class"),
    Column("sideslip_rate", pa.float64(), "rad/s", "kinematic sideslip rate β̇ = a_y/v − ψ̇ (null when unavailable)"),
    Column(
        "evidence", pa.int8(), "", "kinematic evidence: 0 unavailable, 1 none, 2 confirms, 3 strong, 4 contradicted"
    ),
)

ERRORS: tuple[Column, ...] = (
    Column("path", pa.string(), "", "the input that failed"),
    Column("log_hash", pa.string(), "", "its content hash (null when it could not be read)"),
    Column(
        "kind",
        pa.string(),
        "",
        "read (malformed content), profile (no or several profiles match), io, config, task (a worker died)",
    ),
    Column("file", pa.string(), "", "the file the message is about"),
    Column("line", pa.int64(), "", "the line in it (null when not line-based)"),
    Column("message", pa.string(), "", "FILE:LINE: what was expected — the same text the CLI prints"),
    *_COMMON_TAIL,
)

DATASETS: dict[str, tuple[Column, ...]] = {"logs": LOGS, "events": EVENTS, "ticks": TICKS, "errors": ERRORS}
PARTITION_COLUMNS = ("vehicle", "date")


def arrow_schema(name: str, *, docs: bool = False) -> pa.Schema:
    """The Arrow schema of dataset ``name`` (without the partition columns), with its metadata.

    ``docs``: each field also carries its ``unit`` and ``doc`` (not written to the files: in a
    one-row file they would be a third of its size; docs/fleet.md has them)."""
    from .. import __version__

    cols = DATASETS[name]
    fields = [pa.field(c.name, c.type, metadata={"unit": c.unit, "doc": c.doc} if docs else None) for c in cols]
    return pa.schema(
        fields,
        metadata={
            "cvsi_can.dataset": name,
            "cvsi_can.schema_version": str(SCHEMA_VERSION),
            "cvsi_can.version": __version__,
        },
    )


def table(name: str, rows: list[dict[str, object]]) -> pa.Table:
    """Rows (dicts keyed by column name; a missing key is null) as a table of dataset ``name``."""
    return columns_table(name, {c.name: [r.get(c.name) for r in rows] for c in DATASETS[name]}, len(rows))


def columns_table(name: str, data: dict[str, object], n: int) -> pa.Table:
    """Columns (lists or arrays keyed by column name) as a table of dataset ``name``; the
    version columns are filled in."""
    from .. import __version__

    cols = dict(data)
    if "schema_version" in (c.name for c in DATASETS[name]):
        cols["cvsi_can_version"] = [__version__] * n
        cols["schema_version"] = [SCHEMA_VERSION] * n
    schema = arrow_schema(name)
    return pa.table({c.name: cols.get(c.name, pa.nulls(n, c.type)) for c in DATASETS[name]}, schema=schema)
