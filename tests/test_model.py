"""Single-track model against the paper's numbers (docs/method.md §3–§5) and against itself by
independent routes (characteristic polynomial vs eigenvalues of A, transfer functions vs
time integration)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cvsi_can import model
from cvsi_can.config import ConfigError, load_config
from cvsi_can.params import VehicleParams

P = VehicleParams()  # paper Table 1
KMH = 1 / 3.6


def oversteering() -> VehicleParams:
    # cR lR < c'F lF: 40000·1.43 = 57200 < 65000
    return dataclasses.replace(P, rear_cornering_stiffness=40000.0)


def test_vch_table1() -> None:
    # Eq. 11 by hand: 50000·60000·2.73² / (1720·(60000·1.43 − 50000·1.30))
    expected = 50000 * 60000 * 2.73**2 / (1720 * (60000 * 1.43 - 50000 * 1.30))
    assert model.vch2(P) == pytest.approx(expected, rel=1e-12)
    assert model.vch2(P) == pytest.approx(624.96, abs=0.01)
    assert model.vch(P) == pytest.approx(25.0, abs=0.01)
    assert model.steering_tendency(P) == "understeer"
    assert model.critical_speed(P) is None


def test_poles_at_100_kmh() -> None:
    p1, p2 = model.poles(P, 100 * KMH)
    assert p1.real == pytest.approx(-2.79, abs=0.005)
    assert abs(p1.imag) == pytest.approx(2.96, abs=0.005)
    assert p2 == pytest.approx(p1.conjugate())
    # independent route: eigenvalues of A(v)
    a, _ = model.state_matrices(P, 100 * KMH)
    eig = sorted(np.linalg.eigvals(a), key=lambda z: z.imag)
    assert eig[1] == pytest.approx(complex(-2.79, 2.96), abs=0.005)


def test_real_pair_below_about_20_kmh_complex_above() -> None:
    def disc(v: float) -> float:
        a1, a0 = model.characteristic_polynomial(P, v)
        return a1 * a1 - 4 * a0

    # docs/method.md §3: discriminant changes sign at 20.4 km/h (5.68 m/s)
    lo, hi = 1.0, 20.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if disc(mid) > 0 else (lo, mid)
    assert lo == pytest.approx(5.68, abs=0.01)
    assert lo / KMH == pytest.approx(20.4, abs=0.05)
    for v in (2.0, 4.0, 5.6):
        assert all(pole.imag == 0 for pole in model.poles(P, v)), v
    for v in (5.8, 10.0, 30.0, 50.0):
        assert all(pole.imag != 0 for pole in model.poles(P, v)), v


def test_stable_over_paper_speed_range() -> None:
    for v in np.linspace(7.2 * KMH, 180 * KMH, 200):
        assert all(pole.real < 0 for pole in model.poles(P, float(v)))
        a1, a0 = model.characteristic_polynomial(P, float(v))
        assert a1 > 0 and a0 > 0  # Eq. 15/16


def test_double_pole_at_origin_without_cornering_stiffness() -> None:
    p0 = dataclasses.replace(P, front_cornering_stiffness=0.0, rear_cornering_stiffness=0.0)
    for v in (5.0, 20.0, 40.0):
        a1, a0 = model.characteristic_polynomial(p0, v)
        assert a1 == 0.0 and a0 == 0.0
        assert model.poles(p0, v) == (0j, 0j)
        a, _ = model.state_matrices(p0, v)
        # A = [[0, −v], [0, 0]]: both eigenvalues 0, a Jordan block (not diagonalisable)
        assert np.allclose(np.linalg.eigvals(a), 0.0)
        assert np.linalg.matrix_rank(a) == 1


def test_oversteering_rhp_pole_exactly_above_critical_speed() -> None:
    p = oversteering()
    assert model.steering_tendency(p) == "oversteer"
    v2 = model.vch2(p)
    assert v2 < 0
    vcrit = model.critical_speed(p)
    assert vcrit == pytest.approx(math.sqrt(-v2))
    assert model.vch(p) is None
    assert vcrit is not None
    below = [vcrit * f for f in (0.2, 0.5, 0.9, 0.999)]
    above = [vcrit * f for f in (1.001, 1.1, 2.0)]
    for v in below:
        assert max(pole.real for pole in model.poles(p, v)) < 0, v
    for v in above:
        assert max(pole.real for pole in model.poles(p, v)) > 0, v
    # exactly at the critical speed a0 = 0: a pole at the origin
    _, a0 = model.characteristic_polynomial(p, vcrit)
    assert a0 == pytest.approx(0.0, abs=1e-9)


def test_neutral_steer() -> None:
    p = dataclasses.replace(P, rear_cornering_stiffness=50000.0 * 1.30 / 1.43)
    assert model.steering_tendency(p) == "neutral"
    assert model.vch2(p) == math.inf
    assert model.vch(p) == math.inf
    assert model.critical_speed(p) is None
    v = 30.0
    assert model.yaw_rate_gain(p, v) == pytest.approx(v / (p.steering_ratio * p.wheelbase))


@pytest.mark.parametrize("v", [3.0, 10.0, 27.8, 50.0])
def test_transfer_functions_match_state_space(v: float) -> None:
    tfs = model.transfer_functions(P, v)
    a, b = model.state_matrices(P, v)
    a1, a0 = model.characteristic_polynomial(P, v)
    for tf in tfs.values():
        assert tf.den == pytest.approx([1.0, a1, a0], rel=1e-12)
    # frequency response: C (sI − A)⁻¹ b at a few s, independent of the coefficient algebra
    for s in (0.3j, 2j, 1.0 + 5j):
        x = np.linalg.solve(s * np.eye(2) - a, b)
        assert tfs["G11"](s) == pytest.approx(x[1], rel=1e-9)
        assert tfs["G31"](s) == pytest.approx(x[0] / v, rel=1e-9)
        assert tfs["G21"](s) == pytest.approx(s * x[0] + v * x[1], rel=1e-9)
    # static gains = Eq. 9 / Eq. 10
    assert tfs["G11"].static_gain == pytest.approx(model.yaw_rate_gain(P, v), rel=1e-12)
    assert tfs["G21"].static_gain == pytest.approx(model.lateral_accel_gain(P, v), rel=1e-12)
    assert tfs["G21"].static_gain == pytest.approx(v * tfs["G11"].static_gain, rel=1e-12)
    # Eq. 9 in closed form
    eq9 = (v / (P.steering_ratio * P.wheelbase)) / (1 + v * v / 624.9636627906976)
    assert tfs["G11"].static_gain == pytest.approx(eq9, rel=1e-9)


def test_paper_eq2_zero_of_g11() -> None:
    # paper Eq. 2: 11b1 = m v lF / (cR l) · 11b0  → zero at s = −cR l / (m v lF)
    v = 20.0
    (z,) = model.transfer_functions(P, v)["G11"].zeros
    assert z.real == pytest.approx(-P.rear_cornering_stiffness * P.wheelbase / (P.mass * v * P.cg_to_front_axle))
    assert z.imag == 0


def test_step_response_reaches_static_gain_and_matches_rk4() -> None:
    v = 20.0
    t = np.arange(0.0, 6.0, 0.005)
    r = model.step_response(P, v, t, steering_wheel_angle=0.1)
    assert r["yaw_rate"][-1] == pytest.approx(0.1 * model.yaw_rate_gain(P, v), rel=1e-6)
    assert r["lateral_accel"][-1] == pytest.approx(0.1 * model.lateral_accel_gain(P, v), rel=1e-6)
    # independent RK4 of x' = A x + b u
    a, b = model.state_matrices(P, v)
    x = np.zeros(2)
    h = 0.005
    for k in range(400):  # to t = 2 s
        assert x == pytest.approx([r["lateral_velocity"][k], r["yaw_rate"][k]], abs=1e-7)
        f = lambda y: a @ y + b * 0.1  # noqa: E731
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_expm_against_closed_form() -> None:
    # rotation generator: exp([[0, −w], [w, 0]] t) = rotation by w t
    w, t = 3.0, 0.7
    e = model.expm(np.array([[0.0, -w], [w, 0.0]]) * t)
    assert e == pytest.approx(np.array([[math.cos(w * t), -math.sin(w * t)], [math.sin(w * t), math.cos(w * t)]]))
    assert model.expm(np.diag([-50.0, 2.0])) == pytest.approx(np.diag([math.exp(-50.0), math.exp(2.0)]))


def test_bad_speed() -> None:
    with pytest.raises(ValueError, match="speed"):
        model.state_matrices(P, 0.0)
    with pytest.raises(ValueError, match="uniform"):
        model.step_response(P, 10.0, [0.0, 0.1, 0.3])


def _cli_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    from cvsi_can.cli import main

    assert main(["model", "--json", *argv]) == 0
    return json.loads(capsys.readouterr().out)


def test_cli_model_json(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    s = _cli_json(capsys, "--speeds", "100")
    assert s["vch2"] == pytest.approx(624.96, abs=0.01)
    assert s["vch"] == pytest.approx(25.0, abs=0.01)
    assert s["critical_speed"] is None and s["tendency"] == "understeer"
    (row,) = s["speeds"]
    assert row["poles"][0] == pytest.approx([-2.79, 2.96], abs=0.005)
    cfg = tmp_path / "over.toml"
    cfg.write_text("[vehicle]\nrear_cornering_stiffness = 40000.0\n", encoding="utf-8")
    s = _cli_json(capsys, "--config", str(cfg))
    assert s["vch"] is None and s["tendency"] == "oversteer"
    assert s["critical_speed"] == pytest.approx(math.sqrt(-s["vch2"]))
    assert any(not r["stable"] for r in s["speeds"]) and s["speeds"][0]["stable"]


def test_cli_model_table_and_errors(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from cvsi_can.cli import main

    assert main(["model"]) == 0
    out = capsys.readouterr().out
    assert "understeer" in out and "624.96" in out and "-2.790+2.960j" in out
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle]\nmass = 'heavy'\n", encoding="utf-8")
    with pytest.raises(SystemExit) as info:
        main(["model", "--config", str(bad)])
    assert info.value.code == 2
    assert "vehicle.mass" in capsys.readouterr().err
    assert main(["model", "--speeds", "-5"]) == 2


# --------------------------------------------------------------------------- parameter ranges (F14, F4)

_ABSURD = [
    ("mass", 1e308), ("mass", 5e-324), ("mass", 0.0), ("yaw_inertia", 1e-300),
    ("front_cornering_stiffness", 1e-200), ("rear_cornering_stiffness", 1e308),
    ("cg_to_front_axle", 1e-300), ("cg_to_rear_axle", 1e9), ("steering_ratio", 1e308),
    ("steering_ratio", 1e-300), ("track_width", 0.0), ("tyre_radius", 1e-320),
]  # fmt: skip


@pytest.mark.parametrize(("key", "value"), _ABSURD)
def test_absurd_vehicle_parameters_are_config_errors_naming_the_key(tmp_path: Path, key: str, value: float) -> None:
    cfg = tmp_path / "v.toml"
    cfg.write_text(f"[vehicle]\n{key} = {value!r}\n")
    with pytest.raises(ConfigError, match=rf"vehicle\.{key}: got .*expected a value in \["):
        load_config(cfg)


def test_every_vehicle_parameter_has_a_physical_range() -> None:
    for f in dataclasses.fields(VehicleParams):
        if f.type in ("float", float):
            lo, hi = f.metadata["range"]
            assert lo is not None and hi is not None and 0 < lo < hi, f.name


def _corners() -> list[VehicleParams]:
    """Every combination of the range ends of the model's parameters (2⁷ vehicles)."""
    import itertools

    names = ["mass", "yaw_inertia", "front_cornering_stiffness", "rear_cornering_stiffness",
             "cg_to_front_axle", "cg_to_rear_axle", "steering_ratio"]  # fmt: skip
    ranges = {f.name: f.metadata["range"] for f in dataclasses.fields(VehicleParams)}
    return [VehicleParams(**dict(zip(names, c, strict=True))) for c in itertools.product(*(ranges[n] for n in names))]


