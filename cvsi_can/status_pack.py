"""The per-tick packing of CVSI_Status (docs/method.md §7), compiled.

:class:`~cvsi_can.io.dbc.Encoder` compiles every field of the message at start-up into
tables of its bits in the frame word, its CRC term included (the CRC is linear, see
``io/dbc._crc_plan``): the frame is the XOR of the placed fields and one constant.
:class:`StatusPacker` is that XOR per tick, on native fields (mypyc, ``compiled.MODULES``);
``io/dbc.py`` itself is not compiled (cantools, numpy).  It holds the alive counter.
Two entries, one bit layout: :meth:`StatusPacker.encode` of a :class:`TickOutput`, and
:meth:`StatusPacker.pack` of the step kernel's output fields (codes and bit masks: the shell's
path, daemon and replay alike, with no TickOutput made for it).
Anything its tables do not cover — a class or estimator number that is no member, a new set
of stale or implausible inputs, a wide counter, a big-endian or wide physical field — is
handed back to the Encoder's own (interpreted) methods, which fill the shared caches; the
bytes are the same either way (tests/test_encoder.py builds each frame with cantools too).

Built from the Encoder's plan on first use, never pickled (io/plan.py caches the Encoder).
"""

from __future__ import annotations

import math
from typing import Any, Final

from .classifier import CVSI_NOT_AVAILABLE, EVIDENCE_CONFIRMS, EVIDENCE_STRONG
from .params import QUANTITIES
from .types import Cvsi, EstimatorKind, Evidence, TickOutput

__all__ = ["Field", "StatusPacker"]

_CONFIRMS: Final = Evidence.CONFIRMS
_STRONG: Final = Evidence.STRONG
_NAN: Final = math.nan


class Field:
    """One physical field (CharVelocity, VehicleSpeed, SideslipRate): nearest raw of
    ``(value - offset) / scale`` (round half to even) saturated to the DBC range, placed by a
    shift and mask with its CRC term from a table by raw value (``shift`` < 0: by
    ``slot.place``, a big-endian or too wide field)."""

    def __init__(
        self,
        slot: Any,
        offset: float,
        scale: float,
        lo: int,
        hi: int,
        sna: int,
        shift: int,
        visible: int,
        mask: int,
        terms: bytes,
    ) -> None:
        self.slot: Final[Any] = slot
        self.offset: Final[float] = offset
        self.scale: Final[float] = scale
        self.lo: Final[int] = lo
        self.hi: Final[int] = hi
        self.lo_f: Final[float] = float(lo)  # (exact: DBC raw bounds are far below 2**53)
        self.hi_f: Final[float] = float(hi)
        self.sna: Final[int] = sna  # the placed SNA raw value
        self.shift: Final[int] = shift
        self.visible: Final[int] = visible
        # the visible bits as a mask of the raw value: (r & raw_visible) << shift is
        # (r << shift) & visible, but on small ints (the speed's visible mask is above 2**63: a
        # boxed long and an allocation per tick, ~3 % of the block tick, callgrind)
        self.raw_visible: Final[int] = visible >> shift if shift >= 0 else 0
        self.mask: Final[int] = mask
        self.terms: Final[bytes] = terms

    def place(self, v: float) -> int:
        """The frame bits of the finite value ``v`` (comparing before round() also saturates a
        raw too large for a float)."""
        x = (v - self.offset) / self.scale
        r = self.hi if x >= self.hi_f else (self.lo if x <= self.lo_f else round(x))
        if self.shift < 0:
            placed: int = self.slot.place(r)
            return placed
        return ((r & self.raw_visible) << self.shift) ^ self.terms[r & self.mask]


