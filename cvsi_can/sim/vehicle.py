"""Nonlinear single-track (bicycle) model of a real car, fixed-step RK4.

State ``x = (v_x, v_y, ψ̇, z, α'_F, α'_R, a_x,pitch, δ_s)``: longitudinal and lateral velocity
of the centre of gravity in the vehicle frame, yaw rate, ``z`` — a spare state a scenario's
driver model may integrate (e.g. the integral of its yaw-rate error) —, the two axles'
*lagged* slip angles (tyre relaxation), the longitudinal acceleration the body has pitched
to (load transfer), and the steering system's output angle.  ISO 8855 signs.

    m (v̇_y + v_x ψ̇) = F_yF cos δ + F_xF sin δ + F_yR
    J_z ψ̈          = l_F (F_yF cos δ + F_xF sin δ) − l_R F_yR + M_z,brake
    α_F = δ − atan2(v_y + l_F ψ̇, v_x),   α_R = −atan2(v_y − l_R ψ̇, v_x)

What makes it a *real* car rather than the paper's linear reference (:class:`CarParams`;
:meth:`CarParams.ideal` switches every item off and gives back paper Eq. 1 at small slip):

* **tyre relaxation** — a tyre builds its side force over a rolled distance σ, not at once:
  ``α̇'  = (v_x / σ) (α − α')`` and ``F_y = F_y(α')``: a first-order lag of time constant σ/v;
* **steering compliance** — the side force twists the steering system back,
  ``δ = δ_s − k_c F_yF``; the tyre's own stiffness is stiffer than the profile's effective c'F
  by exactly that much (``c_F,tyre = c'F / (1 − k_c c'F)``), so at small slip and static load the
  car's characteristic velocity (Eq. 11) is the profile's;
* **steering lag** — the road wheels follow the steering wheel through the power-steering
  rack with a first-order lag ``δ̇_s = (δst / i_st − δ_s) / τ_s``;
* **longitudinal load transfer** — ``ΔF_z = m a_x h / l`` moves load from the rear to the front
  under braking (the body pitches with time constant τ_p, so ``a_x`` enters lagged); grip
  ``µ F_z`` and cornering stiffness ``c ∝ F_z^n`` (n < 1: degressive) follow the load;
* **friction circle** — braking (``Road.brake``: a share of each wheel's friction) and the
  drive or engine-brake force on the driven axle leave ``√(1 − u²)`` of its side force.

The longitudinal dynamics are ``v̇_x = a_drive + (F_xF cos δ − F_yF sin δ + F_xR)/m + v_y ψ̇``:
the scenario's driver commands ``a_drive`` (a speed controller; a spinning car slows down by
itself).  Brakes (µ-split): each wheel brakes at ``brake`` times its own friction, the
difference between the sides is the yaw moment.

Pure: the scenario supplies functions of (t, x) (x = the first four states); :func:`simulate`
returns arrays.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ..params import VehicleParams, meta
from .tyres import TyreParams, axle_loads, lateral_force

__all__ = ["DEFAULT_STEP", "CarParams", "Road", "Scenario", "State", "Trajectory", "simulate"]

FloatArray = npt.NDArray[np.float64]
State = tuple[float, float, float, float]

DEFAULT_STEP = 0.001  # s; the sensors sample the trajectory on this grid
_MIN_VX = 0.5  # m/s; slip angles are meaningless when the car has (nearly) stopped
_MAX_USAGE = 0.995  # a longitudinal force never takes all of a tyre's friction (ABS, traction control)


@dataclass(frozen=True)
class CarParams:
    """What the real car has and the paper's linear model has not (see the module docstring)."""

    relaxation_length: float = field(default=0.5, metadata=meta("tyre relaxation length σ (lag σ/v)", "m"))
    steering_compliance: float = field(
        default=0.15,
        metadata=meta("share k_c c'F of the front tyre's stiffness lost in the steering system's compliance", ""),
    )
    steering_lag: float = field(
        default=0.04, metadata=meta("time constant τ_s of the steering column, power assist and rack", "s")
    )
    cg_height: float = field(default=0.55, metadata=meta("height h of the centre of gravity", "m"))
    pitch_time_constant: float = field(default=0.12, metadata=meta("time constant τ_p of the load transfer", "s"))
    load_sensitivity: float = field(default=0.8, metadata=meta("exponent n of c ∝ F_z^n", ""))

    def __post_init__(self) -> None:
        for name in ("relaxation_length", "steering_lag", "cg_height", "pitch_time_constant"):
            v = getattr(self, name)
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not 0.0 <= self.steering_compliance < 0.9:
            raise ValueError(f"steering_compliance must lie in [0, 0.9), got {self.steering_compliance!r}")
        if not 0.0 < self.load_sensitivity <= 1.5:
            raise ValueError(f"load_sensitivity must lie in (0, 1.5], got {self.load_sensitivity!r}")

    @staticmethod
    def ideal() -> CarParams:
        """The paper's world: instant tyres, rigid steering, no load transfer."""
        return CarParams(0.0, 0.0, 0.0, 0.0, 0.0, 1.0)

    def front_tyre_stiffness(self, p: VehicleParams) -> float:
        """The front tyres' own stiffness, so that tyre and compliance in series give c'F."""
        return p.front_cornering_stiffness / (1.0 - self.steering_compliance)

    def compliance(self, p: VehicleParams) -> float:
        """k_c in rad/N (road-wheel angle lost per newton of front side force)."""
        cf = p.front_cornering_stiffness
        return self.steering_compliance / cf if cf > 0.0 else 0.0