def test_model_cli_is_consistent_with_itself_at_every_corner_of_the_ranges() -> None:
    """F14: the tendency, vch and critical speed never contradict each other (no 'understeer …
    vch: none (vch² < 0)'), and vch² is finite and non-zero wherever it is not neutral."""
    from cvsi_can.cli.model import render_table, summary

    for p in _corners():
        s = summary(p, [10.0, 30.0])
        text = render_table(s, "corner")
        tendency = s["tendency"]
        if tendency == "understeer":
            assert s["vch2"] is not None and 0.0 < s["vch2"] < math.inf and s["vch"] is not None, p
            assert s["critical_speed"] is None and "none (vch^2 < 0" not in text, p
        elif tendency == "oversteer":
            assert s["vch2"] is not None and -math.inf < s["vch2"] < 0.0 and s["vch"] is None, p
            assert s["critical_speed"] == pytest.approx(math.sqrt(-s["vch2"])), p


def test_core_never_divides_by_zero_at_the_corners_of_the_ranges() -> None:
    """F4: the core step on any vehicle within the ranges, a slalom at 1–60 m/s, gives finite
    outputs or 'not available' and never raises."""
    from cvsi_can.core import StepContext, StepState, step_values

    base = load_config(None, "default")
    for p in _corners():
        ctx = StepContext.from_config(base.replace(vehicle=p))
        state = StepState()
        for k in range(60):
            v = 1.0 + k
            d = 0.5 * math.sin(0.3 * k)
            state, out = step_values(
                state, k * 0.01, d, v, v, v, v, 0.2 * d, 0.2 * d * v, frozenset(), frozenset(), ctx
            )
            assert out.valid == (out.cvsi is not None)
            assert out.q is None or not math.isnan(out.q)
            assert math.isfinite(out.speed) and (math.isnan(out.sideslip_rate) or math.isfinite(out.sideslip_rate))
