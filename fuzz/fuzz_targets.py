"""One-input fuzz targets shared by the atheris harnesses, the plain corpus runner and the tests.

Each ``*_one`` function feeds one input to a part of cvsi-can and checks the part's
contract.  A contract violation raises :class:`Defect`; an input that the part rejects
the documented way (``ConfigError``, a parse error naming FILE:LINE, a counted
rejection) returns normally with a short outcome label.  Anything else escaping the
part (``RecursionError``, ``OverflowError``, ``RuntimeError`` ...) is a crash and is
re-raised as :class:`Defect` naming the original exception.

No globals are mutated except caches of expensive, input-independent objects.
"""

from __future__ import annotations

import dataclasses
import math
import os
import random
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DBC_PATH = ROOT / "dbc" / "cvsi.dbc"

__all__ = [
    "Defect",
    "candump_one",
    "config_one",
    "decoder_one",
    "harness_main",
    "mutate",
    "run_plain",
    "seed_corpus",
]


class Defect(AssertionError):  # noqa: N818 - a finding, not an error of the harness
    """An input made a part of cvsi-can break its contract."""


# --------------------------------------------------------------------------- config


def _check_config_values(cfg: Any) -> None:
    """Every scalar of a returned Config is finite and inside its field's declared range."""
    from cvsi_can.config import Config

    def walk(obj: Any, prefix: str) -> None:
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            key = f"{prefix}{f.name}"
            if dataclasses.is_dataclass(value) and not isinstance(value, type):
                walk(value, f"{key}.")
                continue
            if f.name == "sources" and isinstance(value, dict):
                for q, src in value.items():
                    walk(src, f"{key}.{q}.")
                continue
            md = dict(f.metadata)
            if isinstance(value, float) and not math.isfinite(value):
                raise Defect(f"{key} = {value!r} accepted (not finite)")
            rng = md.get("range")
            if rng is not None and isinstance(value, int | float) and not isinstance(value, bool):
                lo, hi = rng
                if (lo is not None and value < lo) or (hi is not None and value > hi):
                    raise Defect(f"{key} = {value!r} accepted outside {rng}")
            if md.get("positive") and isinstance(value, int | float) and not value > 0:
                raise Defect(f"{key} = {value!r} accepted though it must be > 0")
            choices = md.get("choices")
            if choices is not None and value not in choices:
                raise Defect(f"{key} = {value!r} accepted outside {choices}")

    if not isinstance(cfg, Config):
        raise Defect(f"load_config returned {type(cfg).__name__}, not Config")
    walk(cfg, "")


def config_one(data: bytes, workdir: str | Path | None = None, profile: str | None = None) -> str:
    """Load ``data`` as a user ``--config`` file: Config or ConfigError, nothing else."""
    from cvsi_can.config import ConfigError, load_config

    own_dir = workdir is None
    tmp = Path(tempfile.mkdtemp(prefix="cvsi-fuzz-cfg-")) if own_dir else Path(str(workdir))
    path = tmp / "user.toml"
    try:
        path.write_bytes(data)
        try:
            cfg = load_config(path, profile)
        except ConfigError as exc:
            text = str(exc)
            if not text or (str(path) not in text and "profile" not in text):
                raise Defect(f"ConfigError without the file name: {text!r}") from exc
            return "ConfigError"
        except Exception as exc:
            raise Defect(f"load_config raised {type(exc).__name__}: {exc}"[:400]) from exc
        _check_config_values(cfg)
        return "Config"
    finally:
        if own_dir:
            for p in tmp.iterdir():
                p.unlink()
            tmp.rmdir()


# --------------------------------------------------------------------------- decoder

PROFILES = ("default", "toyota-rav4")
_DEG = math.pi / 180.0
# bus unit -> SI, written out here independently of cvsi_can.io.dbc.UNIT_FACTORS
_SI = {
    "deg": _DEG,
    "rad": 1.0,
    "km/h": 1 / 3.6,
    "m/s": 1.0,
    "mph": 0.44704,
    "deg/s": _DEG,
    "rad/s": 1.0,
    "m/s^2": 1.0,
    "g": 9.80665,
}
_CACHE: dict[str, Any] = {}


