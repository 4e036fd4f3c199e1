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

from fcu.geometry import quat_conj, quat_mul, quat_normalize, quat_rotate, quat_to_rotvec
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


def _reduced_attitude(q: Quat, q_d: Quat, yaw_weight: float) -> Quat:
    """Desired attitude with its yaw part scaled by yaw_weight (0..1) relative to the tilt part."""
    w, x, y, z = q
    zb = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
    w, x, y, z = q_d
    zd = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
    # Shortest rotation (world frame) taking zb to zd.
    c = zb[0] * zd[0] + zb[1] * zd[1] + zb[2] * zd[2]
    ax = (zb[1] * zd[2] - zb[2] * zd[1], zb[2] * zd[0] - zb[0] * zd[2], zb[0] * zd[1] - zb[1] * zd[0])
    if c > -0.9999:
        q_tilt = quat_normalize((1.0 + c, ax[0], ax[1], ax[2]))
    else:  # opposite axes: any perpendicular axis will do
        q_tilt = (0.0, 1.0, 0.0, 0.0)
    q_red = quat_mul(q_tilt, q)
    q_mix = quat_mul(quat_conj(q_red), q_d)  # remaining rotation: yaw about the body z axis
    mw, mz = q_mix[0], q_mix[3]
    if mw < 0.0:
        mw, mz = -mw, -mz
    mw = max(-1.0, min(1.0, mw))
    mz = max(-1.0, min(1.0, mz))
    half = math.atan2(mz, mw) * yaw_weight
    return quat_mul(q_red, (math.cos(half), 0.0, 0.0, math.sin(half)))


def attitude_step(p: AttitudeParams, sp: AttitudeSetpoint, est: VehicleState, dt: float) -> RateSetpoint:
    """Body-rate demand (rad/s, FRD) that drives est.att_q to sp.q_d, plus feed-forward."""
    q = est.att_q
    p_rp = max(p.ang_rll_p, p.ang_pit_p, 1e-6)
    yaw_w = max(0.0, min(1.0, p.ang_yaw_p / p_rp))
    q_target = _reduced_attitude(q, sp.q_d, yaw_w) if yaw_w < 1.0 else sp.q_d
    q_err = quat_mul(quat_conj(q), q_target)
    ex, ey, ez = quat_to_rotvec(q_err)
    if yaw_w > 0.0:
        ez /= yaw_w  # the yaw error handed to the yaw gain is the full one
        ez = max(-math.pi, min(math.pi, ez))
    rx = sqrt_controller(ex, p.ang_rll_p, p.accel_r_max * CDEG_TO_RAD, dt)
    ry = sqrt_controller(ey, p.ang_pit_p, p.accel_p_max * CDEG_TO_RAD, dt)
    rz = sqrt_controller(ez, p.ang_yaw_p, p.accel_y_max * CDEG_TO_RAD, dt)
    if p.rate_ff_enab:
        # Feed-forward is expressed in the desired body frame; rotate it into the current one.
        q_full_err = quat_mul(quat_conj(q), sp.q_d)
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
