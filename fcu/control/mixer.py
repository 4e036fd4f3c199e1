"""Quad-X motor mixer: wrench demand -> per-motor thrust -> linearised throttle -> PWM µs.

Motor layout and numbering follow ArduCopter's quad X (AP_MotorsMatrix, FRAME_TYPE 1):
motor 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW. Body frame
FRD, motors at (±a, ±a) with a = arm length / √2. A motor of thrust f at (x, y) gives
roll torque −y·f, pitch torque x·f; a CCW rotor (seen from above) gives the body a
+c·f yaw torque in FRD (c = k_M / k_F, metres).

Saturation policy, as ArduCopter's: roll and pitch keep priority over collective
thrust, and yaw yields first. The result says which demand directions were cut so the
loops freeze their integrators there.

Thrust linearisation: ArduPilot's MOT_THST_EXPO model, thrust fraction
t = (1 − e)·u + e·u², solved for throttle u; e = 1 for a rotor whose speed is linear
in throttle and whose thrust is k_F ω².
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from fcu.messages import NO_SATURATION, MixerSaturation
from fcu.params import param

N_MOTORS = 4
# (x sign, y sign, yaw sign) per motor, ArduCopter quad-X order.
_LAYOUT: tuple[tuple[float, float, float], ...] = (
    (1.0, 1.0, 1.0),  # 1 front-right, CCW
    (-1.0, -1.0, 1.0),  # 2 rear-left, CCW
    (1.0, -1.0, -1.0),  # 3 front-left, CW
    (-1.0, 1.0, -1.0),  # 4 rear-right, CW
)


@dataclass
class MotorParams:
    """MOT_* parameters (ArduCopter names where ArduCopter has them)."""

    pwm_min: int = param("MOT_PWM_MIN", 1000, "PWM", 800, 2200, "PWM output for zero throttle.", integer=True)
    pwm_max: int = param("MOT_PWM_MAX", 2000, "PWM", 800, 2200, "PWM output for full throttle.", integer=True)
    spin_arm: float = param("MOT_SPIN_ARM", 0.10, "", 0.0, 0.3, "Throttle while armed on the ground (ground idle).")
    spin_min: float = param("MOT_SPIN_MIN", 0.15, "", 0.0, 0.3, "Lowest throttle in flight.")
    spin_max: float = param("MOT_SPIN_MAX", 0.98, "", 0.9, 1.0, "Highest throttle in flight.")
    thst_expo: float = param("MOT_THST_EXPO", 1.0, "", -1.0, 1.0,
                             "Thrust curve: thrust fraction = (1-e)u + e u² of throttle u.")
    thst_max: float = param("MOT_THST_MAX", 44.13, "N", 1.0, 500.0, "Thrust of one motor at full throttle.")
    yaw_coef: float = param("MOT_YAW_COEF", 0.016, "m", 0.001, 0.2,
                            "Rotor yaw torque per newton of thrust (k_M / k_F).")
    spool_time: float = param("MOT_SPOOL_TIME", 0.5, "s", 0.05, 2.0,
                              "Time to spool from ground idle to full control.")
    arm_len: float = param("FRAME_ARM_LEN", 0.4475, "m", 0.05, 2.0,
                           "Distance from the body centre to each rotor axis (half the diagonal wheelbase).")
    bat_volt_max: float = param("MOT_BAT_VOLT_MAX", 0, "V", 0, 100,
                                "Pack voltage at which MOT_THST_MAX holds; below it the rotors' top speed falls "
                                "with the voltage and the mixer asks more throttle for the same thrust (0: no "
                                "compensation). Set it to the full pack: 4.2 V a cell.")
    bat_volt_min: float = param("MOT_BAT_VOLT_MIN", 0, "V", 0, 100,
                                "The compensation stops at this voltage (the pack's empty voltage, 3.3 V a cell).")


class MixResult(NamedTuple):
    """Per-motor thrust (N), throttle (0..1), and the saturation flags of the allocation."""

    thrust_n: tuple[float, ...]
    throttle: tuple[float, ...]
    saturation: MixerSaturation


def lift_max(p: MotorParams, voltage_v: float | None) -> float:
    """Thrust available at the pack's ``voltage_v`` over MOT_THST_MAX's (1 without compensation or a voltage).

    The rotors' top speed is proportional to the supply; with v = V / MOT_BAT_VOLT_MAX (V clamped to
    [MOT_BAT_VOLT_MIN, MOT_BAT_VOLT_MAX]) the full-throttle thrust scales as (1 − e)·v + e·v² for the
    MOT_THST_EXPO curve e, as ArduPilot's lift_max (AP_MotorsMulticopter).
    """
    vmax = p.bat_volt_max
    if vmax <= 0.0 or voltage_v is None or not math.isfinite(voltage_v) or voltage_v <= 0.0:
        return 1.0
    v = min(vmax, max(p.bat_volt_min, voltage_v)) / vmax
    e = p.thst_expo
    return max(0.25, (1.0 - e) * v + e * v * v)


def thrust_to_throttle(frac: float, expo: float) -> float:
    """Throttle u in [0, 1] that gives thrust fraction ``frac`` under the MOT_THST_EXPO curve."""
    if frac <= 0.0:
        return 0.0
    if frac >= 1.0:
        return 1.0
    if abs(expo) < 1e-6:
        return frac
    a = 1.0 - expo
    return (-a + math.sqrt(a * a + 4.0 * expo * frac)) / (2.0 * expo)


def throttle_to_thrust(u: float, expo: float) -> float:
    """Thrust fraction of throttle u under the MOT_THST_EXPO curve."""
    return (1.0 - expo) * u + expo * u * u


def mix(p: MotorParams, thrust_n: float, torque_frd_nm: tuple[float, float, float],
        attitude_priority: bool = True) -> MixResult:
    """Allocate a wrench demand to the four motors with roll/pitch priority and yaw yielding first.

    With ``attitude_priority`` False (touching down, ArduCopter's low throttle mix) the
    collective thrust is kept and roll/pitch are scaled to fit around it instead, so a
    torque demand from a vehicle resting on its gear cannot lift it off again.

    Written out for the four motors of the quad X (it runs at 400 Hz): each motor's
    share is f_i = T/4 + (−y_i τx + x_i τy)/(4a²)·a + s_i τz/(4c), with a the rotor
    offset along each body axis and c the yaw coefficient.
    """
    tx, ty, tz = torque_frd_nm
    if not (math.isfinite(thrust_n) and math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tz)):
        thrust_n, tx, ty, tz = 0.0, 0.0, 0.0, 0.0
    expo = p.thst_expo
    k_rp = 0.25 / (p.arm_len * 0.70710678118654752)
    k_yaw = 0.25 / p.yaw_coef
    f_min = p.thst_max * throttle_to_thrust(p.spin_min, expo)
    f_max = p.thst_max * throttle_to_thrust(p.spin_max, expo)
    span = f_max - f_min
    # Roll/pitch share per motor (layout: 1 FR, 2 RL, 3 FL, 4 RR) and yaw share (CCW +).
    r_roll = tx * k_rp
    r_pitch = ty * k_rp
    rp0 = -r_roll + r_pitch
    rp1 = r_roll - r_pitch
    rp2 = r_roll + r_pitch
    rp3 = -r_roll - r_pitch
    y = tz * k_yaw
    rp_hi = max(rp0, rp1, rp2, rp3)
    rp_lo = min(rp0, rp1, rp2, rp3)
    roll_sat = pitch_sat = yaw_sat = thr_pos = thr_neg = False

    if not attitude_priority:
        base = min(max(thrust_n * 0.25, f_min), f_max)
        room = min(f_max - base, base - f_min)
        worst = max(rp_hi, -rp_lo)
        if worst > room:
            k = room / worst if worst > 0.0 else 0.0
            rp0, rp1, rp2, rp3 = rp0 * k, rp1 * k, rp2 * k, rp3 * k
            rp_hi *= k
            rp_lo *= k
            roll_sat = tx != 0.0
            pitch_sat = ty != 0.0
    # 1. Roll/pitch must fit the span; scale them down if not.
    if rp_hi - rp_lo > span:
        k = span / (rp_hi - rp_lo)
        rp0, rp1, rp2, rp3 = rp0 * k, rp1 * k, rp2 * k, rp3 * k
        rp_hi *= k
        rp_lo *= k
        roll_sat = tx != 0.0
        pitch_sat = ty != 0.0
    # 2. Collective thrust gives way to roll/pitch.
    base = thrust_n * 0.25
    lo_base = f_min - rp_lo
    hi_base = f_max - rp_hi
    if base > hi_base:
        base = hi_base
        thr_pos = True
    elif base < lo_base:
        base = lo_base
        thr_neg = True
    # 3. Yaw gets what headroom is left (motors 1, 2 take +y, motors 3, 4 take −y).
    k_y = 1.0
    if y != 0.0:
        ay = abs(y)
        hi_plus = f_max - base - max(rp0, rp1)  # room above for the +y motors
        lo_minus = base + min(rp2, rp3) - f_min  # room below for the −y motors
        hi_minus = f_max - base - max(rp2, rp3)
        lo_plus = base + min(rp0, rp1) - f_min
        room = min(hi_plus, lo_minus) if y > 0.0 else min(hi_minus, lo_plus)
        if ay > room:
            k_y = max(0.0, room / ay)
            yaw_sat = True
    y *= k_y
    f0 = base + rp0 + y
    f1 = base + rp1 + y
    f2 = base + rp2 - y
    f3 = base + rp3 - y
    inv_max = 1.0 / p.thst_max
    thr = (thrust_to_throttle(f0 * inv_max, expo), thrust_to_throttle(f1 * inv_max, expo),
           thrust_to_throttle(f2 * inv_max, expo), thrust_to_throttle(f3 * inv_max, expo))
    if roll_sat or pitch_sat or yaw_sat or thr_pos or thr_neg:
        sat = MixerSaturation(
            roll_pos=roll_sat and tx > 0.0,
            roll_neg=roll_sat and tx < 0.0,
            pitch_pos=pitch_sat and ty > 0.0,
            pitch_neg=pitch_sat and ty < 0.0,
            yaw_pos=yaw_sat and tz > 0.0,
            yaw_neg=yaw_sat and tz < 0.0,
            thrust_pos=thr_pos,
            thrust_neg=thr_neg,
        )
    else:
        sat = NO_SATURATION
    return MixResult((f0, f1, f2, f3), thr, sat)


def wrench_of(p: MotorParams, thrust_n: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Forward allocation: (collective N, roll, pitch, yaw N·m) produced by per-motor thrusts."""
    a = p.arm_len * 0.70710678118654752
    total = sum(thrust_n)
    tx = sum(-ys * a * f for (_, ys, _), f in zip(_LAYOUT, thrust_n, strict=True))
    ty = sum(xs * a * f for (xs, _, _), f in zip(_LAYOUT, thrust_n, strict=True))
    tz = sum(zs * p.yaw_coef * f for (_, _, zs), f in zip(_LAYOUT, thrust_n, strict=True))
    return total, tx, ty, tz


def throttle_to_pwm(p: MotorParams, u: float) -> int:
    """PWM pulse (µs) for throttle u in [0, 1]."""
    u = 0.0 if u < 0.0 else 1.0 if u > 1.0 else u
    return round(p.pwm_min + (p.pwm_max - p.pwm_min) * u)


# --- spool state (ArduCopter's AP_Motors::SpoolState), a table with a pure transition ----------------

SHUT_DOWN = "SHUT_DOWN"
GROUND_IDLE = "GROUND_IDLE"
SPOOLING_UP = "SPOOLING_UP"
THROTTLE_UNLIMITED = "THROTTLE_UNLIMITED"
SPOOLING_DOWN = "SPOOLING_DOWN"

# (current, desired) -> next, when the ramp has reached its end for the current state.
# Ramp value r in [0, 1]: 0 = ground idle, 1 = full control authority.
_SPOOL_NEXT: dict[tuple[str, str], str] = {
    (SHUT_DOWN, GROUND_IDLE): GROUND_IDLE,
    (SHUT_DOWN, THROTTLE_UNLIMITED): GROUND_IDLE,
    (GROUND_IDLE, SHUT_DOWN): SHUT_DOWN,
    (GROUND_IDLE, THROTTLE_UNLIMITED): SPOOLING_UP,
    (SPOOLING_UP, THROTTLE_UNLIMITED): THROTTLE_UNLIMITED,
    (SPOOLING_UP, GROUND_IDLE): SPOOLING_DOWN,
    (SPOOLING_UP, SHUT_DOWN): SPOOLING_DOWN,
    (THROTTLE_UNLIMITED, GROUND_IDLE): SPOOLING_DOWN,
    (THROTTLE_UNLIMITED, SHUT_DOWN): SPOOLING_DOWN,
    (SPOOLING_DOWN, GROUND_IDLE): GROUND_IDLE,
    (SPOOLING_DOWN, SHUT_DOWN): GROUND_IDLE,
    (SPOOLING_DOWN, THROTTLE_UNLIMITED): SPOOLING_UP,
}


def spool_step(state: str, desired: str, ramp: float, dt: float, spool_time: float) -> tuple[str, float]:
    """Advance the spool state machine by ``dt`` seconds; returns (state, ramp)."""
    step = dt / spool_time
    if state == SPOOLING_UP:
        ramp = min(1.0, ramp + step)
        if desired != THROTTLE_UNLIMITED:
            return _SPOOL_NEXT[(state, desired)], ramp
        return (THROTTLE_UNLIMITED, 1.0) if ramp >= 1.0 else (state, ramp)
    if state == SPOOLING_DOWN:
        ramp = max(0.0, ramp - step)
        if desired == THROTTLE_UNLIMITED:
            return SPOOLING_UP, ramp
        return (GROUND_IDLE, 0.0) if ramp <= 0.0 else (state, ramp)
    if state == desired:
        return state, ramp
    return _SPOOL_NEXT.get((state, desired), state), ramp
