"""Property-based fuzzing (hypothesis) of the config loader, the frame decoder and the candump parser.

Goal (issue 9): no crash, no hang, no wrong-but-silent result.  The one-input contracts
live in ``fuzz/fuzz_targets.py`` and are shared with the atheris harnesses and
``benchmarks/fuzz_campaign.py``; the regression tests below pin every defect the fuzzers
found (see docs/hardening.md).
"""

from __future__ import annotations

import datetime as dt
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cvsi_can.config import MAX_CONFIG_BYTES, ConfigError, iter_reference, load_config
from cvsi_can.params import QUANTITIES

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fuzz"))
import fuzz_targets as ft  # type: ignore[import-not-found,unused-ignore]  # noqa: E402

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------- TOML writer


def _toml_str(s: str) -> str:
    # json escapes are TOML basic-string escapes, except DEL which TOML wants escaped too
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, dt.datetime | dt.date | dt.time):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_str(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def _toml_doc(items: dict[str, Any]) -> str:
    lines = []
    for dotted, value in items.items():
        key = ".".join(part if part.isidentifier() else _toml_str(part) for part in dotted.split("."))
        lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- strategies

_LEAF_KEYS = sorted(
    {k.replace("<quantity>", q) for k, *_ in iter_reference() for q in QUANTITIES} | {"bogus", "vehicle.bogus"}
)

_scalars = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.integers(min_value=10**300, max_value=10**400),  # beyond a float (D6, fixed)
    st.integers(min_value=-20, max_value=2000),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e6, max_value=1e6),
    st.booleans(),
    st.text(max_size=20),
    st.sampled_from(
        [
            "yaw_rate",
            "lateral_accel",
            "auto",
            "deg",
            "rad",
            "km/h",
            "front",
            "rear",
            "robust",
            "mean",
            "cvsi.dbc",
            "../dbc/cvsi.dbc",
            "/dev/null",
            "~no_such_user_cvsi/x.dbc",  # D6, fixed
            "ESP_Sensors",
            "YawRate",
            "default",
        ]
    ),
    st.datetimes(min_value=dt.datetime(1, 1, 1), max_value=dt.datetime(9999, 1, 1)),
)
_values = st.one_of(
    _scalars,
    st.lists(_scalars, max_size=3),
    st.dictionaries(st.sampled_from(["message", "signal", "unit", "x"]), _scalars, max_size=3),
)


def _consistent(keys: dict[str, Any]) -> dict[str, Any]:
    # drop keys that TOML would reject as redefinitions (a.b and a.b.c); other strategies cover bad TOML
    out: dict[str, Any] = {}
    for k in sorted(keys, key=len):
        if any(k.startswith(p + ".") for p in out):
            continue
        out[k] = keys[k]
    return out


_docs = st.dictionaries(st.sampled_from(_LEAF_KEYS), _values, max_size=8).map(_consistent)


def _expected(cfg: Any, dotted: str) -> Any:
    obj = cfg
    parts = dotted.split(".")
    for part in parts:
        obj = cfg.signals.sources[part] if obj is cfg.signals and part in QUANTITIES else getattr(obj, part)
    return obj


# --------------------------------------------------------------------------- config: properties


@FUZZ
@given(doc=_docs)
def test_config_random_documents_give_config_or_config_error(doc: dict[str, Any]) -> None:
    """Random TOML over the real key space: a Config whose values are what was written, or ConfigError."""
    text = _toml_doc(doc)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "user.toml"
        path.write_text(text, encoding="utf-8")
        try:
            cfg = load_config(path)
        except ConfigError as exc:
            assert str(path) in str(exc) or "profile" in str(exc), str(exc)
            return
        except Exception as exc:  # pragma: no cover - this is the defect being hunted
            pytest.fail(f"{type(exc).__name__} escaped load_config for\n{text}\n{exc}")
    ft._check_config_values(cfg)
    # nothing silently changed: every accepted scalar key holds exactly the written value
    for dotted, value in doc.items():
        if dotted.endswith(".dbc") or dotted in ("signals.dbc", "output.dbc", "profile"):
            continue
        if isinstance(value, bool | int | float | str) and not isinstance(value, dt.datetime):
            got = _expected(cfg, dotted)
            want = (value,) if dotted.endswith(".signal") and isinstance(value, str) else value
            assert got == want, f"{dotted}: wrote {value!r}, Config holds {got!r}"