@dataclass(frozen=True, slots=True)
class Road:
    """Friction under each wheel and the brake usage at one instant."""

    mu_fl: float = 1.0
    mu_fr: float = 1.0
    mu_rl: float = 1.0
    mu_rr: float = 1.0
    brake: float = 0.0  # fraction of each wheel's friction used for braking, 0..1

    @staticmethod
    def axles(mu_front: float, mu_rear: float, brake: float = 0.0) -> Road:
        return Road(mu_front, mu_front, mu_rear, mu_rear, brake)


def _zero(t: float, x: State) -> float:
    return 0.0


def _dry(t: float, x: State) -> Road:
    return Road()


@dataclass(frozen=True)
class Scenario:
    """A drive: the car, its start state and the functions of (t, x) that drive it."""

    name: str
    description: str
    duration: float
    vehicle: VehicleParams
    initial_state: State
    steering: Callable[[float, State], float]  # steering wheel angle δst (rad)
    accel: Callable[[float, State], float] = _zero  # commanded longitudinal acceleration (m/s²)
    road: Callable[[float, State], Road] = _dry
    driver_rate: Callable[[float, State], float] = _zero  # ż of the driver model's spare state
    notes: dict[str, float] = field(default_factory=dict)  # facts for tests and reports


@dataclass(frozen=True)
class Trajectory:
    """The simulated drive on the integration grid (SI, ISO 8855)."""

    vehicle: VehicleParams
    tyre: TyreParams
    car: CarParams
    t: FloatArray
    vx: FloatArray
    vy: FloatArray
    yaw_rate: FloatArray
    z: FloatArray
    steering_wheel_angle: FloatArray
    steering_wheel_rate: FloatArray
    longitudinal_accel: FloatArray
    lateral_accel: FloatArray
    alpha_front: FloatArray  # the slip angle the tyre force comes from (lagged by the relaxation)
    alpha_rear: FloatArray
    fy_front: FloatArray
    fy_rear: FloatArray
    grip_front: FloatArray  # side-force capacity µ F_z √(1 − u²), N
    grip_rear: FloatArray
    stiffness_front: FloatArray  # the tyres' own cornering stiffness at the current load, N/rad
    stiffness_rear: FloatArray
    fz_front: FloatArray  # axle normal loads, N
    fz_rear: FloatArray
    road_wheel_angle: FloatArray  # δ after the steering lag and compliance, rad
    yaw_moment: FloatArray  # external (brake) yaw moment, N·m
    brake: FloatArray
    drive_accel: FloatArray  # the driver's drive (> 0) / engine-brake (< 0) command, m/s²

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if self.t.size > 1 else DEFAULT_STEP

    @property
    def beta(self) -> FloatArray:
        """Side-slip angle at the centre of gravity."""
        return np.arctan2(self.vy, np.maximum(self.vx, _MIN_VX))


_AUX = 17  # number of auxiliary outputs of _Model.evaluate
_N = 8  # number of states


