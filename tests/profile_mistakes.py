"""The profile mistakes of issue 14, as TOML bodies on top of a profile: shared by the
offline check (tests/test_calibrate.py) and the online suspect bits (tests/test_learner.py)."""

from __future__ import annotations

from cvsi_can.config import Config


def profile_mistakes(cfg: Config) -> dict[str, str]:
    """TOML bodies of the issue's profile mistakes, on top of ``cfg``'s profile."""
    src = cfg.signals.sources
    swapped = []
    for a, b in (("fl", "fr"), ("rl", "rr")):
        sa, sb = src[f"wheel_speed_{a}"].signal[0], src[f"wheel_speed_{b}"].signal[0]
        swapped.append(f'[signals.wheel_speed_{a}]\nsignal = "{sb}"\n[signals.wheel_speed_{b}]\nsignal = "{sa}"\n')
    i_st = cfg.vehicle.steering_ratio
    return {
        "yaw_sign": f"[signals.yaw_rate]\nsign = {-src['yaw_rate'].sign}\n",
        "steering_sign": f"[signals.steering_wheel_angle]\nsign = {-src['steering_wheel_angle'].sign}\n",
        "ay_sign": f"[signals.lateral_accel]\nsign = {-src['lateral_accel'].sign}\n",
        "steering_rad": '[signals.steering_wheel_angle]\nunit = "rad"\n',
        "wheel_m_s": "".join(f'[signals.wheel_speed_{c}]\nunit = "m/s"\n' for c in ("fl", "fr", "rl", "rr")),
        # km/h on the bus read as a wheel's angular speed: with r = 0.31 m only 12 % off
        "wheel_rad_s": "".join(f'[signals.wheel_speed_{c}]\nunit = "rad/s"\n' for c in ("fl", "fr", "rl", "rr")),
        "ratio_x2": f"[vehicle]\nsteering_ratio = {2 * i_st}\n",
        "ratio_half": f"[vehicle]\nsteering_ratio = {0.5 * i_st}\n",
        "wheel_order": "".join(swapped),
    }