def profile_config(profile: str) -> Any:
    from cvsi_can.config import load_config

    key = f"config:{profile}"
    if key not in _CACHE:
        _CACHE[key] = load_config(None, profile)
    return _CACHE[key]


class DecoderOracle:
    """An independent decoder of the profile's frames built on cantools' own ``decode``.

    Same documented rules as :mod:`cvsi_can.io.dbc` (DLC, CRC (docs/method.md §7), alive counter advancing by
    1..``signals.max_counter_jump`` with a resynchronisation after ``stale_factor`` cycle times,
    SNA, DBC range), none of its code.
    """

    def __init__(self, config: Any) -> None:
        import cantools

        self.config = config
        sig = config.signals
        self.messages: dict[tuple[int, bool], dict[str, Any]] = {}
        for q, src in sig.sources.items():
            path = src.dbc or sig.dbc
            if path not in _CACHE:
                _CACHE[path] = cantools.database.load_file(path, strict=False)
            msg = _CACHE[path].get_message_by_name(src.message)
            key = (int(msg.frame_id), bool(msg.is_extended_frame))
            m = self.messages.setdefault(key, {"msg": msg, "quantities": {}, "last": None})
            m["quantities"][q] = src
        self.gap = {
            k: config.loop.stale_factor * (m["msg"].cycle_time / 1000.0 if m["msg"].cycle_time else 0)
            for k, m in self.messages.items()
        }

    def decode(self, ts: float, can_id: int, data: bytes, ext: bool) -> tuple[dict[str, float], dict[str, str]]:
        """(accepted SI values per quantity, rejection reason per quantity)."""
        from cvsi_can.crc import crc8_sae_j1850

        m = self.messages.get((can_id, ext))
        if m is None:
            return {}, {}
        msg = m["msg"]
        qs = m["quantities"]
        names = {s.name for s in msg.signals}
        crc_name, ctr_name = self.config.signals.crc_signal, self.config.signals.counter_signal
        if len(data) != msg.length:
            return {}, dict.fromkeys(qs, "dlc")
        if crc_name in names:
            want = crc8_sae_j1850(bytes((can_id & 0xFF, (can_id >> 8) & 0xFF)) + data[1:8])
            if data[0] != want:
                return {}, dict.fromkeys(qs, "crc")
        raw = msg.decode(data, decode_choices=False, scaling=False)
        phys = msg.decode(data, decode_choices=False, scaling=True)
        if ctr_name in names:
            counter = int(raw[ctr_name])
            last = m["last"]
            m["last"] = (counter, ts)
            gap = self.gap[(can_id, ext)] or 1.0
            if last is not None and 0.0 <= ts - last[1] <= gap:
                width = msg.get_signal_by_name(ctr_name).length
                # a repeat (0) or a step back is rejected; lost frames (1..max_counter_jump) are not
                max_jump = getattr(self.config.signals, "max_counter_jump", 1)
                if not 1 <= (counter - last[0]) % (1 << width) <= max_jump:
                    return {}, dict.fromkeys(qs, "counter")
        values: dict[str, float] = {}
        reasons: dict[str, str] = {}
        for q, src in qs.items():
            total = 0.0
            bad = ""
            for name in src.signal:
                s = msg.get_signal_by_name(name)
                r = int(raw[name])
                unsigned = r & ((1 << s.length) - 1)
                if any(
                    str(v).strip().lower() == "sna" and (int(k) & ((1 << s.length) - 1)) == unsigned
                    for k, v in (s.choices or {}).items()
                ):
                    bad = "sna"
                    break
                v = float(phys[name])
                lo, hi = s.minimum, s.maximum
                tol = abs(s.scale) * 1e-6
                if not (lo == hi == 0) and ((lo is not None and v < lo - tol) or (hi is not None and v > hi + tol)):
                    bad = "range"
                    break
                total += v
            if bad:
                reasons[q] = bad
                continue
            if src.sign_signal and int(raw[src.sign_signal]) == src.sign_negative_value:
                total = -total
            factor = (
                _SI[src.unit]
                if src.unit in _SI
                else self.config.vehicle.tyre_radius * (1.0 if src.unit == "rad/s" else 2 * math.pi / 60)
            )
            values[q] = total * factor * src.sign
        return values, reasons


