"""io/plan.py: the cached DBC plans decode and encode exactly as the Decoder/Encoder built from
the DBC, are rebuilt when a DBC changes, and let a candump replay start without cantools."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest

from cvsi_can.config import Config, load_config
from cvsi_can.crc import e2e_crc
from cvsi_can.io import plan
from cvsi_can.io.dbc import Decoder, Encoder
from cvsi_can.params import QUANTITIES, SignalSource

ROOT = Path(__file__).resolve().parents[1]
DBC_DIR = ROOT / "cvsi_can" / "dbc"
# a bus unit for each quantity family (the unit only scales; any valid one will do)
UNIT = {"steering_wheel_angle": "deg", "yaw_rate": "deg/s", "lateral_accel": "m/s^2"}


@pytest.fixture(autouse=True)
def _private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("CVSI_CAN_NO_PLAN_CACHE", raising=False)
    monkeypatch.setattr(plan, "_store", True)
    plan._memo.clear()


def _restored_decoder(config: Config) -> Decoder:
    """Built and stored, then (memo forgotten) restored from the file: the path a new process takes."""
    plan.decoder(config)
    plan._memo.clear()
    files = list(plan.cache_dir().glob("*.plan"))  # type: ignore[union-attr]
    assert files, "the plan was not stored"
    return plan.decoder(config)


def _signal_configs(profile: str) -> list[tuple[Config, Any]]:
    """Configs whose quantities, seven at a time, read every integer signal of every message of
    the profile's DBC (so every signal of every shipped DBC goes through a plan)."""
    base = load_config(None, profile)
    path = base.signals.dbc
    db: Any = cantools.database.load_file(path)
    signals = [(m, s) for m in db.messages for s in m.signals if not s.is_float and m.length <= 8]
    configs = []
    for i in range(0, len(signals), len(QUANTITIES)):
        sources = {}
        for q, (m, s) in zip(QUANTITIES, signals[i : i + len(QUANTITIES)], strict=False):
            unit = UNIT.get(q, "km/h")
            sources[q] = SignalSource(message=m.name, signal=(s.name,), unit=unit, dbc=path)
        cfg = base.replace(signals=dataclasses.replace(base.signals, sources=sources))
        configs.append((cfg, db))
    return configs


def _payloads(msg: Any, rng: np.random.Generator) -> list[bytes]:
    """Random payloads, and for each signal its edge raws and every value-table raw (SNA, invalid
    names, ...), with the CRC of docs/method.md §7 made right where the message has one."""
    out = [bytes(rng.integers(0, 256, msg.length, dtype=np.uint8)) for _ in range(40)]
    for s in msg.signals:
        raws = {0, (1 << s.length) - 1, 1 << (s.length - 1), (1 << (s.length - 1)) - 1, *(s.choices or {})}
        if s.minimum is not None:
            raws |= {round((s.minimum - s.offset) / s.scale) + d for d in (-1, 0)}
        if s.maximum is not None:
            raws |= {round((s.maximum - s.offset) / s.scale) + d for d in (0, 1)}
        for raw in raws:
            base = bytearray(rng.integers(0, 256, msg.length, dtype=np.uint8))
            out.append(_with_raw(msg, s, base, int(raw)))
    if any(s.name == "CRC" for s in msg.signals):
        out = [bytes([e2e_crc(msg.frame_id, p)]) + p[1:] for p in out]
    return out


