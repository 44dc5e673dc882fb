"""Profile-driven CAN decoding and the CVSI_Status encoder (docs/method.md §7).

The vehicle profile (``[signals]``) names, per quantity, a DBC message and signal(s).  At
start-up each needed signal is compiled from the cantools database into a
:class:`SignalCodec`: the payload is read once as an integer (``int.from_bytes``) and every
raw value is a shift and a mask of it.  cantools is *not* called per frame.  Measured by
``python benchmarks/decode_speed.py`` on the RAV4 recording (2-core shared machine, one
run): :meth:`Decoder.decode` 5.5 µs per relevant frame, SI samples included, against 4.4 µs
for cantools ``decode_message`` (raw dict, no checks); half of ours is building the frozen
:class:`Sample` objects.  The same codec arithmetic runs unchanged on numpy ``uint64``
arrays: :meth:`Decoder.decode_arrays` (the vectorized replay path) takes 0.09 µs per frame,
about 50x faster than ``decode_message``.

Decoding converts to SI and to ISO 8855 signs here, once (docs/method.md §2).  A sample that cannot be
trusted is dropped and counted in :attr:`Decoder.rejections` under ``(quantity, reason)``:

``dlc``      payload length differs from the DBC message length
``crc``      the message has the profile's ``crc_signal`` and the CRC of docs/method.md §7 does not match
``counter``  the message has the profile's ``counter_signal`` and it did not advance by
             1..``signals.max_counter_jump`` (a repeat is a duplicated frame, a step back a
             reordered one); the first frame, and the first after a gap longer than
             ``loop.stale_factor`` cycle times, is accepted
``sna``      a raw value that is no measurement: one the DBC's value table (``VAL_``) names
             with a name of :data:`INVALID_VALUE_NAMES` (SNA, Fault, Init, NoDataExists, ...;
             case, spaces and underscores ignored), or one the profile lists in
             ``signals.<quantity>.invalid``
``quality``  the profile's ``signals.<quantity>.quality`` signal (same message) holds a raw
             value not in its ``ok`` list: the quantity is then delivered as a NaN sample,
             which the core reads as *implausible* (not stale, not an alarm) until a frame
             with a good quality value arrives
``range``    the physical value lies outside the DBC signal's ``[min|max]``
``decode``   the value is not finite (cannot happen with integer raw values; kept as a guard)

A message-level rejection (dlc, crc, counter) is counted once for every quantity the
message carries, so the counts read "how many yaw-rate samples were lost, and why".

Where the per-signal decode rules live (plain data, for anything that compiles a decode
plan from a :class:`Decoder`): the invalid raw values of a signal are
:attr:`SignalCodec.invalid` (unsigned raw ints: the value-table names of
:data:`INVALID_VALUE_NAMES` plus the profile's ``invalid`` list), read through
``_QuantityPlan.parts`` and, flattened, through ``_MessagePlan.simple``; a quantity's quality
rule is ``_QuantityPlan.quality`` (the quality signal's codec) and
``_QuantityPlan.quality_ok`` (accepted unsigned raw values); a quantity with a quality rule
always takes the general path (``_MessagePlan.general``).  Both rules are applied in
:meth:`Decoder._decode_general` / the ``simple`` loop of :meth:`Decoder.decode` and, the same
arithmetic on arrays, in :meth:`Decoder.decode_arrays`.

Cycle times: each message's ``GenMsgCycleTime`` is read at load; a needed message without one
is named in :attr:`Decoder.warnings` (and logged once) with the fallback used (staleness
after :data:`NO_CYCLE_TIME_TIMEOUT` s, then after ``loop.stale_factor`` × the cycle the core
measures, unless ``signals.<quantity>.timeout`` is set; the counter resynchronises after
1 s).  The interval between frames of each message is measured from traffic (median of the
last :data:`CYCLE_WINDOW` intervals): :meth:`Decoder.cycle_times` reports it beside the
DBC's, flagging a disagreement of more than 50 %.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import re
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from ..config import MAX_DBC_BYTES, Config, ConfigError, check_dbc_path, dbc_problem, read_regular_file
from ..crc import TABLE as _CRC_TABLE
from ..params import group_of
from ..status_pack import StatusPacker
from ..types import INPUT_GROUPS, Cvsi, EstimatorKind, Sample, TickOutput
from .outputs import printable

__all__ = [
    "CYCLE_WINDOW",
    "INVALID_VALUE_NAMES",
    "NO_CYCLE_TIME_TIMEOUT",
    "REASONS",
    "UNIT_FACTORS",
    "CycleTime",
    "Decoder",
    "Encoder",
    "SignalCodec",
    "check_output_id",
    "is_invalid_label",
    "load_dbc",
    "payload_words",
    "unit_factor",
]

REASONS: tuple[str, ...] = ("dlc", "crc", "counter", "sna", "quality", "range", "decode")

log = logging.getLogger(__name__)

# Value-table names (VAL_) that mark a raw value as no measurement, compared after lowering the
# case and dropping spaces, underscores, hyphens, dots and slashes ("Not available" =
# "not_available" = "NOTAVAILABLE").  Whole names only: "NoError" or "Init_Done" are not in it.
# docs/configuration.md lists them (tests/test_profile_robustness.py keeps the two equal).
INVALID_VALUE_NAMES: tuple[str, ...] = (
    "sna",
    "signalnotavailable",
    "notavailable",
    "na",
    "unavailable",
    "novalue",
    "nodata",
    "nodataexists",
    "invalid",
    "notvalid",
    "invalidvalue",
    "error",
    "err",
    "fault",
    "faulty",
    "failure",
    "failed",
    "defect",
    "init",
    "initializing",
    "initialising",
    "initvalue",
    "notinitialized",
    "notinitialised",
    "uninitialized",
    "uninitialised",
    "unknown",
    "undefined",
    "fehler",
    "ungueltig",
    "ungültig",
    "nichtverfuegbar",
    "nichtverfügbar",
)
_INVALID_NAMES = frozenset(INVALID_VALUE_NAMES)
_LABEL_NOISE = re.compile(r"[\s_\-./]+")

# staleness timeout (s) of an input whose DBC message has no cycle time (the core's DEFAULT_TIMEOUT)
NO_CYCLE_TIME_TIMEOUT = 0.5
# frame intervals per message kept for the measured cycle time (their median)
CYCLE_WINDOW = 64
_CYCLE_MIN_INTERVALS = 8  # fewer than this: not measured yet
CYCLE_DISAGREEMENT = 0.5  # |measured - DBC| / DBC beyond this is reported


def is_invalid_label(label: object) -> bool:
    """Whether a value-table name marks its raw value as no measurement (:data:`INVALID_VALUE_NAMES`)."""
    return _LABEL_NOISE.sub("", str(label)).lower() in _INVALID_NAMES


_EXT = 1 << 31
# Returned for every frame that yields nothing; callers must not mutate it.
_EMPTY: list[Sample] = []

_DEG = math.pi / 180.0
# Multiplier from the bus unit to SI, per quantity family; ``None`` = needs the tyre radius.
UNIT_FACTORS: dict[str, dict[str, float | None]] = {
    "steering_wheel_angle": {"deg": _DEG, "rad": 1.0},
    "wheel_speed": {"km/h": 1.0 / 3.6, "m/s": 1.0, "mph": 0.44704, "rad/s": None, "rpm": None},
    "yaw_rate": {"deg/s": _DEG, "rad/s": 1.0},
    "lateral_accel": {"m/s^2": 1.0, "g": 9.80665},
}


def unit_factor(quantity: str, unit: str, tyre_radius: float) -> float:
    """Factor turning a bus value in ``unit`` into SI for ``quantity`` (m/s for wheel speeds)."""
    table = UNIT_FACTORS[group_of(quantity)]
    if unit not in table:
        raise ConfigError(f"got {unit!r}; expected one of {', '.join(table)}", key=f"signals.{quantity}.unit")
    factor = table[unit]
    if factor is not None:
        return factor
    # wheel angular speed: v = ω r
    return tyre_radius if unit == "rad/s" else tyre_radius * 2.0 * math.pi / 60.0


# --------------------------------------------------------------------------- codecs


@dataclass(frozen=True, slots=True)
class SignalCodec:
    """One DBC signal compiled to shift-and-mask arithmetic on the payload read as an integer.

    ``byteorder`` says which integer: ``int.from_bytes(payload, byteorder)`` (or the
    same-endian numpy ``uint64`` view, :func:`payload_words`).  Every method works on a
    Python ``int`` and, elementwise, on a numpy unsigned array.

    The signed raw value is ``(raw ^ sign_bit) - sign_bit``; the methods keep the
    non-negative ``raw ^ sign_bit`` ("biased raw") so that unsigned numpy arrays never wrap.
    """

    name: str
    byteorder: Literal["little", "big"]
    shift: int
    length: int
    mask: int
    sign_bit: int  # 0 when unsigned
    scale: float
    offset: float  # DBC offset
    biased_offset: float  # offset - sign_bit * scale: physical = biased_raw * scale + biased_offset
    biased_min: int  # inclusive bounds of the biased raw value from the DBC [min|max]
    biased_max: int
    minimum: float | None
    maximum: float | None
    sna: frozenset[int] = field(default_factory=frozenset)  # unsigned raw values named SNA (the Encoder's)
    message_length: int = 8
    # unsigned raw values that are no measurement (decoding): value-table names of
    # INVALID_VALUE_NAMES (SNA included) and the profile's ``invalid`` list
    invalid: frozenset[int] = field(default_factory=frozenset)

    @classmethod
    def from_cantools(
        cls, signal: Any, message_length: int, *, where: str = "", invalid: Sequence[int] = ()
    ) -> SignalCodec:
        """Compile a ``cantools`` signal of a message ``message_length`` bytes long.

        ``invalid``: raw values (signed or unsigned, as the user wrote them) that are no
        measurement beside the value-table names; each must fit the field (ConfigError on ``where``).
        """
        name = signal.name
        if signal.is_float:
            raise ConfigError(f"signal {name} is an IEEE float; only integer signals are supported", key=where)
        length = int(signal.length)
        bits = 8 * message_length
        start = int(signal.start)
        if signal.byte_order == "little_endian":
            byteorder: Literal["little", "big"] = "little"
            shift = start
        else:
            byteorder = "big"
            # DBC Motorola start bit = the MSB, numbered bit 7..0 within byte 0, 15..8 within byte 1, ...
            msb = (message_length - 1 - start // 8) * 8 + start % 8
            shift = msb - length + 1
        if shift < 0 or shift + length > bits:
            raise ConfigError(
                f"signal {name} ({start}|{length}) does not fit in a {message_length}-byte message", key=where
            )
        mask = (1 << length) - 1
        sign_bit = 1 << (length - 1) if signal.is_signed else 0
        scale = float(signal.scale)
        offset = float(signal.offset)
        if scale == 0.0:
            raise ConfigError(f"signal {name} has scale 0", key=where)
        minimum = None if signal.minimum is None else float(signal.minimum)
        maximum = None if signal.maximum is None else float(signal.maximum)
        if minimum is not None and maximum is not None and minimum == maximum == 0.0:
            minimum = maximum = None  # [0|0] is DBC editors' "no range given"
        lo_raw, hi_raw = -sign_bit, mask - sign_bit  # signed-raw extent of the field
        bounds: list[int | None] = []
        for phys, is_lo in ((minimum, True), (maximum, False)):
            if phys is None:
                bounds.append(None)
                continue
            r = (phys - offset) / scale
            # tolerate the decimal rounding of [min|max]: 780 at scale 0.1 must admit raw 7800
            eps = 1e-6 * max(1.0, abs(r))
            bounds.append(math.ceil(r - eps) if (is_lo == (scale > 0)) else math.floor(r + eps))
        r_lo, r_hi = bounds if scale > 0 else bounds[::-1]
        lo = lo_raw if r_lo is None else max(lo_raw, r_lo)
        hi = hi_raw if r_hi is None else min(hi_raw, r_hi)
        sna: set[int] = set()
        bad: set[int] = set()
        for raw_value, label in (signal.choices or {}).items():
            if str(label).strip().lower() == "sna":
                sna.add(int(raw_value) & mask)
            if is_invalid_label(label):
                bad.add(int(raw_value) & mask)
        for r in invalid:
            if not (-sign_bit if sign_bit else 0) <= r <= mask:
                lo_s = -sign_bit if sign_bit else 0
                raise ConfigError(
                    f"raw value {r} does not fit signal {name} ({length} bits"
                    f"{', signed' if sign_bit else ''}: {lo_s}..{mask})",
                    key=where.replace(".signal", ".invalid") if where.endswith(".signal") else where,
                )
            bad.add(r & mask)
        return cls(
            name=name,
            byteorder=byteorder,
            shift=shift,
            length=length,
            mask=mask,
            sign_bit=sign_bit,
            scale=scale,
            offset=offset,
            biased_offset=offset - sign_bit * scale,
            biased_min=lo + sign_bit,
            biased_max=hi + sign_bit,
            minimum=minimum,
            maximum=maximum,
            sna=frozenset(sna),
            message_length=message_length,
            invalid=frozenset(bad),
        )

    # -- decoding (int or numpy array) -------------------------------------------------
    def raw(self, word: Any) -> Any:
        """Unsigned raw field value."""
        return (word >> self.shift) & self.mask

    def signed_raw(self, word: Any) -> Any:
        """Raw value with the DBC's signedness (use on Python ints or signed numpy arrays)."""
        return ((word >> self.shift) & self.mask ^ self.sign_bit) - self.sign_bit

    def physical(self, raw: Any) -> Any:
        """Physical value (DBC units) of an unsigned raw value."""
        return (raw ^ self.sign_bit) * self.scale + self.biased_offset

    def decode(self, word: Any) -> Any:
        return self.physical(self.raw(word))

    def in_range(self, raw: Any) -> Any:
        """Raw value within the DBC [min|max] (exact integer comparison)."""
        b = raw ^ self.sign_bit
        return (b >= self.biased_min) & (b <= self.biased_max)

    def is_sna(self, raw: Any) -> Any:
        if isinstance(raw, int):
            return raw in self.sna
        out = np.zeros(np.shape(raw), dtype=bool)
        for v in self.sna:
            out |= raw == v
        return out

    def is_invalid(self, raw: Any) -> Any:
        """Raw value is no measurement (:attr:`invalid`); int or numpy array."""
        if isinstance(raw, int):
            return raw in self.invalid
        out = np.zeros(np.shape(raw), dtype=bool)
        for v in self.invalid:
            out |= raw == v
        return out

    # -- encoding (int only) ------------------------------------------------------------
    def raw_from_physical(self, value: float) -> int:
        """Unsigned raw value nearest to ``value``, saturated to the DBC range and the field."""
        r = round((value - self.offset) / self.scale)
        b = min(max(r + self.sign_bit, self.biased_min), self.biased_max)
        return (b ^ self.sign_bit) & self.mask

    def insert(self, word: int, raw: int) -> int:
        """``word`` with this field set to the unsigned ``raw``."""
        return (word & ~(self.mask << self.shift)) | ((raw & self.mask) << self.shift)