def decoder_frames(data: bytes, oracle: DecoderOracle) -> list[tuple[float, int, bytes, bool]]:
    """Turn fuzz bytes into frames: per frame 3 header bytes then the payload.

    header[0]: < 200 picks one of the profile's messages, else an arbitrary 11/29-bit ID;
    header[1]: bits 0-3 DLC (0..15, >8 = wrong length up to 15), bit 4 fix the CRC, bit 5
    set the next alive counter, bit 6 extended, bit 7 a large time step;
    header[2]: time step in ms.
    """
    from cvsi_can.crc import e2e_crc

    keys = sorted(oracle.messages)
    counters: dict[tuple[int, bool], int] = {}
    out: list[tuple[float, int, bytes, bool]] = []
    pos, ts = 0, 0.0
    while pos + 3 <= len(data) and len(out) < 200:
        sel, flags, step = data[pos], data[pos + 1], data[pos + 2]
        pos += 3
        ts += step * (0.1 if flags & 0x80 else 0.001)
        if sel < 200:
            can_id, ext = keys[sel % len(keys)]
        else:
            ext = bool(flags & 0x40)
            can_id = (
                int.from_bytes(data[pos : pos + 4].ljust(4, b"\0"), "little") if ext else sel * 8 + (flags & 7)
            ) & (0x1FFFFFFF if ext else 0x7FF)
        dlc = flags & 0x0F
        payload = bytearray(data[pos : pos + dlc].ljust(dlc, b"\0"))
        pos += dlc
        m = oracle.messages.get((can_id, ext))
        if m is not None and len(payload) == m["msg"].length:
            names = {s.name for s in m["msg"].signals}
            ctr = oracle.config.signals.counter_signal
            if flags & 0x20 and ctr in names:
                c = (counters.get((can_id, ext), -1) + 1) & 0xF
                counters[(can_id, ext)] = c
                s = m["msg"].get_signal_by_name(ctr)
                if s.byte_order == "little_endian" and s.length == 4:
                    byte, bit = divmod(s.start, 8)
                    payload[byte] = (payload[byte] & ~(0xF << bit)) | (c << bit)
            if flags & 0x10 and oracle.config.signals.crc_signal in names:
                payload[0] = e2e_crc(can_id, payload)
        out.append((round(ts, 6), can_id, bytes(payload), ext))
    return out