@FUZZ
@given(data=st.binary(max_size=600))
def test_config_random_bytes(data: bytes) -> None:
    assert ft.config_one(data) in ("Config", "ConfigError")


_DEFAULT_TOML = (ROOT / "cvsi_can" / "profiles" / "default.toml").read_bytes()


@FUZZ
@given(
    edits=st.lists(
        st.tuples(st.integers(0, len(_DEFAULT_TOML) - 1), st.integers(0, 255), st.sampled_from(["set", "ins", "del"])),
        min_size=1,
        max_size=6,
    )
)
def test_config_mutated_profile(edits: list[tuple[int, int, str]]) -> None:
    """Byte mutations of the shipped profile used as a user config."""
    buf = bytearray(_DEFAULT_TOML)
    for pos, byte, op in edits:
        pos %= max(1, len(buf))
        if op == "set":
            buf[pos] = byte
        elif op == "ins":
            buf.insert(pos, byte)
        else:
            del buf[pos : pos + byte % 16 + 1]
    assert ft.config_one(bytes(buf)) in ("Config", "ConfigError")


@FUZZ
@given(name=st.text(max_size=30))
@example(name="d" * 300)  # D6, fixed: "File name too long"
@example(name="../profiles/default")
@example(name="/etc/passwd")
@example(name="default\x00")
@example(name="")
def test_config_profile_names_are_data(name: str) -> None:
    """A profile name can only pick a shipped profile: no path, no traversal."""
    try:
        cfg = load_config(None, name)
    except ConfigError:
        return
    assert name == cfg.profile and "/" not in name and "\\" not in name and not name.startswith(".")


# --------------------------------------------------------------------------- config: regressions found by fuzzing


_CRASHERS = {
    "deep_array": "description = " + "[" * 5000 + "]" * 5000 + "\n",
    "deep_inline_table": "description = " + "{a=" * 3000 + "1" + "}" * 3000 + "\n",
    "int_too_large_for_float": "[vehicle]\nmass = " + "9" * 400 + "\n",
    "int_over_str_digit_limit": "[vehicle]\nmass = " + "9" * 5000 + "\n",
    "dbc_unknown_user_home": '[signals]\ndbc = "~no_such_user_cvsi/x.dbc"\n',
    "dbc_nul_byte": '[signals]\ndbc = "a\\u0000b.dbc"\n',
    "output_dbc_nul_byte": '[output]\ndbc = "x\\u0000.dbc"\n',
    "profile_name_too_long": 'profile = "' + "d" * 300 + '"\n',
}