def payload_words(payloads: np.ndarray, byteorder: Literal["little", "big"]) -> np.ndarray:
    """(N, L) uint8 payloads, L <= 8, as the N integers the codecs read (numpy uint64).

    Equivalent to ``int.from_bytes(row, byteorder)`` for every row.
    """
    p = np.ascontiguousarray(payloads, dtype=np.uint8)
    if p.ndim != 2 or p.shape[1] > 8:
        raise ValueError(f"expected an (N, L<=8) uint8 array, got shape {p.shape}")
    n, length = p.shape
    if byteorder == "little":
        padded = np.zeros((n, 8), dtype=np.uint8)
        padded[:, :length] = p
        return padded.view("<u8").reshape(n).astype(np.uint64)
    padded = np.zeros((n, 8), dtype=np.uint8)
    padded[:, 8 - length :] = p
    return padded.view(">u8").reshape(n).astype(np.uint64)


# --------------------------------------------------------------------------- DBC loading


_DBC_CACHE: collections.OrderedDict[tuple[str, int, int, int, int], Any] = collections.OrderedDict()
_DBC_CACHE_SIZE = 32
_SYNTAX_PLACE = re.compile(r"line (\d+), column (\d+)")


def _parse_error(exc: Exception) -> str:
    """What is wrong with a DBC, without echoing its content.

    cantools' syntax errors quote the text around the fault (pointed at /proc/self/environ
    that printed the environment): only the line and column are kept.  Errors past the
    syntax (a message or signal that makes no sense) name DBC objects and are kept, escaped
    and shortened.
    """
    text = str(exc)
    m = _SYNTAX_PLACE.search(text)
    if "Invalid syntax" in text or "ParseError" in type(exc).__name__ or m is not None:
        return f"not a valid DBC: syntax error at line {m.group(1)}, column {m.group(2)}" if m else "not a valid DBC"
    detail = text.split('DBC: "', 1)[1].split('"', 1)[0] if 'DBC: "' in text else text
    detail = printable(detail)
    return f"not a valid DBC: {detail[:157] + '...' if len(detail) > 160 else detail}"