def decoder_one(data: bytes) -> str:
    """Decode fuzz frames with cvsi_can's Decoder, its vectorized path and the oracle; all must agree.

    Contract: ``decode`` never raises; samples are finite SI values of the profile's
    quantities stamped with the frame time; they equal the cantools oracle's values; what
    the oracle rejects is counted under the same (quantity, reason); ``decode_arrays``
    over the same frames leaves the same samples and counts.
    """
    import numpy as np

    from cvsi_can.io.dbc import Decoder

    if not data:
        return "empty"
    profile = PROFILES[data[0] % len(PROFILES)]
    cfg = profile_config(profile)
    oracle = DecoderOracle(cfg)
    frames = decoder_frames(data[1:], oracle)
    dec = Decoder(cfg)
    got_all: dict[str, list[tuple[float, float]]] = {}
    want_rej: dict[tuple[str, str], int] = {}
    accepted = 0
    for ts, can_id, payload, ext in frames:
        try:
            samples = dec.decode(ts, can_id, payload, ext)
        except Exception as exc:
            raise Defect(
                f"{profile}: decode(0x{can_id:X}, {payload.hex()}, ext={ext}) raised {type(exc).__name__}: {exc}"
            ) from exc
        want, reasons = oracle.decode(ts, can_id, payload, ext)
        got = {}
        for s in samples:
            if not (isinstance(s.value, float) and math.isfinite(s.value)) or s.timestamp != ts:
                raise Defect(f"{profile}: bad sample {s} from 0x{can_id:X} {payload.hex()}")
            got[s.quantity] = s.value
            got_all.setdefault(s.quantity, []).append((ts, s.value))
        for q, r in reasons.items():
            want_rej[(q, r)] = want_rej.get((q, r), 0) + 1
        if set(got) != set(want) or any(not math.isclose(got[q], want[q], rel_tol=1e-9, abs_tol=1e-9) for q in got):
            raise Defect(
                f"{profile}: frame 0x{can_id:X}{'x' if ext else ''}#{payload.hex()} at {ts}: "
                f"decoder {got} != cantools oracle {want} (oracle rejected {reasons})"
            )
        accepted += bool(got)
    rej = {k: v for k, v in dec.rejections.items() if v}
    if rej != want_rej:
        raise Defect(f"{profile}: rejections {rej} != oracle {want_rej}")
    # vectorized path: the same frames, grouped per ID in time order, must give the same result
    vec = Decoder(cfg)
    vec_all: dict[str, list[tuple[float, float]]] = {}
    by_id: dict[tuple[int, bool], list[tuple[float, bytes]]] = {}
    for ts, can_id, payload, ext in frames:
        by_id.setdefault((can_id, ext), []).append((ts, payload))
    for (can_id, ext), rows in by_id.items():
        t = np.array([r[0] for r in rows], dtype=np.float64)
        p = np.zeros((len(rows), 8), dtype=np.uint8)
        lengths = np.array([len(r[1]) for r in rows], dtype=np.int64)
        for i, (_, pl) in enumerate(rows):
            p[i, : min(8, len(pl))] = np.frombuffer(pl[:8], dtype=np.uint8)
        try:
            res = vec.decode_arrays(can_id, t, p, ext, lengths)
        except Exception as exc:
            raise Defect(f"{profile}: decode_arrays(0x{can_id:X}) raised {type(exc).__name__}: {exc}") from exc
        for q, (tt, vv) in res.items():
            vec_all.setdefault(q, []).extend(zip(tt.tolist(), vv.tolist(), strict=True))
    for q in set(got_all) | set(vec_all):
        a, b = sorted(got_all.get(q, [])), sorted(vec_all.get(q, []))
        if len(a) != len(b) or any(
            x[0] != y[0] or not math.isclose(x[1], y[1], rel_tol=1e-12, abs_tol=1e-12)
            for x, y in zip(a, b, strict=True)
        ):
            raise Defect(f"{profile}: decode_arrays gives {len(b)} {q} samples, decode gives {len(a)}")
    vrej = {k: v for k, v in vec.rejections.items() if v}
    if vrej != rej:
        raise Defect(f"{profile}: decode_arrays rejections {vrej} != decode rejections {rej}")
    return "samples" if accepted else ("rejected" if rej else "empty")


# --------------------------------------------------------------------------- candump

_ABSTAIN = object()


