"""Golden outputs of the monitor core, in two parts:

* ``tests/files/core_golden/classes.txt`` — reviewable text: per drive, the runs of its
  reported class (``start–end  class`` in seconds of the drive, ``sna`` with the input
  groups that were stale or implausible), so that a change of behaviour shows in a diff as
  *which* class changed *where*;
* ``tests/files/core_golden/hashes.json`` — per drive a SHA-256 of its input frames (so a
  change of the simulator or of the recording is told apart from a change of the core), of
  its CVSI_Status payloads, of every ``TickOutput`` field (floats by ``repr``, so exact) and,
  separately, of the core's counters (``stats``): a speed-up of ``core.step_values`` /
  ``MonitorCore.tick`` must leave all of them bit-for-bit unchanged.

The drives: the simulator's scenarios on the default profile (two seeds), one of them with
stale / babbling inputs, one fed through ``hold`` instead of ``feed``, and the RAV4
recording (comma2k19 (comma.ai), MIT licence) on ``toyota-rav4``.  Every drive runs with
``filter_cutoff`` pinned to 2.0 and 5.0 Hz so the golden does not follow shipped defaults.

Regenerate it only for an intended change of the outputs, and review the diff of
classes.txt:

    python tests/test_core_golden.py --regenerate
"""

from __future__ import annotations

import difflib
import hashlib
import json
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from cvsi_can.config import Config, load_config
from cvsi_can.core import MonitorCore
from cvsi_can.types import Sample, TickOutput

ROOT = Path(__file__).resolve().parents[1]
GOLDEN_DIR = ROOT / "tests" / "files" / "core_golden"
CLASSES = GOLDEN_DIR / "classes.txt"
HASHES = GOLDEN_DIR / "hashes.json"
RAV4 = ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log"

SCENARIOS = ("straight", "slalom", "breakaway", "mu-split", "circle", "sine-dwell", "oversteer-vehicle")
SEEDS = (1, 7)
CUTOFFS = (2.0, 5.0)

# (timestamp, arbitration_id, data, is_extended_id)
FrameTuple = tuple[float, int, bytes, bool]


def _config(profile: str, cutoff: float, **estimator: object) -> Config:
    cfg = load_config(None, profile)
    return cfg.replace(estimator=_replace(cfg.estimator, filter_cutoff=cutoff, **estimator))


def _replace(obj: object, **changes: object) -> object:
    import dataclasses

    return dataclasses.replace(obj, **changes)  # type: ignore[type-var]


def _sim_frames(scenario: str, seed: int) -> list[FrameTuple]:
    from cvsi_can.sim import simulate_drive

    drive = simulate_drive(load_config(None, "default"), scenario, seed=seed)
    return [(f.timestamp, f.arbitration_id, bytes(f.data), f.is_extended_id) for f in drive.frames]


def _degraded(frames: list[FrameTuple], cfg: Config) -> list[FrameTuple]:
    """Stale yaw rate (auto falls back to a_y), stale steering (invalid) and a babbling node."""
    decoder = MonitorCore(cfg).decoder
    carries: dict[str, int] = {}
    for ts, fid, data, ext in frames[:200]:
        for s in decoder.decode(ts, fid, data, ext):
            carries[s.quantity] = fid
    yaw_id, steer_id = carries["yaw_rate"], carries["steering_wheel_angle"]
    out: list[FrameTuple] = []
    for f in frames:
        t, fid = f[0], f[1]
        if fid == yaw_id and 3.0 <= t < 4.0:
            continue
        if fid == steer_id and 6.0 <= t < 6.4:
            continue
        out.append(f)
        if 8.0 <= t < 8.5:
            out.extend([f] * 4)  # the same frame again: a second sender on the ID
    return out


def _degraded_samples(frames: list[FrameTuple], cfg: Config) -> list[Sample]:
    """Decoded samples with faults the frame level cannot make past the decoder's checks: a
    yaw rate missing (auto falls back to a_y), jumps, a babbling sender and a frozen
    steering wheel (the stuck check)."""
    decoder = MonitorCore(cfg).decoder
    out: list[Sample] = []
    frozen: float | None = None
    for ts, fid, data, ext in frames:
        for s in decoder.decode(ts, fid, data, ext):
            t, q = s.timestamp, s.quantity
            if q == "yaw_rate" and 2.0 <= t < 2.6:
                continue
            if q == "yaw_rate" and 4.0 <= t < 4.05:
                s = Sample(q, s.value + 0.5, t)  # a jump: implausible
            if q == "steering_wheel_angle" and 9.0 <= t < 11.0:
                frozen = s.value if frozen is None else frozen
                s = Sample(q, frozen, t)
            out.append(s)
            if q.startswith("wheel_speed") and 6.0 <= t < 6.3:
                out.extend([s] * 5)  # babbling
    return out