def load_dbc(path: str | Path, *, key: str = "signals.dbc") -> Any:
    """The cantools database of ``path``, cached per file version; ConfigError if unusable.

    The file must be a regular file of at most :data:`~cvsi_can.config.MAX_DBC_BYTES` (which
    bounds the parse time); it is read once, bounded and non-blocking
    (:func:`~cvsi_can.config.read_regular_file`), and parsed from memory.
    """
    p = str(path)
    check_dbc_path(p, key)
    st = os.stat(p)
    ident = (os.path.realpath(p), st.st_dev, st.st_ino, st.st_mtime_ns, st.st_size)
    db = _DBC_CACHE.get(ident)
    if db is not None:
        _DBC_CACHE.move_to_end(ident)
        return db
    data, fst, why = read_regular_file(p, MAX_DBC_BYTES)
    if data is None or fst is None:
        raise ConfigError(dbc_problem(p, why or ""), key=key)
    # cantools' own default for DBC files; undefined cp1252 bytes do not stop a parse
    text = data.decode("cp1252", errors="replace")
    try:
        # imported here, not at the top: cantools imports python-can, asammdf and pandas (0.4 s), which
        # a replay whose plans are cached (io/plan.py) never needs
        import cantools

        db = cantools.database.load_string(text, database_format="dbc", strict=False)
    except Exception as exc:  # cantools raises several parser error types
        raise ConfigError(_parse_error(exc), key=key, file=printable(p)) from None
    ident = (ident[0], fst.st_dev, fst.st_ino, fst.st_mtime_ns, fst.st_size)
    _DBC_CACHE[ident] = db
    while len(_DBC_CACHE) > _DBC_CACHE_SIZE:
        _DBC_CACHE.popitem(last=False)
    return db


def check_output_id(config: Config) -> None:
    """Every frame the monitor sends must be on an ID no message of an input DBC uses:
    ``output.can_id`` (or, when it is -1, the output message's own ID) for CVSI_Status, and
    the output DBC's CVSI_Diag ID (io/diag.py; only when that DBC has the message).  The
    monitor would decode its own output as an input (with ``receive_own_messages`` the daemon
    ate 1,244 of 1,252 of its own ticks), or share an ID with another ECU's frame.  ConfigError
    naming both messages and the file, with a free ID to use instead; the key is
    ``output.can_id`` for CVSI_Status, ``output.dbc`` for CVSI_Diag (its ID is the DBC's)."""
    from .diag import DIAG_MESSAGE  # (io/diag.py imports this module)

    out = config.output
    out_db = load_dbc(out.dbc, key="output.dbc")
    out_msg = _get_message(out_db, out.message, key="output.message", dbc_path=out.dbc)
    can_id = out.can_id if out.can_id >= 0 else int(out_msg.frame_id)
    ext = bool(out_msg.is_extended_frame) or can_id > 0x7FF
    origin = f"{can_id:#x}" if out.can_id >= 0 else f"{can_id:#x} (the ID of {out_msg.name}; can_id = -1)"
    # (name, ID, extended, how the ID was chosen, config key, how to move it) of every frame sent
    sent = [(out_msg.name, can_id, ext, origin, "output.can_id", "output.can_id = ")]
    try:
        diag_msg = out_db.get_message_by_name(DIAG_MESSAGE)
    except KeyError:
        diag_msg = None  # not sent (io/diag.py)
    if diag_msg is not None and diag_msg.name != out_msg.name:
        diag_id = int(diag_msg.frame_id)
        diag_ext = bool(diag_msg.is_extended_frame) or diag_id > 0x7FF
        where = f"{diag_id:#x} (the ID of {DIAG_MESSAGE} in output DBC {printable(out.dbc)})"
        if (diag_id, diag_ext) == (can_id, ext):
            raise ConfigError(
                f"output.can_id {can_id:#x} is the ID of {DIAG_MESSAGE} in output DBC {printable(out.dbc)}; "
                f"the monitor's {out_msg.name} and {DIAG_MESSAGE} would share one ID: choose another output.can_id",
                key="output.can_id",
            )
        sent.append((DIAG_MESSAGE, diag_id, diag_ext, where, "output.dbc", f"{DIAG_MESSAGE} on "))
    sig = config.signals
    input_paths = sorted({s.dbc or sig.dbc for s in sig.sources.values()})
    input_dbcs = [load_dbc(path, key="signals.dbc") for path in input_paths]
    # a free ID to suggest: none of the input DBCs' nor the output DBC's (the monitor's other frames)
    used = {(int(m.frame_id), bool(m.is_extended_frame)) for db in (*input_dbcs, out_db) for m in db.messages}
    used |= {(i, x) for _, i, x, *_ in sent}
    own = {name for name, *_ in sent}
    for name, fid, fext, where, key, move in sent:
        free = next((i for i in range(fid + 1, 0x800 if not fext else 1 << 29) if (i, fext) not in used), None)
        if free is None:
            hint = ""
        elif key == "output.can_id":
            hint = f" (e.g. {move}{free:#x}, free in the input and output DBCs)"
        else:
            hint = (
                f" (e.g. {move}{free:#x}, free in the input and output DBCs: a copy of {printable(out.dbc)} "
                f"with {DIAG_MESSAGE} there, named in output.dbc)"
            )
        for q, src in sig.sources.items():  # the profile's own input messages: always a conflict
            path = src.dbc or sig.dbc
            msg = _get_message(
                load_dbc(path, key="signals.dbc"), src.message, key=f"signals.{q}.message", dbc_path=path
            )
            if int(msg.frame_id) == fid and bool(msg.is_extended_frame) == fext:
                raise ConfigError(
                    f"{where} is the ID of message {msg.name}, the input signals.{q} is read from; the monitor "
                    f"would read its own {name} as an input: choose an ID no input message uses{hint}",
                    key=key,
                )
        for path, db in zip(input_paths, input_dbcs, strict=True):
            for msg in db.messages:
                # any other message of an input DBC on that ID is another ECU's frame on the same bus;
                # the monitor's own messages, defined beside the inputs (dbc/cvsi.dbc), are not
                if msg.name not in own and int(msg.frame_id) == fid and bool(msg.is_extended_frame) == fext:
                    raise ConfigError(
                        f"{where} is the ID of message {msg.name} in input DBC {printable(path)}; the monitor's "
                        f"{name} and that ECU's {msg.name} would share one ID (a daemon --record replayed "
                        f"with --ticks-from-log could not tell them apart): choose an ID no message of the input "
                        f"DBC uses{hint}",
                        key=key,
                    )