class _Model:
    """The equations of motion with the car's constants precomputed."""

    def __init__(self, sc: Scenario, tyre: TyreParams, car: CarParams) -> None:
        p = sc.vehicle
        self.sc, self.tyre, self.car = sc, tyre, car
        self.m, self.jz = p.mass, p.yaw_inertia
        self.lf, self.lr, self.l = p.cg_to_front_axle, p.cg_to_rear_axle, p.wheelbase
        self.i_st = p.steering_ratio
        self.half_track = 0.5 * p.track_width
        self.fz0f, self.fz0r = axle_loads(p.mass, self.lf, self.lr)
        self.cf0 = car.front_tyre_stiffness(p)
        self.cr0 = p.rear_cornering_stiffness
        self.kc = car.compliance(p)
        self.sigma = car.relaxation_length
        self.tau_s = car.steering_lag
        self.tau_p = car.pitch_time_constant
        self.h_over_l = car.cg_height / self.l
        self.n = car.load_sensitivity
        self.driven = p.driven_axle

    def _front_force(self, delta_s: float, vy: float, r: float, u: float, cf: float, grip: float) -> float:
        """Instant tyres with compliance: solve F = F_y(δ_s − k_c F − atan2(...)) (a contraction)."""
        kin = math.atan2(vy + self.lf * r, u)
        f = 0.0
        for _ in range(30):
            f_new = lateral_force(delta_s - self.kc * f - kin, cf, grip, self.tyre)
            if abs(f_new - f) < 1e-9 * (1.0 + abs(f_new)):
                return f_new
            f = f_new
        return f

    def evaluate(self, t: float, x: tuple[float, ...]) -> tuple[tuple[float, ...], tuple[float, ...]]:
        vx, vy, r, z, af, ar, axp, dls = x
        xs = (vx, vy, r, z)
        sc, m = self.sc, self.m
        u = max(vx, _MIN_VX)
        swa = sc.steering(t, xs)
        dcmd = swa / self.i_st
        delta_s = dls if self.tau_s > 0.0 else dcmd
        road = sc.road(t, xs)
        # longitudinal load transfer (a_x < 0 braking: the front gains what the rear loses)
        dfz = m * axp * self.h_over_l
        fzf = max(self.fz0f - dfz, 0.0)
        fzr = max(self.fz0r + dfz, 0.0)
        cf = self.cf0 * (fzf / self.fz0f) ** self.n if self.n != 1.0 else self.cf0 * fzf / self.fz0f
        cr = self.cr0 * (fzr / self.fz0r) ** self.n if self.n != 1.0 else self.cr0 * fzr / self.fz0r
        muf = 0.5 * (road.mu_fl + road.mu_fr)
        mur = 0.5 * (road.mu_rl + road.mu_rr)
        k = min(max(road.brake, 0.0), 1.0)
        drive = sc.accel(t, xs)
        fdrive = m * drive
        # friction circle: brake share on every wheel, drive/engine-brake share on the driven axle
        if self.driven == "front":
            dshare_f, dshare_r = fdrive, 0.0
        elif self.driven == "rear":
            dshare_f, dshare_r = 0.0, fdrive
        else:
            dshare_f = dshare_r = 0.5 * fdrive
        cap_f, cap_r = muf * fzf, mur * fzr
        uf = min(k + (abs(dshare_f) / cap_f if cap_f > 0.0 else 0.0), _MAX_USAGE)
        ur = min(k + (abs(dshare_r) / cap_r if cap_r > 0.0 else 0.0), _MAX_USAGE)
        grip_f = cap_f * math.sqrt(1.0 - uf * uf)
        grip_r = cap_r * math.sqrt(1.0 - ur * ur)
        tyre = self.tyre
        lf, lr = self.lf, self.lr
        if self.sigma > 0.0:
            fyf = lateral_force(af, cf, grip_f, tyre)
            fyr = lateral_force(ar, cr, grip_r, tyre)
            delta = delta_s - self.kc * fyf
            kin_f = delta - math.atan2(vy + lf * r, u)
            kin_r = -math.atan2(vy - lr * r, u)
            rate = u / self.sigma
            daf, dar = rate * (kin_f - af), rate * (kin_r - ar)
            alpha_f, alpha_r = af, ar
        else:
            fyf = (
                self._front_force(delta_s, vy, r, u, cf, grip_f)
                if self.kc > 0.0
                else lateral_force(delta_s - math.atan2(vy + lf * r, u), cf, grip_f, tyre)
            )
            delta = delta_s - self.kc * fyf
            alpha_f = delta - math.atan2(vy + lf * r, u)
            alpha_r = -math.atan2(vy - lr * r, u)
            fyr = lateral_force(alpha_r, cr, grip_r, tyre)
            daf = dar = 0.0
        # brakes: every wheel at k times its own friction; the side difference yaws the car
        fxf = -k * 0.5 * fzf * (road.mu_fl + road.mu_fr)
        fxr = -k * 0.5 * fzr * (road.mu_rl + road.mu_rr)
        mz = self.half_track * k * 0.5 * (fzf * (road.mu_fl - road.mu_fr) + fzr * (road.mu_rl - road.mu_rr))
        cd, sd = math.cos(delta), math.sin(delta)
        front_lat = fyf * cd + fxf * sd
        ay = (front_lat + fyr) / m  # = v̇_y + v_x ψ̇
        dvy = ay - vx * r
        dr = (lf * front_lat - lr * fyr + mz) / self.jz
        # a_x = v̇_x − v_y ψ̇: the driver's drive/engine-brake command plus the tyre forces along x
        ax = drive + (fxf * cd - fyf * sd + fxr) / m
        dvx = ax + vy * r
        if vx <= _MIN_VX and dvx < 0.0:
            dvx = 0.0  # a braked car stops; it does not reverse
        dz = sc.driver_rate(t, xs)
        daxp = (ax - axp) / self.tau_p if self.tau_p > 0.0 else 0.0
        ddls = (dcmd - dls) / self.tau_s if self.tau_s > 0.0 else 0.0
        return (dvx, dvy, dr, dz, daf, dar, daxp, ddls), (
            swa,
            ax,
            ay,
            alpha_f,
            alpha_r,
            fyf,
            fyr,
            grip_f,
            grip_r,
            mz,
            k,
            drive,
            cf,
            cr,
            fzf,
            fzr,
            delta,
        )

    def initial(self, x0: State) -> tuple[float, ...]:
        """The extended start state: tyres, steering and pitch settled on the start's values."""
        vx, vy, r, z = x0
        u = max(vx, _MIN_VX)
        swa = self.sc.steering(0.0, x0)
        dcmd = swa / self.i_st
        fyf = (
            self._front_force(dcmd, vy, r, u, self.cf0, self.fz0f)
            if self.kc > 0.0
            else lateral_force(dcmd - math.atan2(vy + self.lf * r, u), self.cf0, self.fz0f, self.tyre)
        )
        af = dcmd - self.kc * fyf - math.atan2(vy + self.lf * r, u)
        ar = -math.atan2(vy - self.lr * r, u)
        return (vx, vy, r, z, af, ar, 0.0, dcmd)