def run_samples(samples: list[Sample], cfg: Config) -> dict[str, str]:
    return run([], cfg, samples=samples)


def _rav4_frames() -> list[FrameTuple]:
    from cvsi_can.io.candump import iter_frames

    return [
        (fr.timestamp, fr.arbitration_id, fr.data, fr.is_extended_id)
        for _, _, fr in iter_frames(RAV4)
        if not (fr.is_error_frame or fr.is_remote_frame)
    ]


def _ticks(frames: list[FrameTuple], rate: float) -> Iterator[float]:
    t0, t1 = frames[0][0], frames[-1][0]
    k = 0
    while True:
        t = t0 + 0.005 + k / rate
        if t > t1:
            return
        yield t
        k += 1


def _fields(out: TickOutput) -> str:
    # frozensets sorted: their iteration order follows the (randomised) string hash
    return repr(
        (
            out.time,
            out.valid,
            out.cvsi,
            out.vch2,
            out.q,
            out.speed,
            out.steering_wheel_angle,
            out.yaw_rate,
            out.lateral_accel,
            out.estimator,
            sorted(out.stale),
            sorted(out.implausible),
            out.transient,
            out.low_excitation,
            out.sideslip_rate,
            out.sideslip,
            out.evidence,
        )
    )


def _groups(names: frozenset[str]) -> list[str]:
    return sorted({"wheel_speed" if q.startswith("wheel_speed") else q for q in names})


class _Runs:
    """Run-length text of the reported class: one line per run."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self._key: str | None = None
        self._start = self._end = 0.0

    def add(self, t: float, out: TickOutput) -> None:
        if out.cvsi is not None and out.valid:
            key = str(int(out.cvsi))
        else:
            why = [f"stale {g}" for g in _groups(out.stale)] + [f"implausible {g}" for g in _groups(out.implausible)]
            key = "sna" + (f" ({', '.join(why)})" if why else "")
        if key != self._key:
            self.flush()
            self._key, self._start = key, t
        self._end = t

    def flush(self) -> None:
        if self._key is not None:
            self.lines.append(f"{self._start:8.3f}-{self._end:8.3f}  {self._key}")
        self._key = None


def run(
    frames: list[FrameTuple], cfg: Config, *, via_hold: bool = False, samples: list[Sample] | None = None
) -> dict[str, str]:
    """Feed ``frames`` (or hold ``samples``) in time order, tick at the loop rate, hash."""
    core = MonitorCore(cfg)
    runs = _Runs()
    h_in, h_pay, h_out = hashlib.sha256(), hashlib.sha256(), hashlib.sha256()
    for f in frames:
        h_in.update(repr((f[0], f[1], f[3])).encode() + f[2])
    if samples is not None:
        h_in.update(repr(samples).encode())
        frames = [(s.timestamp, 0, b"", False) for s in samples]
    i, n = 0, len(frames)
    start = frames[0][0] if frames else 0.0
    for t in _ticks(frames, cfg.loop.rate):
        while i < n and frames[i][0] <= t:
            if samples is not None:
                core.hold(samples[i])
                i += 1
                continue
            ts, fid, data, ext = frames[i]
            if via_hold:
                for s in core.decoder.decode(ts, fid, data, ext):
                    core.hold(s)
            else:
                core.feed(ts, fid, data, is_extended_id=ext)
            i += 1
        out, payload = core.tick(t)
        h_pay.update(payload)
        h_out.update(_fields(out).encode() + b"\n")
        runs.add(t - start, out)
    runs.flush()
    stats = hashlib.sha256(json.dumps(core.stats, sort_keys=True).encode()).hexdigest()  # the counters, apart
    return {
        "inputs": h_in.hexdigest(),
        "payloads": h_pay.hexdigest(),
        "outputs": h_out.hexdigest(),
        "stats": stats,
        "classes": "\n".join(runs.lines),
    }


def drives() -> Iterator[tuple[str, Callable[[], dict[str, str]]]]:
    """(name, compute) of every golden drive; frames are simulated once per scenario/seed."""
    cache: dict[tuple[str, int], list[FrameTuple]] = {}

    def sim(scenario: str, seed: int) -> list[FrameTuple]:
        if (scenario, seed) not in cache:
            cache[(scenario, seed)] = _sim_frames(scenario, seed)
        return cache[(scenario, seed)]

    for scenario in SCENARIOS:
        for seed in SEEDS:
            for fc in CUTOFFS:
                yield (
                    f"{scenario}/seed{seed}/fc{fc:g}",
                    lambda s=scenario, sd=seed, fc=fc: run(sim(s, sd), _config("default", fc)),  # type: ignore[misc]
                )
    for fc in CUTOFFS:
        yield (
            f"slalom-degraded-auto/seed1/fc{fc:g}",
            lambda fc=fc: run(  # type: ignore[misc]
                _degraded(sim("slalom", 1), _config("default", fc)), _config("default", fc, source="auto")
            ),
        )
        yield (
            f"sine-dwell-lateral-accel-hold/seed1/fc{fc:g}",
            lambda fc=fc: run(  # type: ignore[misc]
                sim("sine-dwell", 1), _config("default", fc, source="lateral_accel"), via_hold=True
            ),
        )
        yield (
            f"slalom-degraded-samples-auto/seed7/fc{fc:g}",
            lambda fc=fc: run_samples(  # type: ignore[misc]
                _degraded_samples(sim("slalom", 7), _config("default", fc)), _config("default", fc, source="auto")
            ),
        )
        yield (
            f"circle-mean-speed/seed7/fc{fc:g}",
            lambda fc=fc: run(sim("circle", 7), _config("default", fc, speed_method="mean")),  # type: ignore[misc]
        )
    if RAV4.exists():
        rav4: list[list[FrameTuple]] = []

        def rav4_frames() -> list[FrameTuple]:
            if not rav4:
                rav4.append(_rav4_frames())
            return rav4[0]

        for fc in CUTOFFS:
            yield (f"rav4/fc{fc:g}", lambda fc=fc: run(rav4_frames(), _config("toyota-rav4", fc)))  # type: ignore[misc]


def _read_classes() -> dict[str, str]:
    """classes.txt: ``== name`` then that drive's runs."""
    out: dict[str, list[str]] = {}
    name = ""
    for line in CLASSES.read_text().splitlines():
        if line.startswith("== "):
            name = line[3:]
            out[name] = []
        elif line and name:
            out[name].append(line)
    return {k: "\n".join(v) for k, v in out.items()}


