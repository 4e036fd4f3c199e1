"""Attitude loop: quaternion error -> body-rate demand, square-root shaped as ArduCopter's.

The tilt error is corrected first and the yaw error with a reduced weight (the
"thrust vector first" split PX4 and ArduCopter both use): a reduced attitude aligns
the thrust axis, then a fraction of the remaining yaw rotation is added. Each axis is
shaped by a square-root controller: linear with gain P near zero, and the rate that
decelerates at the axis' acceleration limit further out, so large errors do not
demand rates the vehicle cannot stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcu.geometry import quat_rotate, quat_to_rotvec
from fcu.messages import AttitudeSetpoint, Quat, RateSetpoint, VehicleState
from fcu.params import param

CDEG_TO_RAD = math.pi / 18000.0


@dataclass
class AttitudeParams:
    """ATC_* attitude-loop parameters."""

    ang_rll_p: float = param("ATC_ANG_RLL_P", 9.0, "1/s", 0.0, 30.0, "Roll angle error to roll rate gain.")
    ang_pit_p: float = param("ATC_ANG_PIT_P", 9.0, "1/s", 0.0, 30.0, "Pitch angle error to pitch rate gain.")
    ang_yaw_p: float = param("ATC_ANG_YAW_P", 4.5, "1/s", 0.0, 30.0, "Yaw angle error to yaw rate gain.")
    accel_r_max: float = param("ATC_ACCEL_R_MAX", 72000, "cdeg/s²", 0, 180000,
                               "Roll acceleration limit of the square-root shaping (0 = linear).")
    accel_p_max: float = param("ATC_ACCEL_P_MAX", 72000, "cdeg/s²", 0, 180000,
                               "Pitch acceleration limit of the square-root shaping (0 = linear).")
    accel_y_max: float = param("ATC_ACCEL_Y_MAX", 18000, "cdeg/s²", 0, 72000,
                               "Yaw acceleration limit of the square-root shaping (0 = linear).")
    rate_ff_enab: int = param("ATC_RATE_FF_ENAB", 1, "", 0, 1,
                              "Add the body-rate feed-forward of the reference jerk.", integer=True,
                              values=((0, "disabled"), (1, "enabled")))
    rate_max: float = param("ATC_RATE_MAX", 180.0, "deg/s", 10.0, 720.0, "Largest body-rate demand per axis.")


def sqrt_controller(err: float, p: float, accel_max: float, dt: float) -> float:
    """Rate demand for an angle error: linear (gain p) near zero, √(2·a·|e|)-shaped beyond.

    err (rad), p (1/s), accel_max (rad/s², 0 = purely linear), dt (s). The demand never
    exceeds what would close the error in one step.
    """
    if accel_max <= 0.0:
        out = p * err
    elif p <= 0.0:
        out = math.copysign(math.sqrt(2.0 * accel_max * abs(err)), err)
    else:
        lin = accel_max / (p * p)
        if abs(err) > lin:
            out = math.copysign(math.sqrt(2.0 * accel_max * (abs(err) - 0.5 * lin)), err)
        else:
            out = p * err
    if dt > 0.0:
        lim = abs(err) / dt
        if out > lim:
            out = lim
        elif out < -lim:
            out = -lim
    return out


def attitude_error(q: Quat, q_d: Quat, yaw_weight: float) -> tuple[Quat, Quat]:
    """Body-frame attitude error with the yaw part scaled by yaw_weight (0..1); also the full error.

    The full error is q_e = q⁻¹ ⊗ q_d. Its tilt part is the shortest rotation taking the
    body z axis to the desired one, z_d expressed in the body frame being q_e's own z
    axis: q_tilt = normalise(1 + z_d·e_z, e_z × z_d). What remains, q_tilt⁻¹ ⊗ q_e, is a
    rotation about z (the yaw error), of which the fraction yaw_weight is kept. Working
    in the body frame needs two quaternion products instead of the five of the
    world-frame construction (PX4's AttitudeControl does the same split in the world frame).
    """
    w, x, y, z = q
    dw, dx, dy, dz = q_d
    # q_e = conj(q) ⊗ q_d
    ew = w * dw + x * dx + y * dy + z * dz
    ex = w * dx - x * dw - y * dz + z * dy
    ey = w * dy + x * dz - y * dw - z * dx
    ez = w * dz - x * dy + y * dx - z * dw
    if ew < 0.0:
        ew, ex, ey, ez = -ew, -ex, -ey, -ez
    q_e = (ew, ex, ey, ez)
    if yaw_weight >= 1.0:
        return q_e, q_e
    # desired z axis in the body frame
    zx = 2.0 * (ex * ez + ew * ey)
    zy = 2.0 * (ey * ez - ew * ex)
    zz = 1.0 - 2.0 * (ex * ex + ey * ey)
    if zz > -0.9999:
        a, b, c = 1.0 + zz, -zy, zx
        n = math.sqrt(a * a + b * b + c * c)
        a, b, c = a / n, b / n, c / n
    else:  # thrust axes opposite: any perpendicular axis will do
        a, b, c = 0.0, 1.0, 0.0
    # q_mix = conj(q_tilt) ⊗ q_e has only w and z parts; keep yaw_weight of its angle
    mw = a * ew + b * ex + c * ey
    mz = a * ez - b * ey + c * ex
    if mw < 0.0:
        mw, mz = -mw, -mz
    half = math.atan2(mz, mw) * yaw_weight
    cs, sn = math.cos(half), math.sin(half)
    return (a * cs, b * cs + c * sn, c * cs - b * sn, a * sn), q_e


def attitude_step(p: AttitudeParams, sp: AttitudeSetpoint, est: VehicleState, dt: float) -> RateSetpoint:
    """Body-rate demand (rad/s, FRD) that drives est.att_q to sp.q_d, plus feed-forward."""
    q = est.att_q
    p_rp = max(p.ang_rll_p, p.ang_pit_p, 1e-6)
    yaw_w = max(0.0, min(1.0, p.ang_yaw_p / p_rp))
    q_err, q_full_err = attitude_error(q, sp.q_d, yaw_w)
    ex, ey, ez = quat_to_rotvec(q_err)
    if 0.0 < yaw_w < 1.0:
        ez /= yaw_w  # the yaw error handed to the yaw gain is the full one
        ez = max(-math.pi, min(math.pi, ez))
    rx = sqrt_controller(ex, p.ang_rll_p, p.accel_r_max * CDEG_TO_RAD, dt)
    ry = sqrt_controller(ey, p.ang_pit_p, p.accel_p_max * CDEG_TO_RAD, dt)
    rz = sqrt_controller(ez, p.ang_yaw_p, p.accel_y_max * CDEG_TO_RAD, dt)
    if p.rate_ff_enab:
        # Feed-forward is expressed in the desired body frame; rotate it into the current one.
        ff = quat_rotate(q_full_err, sp.rate_ff_frd_rad_s)
        rx += ff[0]
        ry += ff[1]
        rz += ff[2]
    lim = math.radians(p.rate_max)
    rx = max(-lim, min(lim, rx))
    ry = max(-lim, min(lim, ry))
    rz = max(-lim, min(lim, rz))
    # Collective thrust: the demanded thrust vector projected on the current thrust axis
    # (re-done here at the attitude rate; the position loop runs slower).
    fx, fy, fz = sp.thrust_ned_n
    if fx or fy or fz:
        w, x, y, z = q
        thrust = -(fx * 2 * (x * z + w * y) + fy * 2 * (y * z - w * x) + fz * (1 - 2 * (x * x + y * y)))
        thrust = thrust if thrust > 0.0 else 0.0
    else:
        thrust = sp.thrust_n
    return RateSetpoint(sp.t_us, (rx, ry, rz), thrust)