def simulate(
    scenario: Scenario,
    *,
    duration: float | None = None,
    step: float = DEFAULT_STEP,
    tyre: TyreParams | None = None,
    car: CarParams | None = None,
) -> Trajectory:
    """Integrate ``scenario`` with classical fixed-step RK4 (controls evaluated at every stage).

    ``car`` defaults to :class:`CarParams` (a real car); ``CarParams.ideal()`` is the paper's.
    """
    tyre = tyre or TyreParams()
    car = CarParams() if car is None else car
    duration = scenario.duration if duration is None else duration
    if not (duration > 0.0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    if not 0.0 < step <= 0.01:
        raise ValueError(f"integration step must be in (0, 0.01] s, got {step!r}")
    p = scenario.vehicle
    model = _Model(scenario, tyre, car)
    ev = model.evaluate
    n = round(duration / step)
    states = np.empty((n + 1, _N))
    aux = np.empty((n + 1, _AUX))
    x = model.initial(scenario.initial_state)
    h = step
    hh, h6 = 0.5 * h, h / 6.0
    rng = range(_N)
    for i in range(n + 1):
        t = i * h
        k1, a1 = ev(t, x)
        states[i] = x
        aux[i] = a1
        if i == n:
            break
        k2, _ = ev(t + hh, tuple([x[j] + hh * k1[j] for j in rng]))
        k3, _ = ev(t + hh, tuple([x[j] + hh * k2[j] for j in rng]))
        k4, _ = ev(t + h, tuple([x[j] + h * k3[j] for j in rng]))
        x = tuple([x[j] + h6 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) for j in rng])
        if not all(math.isfinite(v) for v in x):
            raise FloatingPointError(f"scenario {scenario.name!r} diverged numerically at t = {t:.3f} s")
    t_arr = np.arange(n + 1, dtype=np.float64) * h
    swa = aux[:, 0].copy()
    return Trajectory(
        vehicle=p,
        tyre=tyre,
        car=car,
        t=t_arr,
        vx=states[:, 0].copy(),
        vy=states[:, 1].copy(),
        yaw_rate=states[:, 2].copy(),
        z=states[:, 3].copy(),
        steering_wheel_angle=swa,
        steering_wheel_rate=np.gradient(swa, h) if n > 0 else np.zeros_like(swa),
        longitudinal_accel=aux[:, 1].copy(),
        lateral_accel=aux[:, 2].copy(),
        alpha_front=aux[:, 3].copy(),
        alpha_rear=aux[:, 4].copy(),
        fy_front=aux[:, 5].copy(),
        fy_rear=aux[:, 6].copy(),
        grip_front=aux[:, 7].copy(),
        grip_rear=aux[:, 8].copy(),
        yaw_moment=aux[:, 9].copy(),
        brake=aux[:, 10].copy(),
        drive_accel=aux[:, 11].copy(),
        stiffness_front=aux[:, 12].copy(),
        stiffness_rear=aux[:, 13].copy(),
        fz_front=aux[:, 14].copy(),
        fz_rear=aux[:, 15].copy(),
        road_wheel_angle=aux[:, 16].copy(),
    )