def _candump_oracle(data: bytes) -> Any:
    """Independent reading of candump -L text.

    Returns the list of (timestamp_us, id, extended, data) when every line is a plain
    classic data frame this oracle is sure about; ``("bad", line_no)`` when a line is
    certainly not candump (and all lines before it are sure); ``_ABSTAIN`` otherwise
    (documented extensions: FD, remote, error frames, '.'-separated data, odd spacing ...).
    """
    import re

    strict = re.compile(
        r"\((\d{1,12})\.(\d{6})\) ([A-Za-z0-9_\-]{1,16}) ([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#((?:[0-9A-Fa-f]{2}){0,8})\r*"
    )
    lenient = re.compile(
        r"\s*\(\d+\.\d+\)\s+[^\s#()]+\s+(?:[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
        r"(?:(?:[0-9A-Fa-f]{2})*|[0-9A-Fa-f]{2}(?:\.[0-9A-Fa-f]{2})*|[Rr](?:[0-8](?:_[0-9A-Fa-f])?)?"
        r"|#[0-9A-Fa-f](?:[0-9A-Fa-f]{2})*|#[0-9A-Fa-f][0-9A-Fa-f]{2}(?:\.[0-9A-Fa-f]{2})*"
        r"|(?:[0-9A-Fa-f]{2}){8}_[0-9A-Fa-f])(?:\s+[RTrt])?\s*"
    )
    frames = []
    sure = True
    for line_no, raw in enumerate(data.split(b"\n"), 1):
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            return ("bad", line_no) if sure else _ABSTAIN
        if not line.strip():
            continue
        m = strict.fullmatch(line)
        if m is not None:
            can_id = int(m.group(4), 16)
            ext = len(m.group(4)) == 8
            if (not ext and can_id <= 0x7FF) or (ext and can_id <= 0x1FFFFFFF):
                frames.append((int(m.group(1)) * 1_000_000 + int(m.group(2)), can_id, ext, bytes.fromhex(m.group(5))))
                continue
            if not ext or can_id & 0xC0000000:
                return ("bad", line_no) if sure else _ABSTAIN
            sure = False  # an error frame
            continue
        if lenient.fullmatch(line) is None:
            return ("bad", line_no) if sure else _ABSTAIN
        sure = False
    return frames if sure else _ABSTAIN


def candump_one(data: bytes, workdir: str | Path | None = None) -> str:
    """Parse ``data`` as a candump -L log with both readers (exact and vectorized).

    Contract: no exception but :class:`CandumpError`, which names FILE:LINE; both readers
    agree (same frames, or the same error at the same line); where the independent oracle
    is sure, they match it: the frames it reads, or an error at the first bad line.
    """
    from cvsi_can.io import candump

    own_dir = workdir is None
    tmp = Path(tempfile.mkdtemp(prefix="cvsi-fuzz-log-")) if own_dir else Path(str(workdir))
    path = tmp / "in.log"
    try:
        path.write_bytes(data)
        results: list[tuple[str, Any]] = []
        for reader in ("exact", "vector"):
            try:
                if reader == "exact":
                    got = [_frame_key(f) for _, _, f in candump.iter_frames(path)]
                else:
                    got = [
                        _frame_key(ch.frame(i))
                        for ch in candump.iter_chunks(path, chunk_bytes=64)
                        for i in range(len(ch))
                    ]
                results.append(("frames", got))
            except candump.CandumpError as exc:
                text = str(exc)
                if not text.startswith(f"{path}:{exc.line_no}: "):
                    raise Defect(f"{reader}: parse error without FILE:LINE: {text!r}") from exc
                results.append(("error", exc.line_no))
            except Exception as exc:
                raise Defect(f"{reader} reader raised {type(exc).__name__}: {exc}"[:400]) from exc
        if results[0] != results[1]:
            raise Defect(f"exact reader {str(results[0])[:200]} != vectorized reader {str(results[1])[:200]}")
        kind, value = results[0]
        want = _candump_oracle(data)
        if want is not _ABSTAIN:
            if isinstance(want, tuple):
                if kind != "error":
                    raise Defect(f"malformed line {want[1]} accepted silently: {data[:200]!r}")
                if value != want[1]:
                    raise Defect(f"error reported at line {value}, first bad line is {want[1]}")
            elif kind != "frames" or [(f[0], f[1], f[2], f[3]) for f in value] != want:
                raise Defect(f"valid log read as {str(results[0])[:200]}, expected {str(want)[:200]}")
        return "error" if kind == "error" else ("frames" if value else "empty")
    finally:
        if own_dir:
            for p in tmp.iterdir():
                p.unlink()
            tmp.rmdir()