def _get_message(db: Any, name: str, *, key: str, dbc_path: str) -> Any:
    try:
        return db.get_message_by_name(name)
    except KeyError:
        names = sorted(m.name for m in db.messages)
        shown = ", ".join(names[:20]) + (" ..." if len(names) > 20 else "")
        raise ConfigError(f"no message {name!r} in {dbc_path}; it has {shown}", key=key) from None


def _get_signal(message: Any, name: str, *, key: str, dbc_path: str) -> Any:
    for s in message.signals:
        if s.name == name:
            return s
    shown = ", ".join(s.name for s in message.signals)
    raise ConfigError(f"no signal {name!r} in message {message.name} of {dbc_path}; it has {shown}", key=key)


def _has_signal(message: Any, name: str) -> bool:
    return bool(name) and any(s.name == name for s in message.signals)


# --------------------------------------------------------------------------- decoder


@dataclass(frozen=True, slots=True)
class _Mux:
    codec: SignalCodec
    big: bool
    values: frozenset[int]


@dataclass(frozen=True, slots=True)
class _Part:
    """One summand of a quantity: a codec and which payload integer it reads."""

    codec: SignalCodec
    big: bool


@dataclass(frozen=True, slots=True)
class _QuantityPlan:
    quantity: str
    parts: tuple[_Part, ...]
    sign_part: _Part | None
    sign_negative_raw: int
    factor: float  # unit conversion x profile sign
    mux: _Mux | None
    quality: _Part | None = None  # signals.<q>.quality.signal
    quality_ok: frozenset[int] = frozenset()  # its accepted unsigned raw values


@dataclass(slots=True)
class _MessagePlan:
    name: str
    dbc: str
    frame_id: int
    extended: bool
    length: int
    cycle_time: float | None
    need_little: bool
    need_big: bool
    crc_data_id: int  # -1 = no CRC check
    counter: _Part | None
    counter_gap: float
    quantities: list[_QuantityPlan]
    names: tuple[str, ...]  # quantity names, for message-level rejections
    # single-signal quantities flattened for the hot loop:
    # (quantity, reads_big_word, shift, mask, invalid, sign_bit, biased_min, biased_max, k, c0),
    # SI value = biased*k + c0
    simple: tuple[tuple[str, bool, int, int, frozenset[int], int, int, int, float, float], ...] = ()
    general: tuple[_QuantityPlan, ...] = ()
    last_counter: int = -1
    last_time: float = -math.inf
    # measured cycle time: arrival of the last frame on this ID, the last CYCLE_WINDOW intervals
    seen_last: float = -math.inf
    intervals: collections.deque[float] = field(default_factory=lambda: collections.deque(maxlen=CYCLE_WINDOW))
    timeout_set: bool = False  # every quantity of the message has its own signals.<q>.timeout


@dataclass(frozen=True)
class CycleTime:
    """One needed message's cycle time: the DBC's (``GenMsgCycleTime``) and the one measured from traffic."""

    message: str
    dbc: str
    quantities: tuple[str, ...]
    dbc_cycle: float | None  # s
    measured: float | None  # s; None until CYCLE_WINDOW / 8 intervals were seen

    @property
    def disagrees(self) -> bool:
        """Measured and DBC cycle time differ by more than :data:`CYCLE_DISAGREEMENT` (50 %)."""
        m, d = self.measured, self.dbc_cycle
        return m is not None and d is not None and abs(m - d) > CYCLE_DISAGREEMENT * d

    def describe(self) -> str:
        """``WheelSpeeds 20.1/20 ms`` (measured/DBC), with a warning when they disagree."""
        m = "?" if self.measured is None else f"{self.measured * 1000:.4g}"
        d = "none" if self.dbc_cycle is None else f"{self.dbc_cycle * 1000:g}"
        text = f"{self.message} {m}/{d} ms"
        if self.disagrees:
            text += " (WARNING: measured and DBC cycle time differ by more than 50 %)"
        return text


