"""Body-rate loop at the main rate: rate error -> angular-acceleration PID -> body torque.

The PID output is an angular acceleration demand (rad/s²); the torque is
τ = J·α + ω × (J·ω) with the vehicle inertia J (diagonal, kg·m²) and the gyroscopic
term cancelled. Units are physical, so the gains carry over between airframes of
different size once J is set. A torque feed-forward (N·m, FRD) from other modules
(the arm's reaction, later) is added after the PID.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from fcu.control.pid import PID_RESET, PidGains, PidState, pid_step
from fcu.messages import ActuatorSetpoint, MixerSaturation, RateSetpoint, Vec3, VehicleState
from fcu.params import param


@dataclass
class RateParams:
    """ATC_RAT_* rate-loop parameters and the vehicle inertia they act through."""

    rll_p: float = param("ATC_RAT_RLL_P", 22.0, "1/s", 0.0, 200.0, "Roll rate error to angular acceleration.")
    rll_i: float = param("ATC_RAT_RLL_I", 10.0, "1/s²", 0.0, 200.0, "Roll rate integral gain.")
    rll_d: float = param("ATC_RAT_RLL_D", 0.7, "", 0.0, 10.0, "Roll rate derivative gain.")
    rll_imax: float = param("ATC_RAT_RLL_IMAX", 10.0, "rad/s²", 0.0, 100.0, "Roll rate integrator limit.")
    rll_fltd: float = param("ATC_RAT_RLL_FLTD", 40.0, "Hz", 0.0, 200.0, "Roll rate derivative filter (N = 2π·f).")
    pit_p: float = param("ATC_RAT_PIT_P", 22.0, "1/s", 0.0, 200.0, "Pitch rate error to angular acceleration.")
    pit_i: float = param("ATC_RAT_PIT_I", 10.0, "1/s²", 0.0, 200.0, "Pitch rate integral gain.")
    pit_d: float = param("ATC_RAT_PIT_D", 0.7, "", 0.0, 10.0, "Pitch rate derivative gain.")
    pit_imax: float = param("ATC_RAT_PIT_IMAX", 10.0, "rad/s²", 0.0, 100.0, "Pitch rate integrator limit.")
    pit_fltd: float = param("ATC_RAT_PIT_FLTD", 40.0, "Hz", 0.0, 200.0,
                            "Pitch rate derivative filter (N = 2π·f).")
    yaw_p: float = param("ATC_RAT_YAW_P", 8.0, "1/s", 0.0, 200.0, "Yaw rate error to angular acceleration.")
    yaw_i: float = param("ATC_RAT_YAW_I", 2.0, "1/s²", 0.0, 200.0, "Yaw rate integral gain.")
    yaw_d: float = param("ATC_RAT_YAW_D", 0.0, "", 0.0, 10.0, "Yaw rate derivative gain.")
    yaw_imax: float = param("ATC_RAT_YAW_IMAX", 5.0, "rad/s²", 0.0, 100.0, "Yaw rate integrator limit.")
    yaw_fltd: float = param("ATC_RAT_YAW_FLTD", 20.0, "Hz", 0.0, 200.0, "Yaw rate derivative filter (N = 2π·f).")
    ixx: float = param("VEH_IXX", 0.2514, "kg·m²", 0.001, 50.0, "Vehicle roll inertia about the body x axis.")
    iyy: float = param("VEH_IYY", 0.3158, "kg·m²", 0.001, 50.0, "Vehicle pitch inertia about the body y axis.")
    izz: float = param("VEH_IZZ", 0.465, "kg·m²", 0.001, 50.0, "Vehicle yaw inertia about the body z axis.")


class RateState(NamedTuple):
    """Rate PID states, roll, pitch, yaw."""

    r: PidState = PID_RESET
    p: PidState = PID_RESET
    y: PidState = PID_RESET


RATE_RESET = RateState()


def rate_step(
    prm: RateParams,
    s: RateState,
    sp: RateSetpoint,
    est: VehicleState,
    sat: MixerSaturation,
    dt: float,
    torque_ff_frd_nm: Vec3 = (0.0, 0.0, 0.0),
) -> tuple[ActuatorSetpoint, RateState]:
    """One rate-loop update; returns the wrench demand for the mixer and the new state."""
    wx, wy, wz = est.rate_frd_rad_s
    cx, cy, cz = sp.rate_frd_rad_s
    two_pi = 2.0 * math.pi
    ax, sr = pid_step(PidGains(prm.rll_p, prm.rll_i, prm.rll_d, two_pi * prm.rll_fltd, prm.rll_imax, False),
                      s.r, cx, wx, dt, sat.roll_pos, sat.roll_neg)
    ay, sp_ = pid_step(PidGains(prm.pit_p, prm.pit_i, prm.pit_d, two_pi * prm.pit_fltd, prm.pit_imax, False),
                       s.p, cy, wy, dt, sat.pitch_pos, sat.pitch_neg)
    az, sy = pid_step(PidGains(prm.yaw_p, prm.yaw_i, prm.yaw_d, two_pi * prm.yaw_fltd, prm.yaw_imax, False),
                      s.y, cz, wz, dt, sat.yaw_pos, sat.yaw_neg)
    ixx, iyy, izz = prm.ixx, prm.iyy, prm.izz
    # τ = J α + ω × J ω (diagonal J)
    tx = ixx * ax + (izz - iyy) * wy * wz + torque_ff_frd_nm[0]
    ty = iyy * ay + (ixx - izz) * wz * wx + torque_ff_frd_nm[1]
    tz = izz * az + (iyy - ixx) * wx * wy + torque_ff_frd_nm[2]
    return ActuatorSetpoint(sp.t_us, sp.thrust_n, (tx, ty, tz)), RateState(sr, sp_, sy)