def _frame_key(f: Any) -> tuple[int, int, bool, bytes, bool, bool, bool]:
    return (
        int(f.timestamp_us),
        int(f.arbitration_id),
        bool(f.is_extended_id),
        bytes(f.data),
        bool(f.is_remote_frame),
        bool(f.is_error_frame),
        bool(f.is_fd),
    )


# --------------------------------------------------------------------------- plain runner


def mutate(rng: random.Random, data: bytes, max_len: int = 8192) -> bytes:
    """A small libFuzzer-like byte mutator (for the plain runner; atheris has its own)."""
    buf = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(7)
        if op == 0 and buf:  # flip a bit
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)
        elif op == 1 and buf:  # replace a byte
            buf[rng.randrange(len(buf))] = rng.randrange(256)
        elif op == 2:  # insert an interesting byte
            buf.insert(rng.randrange(len(buf) + 1), rng.choice(b"\x00\xff\n\r#.()[]{}=\"'-+0123456789eEabcdefxX\\ "))
        elif op == 3 and buf:  # delete a range
            i = rng.randrange(len(buf))
            del buf[i : i + rng.randint(1, 8)]
        elif op == 4 and buf:  # duplicate a chunk
            i = rng.randrange(len(buf))
            j = min(len(buf), i + rng.randint(1, 64))
            buf[i:i] = buf[i:j]
        elif op == 5 and buf:  # interesting numbers as text
            i = rng.randrange(len(buf) + 1)
            buf[i:i] = rng.choice(
                [
                    b"nan",
                    b"inf",
                    b"-1",
                    b"1e999",
                    b"9" * 40,
                    b"9" * 400,
                    b"[" * 1200,
                    b"{a=" * 800,
                    b"0x7FF",
                    b"~nouser/",
                    b"../",
                    b"\x00",
                    b"\\u0000",
                    b"(" + b"1" * 25 + b".000000)",
                ]
            )
        elif op == 6 and len(buf) > 1:  # swap two bytes
            i, j = rng.randrange(len(buf)), rng.randrange(len(buf))
            buf[i], buf[j] = buf[j], buf[i]
    return bytes(buf[:max_len])


def seed_corpus(target: str) -> list[bytes]:
    """Small seed inputs for a target, from the repo's own files."""
    if target == "config":
        return [
            (ROOT / "cvsi_can" / "profiles" / "default.toml").read_bytes(),
            b'profile = "default"\n[vehicle]\nmass = 1500.0\n',
            b"[loop]\nrate = 50.0\nstale_factor = 5\n",
            b'[signals.yaw_rate]\nmessage = "ESP_Sensors"\nsignal = ["YawRate"]\nunit = "rad/s"\nsign = -1\n',
        ]
    if target == "candump":
        return [
            b"(1600000000.000000) can0 0C2#0011223344556677\n(1600000000.010000) can0 130#00\n",
            b"(0.000000) vcan0 1A0#\n(0.020000) vcan0 12345678#DEADBEEF\n",
            b"(1.5) can0 3E0#0102030405060708\n",
        ]
    if target == "decoder":
        seeds = []
        for profile in range(2):
            body = b""
            for k in range(12):
                payload = bytearray(range(k, k + 8))
                body += bytes([k % 3, 0x38, 10]) + bytes(payload)
            seeds.append(bytes([profile]) + body)
        return seeds
    raise ValueError(target)