class Decoder:
    """Decodes the profile's input frames to SI, ISO 8855 :class:`Sample` s (see module doc).

    :attr:`warnings`: what the profile leaves to a fallback (a needed message without a
    cycle time), one line each, also logged at load.  :attr:`quality_bad`: quantity -> the
    raw value of its quality signal, for every quantity whose latest frame said "not usable".
    """

    _warned: ClassVar[set[str]] = set()  # logged once per process (a fleet builds many decoders)

    def __init__(self, config: Config) -> None:
        self.config = config
        self.rejections: collections.Counter[tuple[str, str]] = collections.Counter()
        self.quality_bad: dict[str, int] = {}
        self.warnings: list[str] = []
        sig = config.signals
        plans: dict[tuple[str, str], _MessagePlan] = {}
        quantity_messages: dict[str, _MessagePlan] = {}
        message_checks: dict[str, tuple[str, tuple[str, str]]] = {}
        for q, src in sig.sources.items():
            key = f"signals.{q}"
            dbc_path = src.dbc or sig.dbc
            db = load_dbc(dbc_path, key=f"{key}.dbc" if src.dbc else "signals.dbc")
            msg = _get_message(db, src.message, key=f"{key}.message", dbc_path=dbc_path)
            checks = (src.counter_signal or sig.counter_signal, src.crc_signal or sig.crc_signal)
            plan = plans.get((dbc_path, msg.name))
            if plan is None:
                plan = self._message_plan(msg, dbc_path, key, *checks)
                plans[(dbc_path, msg.name)] = plan
                message_checks[msg.name] = (q, checks)
            elif message_checks[msg.name][1] != checks:
                first = message_checks[msg.name][0]
                raise ConfigError(
                    f"message {msg.name} is shared with signals.{first}, which names counter/CRC signals "
                    f"{message_checks[msg.name][1]}, not {checks}",
                    key=f"{key}.counter_signal",
                )
            parts = tuple(
                self._part(
                    msg, _get_signal(msg, s, key=f"{key}.signal", dbc_path=dbc_path), f"{key}.signal", src.invalid
                )
                for s in src.signal
            )
            sign_part = None
            if src.sign_signal:
                sign_sig = _get_signal(msg, src.sign_signal, key=f"{key}.sign_signal", dbc_path=dbc_path)
                sign_part = self._part(msg, sign_sig, f"{key}.sign_signal")
            mux = self._mux(msg, [_get_signal(msg, s, key=f"{key}.signal", dbc_path=dbc_path) for s in src.signal], key)
            factor = src.sign * unit_factor(q, src.unit, config.vehicle.tyre_radius)
            quality, quality_ok = None, frozenset[int]()
            if src.quality.signal:
                qkey = f"{key}.quality.signal"
                quality = self._part(msg, _get_signal(msg, src.quality.signal, key=qkey, dbc_path=dbc_path), qkey)
                wide = [v for v in src.quality.ok if v > quality.codec.mask]
                if wide:
                    raise ConfigError(
                        f"raw value {wide[0]} does not fit quality signal {src.quality.signal} "
                        f"({quality.codec.length} bits: 0..{quality.codec.mask})",
                        key=f"{key}.quality.ok",
                    )
                quality_ok = frozenset(src.quality.ok)
            plan.quantities.append(
                _QuantityPlan(q, parts, sign_part, src.sign_negative_value, factor, mux, quality, quality_ok)
            )
            quantity_messages[q] = plan
        by_id: dict[int, _MessagePlan] = {}
        for plan in plans.values():
            plan.names = tuple(qp.quantity for qp in plan.quantities)
            plan.timeout_set = all(sig.sources[qp.quantity].timeout > 0.0 for qp in plan.quantities)
            bigs = [
                pt.big
                for qp in plan.quantities
                for pt in (*qp.parts, qp.sign_part, qp.mux, qp.quality)
                if pt is not None
            ]
            if plan.counter is not None:
                bigs.append(plan.counter.big)
            plan.need_little = not all(bigs)
            plan.need_big = any(bigs)
            simple = []
            general = []
            for qp in plan.quantities:
                if len(qp.parts) == 1 and qp.sign_part is None and qp.mux is None and qp.quality is None:
                    part = qp.parts[0]
                    c = part.codec
                    k = c.scale * qp.factor
                    c0 = c.biased_offset * qp.factor
                    if not math.isfinite(abs(k) * (c.mask + 1) + abs(c0)):
                        raise ConfigError(f"signal {c.name}: scale/offset overflow", key=f"signals.{qp.quantity}")
                    bounds = (c.sign_bit, c.biased_min, c.biased_max)
                    simple.append((qp.quantity, part.big, c.shift, c.mask, c.invalid, *bounds, k, c0))
                else:
                    general.append(qp)
            plan.simple = tuple(simple)
            plan.general = tuple(general)
            id_key = plan.frame_id | _EXT if plan.extended else plan.frame_id
            other = by_id.get(id_key)
            if other is not None:
                raise ConfigError(
                    f"messages {other.name} ({other.dbc}) and {plan.name} ({plan.dbc}) share CAN ID "
                    f"0x{plan.frame_id:X}; one frame ID can carry only one message",
                    key="signals",
                )
            by_id[id_key] = plan
        self._plans = by_id
        self._max_jump = self.config.signals.max_counter_jump
        self._by_quantity = quantity_messages
        self.frame_ids: frozenset[int] = frozenset(p.frame_id for p in by_id.values())
        self._warn_cycle_times()

    # -- construction -----------------------------------------------------------------
    def _part(self, msg: Any, signal: Any, key: str, invalid: Sequence[int] = ()) -> _Part:
        codec = SignalCodec.from_cantools(signal, msg.length, where=key, invalid=invalid)
        return _Part(codec, codec.byteorder == "big")

    def _warn_cycle_times(self) -> None:
        """One warning per needed message without a cycle time whose staleness falls back."""
        for plan in sorted(self._plans.values(), key=lambda p: p.frame_id):
            if plan.cycle_time is not None or plan.timeout_set:
                continue
            keys = ", ".join(f"signals.{q}.timeout" for q in plan.names)
            text = (
                f"message {plan.name} (0x{plan.frame_id:X}, {', '.join(plan.names)}) has no cycle time "
                f"(GenMsgCycleTime) in {printable(plan.dbc)}: its inputs go stale after the fallback "
                f"{NO_CYCLE_TIME_TIMEOUT:g} s until its cycle is measured from the traffic, then after "
                f"loop.stale_factor x the measured cycle (and no second sender on its ID is detected); "
                f"set {keys} (loop.stale_factor x its cycle time), or add the cycle time to the DBC"
            )
            self.warnings.append(text)
        self.log_warnings()

    def log_warnings(self) -> None:
        """Log each of :attr:`warnings` once per process (also for a decoder restored from a cache)."""
        for text in self.warnings:
            if text not in Decoder._warned:
                Decoder._warned.add(text)
                log.warning("%s", text)

    def _mux(self, msg: Any, signals: Sequence[Any], key: str) -> _Mux | None:
        muxed = [s for s in signals if s.multiplexer_ids]
        if not muxed:
            return None
        ids = {tuple(s.multiplexer_ids) for s in muxed}
        names = {s.multiplexer_signal for s in muxed}
        if len(ids) > 1 or len(names) > 1 or len(muxed) != len(signals):
            raise ConfigError(
                "the signals summed for one quantity must share one multiplexer value", key=f"{key}.signal"
            )
        mux_signal = _get_signal(msg, next(iter(names)), key=f"{key}.signal", dbc_path="")
        part = self._part(msg, mux_signal, f"{key}.signal")
        return _Mux(part.codec, part.big, frozenset(next(iter(ids))))

    def _message_plan(self, msg: Any, dbc_path: str, key: str, counter_name: str, crc_name: str) -> _MessagePlan:
        cycle = float(msg.cycle_time) / 1000.0 if msg.cycle_time else None
        crc_data_id = -1
        if _has_signal(msg, crc_name):
            crc = _get_signal(msg, crc_name, key="signals.crc_signal", dbc_path=dbc_path)
            if crc.byte_order != "little_endian" or crc.start != 0 or crc.length != 8 or msg.length < 2:
                raise ConfigError(
                    f"{msg.name}.{crc.name} must be byte 0 (0|8@1+) for the CRC of docs/method.md §7; "
                    'set signals.crc_signal to another name (or "") to skip the check',
                    key="signals.crc_signal",
                )
            crc_data_id = int(msg.frame_id) & 0xFFFF
        counter = None
        if _has_signal(msg, counter_name):
            counter_sig = _get_signal(msg, counter_name, key="signals.counter_signal", dbc_path=dbc_path)
            counter = self._part(msg, counter_sig, "signals.counter_signal")
        # after this long without the message the sender may have restarted: resynchronise
        gap = self.config.loop.stale_factor * cycle if cycle else 1.0
        return _MessagePlan(
            name=msg.name,
            dbc=dbc_path,
            frame_id=int(msg.frame_id),
            extended=bool(msg.is_extended_frame),
            length=int(msg.length),
            cycle_time=cycle,
            need_little=False,
            need_big=False,
            crc_data_id=crc_data_id,
            counter=counter,
            counter_gap=gap,
            quantities=[],
            names=(),
        )

    # -- queries --------------------------------------------------------------------------
    def can_filters(self) -> list[dict[str, Any]]:
        """python-can ``can_filters`` admitting exactly the profile's frame IDs."""
        return [
            {"can_id": p.frame_id, "can_mask": 0x1FFFFFFF if p.extended else 0x7FF, "extended": p.extended}
            for p in sorted(self._plans.values(), key=lambda p: (p.extended, p.frame_id))
        ]

    def cycle_time(self, quantity: str) -> float | None:
        """Cycle time in s of the message carrying ``quantity`` (DBC GenMsgCycleTime), if known."""
        plan = self._by_quantity.get(quantity)
        return None if plan is None else plan.cycle_time

    def cycle_times(self) -> list[CycleTime]:
        """Per needed message, in CAN-ID order: DBC and measured cycle time (see :class:`CycleTime`)."""
        out = []
        for p in sorted(self._plans.values(), key=lambda p: (p.extended, p.frame_id)):
            iv = p.intervals
            measured = statistics.median(iv) if len(iv) >= _CYCLE_MIN_INTERVALS else None
            out.append(CycleTime(p.name, p.dbc, p.names, p.cycle_time, measured))
        return out

    def input_decoding(self) -> dict[str, tuple[Any, ...]]:
        """Per input, what its held values mean: the message (name, DBC, ID, length) and how the
        quantity is read from it (signal codecs, unit factor, sign, invalid values, quality).
        Equal for two decoders = a value held by one means the same in the other (a reload)."""
        found: dict[str, tuple[Any, ...]] = {}
        for q, plan in self._by_quantity.items():
            qplan = next(p for p in plan.quantities if p.quantity == q)
            found[q] = (plan.name, plan.dbc, plan.frame_id, plan.extended, plan.length, qplan)
        return found

    def adopt_cycle_times(self, old: Decoder) -> None:
        """The intervals ``old`` measured for each message this decoder reads too (a reload)."""
        theirs_by_key = {(p.name, p.dbc): p for p in old._plans.values()}
        for p in self._plans.values():
            o = theirs_by_key.get((p.name, p.dbc))
            if o is not None:
                p.intervals.clear()
                p.intervals.extend(o.intervals)
                p.seen_last = o.seen_last

    def message_of(self, quantity: str) -> str | None:
        plan = self._by_quantity.get(quantity)
        return None if plan is None else plan.name

    @property
    def quantities(self) -> tuple[str, ...]:
        return tuple(self._by_quantity)

    def reset(self) -> None:
        """Forget the counter history (e.g. between replayed files); keeps the rejection counts."""
        for p in self._plans.values():
            p.last_counter = -1
            p.last_time = -math.inf
            p.seen_last = -math.inf  # the next file's first frame is no interval of this one
        self.quality_bad.clear()

    # -- hot path -----------------------------------------------------------------------
    def _reject(self, plan: _MessagePlan, reason: str) -> list[Sample]:
        rej = self.rejections
        for name in plan.names:
            rej[(name, reason)] += 1
        return _EMPTY

    def decode(self, timestamp: float, arbitration_id: int, data: bytes, is_extended_id: bool = False) -> list[Sample]:
        """Samples carried by one data frame; ``[]`` (shared, do not mutate) for unknown IDs or rejections."""
        plan = self._plans.get(arbitration_id | _EXT if is_extended_id else arbitration_id)
        if plan is None:
            return _EMPTY
        seen = plan.seen_last
        plan.seen_last = timestamp
        if seen != -math.inf:
            plan.intervals.append(timestamp - seen)
        if len(data) != plan.length:
            return self._reject(plan, "dlc")
        if plan.crc_data_id >= 0:
            crc = 0xFF
            table = _CRC_TABLE
            crc = table[crc ^ (plan.crc_data_id & 0xFF)]
            crc = table[crc ^ (plan.crc_data_id >> 8)]
            for b in data[1:8]:
                crc = table[crc ^ b]
            if crc ^ 0xFF != data[0]:
                return self._reject(plan, "crc")
        little = int.from_bytes(data, "little") if plan.need_little else 0
        big = int.from_bytes(data, "big") if plan.need_big else 0
        if plan.counter is not None:
            c = plan.counter.codec
            counter = ((big if plan.counter.big else little) >> c.shift) & c.mask
            last = plan.last_counter
            dt = timestamp - plan.last_time
            plan.last_counter = counter
            plan.last_time = timestamp
            # step 0 is a duplicated frame, a step past max_counter_jump a reordered or stale
            # one; a few lost frames do not make this (CRC-valid, fresh) one untrustworthy.
            # Either way resynchronise on the new value.
            if last >= 0 and 0.0 <= dt <= plan.counter_gap and not 1 <= (counter - last) & c.mask <= self._max_jump:
                return self._reject(plan, "counter")
        out: list[Sample] = []
        for quantity, word_is_big, shift, mask, invalid, sign_bit, lo, hi, k, c0 in plan.simple:
            raw = ((big if word_is_big else little) >> shift) & mask
            if raw in invalid:
                self.rejections[(quantity, "sna")] += 1
                continue
            b = raw ^ sign_bit
            if b < lo or b > hi:
                self.rejections[(quantity, "range")] += 1
                continue
            out.append(Sample(quantity, b * k + c0, timestamp))
        for qp in plan.general:
            sample = self._decode_general(qp, little, big, timestamp)
            if sample is not None:
                out.append(sample)
        return out

    def _decode_general(self, qp: _QuantityPlan, little: int, big: int, timestamp: float) -> Sample | None:
        """A quantity summed from several signals, with a sign bit, multiplexed, or with a quality signal."""
        mux = qp.mux
        if mux is not None:
            mc = mux.codec
            if (((big if mux.big else little) >> mc.shift) & mc.mask) not in mux.values:
                return None  # another multiplexer page: this quantity is not in the frame
        quality = qp.quality
        if quality is not None:
            qc = quality.codec
            qraw = ((big if quality.big else little) >> qc.shift) & qc.mask
            if qraw not in qp.quality_ok:
                # the sensor says its value is not usable: a NaN sample, which the core holds
                # and reports as implausible (no value invented, no staleness delay)
                self.rejections[(qp.quantity, "quality")] += 1
                self.quality_bad[qp.quantity] = qraw
                return Sample(qp.quantity, math.nan, timestamp)
            if self.quality_bad:
                self.quality_bad.pop(qp.quantity, None)
        total: float = 0.0
        for part in qp.parts:
            c = part.codec
            raw = ((big if part.big else little) >> c.shift) & c.mask
            if raw in c.invalid:
                self.rejections[(qp.quantity, "sna")] += 1
                return None
            b = raw ^ c.sign_bit
            if b < c.biased_min or b > c.biased_max:
                self.rejections[(qp.quantity, "range")] += 1
                return None
            total += b * c.scale + c.biased_offset
        if qp.sign_part is not None:
            sc = qp.sign_part.codec
            sraw = ((big if qp.sign_part.big else little) >> sc.shift) & sc.mask
            if sraw in sc.invalid:
                self.rejections[(qp.quantity, "sna")] += 1
                return None
            if sraw == qp.sign_negative_raw:
                total = -total
        value = total * qp.factor
        if not math.isfinite(value):
            self.rejections[(qp.quantity, "decode")] += 1
            return None
        return Sample(qp.quantity, value, timestamp)

    # -- vectorized path ------------------------------------------------------------------
    def decode_arrays(
        self,
        arbitration_id: int,
        timestamps: np.ndarray,
        payloads: np.ndarray,
        is_extended_id: bool = False,
        lengths: np.ndarray | None = None,
    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Vectorized :meth:`decode` of N frames of one CAN ID, in time order.

        ``payloads`` is (N, L) uint8 with L <= 8 (shorter frames zero-padded), ``lengths``
        their DLCs (default: all L).  Returns ``{quantity: (timestamps, values)}`` of the
        accepted samples; rejections, and the counter history, are exactly as N calls of
        :meth:`decode` would leave them.  Unknown IDs give ``{}``.
        """
        from .arrays import decode_arrays  # the vectorised decoder (numpy), io/arrays.py

        return decode_arrays(self, arbitration_id, timestamps, payloads, is_extended_id, lengths)

    def decode_words(
        self,
        arbitration_id: int,
        timestamps: np.ndarray,
        words: np.ndarray,
        is_extended_id: bool = False,
        *,
        lengths: np.ndarray | int,
    ) -> list[tuple[str, np.ndarray | None, np.ndarray]]:
        """:meth:`decode_arrays` of N frames given as their payloads' little-endian ``uint64``
        words (the first 8 bytes; those past each frame's length zero) and their lengths (an
        array, or one length for all) — the replay's entry, whose block parser hands it words.

        Returns, per quantity in the message's order, ``(quantity, rows, values)``: ``rows``
        the bool mask of the frames whose sample it kept, or None when it kept every frame
        (then ``values`` holds one per frame); ``values`` the kept samples' values.  Unknown
        IDs give ``[]``; rejections and counter history as :meth:`decode_arrays` leaves them.
        """
        from .arrays import decode_words  # io/arrays.py

        return decode_words(self, arbitration_id, timestamps, words, is_extended_id, lengths)


# --------------------------------------------------------------------------- encoder


@dataclass(frozen=True, slots=True)
class _Slot:
    """Where one output field lands in the frame read as a little-endian integer.

    ``visible`` is the field's mask in its own word (little- or big-endian, as the codec
    reads it) minus the bits of fields written after it: where two fields overlap the later
    one wins, as when they were inserted one after another in the DBC's order.  With a CRC,
    :meth:`place` also puts the field's own CRC term into byte 0 (the CRC is linear, see
    :func:`_crc_plan`), so a frame is the XOR of its placed fields and one constant.
    """

    shift: int
    visible: int
    big: bool
    length: int  # message length in bytes
    keep: int  # frame bits a field may occupy (byte 0 is the CRC's when there is one)
    crc_tables: tuple[bytes, bytes, bytes, bytes] | None

    def frame_bits(self, raw: int) -> int:
        """``raw`` (any int; only its field bits count) positioned in the little-endian frame word."""
        bits = (raw << self.shift) & self.visible
        if self.big:
            bits = int.from_bytes(bits.to_bytes(self.length, "big"), "little")
        return bits & self.keep

    def place(self, raw: int) -> int:
        """:meth:`frame_bits` plus their CRC term in byte 0."""
        bits = self.frame_bits(raw)
        return bits if self.crc_tables is None else bits | _crc_term(self.crc_tables, bits)


class Encoder:
    """Builds one CVSI_Status payload per tick from a :class:`TickOutput` (docs/method.md §7).

    Every field is compiled at start-up: the discrete ones (counter, Valid + CVSI,
    estimator, status bits) to tables of their bits in the frame word, CRC term included;
    the physical ones to a shift, a mask and a table of CRC terms by raw value (``_plan``).
    ``encode`` XORs them into one integer and converts it once — in compiled code: the
    :class:`~cvsi_can.status_pack.StatusPacker` of that plan (:meth:`packer`), which comes
    back to this class's methods only for what the tables do not hold; cantools is not
    called per tick.  ``python benchmarks/decode_speed.py`` (2-core shared machine, load ~3,
    one run): 3.1 µs per interpreted encode against 49 µs for cantools ``Message.encode`` +
    ``e2e_crc`` (16x); the field-by-field encoder that replaced took 26-33 µs.
    """

    # status-bit signals per input group (CVSI_Status in dbc/cvsi.dbc); absent ones are skipped
    _GROUP_SIGNAL: ClassVar[dict[str, str]] = {
        "steering_wheel_angle": "SteeringWheelAngle",
        "wheel_speed": "WheelSpeed",
        "yaw_rate": "YawRate",
        "lateral_accel": "LateralAccel",
    }
    CHAR_VELOCITY_LIMIT = 300.0  # m/s: |vch| beyond this is "neutral steer", reported saturated
    _CACHE_LIMIT = 1024  # distinct stale/implausible sets remembered (a handful occur in practice)

    def __init__(self, config: Config) -> None:
        out = config.output
        db = load_dbc(out.dbc, key="output.dbc")
        msg = _get_message(db, out.message, key="output.message", dbc_path=out.dbc)
        self.message_name: str = msg.name
        self.length: int = int(msg.length)
        self.can_id: int = out.can_id if out.can_id >= 0 else int(msg.frame_id)
        self.is_extended_id: bool = bool(msg.is_extended_frame) or self.can_id > 0x7FF
        self.data_id: int = out.data_id if out.data_id >= 0 else self.can_id & 0xFFFF
        self.cycle_time: float | None = float(msg.cycle_time) / 1000.0 if msg.cycle_time else None
        self._counter = 0  # the alive counter until the packer holds it (counter)
        self._packer: StatusPacker | None = None
        self._codecs: dict[str, SignalCodec] = {
            s.name: SignalCodec.from_cantools(s, self.length, where=f"output.message ({s.name})") for s in msg.signals
        }
        for required in ("Valid", "CVSI"):
            if required not in self._codecs:
                raise ConfigError(f"output message {msg.name} has no signal {required}", key="output.message")
        crc = self._codecs.get("CRC")
        if crc is not None and not (crc.byteorder == "little" and crc.shift == 0 and crc.length == 8):
            raise ConfigError(
                f"{msg.name}.CRC must be byte 0 (0|8@1+) for the CRC of docs/method.md §7", key="output.message"
            )
        counter = self._codecs.get("Counter")
        self._counter_mask = counter.mask if counter is not None else 0xF
        self._compile(crc is not None)

    # -- compilation ------------------------------------------------------------------
    def _write_order(self) -> list[str]:
        """Fields in the order the encoder sets them; a later field wins where two overlap."""
        names = ["Counter", "Valid", "CVSI", "Estimator"]
        for group in INPUT_GROUPS:
            suffix = self._GROUP_SIGNAL[group]
            names += [f"Stale{suffix}", f"Implausible{suffix}"]
        tail = ["Transient", "LowExcitation", "KinematicEvidence", "SideslipRate", "CharVelocity", "VehicleSpeed"]
        return [*names, *tail]

    def _compile(self, has_crc: bool) -> None:
        n = self.length
        keep = ((1 << (8 * n)) - 1) & ~(0xFF if has_crc else 0)
        crc_constant, crc_tables = _crc_plan(self.data_id, min(n, 8) - 1) if has_crc else (0, None)
        order = [name for name in self._write_order() if name in self._codecs]
        slots: dict[str, _Slot] = {}
        later = {"little": 0, "big": 0}
        for name in reversed(order):
            c = self._codecs[name]
            field_bits = c.mask << c.shift
            slots[name] = _Slot(c.shift, field_bits & ~later[c.byteorder], c.byteorder == "big", n, keep, crc_tables)
            later[c.byteorder] |= field_bits
        # fields are combined by XOR (that is what carries the CRC terms), so no frame bit may
        # belong to two of them; within one byte order the later field already owns shared bits
        owner: dict[int, str] = {}
        for name in order:
            bits = slots[name].frame_bits(-1)
            for other_bits, other in owner.items():
                if bits & other_bits:
                    raise ConfigError(
                        f"{self.message_name}: signals {other} and {name} share bits in different byte orders",
                        key="output.message",
                    )
            owner[bits] = name
        self._slots = slots

        def place(name: str, raw: int) -> int:
            slot = slots.get(name)
            return 0 if slot is None else slot.place(raw)

        cm = self._counter_mask
        # a wide counter would make a huge table; 12 bits covers every alive counter seen on a bus
        self._counter_bits: list[int] | None = [place("Counter", k) for k in range(cm + 1)] if cm < 4096 else None
        cvsi_raw = self._codecs["CVSI"].raw_from_physical
        self._valid_bits: dict[int, int] = {
            int(k): place("Valid", 1) ^ place("CVSI", cvsi_raw(float(int(k)))) for k in Cvsi
        }
        self._invalid_bits = place("Valid", 0) ^ place("CVSI", self._sna("CVSI"))
        self._estimator_bits: dict[int, int] = {int(k): place("Estimator", int(k)) for k in EstimatorKind}
        self._stale_group_bits = {g: place(f"Stale{self._GROUP_SIGNAL[g]}", 1) for g in INPUT_GROUPS}
        self._implausible_group_bits = {g: place(f"Implausible{self._GROUP_SIGNAL[g]}", 1) for g in INPUT_GROUPS}
        self._stale_cache: dict[frozenset[str], int] = {}
        self._implausible_cache: dict[frozenset[str], int] = {}
        self._plan = (
            cm,
            self._counter_bits,
            self._valid_bits,
            self._invalid_bits,
            self._estimator_bits,
            place("Transient", 1),
            place("LowExcitation", 1),
            self._continuous("CharVelocity"),
            float(self.CHAR_VELOCITY_LIMIT),
            self._continuous("VehicleSpeed"),
            n,
            crc_constant,
            place("KinematicEvidence", 1),
            self._continuous("SideslipRate"),
        )

    def _continuous(self, name: str) -> tuple[_Slot, float, float, int, int, int, int, int, int, bytes] | None:
        """(slot, offset, scale, lowest raw, highest raw, SNA bits, shift, visible, mask, CRC terms).

        ``shift`` is -1 (use ``slot.place``) for a big-endian field or one too wide for a
        table of CRC terms indexed by its raw value.
        """
        c = self._codecs.get(name)
        if c is None:
            return None
        slot = self._slots[name]
        lo, hi = c.biased_min - c.sign_bit, c.biased_max - c.sign_bit  # signed raw bounds
        sna = slot.place(self._sna(name))
        if slot.big or c.length > 16:
            return slot, c.offset, c.scale, lo, hi, sna, -1, 0, 0, b""
        terms = np.zeros(1 << c.length, dtype=np.uint8)
        for i in range(c.length):  # by linearity: the term of raw r is the XOR of its bits' terms
            bit = slot.place(1 << i) & 0xFF if slot.crc_tables is not None else 0
            terms[1 << i : 2 << i] = terms[: 1 << i] ^ np.uint8(bit)
        return slot, c.offset, c.scale, lo, hi, sna, slot.shift, slot.visible & slot.keep, c.mask, terms.tobytes()

    def _sna(self, name: str) -> int:
        c = self._codecs[name]
        return min(c.sna) if c.sna else c.mask

    def _flag_bits(self, quantities: Any, group_bits: dict[str, int], cache: dict[frozenset[str], int]) -> int:
        """Status bits of the input groups of ``quantities``, remembered per frozenset."""
        bits = 0
        for group in {_group(q) for q in quantities}:
            bits ^= group_bits.get(group, 0)
        if isinstance(quantities, frozenset):
            if len(cache) >= self._CACHE_LIMIT:
                cache.clear()
            cache[quantities] = bits
        return bits

    @staticmethod
    def char_velocity(vch2: float | None) -> float | None:
        """sign(vch²)·√|vch²| saturating at ±300 m/s; None when vch² is undefined."""
        if vch2 is None or math.isnan(vch2):
            return None
        v = math.copysign(math.sqrt(abs(vch2)), vch2) if math.isfinite(vch2) else math.copysign(math.inf, vch2)
        return max(-Encoder.CHAR_VELOCITY_LIMIT, min(Encoder.CHAR_VELOCITY_LIMIT, v))

    # -- per tick -----------------------------------------------------------------------
    def encode(self, out: TickOutput) -> bytes:
        """The CVSI_Status payload for ``out``; advances the alive counter (wraps 15 → 0)."""
        return self.packer().encode(out)

    def packer(self) -> StatusPacker:
        """The compiled per-tick packing of this plan (:class:`~cvsi_can.status_pack.StatusPacker`),
        made on first use; it holds the alive counter.  MonitorCore calls its ``encode``
        directly (one interpreted call less per tick)."""
        p = self._packer
        if p is None:
            p = self._packer = StatusPacker(self, self._plan, self._counter)
        return p

    @property
    def counter(self) -> int:
        """The alive counter of the next frame."""
        p = self._packer
        return p.counter if p is not None else self._counter

    @counter.setter
    def counter(self, value: int) -> None:
        p = self._packer
        if p is not None:
            p.counter = value
        else:
            self._counter = value

    def __getstate__(self) -> dict[str, Any]:
        # the plan without its compiled packer (rebuilt from ``_plan`` on first use): the
        # plan cache stores this (io/plan.py), and a native object is no plain container
        state = dict(self.__dict__)
        state["_counter"] = self.counter
        state["_packer"] = None
        return state

    def _place(self, name: str, raw: int) -> int:
        slot = self._slots.get(name)
        return 0 if slot is None else slot.place(raw)

    def _valid_number_bits(self, number: int) -> int:
        """Valid = 1 and CVSI = ``number`` (an int that is no :class:`Cvsi`), saturated."""
        return self._place("Valid", 1) ^ self._place("CVSI", self._codecs["CVSI"].raw_from_physical(float(number)))


_group = group_of  # the one quantity -> group map: params.QUANTITY_GROUP


def _crc_term(tables: tuple[bytes, bytes, bytes, bytes], word: int) -> int:
    """The linear part of the CRC of docs/method.md §7 of a frame word (bytes 1..8 read in 16-bit pairs)."""
    t0, t1, t2, t3 = tables
    return t0[(word >> 8) & 0xFFFF] ^ t1[(word >> 24) & 0xFFFF] ^ t2[(word >> 40) & 0xFFFF] ^ t3[(word >> 56) & 0xFFFF]


@lru_cache(maxsize=16)
def _crc_plan(data_id: int, count: int) -> tuple[int, tuple[bytes, bytes, bytes, bytes]]:
    """CRC (docs/method.md §7) of a frame whose bytes 1..``count`` are protected, split by linearity.

    The CRC register update ``T[crc ^ b]`` is linear over GF(2), so the CRC is a constant
    (data ID and init pushed through ``count`` zero bytes, then xorout) XOR one term per
    payload byte.  Returns that constant and four tables indexed by the 16-bit pairs of
    bytes (1,2), (3,4), (5,6), (7,8) of the frame word; bytes past ``count`` weigh nothing.
    """
    t = np.asarray(_CRC_TABLE, dtype=np.uint8)
    state = t[t[0xFF ^ (data_id & 0xFF)] ^ ((data_id >> 8) & 0xFF)]
    for _ in range(count):
        state = t[state]
    per_byte = []
    for position in range(1, 9):
        term = np.zeros(256, dtype=np.uint8)
        if position <= count:
            term = t[np.arange(256)]
            for _ in range(count - position):
                term = t[term]
        per_byte.append(term)
    pairs = [np.bitwise_xor.outer(per_byte[k + 1], per_byte[k]).tobytes() for k in range(0, 8, 2)]
    return int(state) ^ 0xFF, (pairs[0], pairs[1], pairs[2], pairs[3])
