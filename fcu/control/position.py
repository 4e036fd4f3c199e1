"""Position and velocity loops: reference + feedback -> acceleration demand -> attitude setpoint.

Position is a P loop that adds to the reference velocity; velocity is a PID (the
paper's PID form) that adds to the reference acceleration (feed-forward). The
acceleration demand becomes a thrust vector, a collective thrust and an attitude
quaternion for the demanded yaw, with the body-rate feed-forward that the reference
jerk implies by differential flatness (Mellinger & Kumar, ICRA 2011):

    ω_ff = ( (j·ŷ_d) / c,  −(j·x̂_d) / c,  ψ̇ (ẑ_d · ê_down) )   in the desired body frame FRD,

with c the specific thrust (m/s²) and ê_down = (0, 0, 1) NED. Frames: NED, FRD; all SI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from fcu.control.pid import PID_RESET, PidGains, PidState, pid_step
from fcu.geometry import cross3, dcm_to_quat, dot3, norm3
from fcu.messages import AttitudeSetpoint, MixerSaturation, TrajectorySetpoint, VehicleState
from fcu.params import param

GRAVITY_M_S2 = 9.80665
# Below this specific thrust (m/s²) the thrust direction is ill-defined; keep upright.
_MIN_SPECIFIC_THRUST_M_S2 = 0.5


@dataclass
class PosControlParams:
    """PSC_* position/velocity controller parameters (ArduCopter names; SI units as stated)."""

    pos_xy_p: float = param("PSC_POSXY_P", 1.6, "1/s", 0.0, 10.0, "Horizontal position error to velocity gain.")
    pos_z_p: float = param("PSC_POSZ_P", 2.0, "1/s", 0.0, 10.0, "Vertical position error to velocity gain.")
    vel_xy_p: float = param("PSC_VELXY_P", 4.0, "1/s", 0.0, 20.0,
                            "Horizontal velocity error to acceleration gain.")
    vel_xy_i: float = param("PSC_VELXY_I", 2.0, "1/s²", 0.0, 20.0, "Horizontal velocity integral gain.")
    vel_xy_d: float = param("PSC_VELXY_D", 0.2, "", 0.0, 5.0, "Horizontal velocity derivative gain.")
    vel_xy_imax: float = param("PSC_VELXY_IMAX", 3.0, "m/s²", 0.0, 10.0,
                               "Horizontal velocity integrator limit.")
    vel_xy_fltd: float = param("PSC_VELXY_FLTD", 8.0, "Hz", 0.0, 200.0,
                               "Horizontal velocity derivative filter corner (N = 2π·f).")
    vel_z_p: float = param("PSC_VELZ_P", 6.0, "1/s", 0.0, 30.0, "Vertical velocity error to acceleration gain.")
    vel_z_i: float = param("PSC_VELZ_I", 4.0, "1/s²", 0.0, 30.0, "Vertical velocity integral gain.")
    vel_z_d: float = param("PSC_VELZ_D", 0.2, "", 0.0, 5.0, "Vertical velocity derivative gain.")
    vel_z_imax: float = param("PSC_VELZ_IMAX", 5.0, "m/s²", 0.0, 10.0, "Vertical velocity integrator limit.")
    vel_z_fltd: float = param("PSC_VELZ_FLTD", 8.0, "Hz", 0.0, 200.0,
                              "Vertical velocity derivative filter corner (N = 2π·f).")
    ff_lead: float = param("PSC_FF_LEAD", 0.05, "s", 0.0, 0.5,
                           "Lead of the acceleration feed-forward (a + lead·jerk) that cancels the rotor-speed lag; "
                           "set to the motor time constant.")
    angle_max: float = param("ANGLE_MAX", 3000, "cdeg", 1000, 8000, "Largest lean angle in flight.")
    mass: float = param("VEH_MASS", 8.22, "kg", 0.5, 50.0,
                        "Vehicle mass without payload (airframe with batteries + arm), used to turn acceleration "
                        "into thrust; a package in the gripper adds ARM_PKG_MASS.")


class PosState(NamedTuple):
    """Velocity PID states, N, E, D."""

    vn: PidState = PID_RESET
    ve: PidState = PID_RESET
    vd: PidState = PID_RESET


POS_RESET = PosState()


def _gains_xy(p: PosControlParams) -> PidGains:
    return PidGains(p.vel_xy_p, p.vel_xy_i, p.vel_xy_d, 2.0 * math.pi * p.vel_xy_fltd, p.vel_xy_imax, False)


def _gains_z(p: PosControlParams) -> PidGains:
    return PidGains(p.vel_z_p, p.vel_z_i, p.vel_z_d, 2.0 * math.pi * p.vel_z_fltd, p.vel_z_imax, False)


def position_step(
    p: PosControlParams,
    s: PosState,
    ref: TrajectorySetpoint,
    est: VehicleState,
    sat: MixerSaturation,
    dt: float,
    extra_mass_kg: float = 0.0,
    ext_force_ned_n: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[AttitudeSetpoint, PosState]:
    """One position/velocity update; returns the attitude setpoint and the new loop state.

    extra_mass_kg: mass carried beyond VEH_MASS (a package in the gripper), kg.
    ext_force_ned_n: a known external force (the arm's reaction), N, NED; the thrust
    vector is changed so that it and the thrust together give the demanded acceleration.
    """
    pn, pe, pd = est.pos_ned_m
    vn, ve, vd = est.vel_ned_m_s
    rp, rv, ra = ref.pos_ned_m, ref.vel_ned_m_s, ref.accel_ned_m_s2
    # Position P adds to the reference velocity (velocity feed-forward).
    vcn = rv[0] + p.pos_xy_p * (rp[0] - pn)
    vce = rv[1] + p.pos_xy_p * (rp[1] - pe)
    vcd = rv[2] + p.pos_z_p * (rp[2] - pd)

    # Lean limit: horizontal acceleration the tilt limit allows at 1 g of vertical thrust.
    tilt_max = math.radians(p.angle_max * 0.01)
    a_xy_max = GRAVITY_M_S2 * math.tan(tilt_max)
    # Saturation from the mixer's roll/pitch limits or from the lean limit freezes the XY integrators.
    xy_sat = sat.roll_pos or sat.roll_neg or sat.pitch_pos or sat.pitch_neg
    gxy = _gains_xy(p)
    un, sn = pid_step(gxy, s.vn, vcn, vn, dt, xy_sat, xy_sat)
    ue, se = pid_step(gxy, s.ve, vce, ve, dt, xy_sat, xy_sat)
    # NED down: more thrust means more negative acceleration, so thrust saturation maps inverted.
    ud, sd = pid_step(_gains_z(p), s.vd, vcd, vd, dt, sat.thrust_neg, sat.thrust_pos)

    an = ra[0] + un
    ae = ra[1] + ue
    ad = ra[2] + ud
    a_xy = math.hypot(an, ae)
    if a_xy > a_xy_max:
        k = a_xy_max / a_xy
        an *= k
        ae *= k
        # Hold the integrators that pushed past the limit (anti-windup of the lean limit).
        sn = sn._replace(integ=s.vn.integ)
        se = se._replace(integ=s.ve.integ)

    m = p.mass + extra_mass_kg
    fe = ext_force_ned_n
    if fe[0] or fe[1] or fe[2]:
        an -= fe[0] / m
        ae -= fe[1] / m
        ad -= fe[2] / m
    att = thrust_vector_to_attitude(m, (an, ae, ad), ref, est, tilt_max, p.ff_lead)
    return att, PosState(sn, se, sd)


def thrust_vector_to_attitude(
    mass_kg: float,
    accel_cmd_ned: tuple[float, float, float],
    ref: TrajectorySetpoint,
    est: VehicleState,
    tilt_max_rad: float,
    lead_s: float = 0.0,
) -> AttitudeSetpoint:
    """Acceleration demand (NED, m/s²) -> attitude quaternion, thrust (N) and body-rate feed-forward.

    ``lead_s`` leads the collective thrust by lead·jerk (along the thrust axis) to cancel
    the rotor-speed lag: a first-order lag of time constant τ turns a + τ·j back into a.
    The thrust direction needs no lead; the jerk's body-rate feed-forward already turns
    the vehicle ahead of the acceleration.
    """
    # Specific force the rotors must provide: a − g (NED, m/s²); body z points opposite to it.
    fx, fy, fz = accel_cmd_ned[0], accel_cmd_ned[1], accel_cmd_ned[2] - GRAVITY_M_S2
    if fz > -_MIN_SPECIFIC_THRUST_M_S2:
        fz = -_MIN_SPECIFIC_THRUST_M_S2
    # Tilt limit on the thrust direction.
    fxy = math.hypot(fx, fy)
    max_xy = -fz * math.tan(tilt_max_rad)
    if fxy > max_xy:
        k = max_xy / fxy
        fx *= k
        fy *= k
    c = math.sqrt(fx * fx + fy * fy + fz * fz)
    zb = (-fx / c, -fy / c, -fz / c)
    yaw = ref.yaw_rad
    xc = (math.cos(yaw), math.sin(yaw), 0.0)
    yb = cross3(zb, xc)
    ny = norm3(yb)
    yb = (yb[0] / ny, yb[1] / ny, yb[2] / ny)
    xb = cross3(yb, zb)
    q_d = dcm_to_quat(((xb[0], yb[0], zb[0]), (xb[1], yb[1], zb[1]), (xb[2], yb[2], zb[2])))

    # Collective thrust: the demanded specific force projected on the current thrust axis.
    w, x, y, z = est.att_q
    zb_now = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
    j = ref.jerk_ned_m_s3
    lx, ly, lz = mass_kg * (fx + lead_s * j[0]), mass_kg * (fy + lead_s * j[1]), mass_kg * (fz + lead_s * j[2])
    thrust = max(0.0, -(lx * zb_now[0] + ly * zb_now[1] + lz * zb_now[2]))

    rate_ff = (dot3(j, yb) / c, -dot3(j, xb) / c, ref.yaw_rate_rad_s * zb[2])
    return AttitudeSetpoint(est.t_us, q_d, thrust, rate_ff, (lx, ly, lz))