def run_plain(
    target: Callable[[bytes], str],
    corpus: Iterable[bytes],
    iterations: int,
    seed: int = 0,
    on_defect: Callable[[bytes, Defect], None] | None = None,
    *,
    max_len: int = 8192,
    stop: Callable[[], bool] | None = None,
) -> dict[str, int]:
    """Run ``target`` over the corpus and ``iterations`` mutations of it (each at most
    ``max_len`` bytes); count outcomes.  ``stop()``, checked every 64 inputs, ends it early."""
    rng = random.Random(seed)
    pool = [bytes(c) for c in corpus] or [b""]
    counts: dict[str, int] = {"inputs": 0, "defects": 0}
    for i in range(len(pool) + iterations):
        if stop is not None and not i & 63 and stop():
            break
        data = pool[i] if i < len(pool) else mutate(rng, rng.choice(pool), max_len)
        counts["inputs"] += 1
        try:
            outcome = target(data)
        except Defect as exc:
            counts["defects"] += 1
            if on_defect is not None:
                on_defect(data, exc)
            continue
        counts[outcome] = counts.get(outcome, 0) + 1
        if outcome not in ("ConfigError", "error", "rejected", "empty") and len(pool) < 256:
            pool.append(data)  # keep inputs that got through, as a crude coverage proxy
    return counts


def corpus_from_dir(path: str | os.PathLike[str] | None, target: str) -> list[bytes]:
    if path is None:
        return seed_corpus(target)
    p = Path(path)
    files = sorted(p.iterdir()) if p.is_dir() else [p]
    return [f.read_bytes() for f in files if f.is_file()]


# --------------------------------------------------------------------------- harness entry point


def harness_main(target_name: str, one: Callable[[bytes], str], argv: list[str] | None = None) -> int:
    """Entry point of ``fuzz/fuzz_<target>.py``.

    ``--plain [--iterations N] [--seed S] [CORPUS]``: run the built-in mutator over the corpus
    for a bounded number of iterations and print a JSON summary (works without atheris).
    Otherwise the arguments go to atheris/libFuzzer (``-runs=N``, ``-max_total_time=S``, corpus
    directories, ``-artifact_prefix=DIR/``); atheris missing falls back to ``--plain``.
    """
    import argparse
    import json
    import sys

    args = list(sys.argv[1:] if argv is None else argv)
    import importlib

    try:
        atheris: Any = importlib.import_module("atheris")  # optional, not a project dependency
    except ImportError:
        atheris = None
    if "--plain" in args or atheris is None:
        ap = argparse.ArgumentParser(prog=f"fuzz_{target_name}.py --plain")
        ap.add_argument("--plain", action="store_true")
        ap.add_argument("--iterations", type=int, default=2000)
        ap.add_argument("--seed", type=int, default=0)
        ap.add_argument("--crash-dir", default="")
        ap.add_argument("corpus", nargs="?")
        ns, unknown = ap.parse_known_args(args)
        for a in unknown:  # honour libFuzzer's bound when atheris is missing
            if a.startswith("-runs="):
                ns.iterations = int(a.split("=", 1)[1])
            elif not a.startswith("-") and ns.corpus is None:
                ns.corpus = a
        found: list[str] = []

        def on_defect(data: bytes, exc: Defect) -> None:
            found.append(str(exc)[:300])
            if ns.crash_dir:
                import hashlib

                d = Path(ns.crash_dir)
                d.mkdir(parents=True, exist_ok=True)
                (d / f"crash-{target_name}-{hashlib.sha1(data).hexdigest()[:12]}").write_bytes(data)

        counts = run_plain(one, corpus_from_dir(ns.corpus, target_name), ns.iterations, ns.seed, on_defect)
        unique = sorted(set(found))
        print(json.dumps({"target": target_name, "mode": "plain", **counts, "unique_defects": unique}))
        return 1 if found else 0

    def test_one_input(data: bytes) -> None:
        one(data)

    # coverage of the project's code only: instrumenting numpy/cantools too costs minutes at start-up
    with atheris.instrument_imports(include=["cvsi_can", "tomllib"]):
        for module in ("cvsi_can.config", "cvsi_can.crc", "cvsi_can.io.candump", "cvsi_can.io.dbc"):
            importlib.import_module(module)
    atheris.Setup([sys.argv[0], *args], test_one_input)
    atheris.Fuzz()
    return 0