def _with_raw(msg: Any, sig: Any, data: bytearray, raw: int) -> bytes:
    """``data`` with ``sig``'s field set to the unsigned ``raw`` (DBC bit numbering)."""
    mask = (1 << sig.length) - 1
    raw &= mask
    n = msg.length
    if sig.byte_order == "little_endian":
        word = int.from_bytes(data, "little")
        word = (word & ~(mask << sig.start)) | (raw << sig.start)
        return word.to_bytes(n, "little")
    msb = (n - 1 - sig.start // 8) * 8 + sig.start % 8
    shift = msb - sig.length + 1
    word = int.from_bytes(data, "big")
    word = (word & ~(mask << shift)) | (raw << shift)
    return word.to_bytes(n, "big")


@pytest.mark.parametrize("profile", ["default", "toyota-rav4"])
def test_plan_decodes_every_signal_of_every_shipped_dbc_as_the_decoder(profile: str) -> None:
    rng = np.random.default_rng(5)
    checked = 0
    covered: set[tuple[str, str]] = set()
    configs = _signal_configs(profile)
    for cfg, db in configs:
        covered |= {(src.message, src.signal[0]) for src in cfg.signals.sources.values()}
        fresh = Decoder(cfg)
        restored = _restored_decoder(cfg)
        assert restored is not fresh
        for m in db.messages:
            if m.frame_id not in fresh.frame_ids:
                continue
            payloads = _payloads(m, rng)
            for i, data in enumerate(payloads):
                t = 0.01 * i
                want = fresh.decode(t, m.frame_id, data, m.is_extended_frame)
                got = restored.decode(t, m.frame_id, data, m.is_extended_frame)
                # NaN (a quality rule) compares by its repr
                assert repr(got) == repr(want), (m.name, data.hex())
                checked += 1
            arr = np.frombuffer(b"".join(payloads), np.uint8).reshape(-1, m.length)
            times = 100.0 + 0.01 * np.arange(arr.shape[0])
            want_a = fresh.decode_arrays(m.frame_id, times, arr, m.is_extended_frame)
            got_a = restored.decode_arrays(m.frame_id, times, arr, m.is_extended_frame)
            assert want_a.keys() == got_a.keys()
            for q in want_a:
                for w, g in zip(want_a[q], got_a[q], strict=True):
                    np.testing.assert_array_equal(g, w)
        assert restored.rejections == fresh.rejections
    db = configs[0][1]
    assert covered == {(m.name, s.name) for m in db.messages for s in m.signals if not s.is_float}
    assert checked >= 10 * len(covered)


def test_restored_encoder_matches_on_a_replay(tmp_path: Path) -> None:
    """A whole replay through restored plans (decoder, encoder) writes the bytes of one with
    freshly built ones (plans off)."""
    from cvsi_can.replay import replay_file

    log = ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log"
    cfg = load_config(None, "toyota-rav4")
    os.environ["CVSI_CAN_NO_PLAN_CACHE"] = "1"
    try:
        replay_file(log, cfg, log_out=tmp_path / "fresh.log", csv_out=tmp_path / "fresh.csv")
    finally:
        del os.environ["CVSI_CAN_NO_PLAN_CACHE"]
    replay_file(log, cfg, log_out=tmp_path / "store.log")  # builds and stores
    plan._memo.clear()
    replay_file(log, cfg, log_out=tmp_path / "cached.log", csv_out=tmp_path / "cached.csv")
    assert (tmp_path / "cached.log").read_bytes() == (tmp_path / "fresh.log").read_bytes()
    assert (tmp_path / "cached.csv").read_bytes() == (tmp_path / "fresh.csv").read_bytes()


def test_changed_dbc_rebuilds_the_plan(tmp_path: Path) -> None:
    base = load_config(None, "default")
    dbc = tmp_path / "bus.dbc"
    text = (DBC_DIR / "cvsi.dbc").read_text(encoding="cp1252")
    dbc.write_text(text, encoding="cp1252")
    cfg = base.replace(signals=dataclasses.replace(base.signals, dbc=str(dbc)))
    enc_id = Encoder(cfg).can_id
    assert enc_id
    before = _restored_decoder(cfg)
    stored = len(list(plan.cache_dir().glob("*.plan")))  # type: ignore[union-attr]
    # the steering wheel angle's scale doubled (0.1 -> 0.2 deg/bit)
    line = next(x for x in text.splitlines() if "SG_ SteeringWheelAngle " in x)
    assert "(0.1," in line
    dbc.write_text(text.replace(line, line.replace("(0.1,", "(0.2,")), encoding="cp1252")
    plan._memo.clear()
    after = plan.decoder(cfg)
    data = bytes([0, 0, 100, 0, 0, 0, 0, 0])
    data = bytes([e2e_crc(0xC2, data)]) + data[1:]
    (x0,) = before.decode(0.0, 0xC2, data)
    (x1,) = after.decode(0.0, 0xC2, data)
    assert x1.value == pytest.approx(2 * x0.value)
    assert repr(plan.decoder(cfg).decode(0.0, 0xC2, data)) == repr(Decoder(cfg).decode(0.0, 0xC2, data))
    assert len(list(plan.cache_dir().glob("*.plan"))) == stored + 1  # type: ignore[union-attr]


def test_corrupt_or_foreign_cache_file_is_rebuilt_not_run(tmp_path: Path) -> None:
    import pickle

    cfg = load_config(None, "default")
    key = plan.plan_key("decoder", cfg)
    directory = plan.cache_dir()
    assert key is not None and directory is not None
    directory.mkdir(parents=True, exist_ok=True)  # (load_config stored its plans there)
    path = directory / f"{key}.plan"
    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self) -> tuple[Any, ...]:
            return (os.system, (f"touch {marker}",))

    for junk in (b"\x80\x05garbage", pickle.dumps(("decoder", Evil()))):
        path.write_bytes(junk)
        plan._memo.clear()
        dec = plan.decoder(cfg)
        assert isinstance(dec, Decoder) and dec.frame_ids == Decoder(cfg).frame_ids
        assert not marker.exists()
        # rewritten with a good plan
        assert plan._restore(path.read_bytes())[1].frame_ids == dec.frame_ids


def test_candump_replay_imports_neither_python_can_nor_cantools(tmp_path: Path) -> None:
    log = tmp_path / "in.log"
    lines = (ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log").read_bytes().splitlines(keepends=True)
    log.write_bytes(b"".join(lines[:500]))
    probe = (
        "import sys; from cvsi_can.cli import main; rc = main(sys.argv[1:]);"
        "print(sorted(m for m in ('can', 'cantools', 'pandas', 'asammdf') if m in sys.modules))"
    )
    args = [sys.executable, "-c", probe, "replay", str(log), "--profile", "toyota-rav4", "-o", str(tmp_path / "o.log")]
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    first = subprocess.run(args, capture_output=True, text=True, env=env, check=True)
    assert "cantools" in first.stdout  # the first run builds the plans with cantools ...
    again = subprocess.run(args, capture_output=True, text=True, env=env, check=True)
    assert again.stdout.strip().splitlines()[-1] == "[]"  # ... the next needs none of them
    assert (tmp_path / "o.log").stat().st_size > 0


def test_only_an_offline_command_writes_plans(monkeypatch: pytest.MonkeyPatch) -> None:
    """The daemon reads plans but writes none (least privilege: it opens no file for writing)."""
    monkeypatch.setattr(plan, "_store", False)
    cfg = load_config(None, "toyota-rav4")
    assert isinstance(plan.decoder(cfg), Decoder)
    assert not plan.cache_dir().exists()  # type: ignore[union-attr]
    plan.store_plans()
    plan._memo.clear()
    plan.decoder(cfg)
    assert len(list(plan.cache_dir().glob("*.plan"))) == 1  # type: ignore[union-attr]