@pytest.mark.parametrize("name", sorted(_CRASHERS))
def test_config_crashers_found_by_fuzzing_raise_config_error(name: str, tmp_path: Path) -> None:
    path = tmp_path / f"{name}.toml"
    path.write_text(_CRASHERS[name], encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in str(info.value)


def test_config_path_with_nul_byte_is_config_error() -> None:
    with pytest.raises(ConfigError):
        load_config("user\x00.toml")


def test_config_size_limit(tmp_path: Path) -> None:
    path = tmp_path / "huge.toml"
    path.write_bytes(b"# padding\n" * (MAX_CONFIG_BYTES // 10 + 1))
    with pytest.raises(ConfigError, match="at most"):
        load_config(path)


def test_config_is_data_not_code(tmp_path: Path) -> None:
    """A string that looks like code is kept as text where text is allowed and rejected elsewhere."""
    marker = tmp_path / "pwned"
    payload = f"__import__('pathlib').Path({str(marker)!r}).touch()"
    path = tmp_path / "evil.toml"
    path.write_text(f"description = {_toml_str(payload)}\n", encoding="utf-8")
    assert load_config(path).description == payload
    path.write_text(f"[estimator]\nsource = {_toml_str(payload)}\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"estimator\.source"):
        load_config(path)
    assert not marker.exists()


def test_no_eval_or_dynamic_import_in_the_package() -> None:
    """Config is data: nothing in cvsi_can evaluates text or imports a module by a configured name."""
    import re

    pattern = re.compile(r"\b(eval|exec|__import__|import_module|compile)\s*\(|pickle\.loads?|yaml\.load\(|shell=True")
    # reviewed sites: the CLI registry imports its own subcommand modules from a constant tuple
    allowed = {("cvsi_can/cli/__init__.py", 'importlib.import_module(f"{__name__}.{name}")')}
    hits = []
    for src in sorted((ROOT / "cvsi_can").rglob("*.py")):
        rel = src.relative_to(ROOT).as_posix()
        for lineno, line in enumerate(src.read_text(encoding="utf-8").splitlines(), 1):
            code = line.split("#", 1)[0]
            if not pattern.search(code) or "re.compile" in code:
                continue
            if any(rel == f and snippet in code for f, snippet in allowed):
                continue
            hits.append(f"{rel}:{lineno}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_mutator_is_deterministic() -> None:
    import random

    a = [ft.mutate(random.Random(3), b"hello world") for _ in range(3)]
    b = [ft.mutate(random.Random(3), b"hello world") for _ in range(3)]
    assert a == b


# --------------------------------------------------------------------------- frame decoder


_frame_bytes = st.binary(min_size=0, max_size=400)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(profile=st.integers(0, 1), body=_frame_bytes)
def test_decoder_fuzz_matches_cantools_oracle(profile: int, body: bytes) -> None:
    """Arbitrary IDs/payloads/DLCs (CRC and counter fixed up or not): never raises, never NaN,
    accepted values equal cantools' decode, rejections counted with the oracle's reasons,
    and the vectorized path agrees with the per-frame path."""
    assert ft.decoder_one(bytes([profile]) + body) in ("samples", "rejected", "empty")


@settings(max_examples=60, deadline=None)
@given(
    profile=st.integers(0, 1),
    frames=st.lists(
        st.tuples(st.integers(0, 2), st.integers(0, 255), st.binary(min_size=8, max_size=8)), min_size=1, max_size=60
    ),
)
def test_decoder_fuzz_valid_crc_random_content(profile: int, frames: list[tuple[int, int, bytes]]) -> None:
    """Frames of the profile's messages with the CRC and alive counter made right: content reaches
    the SNA/range checks and must still match the oracle."""
    body = b"".join(bytes([sel, 0x38, step]) + payload for sel, step, payload in frames)
    assert ft.decoder_one(bytes([profile]) + body) in ("samples", "rejected")


def _valid_frame(name: str, counter: int, **values: float) -> tuple[int, bytes]:
    import cantools

    from cvsi_can.crc import e2e_crc

    db: Any = cantools.database.load_file(str(ROOT / "dbc" / "cvsi.dbc"))
    msg = db.get_message_by_name(name)
    base = {s.name: 0 for s in msg.signals}
    data = bytearray(msg.encode({**base, **values, "Counter": counter}, strict=False))
    data[0] = e2e_crc(msg.frame_id, data)
    return msg.frame_id, bytes(data)


@pytest.mark.parametrize(
    "name,values",
    [
        ("SteeringWheel", {"SteeringWheelAngle": 45.3}),
        ("ESP_Sensors", {"YawRate": 12.5, "LateralAccel": 3.2}),
        ("WheelSpeeds", {"WheelSpeedFL": 72.0, "WheelSpeedFR": 72.5, "WheelSpeedRL": 71.0, "WheelSpeedRR": 71.5}),
    ],
)
def test_every_single_and_double_bit_flip_is_caught(name: str, values: dict[str, float]) -> None:
    """Exhaustive: each of the 64 single and 2016 double bit flips of a valid frame is rejected
    (CRC-8/SAE-J1850 has Hamming distance >= 3 over 72 bits), counted as 'crc', never a sample."""
    from cvsi_can.io.dbc import Decoder

    cfg = load_config(None, "default")
    can_id, good = _valid_frame(name, 5, **values)
    dec = Decoder(cfg)
    assert dec.decode(0.0, can_id, good)  # the unflipped frame is good
    flips = [(i,) for i in range(64)] + [(i, j) for i in range(64) for j in range(i + 1, 64)]
    passed = []
    for n, bits in enumerate(flips):
        dec.reset()
        word = int.from_bytes(good, "little")
        for b in bits:
            word ^= 1 << b
        if dec.decode(1.0 + n, can_id, word.to_bytes(8, "little")):
            passed.append(bits)
    assert not passed, f"bit flips {passed[:5]} decoded as samples"
    crc_rejections = sum(v for (q, r), v in dec.rejections.items() if r == "crc")
    assert crc_rejections == len(flips) * len(Decoder(cfg).decode(0.0, can_id, good))


def test_replayed_and_duplicated_frames_are_caught_by_the_counter() -> None:
    """A valid frame repeated (same counter) or from the past (counter jumps back) is a counter rejection."""
    from cvsi_can.io.dbc import Decoder

    dec = Decoder(load_config(None, "default"))
    frames = [_valid_frame("ESP_Sensors", c, YawRate=1.0, LateralAccel=0.5) for c in range(4)]
    assert dec.decode(0.00, *frames[0]) and dec.decode(0.01, *frames[1])
    assert dec.decode(0.02, *frames[1]) == []  # duplicate
    assert dec.decode(0.03, *frames[0]) == []  # replay of an old frame
    assert dec.rejections[("yaw_rate", "counter")] == 2 and dec.rejections[("lateral_accel", "counter")] == 2


# --------------------------------------------------------------------------- candump parser

_GOOD_LINE = st.builds(
    lambda sec, us, iface, ext, can_id, data: (
        f"({sec}.{us:06d}) {iface} {(f'{can_id & 0x1FFFFFFF:08X}' if ext else f'{can_id & 0x7FF:03X}')}#{data.hex()}"
    ),
    st.integers(0, 2_000_000_000),
    st.integers(0, 999_999),
    st.sampled_from(["can0", "vcan0", "can1", "slcan0"]),
    st.booleans(),
    st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=8),
)
# lines whose verdict is known without parsing: "ok" (a frame), "blank", "bad" (never candump)
_KNOWN_LINE = st.sampled_from(
    [
        ("blank", ""),
        ("blank", "   "),
        ("ok", "(1.0) can0 123#R"),
        ("ok", "(1.0) can0 123##1AABB"),
        ("ok", "(1.0) can0 20000080#0000000000000000"),
        ("ok", "(1.000000) can0 123#11.22.33"),
        ("ok", "(1.0000001) can0 123#00 R"),
        ("bad", "(1.000000) can0 1234#00"),
        ("bad", "(1.000000) can0 800#00"),
        ("bad", "(1.000000) can0 123#0"),
        ("bad", "(1.000000) can0 123#001122334455667788"),
        ("bad", "(1.000000) \x1b[2Jcan0 123#00"),
    ]
)
_ODD_LINE = st.one_of(
    st.tuples(st.just("?"), st.text(alphabet="()0123456789.#abcdefABCDEF RrTt_-\t\r", max_size=60)),
    _KNOWN_LINE,
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    lines=st.lists(st.one_of(st.tuples(st.just("ok"), _GOOD_LINE), _ODD_LINE), max_size=12),
    crlf=st.booleans(),
)
def test_candump_fuzz_lines(lines: list[tuple[str, str]], crlf: bool) -> None:
    """Random/mutated candump lines: both readers agree and match the oracle (inside candump_one,
    which raises Defect otherwise); where every line's verdict is known, the outcome is the one
    the lines imply: any bad line -> error, else frames if any frame line, else empty."""
    eol = "\r\n" if crlf else "\n"
    outcome = ft.candump_one(eol.join(text for _, text in lines).encode("ascii") + eol.encode())
    kinds = {kind for kind, _ in lines}
    if "?" not in kinds:
        assert outcome == ("error" if "bad" in kinds else "frames" if "ok" in kinds else "empty")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=300))
def test_candump_fuzz_bytes(data: bytes) -> None:
    """Arbitrary bytes: a non-ASCII byte on any line, or a NUL, can never be candump (error);
    only whitespace is an empty log; the two readers agree (candump_one)."""
    outcome = ft.candump_one(data)
    if any(b >= 0x80 or b == 0 for b in data):
        assert outcome == "error"
    elif not data.strip():
        assert outcome == "empty"


_CANDUMP_REGRESSIONS = {
    "iface_paren": b"(1.000000) c)n0 123#00\n",
    "iface_non_ascii": b"(1.000000) \xe3an0 123#00\n",
    "ts_5000_digits": b"(" + b"1" * 5000 + b".000000) can0 123#00\n",
}


@pytest.mark.parametrize("name", sorted(_CANDUMP_REGRESSIONS))
def test_candump_regressions(name: str) -> None:
    """Inputs the candump fuzzer found: both readers must raise CandumpError naming FILE:LINE."""
    from cvsi_can.io import candump

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{name}.log"
        path.write_bytes(_CANDUMP_REGRESSIONS[name])
        with pytest.raises(candump.CandumpError, match=rf"^{path}:\d+: "):
            list(candump.iter_frames(path))
        with pytest.raises(candump.CandumpError, match=rf"^{path}:\d+: "):
            for ch in candump.iter_chunks(path):
                [ch.frame(i) for i in range(len(ch))]


def test_candump_timestamp_beyond_int64_microseconds() -> None:
    """Found by fuzzing: 10^20 s overflowed the vectorized reader's int64 arrays (OverflowError)
    while the exact reader accepted it.  20 digits of seconds exceed the documented 12: both
    readers must stop at line 2 with a timestamp error."""
    from cvsi_can.io import candump

    data = b"(1.000000) can0 123#00\n(99999999999999999999.000000) can0 123#00\n"
    assert ft.candump_one(data) == "error"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.log"
        path.write_bytes(data)
        for read in (lambda: list(candump.iter_frames(path)), lambda: list(candump.iter_chunks(path))):
            with pytest.raises(candump.CandumpError) as exc:
                read()
            assert (exc.value.line_no, exc.value.kind) == (2, "timestamp")


# --------------------------------------------------------------------------- monitor (status frames off the bus)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    mode=st.sampled_from(["watch", "core"]),
    start=st.floats(0, 2e9),
    frames=st.lists(
        st.tuples(
            st.sampled_from([0.001, 0.01, 0.02, -0.5, 5.0, 3600.0, -3600.0, 1e6]),
            st.sampled_from([0x0C2, 0x130, 0x1A0, 0x3E0, 0x123]),
            st.binary(max_size=8),
            st.booleans(),
        ),
        max_size=40,
    ),
    later=st.floats(-10, 1e4),
)
def test_monitor_survives_arbitrary_frames_and_clock_jumps(
    mode: str, start: float, frames: list[tuple[float, int, bytes, bool]], later: float
) -> None:
    """`cvsi-can monitor` decodes CVSI_Status and input frames off a bus it does not control: random
    payloads (bad CRC, wrong DLC), error frames and receive-clock jumps of ±1 h never crash it; a
    jump forward is not ticked through (at most MAX_CATCH_UP s of ticks per call, not 10^6 s of
    them); no input counts more samples than frames of its message were fed; the screen has a
    row per input."""
    from cvsi_can.monitor import MAX_CATCH_UP, BusMonitor, render_text

    cfg = load_config(None, "default")
    m = BusMonitor(cfg, mode)
    ts = start
    fed: dict[int, int] = {}
    for dt_, can_id, data, err in frames:
        ts += dt_
        is_err = err and can_id == 0x123
        m.feed(ts, can_id, data, is_error_frame=is_err)
        m.idle(ts + 0.05)
        if not is_err:
            fed[can_id] = fed.get(can_id, 0) + 1
    snap = m.snapshot(ts + later)
    text = render_text(snap)
    msg_id = {"SteeringWheel": 0x0C2, "ESP_Sensors": 0x130, "WheelSpeeds": 0x1A0}  # dbc/cvsi.dbc
    for view in snap.inputs:
        assert view.frames <= fed.get(msg_id[view.message], 0), view
        assert view.age is None or view.age >= 0.0
        assert sum(line.startswith(view.quantity + " ") for line in text.splitlines()) == 1
    seen = sum(snap.classes.values())
    if mode == "core":
        calls = 2 * len(frames)
        assert seen <= calls * (MAX_CATCH_UP * cfg.loop.rate + 2)
    else:
        assert seen <= fed.get(0x3E0, 0)  # watch mode counts the daemon's status frames
