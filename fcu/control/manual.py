"""Pilot-mode setpoints -> attitude setpoints: the STABILIZE and ALT_HOLD laws, as pure functions.

A pilot mode (:mod:`fcu.modes.pilot`) returns a :class:`~fcu.modes.base.ManualSetpoint`: lean
angles, a held heading with its rate, and either a throttle (STABILIZE) or a climb rate
(ALT_HOLD). :func:`manual_step` turns it into the :class:`~fcu.messages.AttitudeSetpoint` that
the existing attitude and rate loops fly, in place of the position cascade:

- attitude: ``q_d`` from the Euler angles (roll, pitch, held heading), the lean limited to
  ANGLE_MAX (circular limit, as ArduCopter's ``get_pilot_desired_lean_angles``); the rate
  feed-forward is the heading rate alone, expressed in the desired body frame
  (ω = ψ̇ · (−sin θ, sin φ cos θ, cos φ cos θ), the Euler-rate kinematics at constant roll
  and pitch); no roll or pitch rate feed-forward.
- STABILIZE collective: ArduCopter's ``Mode::get_pilot_desired_throttle``: the stick is
  split at mid-stick and passed through the cubic expo that puts mid-stick exactly on the
  hover fraction, e = clamp(−(h − 0.5)/0.375, −0.5, 1), out = (1 − e)·u + e·u³. ArduCopter
  applies it to the throttle in its thrust-linearised space, where MOT_THST_HOVER is a
  thrust fraction; here the same curve maps the stick to a fraction of ``max_thrust_n``,
  with h = hover_thrust_n / max_thrust_n, and the mixer's MOT_THST_EXPO model turns thrust
  into throttle afterwards.
- ALT_HOLD collective: ArduCopter's vertical position controller in this stack's cascade
  form. A held altitude integrates the demanded climb rate (so it holds wherever the stick
  is centred), PSC_POSZ_P turns its error into a velocity added to the climb rate, and the
  PSC_VELZ PID (:func:`~fcu.control.pid.pid_step`, its own state) plus the climb-rate change
  as acceleration feed-forward give the vertical acceleration; the collective is the vertical
  force m·(g − a_d), m = hover_thrust_n / g. The integrator freezes in the direction the mixer
  reports saturated.
- tilt compensation, both modes: ArduCopter's angle boost (``get_throttle_boosted``, ANGLE_BOOST
  on): the collective is divided by the cosine of the *current* lean angle (limited to ≥ 0.1,
  ArduCopter's ``thrust_angle`` is the body's) so that its vertical part is the one asked for,
  and cut as the vehicle nears inverted (× clamp(10·cos tilt, 0, 1)). It is worked out here at
  the position-loop rate; ``thrust_ned_n`` is left zero, so the attitude loop flies
  ``thrust_n`` as given.

State: :class:`ManualState`. The vehicle keeps one, starts from :data:`MANUAL_RESET` and
passes back what each step returns. The altitude hold re-initialises by itself (held altitude
= the current one, PID reset) on the first ALT_HOLD step, after a STABILIZE step, and when the
previous step is older than :data:`STALE_US` (the loop was not running: on the ground, or
another mode flew); the vehicle should still reset it on arming and on every mode change.

Non-finite inputs (setpoint, estimate, dt, thrust figures) are rejected: the last good output
is held (or, before any, a level attitude at the hover thrust) and the state is kept.
Frames: NED world, FRD body; SI units.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

from fcu.control.pid import PID_RESET, PidGains, PidState, pid_step
from fcu.control.position import GRAVITY_M_S2, PosControlParams
from fcu.geometry import quat_from_euler, quat_to_euler
from fcu.messages import AttitudeSetpoint, MixerSaturation, VehicleState

if TYPE_CHECKING:  # the control laws do not import the modes at run time
    from fcu.modes.base import ManualSetpoint

CDEG_TO_RAD = math.pi / 18000.0
# ArduCopter's throttle expo (Mode::get_pilot_desired_throttle): e = −(h − 0.5)/0.375, within [−0.5, 1].
_EXPO_SPAN = 0.375
_EXPO_MIN, _EXPO_MAX = -0.5, 1.0
_BOOST_COS_MIN = 0.1  # angle boost: 1/cos tilt is limited to 10 (get_throttle_boosted)
_INVERTED_GAIN = 10.0  # angle boost: thrust × clamp(10·cos tilt, 0, 1) as the vehicle nears inverted
_MIN_SPECIFIC_THRUST_M_S2 = 0.5  # never ask for less upward specific force than this (as position_step)
ALT_ERROR_MAX_M = 1.0  # the held altitude stays within this of the vehicle (no run-away target when saturated)
STALE_US = 100_000  # a gap longer than this between steps re-initialises the altitude hold
DT_MIN_S, DT_MAX_S = 1e-4, 0.1


class ManualState(NamedTuple):
    """State of the ALT_HOLD vertical law.

    alt_hold: the hold is initialised; alt_d_m: held altitude (NED down, m); climb_m_s: the
    climb-rate demand of the last step (up, m/s), for the acceleration feed-forward; vd: the
    PSC_VELZ PID state; t_us: time of the last step (µs); last: the last good output.
    """

    alt_hold: bool = False
    alt_d_m: float = 0.0
    climb_m_s: float = 0.0
    vd: PidState = PID_RESET
    t_us: int = 0
    last: AttitudeSetpoint | None = None


MANUAL_RESET = ManualState()


def _velz_gains(p: PosControlParams) -> PidGains:
    """The PSC_VELZ gains, as the position cascade uses them."""
    return PidGains(p.vel_z_p, p.vel_z_i, p.vel_z_d, 2.0 * math.pi * p.vel_z_fltd, p.vel_z_imax, False)


def limit_lean(roll_rad: float, pitch_rad: float, angle_max_rad: float) -> tuple[float, float]:
    """Scale (roll, pitch) down together so that their norm is at most ``angle_max_rad`` (circular limit)."""
    total = math.hypot(roll_rad, pitch_rad)
    if total > angle_max_rad > 0.0:
        k = angle_max_rad / total
        return roll_rad * k, pitch_rad * k
    return roll_rad, pitch_rad


def pilot_thrust_fraction(throttle: float, hover_frac: float) -> float:
    """Stick 0..1 -> thrust fraction 0..1 with mid-stick at ``hover_frac`` (ArduCopter's throttle curve).

    Mid-stick gives exactly ``hover_frac`` while it lies within [0.125, 0.6875] (the expo's
    range); outside it, the nearest end of that range.
    """
    u = min(max(throttle, 0.0), 1.0)
    expo = min(max(-(hover_frac - 0.5) / _EXPO_SPAN, _EXPO_MIN), _EXPO_MAX)
    return u * (1.0 - expo) + expo * u * u * u


def _body_z_ned(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """The body down axis (FRD z) in NED for a body-to-NED quaternion."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def _finite(*values: float) -> bool:
    try:
        return math.isfinite(math.fsum(values))
    except (TypeError, OverflowError):
        return False


def manual_step(
    p: PosControlParams,
    s: ManualState,
    sp: ManualSetpoint,
    est: VehicleState,
    sat: MixerSaturation,
    dt: float,
    hover_thrust_n: float,
    max_thrust_n: float,
) -> tuple[AttitudeSetpoint, ManualState]:
    """One pilot-mode update: ManualSetpoint -> AttitudeSetpoint, and the new state.

    p: PSC_* gains and ANGLE_MAX; s: the state from the last call (or MANUAL_RESET);
    sp: the mode's output (``throttle_frac`` set: STABILIZE; else ``climb_rate_m_s``:
    ALT_HOLD; neither: ALT_HOLD at zero climb); est: the estimate flown on; sat: the
    mixer's saturation of the last allocation; dt: the step (s, clamped to
    [1e-4, 0.1]); hover_thrust_n: collective thrust that hovers the vehicle as loaded
    now, N (e.g. (VEH_MASS + payload)·g); max_thrust_n: collective thrust at full
    throttle, N (e.g. 4·MOT_THST_MAX).
    """
    climb = sp.climb_rate_m_s
    thr = sp.throttle_frac
    ok = (_finite(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.yaw_rate_rad_s, dt, hover_thrust_n, max_thrust_n)
          and (thr is None or _finite(thr)) and (climb is None or _finite(climb))
          and _finite(*est.pos_ned_m, *est.vel_ned_m_s, *est.att_q)
          and hover_thrust_n > 0.0 and max_thrust_n > 0.0)
    if not ok:
        if s.last is not None:
            return s.last, s
        yaw_now = quat_to_euler(est.att_q)[2] if _finite(*est.att_q) else 0.0
        level = quat_from_euler(0.0, 0.0, yaw_now)
        hover = hover_thrust_n if _finite(hover_thrust_n) and hover_thrust_n > 0.0 else 0.0
        return AttitudeSetpoint(est.t_us, level, hover, (0.0, 0.0, 0.0)), s
    dt = min(max(dt, DT_MIN_S), DT_MAX_S)

    tilt_max = p.angle_max * CDEG_TO_RAD
    roll, pitch = limit_lean(sp.roll_rad, sp.pitch_rad, tilt_max)
    yaw = sp.yaw_rad
    q_d = quat_from_euler(roll, pitch, yaw)
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sn_p = math.cos(pitch), math.sin(pitch)
    r = sp.yaw_rate_rad_s
    rate_ff = (-sn_p * r, sr * cp * r, cr * cp * r)
    # Angle boost on the current lean: cos tilt is the NED-down component of the body z axis.
    cos_tilt = _body_z_ned(est.att_q)[2]
    boost = min(max(_INVERTED_GAIN * cos_tilt, 0.0), 1.0) / max(cos_tilt, _BOOST_COS_MIN)

    if thr is not None:  # STABILIZE: the stick's thrust, angle-boosted
        frac = pilot_thrust_fraction(thr, hover_thrust_n / max_thrust_n)
        thrust = min(frac * max_thrust_n * boost, max_thrust_n)
        out = AttitudeSetpoint(est.t_us, q_d, thrust, rate_ff)
        return out, ManualState(t_us=sp.t_us, last=out)

    # ALT_HOLD: held altitude -> climb velocity -> PSC_VELZ PID -> vertical force, angle-boosted.
    climb_up = 0.0 if climb is None else climb
    pd, vd = est.pos_ned_m[2], est.vel_ned_m_s[2]
    if not s.alt_hold or sp.t_us - s.t_us > STALE_US or sp.t_us < s.t_us:
        s = ManualState(True, pd, climb_up, PID_RESET, sp.t_us, s.last)
    alt_d = s.alt_d_m - climb_up * dt
    alt_d = min(max(alt_d, pd - ALT_ERROR_MAX_M), pd + ALT_ERROR_MAX_M)
    vel_cmd_d = -climb_up + p.pos_z_p * (alt_d - pd)
    accel_ff_d = -(climb_up - s.climb_m_s) / dt
    # NED down: more thrust is more negative acceleration, so thrust saturation maps inverted.
    u, vd_state = pid_step(_velz_gains(p), s.vd, vel_cmd_d, vd, dt, sat.thrust_neg, sat.thrust_pos)
    accel_d = accel_ff_d + u
    f_up = max(GRAVITY_M_S2 - accel_d, _MIN_SPECIFIC_THRUST_M_S2)
    thrust = hover_thrust_n / GRAVITY_M_S2 * f_up * boost
    out = AttitudeSetpoint(est.t_us, q_d, thrust, rate_ff)
    return out, ManualState(True, alt_d, climb_up, vd_state, sp.t_us, out)
