"""Decode speed: cvsi-can's compiled codecs vs cantools ``decode_message``, per relevant frame.

Reads the RAV4 recording (comma2k19 (comma.ai), MIT licence), keeps the frames the
``toyota-rav4`` profile uses, and times (1) ``Decoder.decode`` per frame, (2) cantools
``Database.decode_message`` per frame, (3) ``Decoder.decode_arrays`` (vectorized, per ID)
and ``Decoder.decode_words`` (the same on the payloads' words: the replay's entry).
Also times the default profile on synthetic frames with CRC and counter checks, and the
CVSI_Status encoder: ``Encoder.encode`` per tick against cantools ``Message.encode`` of the
same frame (plus the CRC of docs/method.md §7, as the product needs it).
Prints µs per frame and the ratios, all measured in this one run.

    python benchmarks/decode_speed.py
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cantools
import numpy as np

from cvsi_can.config import load_config
from cvsi_can.crc import e2e_crc
from cvsi_can.io.dbc import Decoder, Encoder
from cvsi_can.types import Cvsi, EstimatorKind, TickOutput

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log"


def read_frames(ids: frozenset[int]) -> list[tuple[float, int, bytes]]:
    out = []
    with LOG.open() as fh:
        for line in fh:
            ts, _ch, frame = line.split()
            fid, data = frame.split("#")
            i = int(fid, 16)
            if i in ids:
                out.append((float(ts[1:-1]), i, bytes.fromhex(data)))
    return out


def best_of(fn: Callable[[], None], repeat: int = 5) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def time_decoders(cfg: Any, db: Any, frames: list[tuple[float, int, bytes]]) -> tuple[float, float]:
    """Best-of seconds for Decoder.decode and cantools decode_message over the same frames."""

    def ours() -> None:
        dec = Decoder(cfg).decode
        for t, i, data in frames:
            dec(t, i, data)

    def theirs() -> None:
        dm = db.decode_message
        for _t, i, data in frames:
            dm(i, data)

    return best_of(ours), best_of(theirs)


def main() -> None:
    cfg = load_config(None, "toyota-rav4")
    frames = read_frames(Decoder(cfg).frame_ids)
    n = len(frames)
    db: Any = cantools.database.load_file(str(ROOT / "cvsi_can" / "dbc" / "toyota_rav4.dbc"))

    by_id: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for i in {f[1] for f in frames}:
        sel = [f for f in frames if f[1] == i]
        by_id[i] = (np.array([f[0] for f in sel]), np.frombuffer(b"".join(f[2] for f in sel), np.uint8).reshape(-1, 8))

    def vectorized() -> None:
        d = Decoder(cfg)
        for i, (t, p) in by_id.items():
            d.decode_arrays(i, t, p)

    words = {i: (t, p.view("<u8").reshape(-1)) for i, (t, p) in by_id.items()}

    def on_words() -> None:
        d = Decoder(cfg)
        for i, (t, w) in words.items():
            d.decode_words(i, t, w, lengths=8)

    t_ours, t_theirs = time_decoders(cfg, db, frames)
    t_vec = best_of(vectorized)
    t_words = best_of(on_words)
    print(f"toyota-rav4, {n} relevant frames of the recording")
    print(f"  Decoder.decode           {t_ours / n * 1e6:7.2f} us/frame")
    print(f"  cantools decode_message  {t_theirs / n * 1e6:7.2f} us/frame   (cantools/ours {t_theirs / t_ours:.2f})")
    print(f"  Decoder.decode_arrays    {t_vec / n * 1e6:7.3f} us/frame   ({t_theirs / t_vec:.0f}x cantools' speed)")
    print(f"  Decoder.decode_words     {t_words / n * 1e6:7.3f} us/frame   ({t_theirs / t_words:.0f}x cantools' speed)")

    # default profile: CRC + counter checked on every frame
    dcfg = load_config(None, "default")
    ddb: Any = cantools.database.load_file(str(ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"))
    msgs = [ddb.get_message_by_name(m) for m in ("SteeringWheel", "WheelSpeeds", "ESP_Sensors")]
    synth = []
    for k in range(6000):
        m = msgs[k % 3]
        values = {s.name: 0 for s in m.signals}
        values["Counter"] = (k // 3) % 16
        data = bytearray(m.encode(values))
        data[0] = e2e_crc(m.frame_id, data)
        synth.append((k * 0.01 / 3, m.frame_id, bytes(data)))

    a, b = time_decoders(dcfg, ddb, synth)
    synth_ids = sorted({i for _t, i, _d in synth})
    synth_words = {
        i: (
            np.array([t for t, j, _d in synth if j == i]),
            np.frombuffer(b"".join(d for _t, j, d in synth if j == i), "<u8"),
        )
        for i in synth_ids
    }

    def synth_vectorized() -> None:
        d = Decoder(dcfg)
        for i, (t, w) in synth_words.items():
            d.decode_words(i, t, w, lengths=8)

    c = best_of(synth_vectorized)
    print(f"default (CRC + counter checked), {len(synth)} synthetic frames")
    print(f"  Decoder.decode           {a / len(synth) * 1e6:7.2f} us/frame")
    print(f"  cantools decode_message  {b / len(synth) * 1e6:7.2f} us/frame   (cantools/ours {b / a:.2f}, no checks)")
    print(f"  Decoder.decode_words     {c / len(synth) * 1e6:7.3f} us/frame   (one call per ID: 2,000 frames each)")

    encode_section()


def encode_section() -> None:
    """Encoder.encode vs cantools Message.encode (+ CRC) on a mix of ticks."""
    cfg = load_config(None, "default")
    ddb: Any = cantools.database.load_file(str(ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"))
    msg = ddb.get_message_by_name("CVSI_Status")
    outs = []
    for k in range(2000):
        valid = k % 7 != 0
        outs.append(
            TickOutput(
                time=k * 0.01,
                valid=valid,
                cvsi=Cvsi(k % 7 - 1) if valid else None,
                vch2=None if k % 11 == 0 else (k - 1000) * 3.7,
                q=None,
                speed=15.0 + (k % 50) * 0.3,
                estimator=EstimatorKind(k % 3),
                stale=frozenset({"yaw_rate"}) if k % 13 == 0 else frozenset(),
                transient=k % 5 == 0,
            )
        )
    # the same frames as cantools signal dicts (physical values, SNA by name)
    dicts = []
    for k, o in enumerate(outs):
        v = Encoder.char_velocity(o.vch2)
        d: dict[str, Any] = {s.name: 0 for s in msg.signals}
        d.update(
            Counter=k % 16,
            Valid=int(o.valid),
            CVSI=float(int(o.cvsi)) if o.cvsi is not None else "SNA",
            Estimator=int(o.estimator),
            StaleYawRate=int("yaw_rate" in o.stale),
            Transient=int(o.transient),
            CharVelocity="SNA" if v is None else v,
            VehicleSpeed=o.speed,
        )
        dicts.append(d)

    encode = Encoder(cfg).encode

    def ours() -> None:
        for o in outs:
            encode(o)

    def theirs() -> None:
        me = msg.encode
        for d in dicts:
            data = bytearray(me(d))
            data[0] = e2e_crc(0x3E0, data)

    enc = Encoder(cfg)
    mismatches = sum(enc.encode(o)[1:] != bytes(msg.encode(d))[1:] for o, d in zip(outs, dicts, strict=True))
    a, b = best_of(ours), best_of(theirs)
    n = len(outs)
    print(f"CVSI_Status encode, {n} ticks")
    print(f"  Encoder.encode           {a / n * 1e6:7.2f} us/tick")
    print(f"  cantools Message.encode  {b / n * 1e6:7.2f} us/tick   (+ e2e_crc; cantools/ours {b / a:.1f})")
    print(f"  frames differing from cantools outside the CRC byte: {mismatches}")


if __name__ == "__main__":
    main()