def _write(result: dict[str, dict[str, str]]) -> None:
    GOLDEN_DIR.mkdir(exist_ok=True)
    text = [f"== {name}\n{r['classes']}\n" for name, r in result.items()]
    CLASSES.write_text("\n".join(text))
    hashes = {name: {k: v for k, v in r.items() if k != "classes"} for name, r in result.items()}
    HASHES.write_text(json.dumps(hashes, indent=1, sort_keys=True) + "\n")


def test_core_outputs_match_golden() -> None:
    classes = _read_classes()
    hashes: dict[str, dict[str, str]] = json.loads(HASHES.read_text())
    names = []
    mismatches = []
    for name, compute in drives():
        names.append(name)
        if name not in hashes or name not in classes:
            mismatches.append(f"{name}: not in {GOLDEN_DIR.name}")
            continue
        got, want = compute(), hashes[name]
        if got["inputs"] != want["inputs"]:
            pytest.fail(
                f"{name}: the input frames changed (simulator, profile or recording), so the golden no "
                "longer applies; regenerate it from a core known to be right"
            )
        if got["classes"] != classes[name]:
            diff = difflib.unified_diff(classes[name].splitlines(), got["classes"].splitlines(), lineterm="", n=1)
            mismatches.append(f"{name}: class runs differ from the golden:\n" + "\n".join(list(diff)[2:40]))
        for key in ("payloads", "outputs", "stats"):
            if got[key] != want[key]:
                mismatches.append(f"{name}: {key} differ from the golden")
    assert not mismatches, "\n".join(mismatches)
    assert len(names) >= 38  # the golden really covers the drives listed above


def _regenerate() -> None:
    result = {name: compute() for name, compute in drives()}
    _write(result)
    print(f"wrote {len(result)} drives to {GOLDEN_DIR}")


if __name__ == "__main__":
    if sys.argv[1:] == ["--regenerate"]:
        _regenerate()
    else:
        sys.exit(pytest.main([__file__, "-q"]))