class StatusPacker:
    """The CVSI_Status payload of one :class:`TickOutput` from the Encoder's plan (module doc).

    Measured on the shared 2-core machine (load ~5, one run each, 20,000 encodes of a valid
    frame): 0.47-0.50 µs per encode compiled against 3.0-3.2 µs for the interpreted
    ``Encoder.encode`` it replaced (0.9-1.3 µs of a quiet tick), same bytes.
    """

    def __init__(self, owner: Any, plan: tuple[Any, ...], counter: int) -> None:
        (counter_mask, counter_bits, valid_bits, invalid_bits, estimator_bits, transient_bits,
         low_excitation_bits, cv, cv_limit, vs, length, crc_constant, evidence_bits, ss) = plan  # fmt: skip
        self.owner: Final[Any] = owner  # the Encoder: its methods for what the tables do not cover
        self.counter: int = counter
        self.counter_mask: Final[int] = counter_mask
        self.counter_bits: Final[list[int]] = counter_bits if counter_bits is not None else []
        self.wide_counter: Final[bool] = counter_bits is None
        self.valid_bits: Final[dict[int, int]] = valid_bits
        self.invalid_bits: Final[int] = invalid_bits
        self.estimator_bits: Final[dict[int, int]] = estimator_bits
        self.stale_cache: Final[dict[frozenset[str], int]] = owner._stale_cache  # shared: the owner fills them
        self.implausible_cache: Final[dict[frozenset[str], int]] = owner._implausible_cache
        self.transient_bits: Final[int] = transient_bits
        self.low_excitation_bits: Final[int] = low_excitation_bits
        self.evidence_bits: Final[int] = evidence_bits
        self.cv: Final[Field | None] = Field(*cv) if cv is not None else None
        self.cv_limit: Final[float] = cv_limit
        self.vs: Final[Field | None] = Field(*vs) if vs is not None else None
        self.ss: Final[Field | None] = Field(*ss) if ss is not None else None
        self.length: Final[int] = length
        self.crc_constant: Final[int] = crc_constant
        # the last tick's discrete fields and their bits (encode)
        self._cvsi: object = None
        self._cvsi_bits = 0
        self._estimator: object = None
        self._estimator_bits = 0
        self._stale: object = None
        self._stale_bits = 0
        self._implausible: object = None
        self._implausible_bits = 0
        # ... and pack's (codes and masks over params.QUANTITIES: see pack)
        self._cvsi_code = CVSI_NOT_AVAILABLE
        self._cvsi_code_bits: int = invalid_bits
        self._estimator_code = -1
        self._estimator_code_bits = 0
        self._stale_mask = 0
        self._stale_mask_bits = 0
        self._implausible_mask = 0
        self._implausible_mask_bits = 0
        self._mask_bits: Final[dict[int, int]] = {}  # stale: mask -> bits; implausible: -1 - mask -> bits

    def _valid_bits(self, cvsi: Cvsi) -> int:
        """Valid = 1 and CVSI = ``cvsi``."""
        bits = self.valid_bits.get(cvsi)
        if bits is not None:
            return bits
        number: int = self.owner._valid_number_bits(int(cvsi))  # (an int that is no Cvsi member)
        return number

    def _valid_number(self, number: int) -> int:
        bits: int = self.owner._valid_number_bits(number)
        return bits

    def _estimator_number(self, number: int) -> int:
        bits: int = self.owner._place("Estimator", number)
        return bits

    def _kind_bits(self, est: EstimatorKind) -> int:
        bits = self.estimator_bits.get(est)
        if bits is not None:
            return bits
        placed: int = self.owner._place("Estimator", int(est))
        return placed

    def _flags(self, flags: frozenset[str], cache: dict[frozenset[str], int], group_bits: dict[str, int]) -> int:
        """The status bits of the input groups of ``flags`` (cached per frozenset by the owner;
        a set that is no frozenset, from a hand-made output in pure Python, is not cached)."""
        bits = cache.get(flags) if isinstance(flags, frozenset) else None
        if bits is not None:
            return bits
        made: int = self.owner._flag_bits(flags, group_bits, cache)
        return made

    def encode(self, out: TickOutput) -> bytes:
        """The CVSI_Status payload for ``out``; advances the alive counter (wraps at its mask)."""
        word = 0
        # the class, the estimator and the stale / implausible sets rarely change from one tick
        # to the next (and the core hands the same frozenset objects again): their bits are
        # kept with the object they were made for, and looked up only when it changes
        cvsi = out.cvsi
        if out.valid and cvsi is not None:
            if cvsi is not self._cvsi:
                self._cvsi = cvsi
                self._cvsi_bits = self._valid_bits(cvsi)
            word ^= self._cvsi_bits
        else:
            word ^= self.invalid_bits
        est = out.estimator
        if est is not self._estimator:
            self._estimator = est
            self._estimator_bits = self._kind_bits(est)
        word ^= self._estimator_bits
        flags = out.stale
        if flags is not self._stale:
            self._stale = flags
            self._stale_bits = self._flags(flags, self.stale_cache, self.owner._stale_group_bits) if flags else 0
        word ^= self._stale_bits
        flags = out.implausible
        if flags is not self._implausible:
            self._implausible = flags
            cache = self.implausible_cache
            self._implausible_bits = self._flags(flags, cache, self.owner._implausible_group_bits) if flags else 0
        word ^= self._implausible_bits
        evidence = out.evidence
        vch2 = out.vch2
        word = self._finish(
            word,
            out.transient,
            out.low_excitation,
            evidence is _CONFIRMS or evidence is _STRONG,  # Evidence.confirms, without its property call
            _NAN if vch2 is None else vch2,
            out.speed,
            out.sideslip_rate,
        )
        return word.to_bytes(self.length, "little")

    def pack(
        self,
        cvsi: int,
        estimator: int,
        stale: int,
        implausible: int,
        transient: bool,
        low_excitation: bool,
        evidence: int,
        vch2: float,
        speed: float,
        sideslip_rate: float,
    ) -> int:
        """The frame word (:meth:`payload`: its bytes) of :meth:`encode`'s payload for the
        output given by its fields as the step kernel keeps them
        (``step.StepKernel.advance``): the class, estimator and evidence as codes
        (``classifier.CVSI_NOT_AVAILABLE``: not valid), the stale and implausible inputs as bit
        masks over ``params.QUANTITIES``, vch² NaN for undefined.  The same bytes as
        :meth:`encode` of the TickOutput those fields make (tests/test_supervision.py); no
        object is made (the block tick's path).  Advances the alive counter."""
        word = 0
        if cvsi != self._cvsi_code:
            self._cvsi_code = cvsi
            if cvsi == CVSI_NOT_AVAILABLE:
                self._cvsi_code_bits = self.invalid_bits
            else:
                bits = self.valid_bits.get(cvsi)
                self._cvsi_code_bits = bits if bits is not None else self._valid_number(cvsi)
        word ^= self._cvsi_code_bits
        if estimator != self._estimator_code:
            self._estimator_code = estimator
            bits = self.estimator_bits.get(estimator)
            self._estimator_code_bits = bits if bits is not None else self._estimator_number(estimator)
        word ^= self._estimator_code_bits
        if stale != self._stale_mask:
            self._stale_mask = stale
            self._stale_mask_bits = self._masked(stale, stale, self.stale_cache, self.owner._stale_group_bits)
        word ^= self._stale_mask_bits
        if implausible != self._implausible_mask:
            self._implausible_mask = implausible
            cache, group_bits = self.implausible_cache, self.owner._implausible_group_bits
            self._implausible_mask_bits = self._masked(implausible, -1 - implausible, cache, group_bits)
        word ^= self._implausible_mask_bits
        return self._finish(
            word,
            transient,
            low_excitation,
            evidence in (EVIDENCE_CONFIRMS, EVIDENCE_STRONG),
            vch2,
            speed,
            sideslip_rate,
        )

    def _masked(self, mask: int, key: int, cache: dict[frozenset[str], int], group_bits: dict[str, int]) -> int:
        """The status bits of the quantities of ``mask`` (remembered under ``key``)."""
        if not mask:
            return 0
        bits = self._mask_bits.get(key)
        if bits is None:
            names = frozenset([q for i, q in enumerate(QUANTITIES) if mask >> i & 1])
            bits = self._flags(names, cache, group_bits)
            self._mask_bits[key] = bits
        return bits

    def _finish(
        self,
        word: int,
        transient: bool,
        low_excitation: bool,
        confirms: bool,
        vch2: float,
        speed: float,
        sideslip_rate: float,
    ) -> int:
        """The frame word from the discrete fields' ``word``: the alive counter (advanced: it
        wraps at its mask), the flags, the physical fields, the CRC constant."""
        c = self.counter
        self.counter = (c + 1) & self.counter_mask
        if self.wide_counter:
            word ^= self.owner._slots["Counter"].place(c)
        else:
            word ^= self.counter_bits[c & self.counter_mask]
        if transient:
            word ^= self.transient_bits
        if low_excitation:
            word ^= self.low_excitation_bits
        if confirms:
            word ^= self.evidence_bits
        f = self.cv
        if f is not None:
            if vch2 != vch2:  # undefined (NaN)
                word ^= f.sna
            else:
                v = math.sqrt(vch2) if vch2 >= 0.0 else -math.sqrt(-vch2)  # sign(vch²)·√|vch²|, ±inf stays ±inf
                limit = self.cv_limit
                word ^= f.place(limit if v > limit else (-limit if v < -limit else v))
        f = self.vs
        if f is not None:
            v = speed
            if v - v != 0.0:  # NaN or ±inf
                word ^= f.sna
            else:
                word ^= f.place(v if v > 0.0 else 0.0)
        f = self.ss
        if f is not None:  # the kinematic sideslip rate, signed, saturated to the DBC range
            v = sideslip_rate
            word ^= f.sna if v - v != 0.0 else f.place(v)  # (NaN: unavailable, or ±inf)
        return word ^ self.crc_constant

    def payload(self, word: int) -> bytes:
        """The payload of a frame word (:meth:`pack`)."""
        return word.to_bytes(self.length, "little")
