"""LOITER (5) and BRAKE (17): position-controlled modes whose reference the full cascade flies.

LOITER follows ArduPilot's ``AC_Loiter::calc_desired_velocity``. The roll and pitch sticks
ask for a horizontal acceleration in the heading frame (full stick: the pilot acceleration
limit, below), which reaches the reference through a first-order lag of
:data:`PILOT_ACCEL_TC_S` (standing in for ArduPilot's prediction of the attitude response);
the reference velocity integrates it and loses a "drag" of a_pilot·v/LOIT_SPEED, so full stick
settles at LOIT_SPEED (and the speed is clipped there). When the sticks are centred for
LOIT_BRK_DELAY, a brake deceleration rises at LOIT_BRK_JERK to at most LOIT_BRK_ACCEL, shaped
near standstill by the square-root controller on the remaining speed (gain ½·PSC_VELXY_P, as
ArduPilot); the reference comes to rest and the position it reached is held. The reference
position integrates the velocity and is kept within :data:`POS_ERROR_MAX_M` of the vehicle
(ArduPilot's LOITER_POS_CORRECTION_MAX). The pilot acceleration limit is the smaller of
LOIT_ACC_MAX and g·tan(lean limit), the lean limit being LOIT_ANG_MAX or, when that is 0, ⅔ of
ANGLE_MAX; ArduPilot uses the lean angle alone for the pilot's acceleration and LOIT_ACC_MAX for
the position controller's corrections (the cascade here has no separate correction limit).

LOITER's vertical reference is ALT_HOLD's law: the throttle stick's climb rate
(:func:`~fcu.modes.pilot.pilot_climb_rate`, THR_DZ dead band) shaped by PILOT_ACCEL_Z is
integrated into the reference altitude, kept within :data:`ALT_ERROR_MAX_M` of the vehicle.
Heading: the yaw stick's rate into a held heading (:class:`~fcu.modes.pilot.HeadingHold`).
The reference acceleration is the change of the reference velocity over the step, so position,
velocity and acceleration agree; jerk is zero. Without valid RC LOITER holds (sticks read as
centred, so it brakes to a stop first).

BRAKE decelerates the velocity it entered with to a stop along a straight line and then holds
that position and heading, the pilot's sticks ignored. Its deceleration is ArduCopter's fixed
BRAKE_MODE_DECEL_RATE (750 cm/s²) where the lean limit allows it, and otherwise
:data:`BRAKE_LEAN_FRACTION` of the g·tan(ANGLE_MAX) the tilt limit can give (about 4.0 m/s² at
the default 30°), leaving the position loop room to correct; the deceleration rises over
:data:`BRAKE_JERK_TIME_S` and falls away at the same jerk at the end (a trapezoidal
deceleration, so the reference stops within about v²/(2a) + v·BRAKE_JERK_TIME_S/2). Vertical speed is stopped
the same way at :data:`BRAKE_DECEL_Z_M_S2`. Unlike ArduCopter, BRAKE may be armed in (MAVSDK's
``Action.arm()`` switches to it first); on the ground it holds where the vehicle is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcu.control.attitude import sqrt_controller
from fcu.control.position import GRAVITY_M_S2, PosControlParams
from fcu.messages import TrajectorySetpoint, Vec3
from fcu.modes.base import BRAKE, LOITER, ModeContext
from fcu.modes.pilot import (
    CDEG_TO_RAD,
    HeadingHold,
    PilotParams,
    mode_dt,
    pilot_climb_rate,
    pilot_yaw_rate,
    slew,
    speed_dn_m_s,
)
from fcu.params import param

ZERO3: Vec3 = (0.0, 0.0, 0.0)
US_PER_S = 1_000_000
PILOT_ACCEL_TC_S = 0.15  # lag of the pilot's acceleration demand (ArduCopter's default ATC_INPUT_TC)
LOITER_LEAN_FRACTION = 2.0 / 3.0  # LOIT_ANG_MAX = 0: this fraction of ANGLE_MAX (AC_Loiter::get_angle_max)
POS_ERROR_MAX_M = 2.0  # the reference stays within this of the vehicle horizontally (LOITER_POS_CORRECTION_MAX)
ALT_ERROR_MAX_M = 1.0  # ... and vertically
BRAKE_DECEL_M_S2 = 7.5  # ArduCopter's BRAKE_MODE_DECEL_RATE, 750 cm/s²
BRAKE_LEAN_FRACTION = 0.7  # BRAKE decelerates at no more than this share of g·tan(ANGLE_MAX)
BRAKE_JERK_TIME_S = 0.25  # BRAKE's deceleration rises to its full value over this time
BRAKE_DECEL_Z_M_S2 = 2.5  # BRAKE's vertical deceleration (ArduCopter's 250 cm/s² vertical defaults)
_BRAKE_GAIN_OF_VEL_P = 0.5  # LOITER's brake: square-root gain ½·PSC_VELXY_P (1/s), as AC_Loiter


@dataclass
class LoiterParams:
    """LOIT_* parameters (ArduCopter names, units and defaults)."""

    ang_max: float = param("LOIT_ANG_MAX", 0, "deg", 0, 45,
                           "Largest lean the pilot's sticks ask for in LOITER; 0 uses 2/3 of ANGLE_MAX.")
    speed: float = param("LOIT_SPEED", 1250, "cm/s", 20, 3500, "Largest horizontal speed in LOITER.")
    acc_max: float = param("LOIT_ACC_MAX", 500, "cm/s²", 100, 981,
                           "Largest horizontal acceleration the sticks ask for in LOITER.")
    brk_accel: float = param("LOIT_BRK_ACCEL", 250, "cm/s²", 25, 250,
                             "Braking deceleration in LOITER once the sticks are centred.")
    brk_jerk: float = param("LOIT_BRK_JERK", 500, "cm/s³", 500, 5000,
                            "Rate at which LOITER's braking deceleration builds up and falls away.")
    brk_delay: float = param("LOIT_BRK_DELAY", 1.0, "s", 0.0, 2.0,
                             "Time the sticks must be centred before LOITER brakes.")


def _clamp_near(target: float, actual: float, max_err: float) -> float:
    return min(max(target, actual - max_err), actual + max_err)


def _clamp_near2(tn: float, te: float, an: float, ae: float, max_err: float) -> tuple[float, float]:
    dn, de = tn - an, te - ae
    d = math.hypot(dn, de)
    if d > max_err:
        k = max_err / d
        return an + dn * k, ae + de * k
    return tn, te


class _Vertical:
    """The pilot's vertical reference: a shaped climb rate integrated into a held altitude (NED down)."""

    def __init__(self) -> None:
        self.pos_d_m = 0.0
        self.climb_m_s = 0.0

    def reset(self, pos_d_m: float, climb_m_s: float) -> None:
        self.pos_d_m = pos_d_m
        self.climb_m_s = climb_m_s

    def step(self, target_climb_m_s: float, accel_m_s2: float, pos_d_now_m: float,
             dt: float) -> tuple[float, float, float]:
        """(reference down position m, down velocity m/s, down acceleration m/s²) for this step."""
        old = self.climb_m_s
        self.climb_m_s = slew(old, target_climb_m_s, accel_m_s2, dt)
        self.pos_d_m = _clamp_near(self.pos_d_m - self.climb_m_s * dt, pos_d_now_m, ALT_ERROR_MAX_M)
        a_d = -(self.climb_m_s - old) / dt if dt > 0.0 else 0.0
        return self.pos_d_m, -self.climb_m_s, a_d


def _finite_state(ctx: ModeContext) -> bool:
    e = ctx.est
    return all(math.isfinite(v) for v in (*e.pos_ned_m, *e.vel_ned_m_s, ctx.yaw_rad))


class LoiterMode:
    """LOITER: sticks -> horizontal velocity up to LOIT_SPEED, braking to a held position when centred."""

    number = LOITER
    name = "LOITER"
    requires_position = True
    allows_arming = True
    manual_throttle = False
    is_landing = False

    def __init__(self, params: LoiterParams, pilot: PilotParams, psc: PosControlParams) -> None:
        self.params = params
        self.pilot = pilot
        self.psc = psc
        self.heading = HeadingHold()
        self.vertical = _Vertical()
        self.pos_ne_m = (0.0, 0.0)
        self.vel_ne_m_s = (0.0, 0.0)
        self._accel_ne = (0.0, 0.0)  # the lagged pilot acceleration, m/s²
        self._brake_m_s2 = 0.0
        self._brake_timer_us = 0
        self._last_us: int | None = None
        self._last_sp: TrajectorySetpoint | None = None

    def pilot_accel_max_m_s2(self) -> float:
        """The pilot's acceleration at full stick: min(LOIT_ACC_MAX, g·tan(lean limit)), m/s²."""
        angle_max = self.psc.angle_max * CDEG_TO_RAD
        lean = math.radians(self.params.ang_max) if self.params.ang_max > 0 else LOITER_LEAN_FRACTION * angle_max
        lean = min(lean, angle_max)
        return min(self.params.acc_max * 0.01, GRAVITY_M_S2 * math.tan(lean))

    def enter(self, ctx: ModeContext) -> None:
        e = ctx.est
        self.heading.reset(ctx.yaw_rad)
        self.pos_ne_m = (e.pos_ned_m[0], e.pos_ned_m[1])
        speed_max = self.params.speed * 0.01
        vn, ve = e.vel_ned_m_s[0], e.vel_ned_m_s[1]
        v = math.hypot(vn, ve)
        k = speed_max / v if v > speed_max else 1.0
        self.vel_ne_m_s = (vn * k, ve * k) if ctx.flying else (0.0, 0.0)
        up, dn = self.pilot.speed_up * 0.01, speed_dn_m_s(self.pilot)
        climb = min(max(-e.vel_ned_m_s[2], -dn), up) if ctx.flying else 0.0
        self.vertical.reset(e.pos_ned_m[2], climb)
        self._accel_ne = (0.0, 0.0)
        self._brake_m_s2 = 0.0
        self._brake_timer_us = ctx.now_us
        self._last_us = ctx.now_us
        self._last_sp = None

    def exit(self, ctx: ModeContext) -> None:
        self._last_us = None

    def wants_flight(self, ctx: ModeContext) -> bool:
        """Airborne, or the pilot asks to climb."""
        rc = ctx.rc
        return ctx.flying or (rc.valid and math.isfinite(rc.throttle) and pilot_climb_rate(rc.throttle, self.pilot) > 0)

    def update(self, ctx: ModeContext) -> TrajectorySetpoint:
        now = ctx.now_us
        dt = mode_dt(self._last_us, now)
        self._last_us = now
        if not _finite_state(ctx):  # a bad estimate: hold the last reference
            if self._last_sp is not None:
                return self._last_sp._replace(t_us=now)
            return TrajectorySetpoint(now, (self.pos_ne_m[0], self.pos_ne_m[1], self.vertical.pos_d_m), ZERO3, ZERO3,
                                      ZERO3, self.heading.yaw_rad, 0.0)
        e = ctx.est
        rc = ctx.rc
        sticks = rc.valid and all(math.isfinite(v) for v in (rc.roll, rc.pitch, rc.yaw, rc.throttle))
        roll_s = min(max(rc.roll, -1.0), 1.0) if sticks else 0.0
        pitch_s = min(max(rc.pitch, -1.0), 1.0) if sticks else 0.0
        yaw_rate = pilot_yaw_rate(rc.yaw, self.pilot) if sticks else 0.0
        climb = pilot_climb_rate(rc.throttle, self.pilot) if sticks else 0.0

        if not ctx.flying and climb <= 0.0:  # on the ground: the reference sits on the vehicle
            self.enter(ctx)
            sp = TrajectorySetpoint(now, e.pos_ned_m, (0.0, 0.0, speed_dn_m_s(self.pilot)), ZERO3, ZERO3,
                                    self.heading.yaw_rad, 0.0)
            self._last_sp = sp
            return sp

        # Pilot acceleration in the heading frame (forward = nose-down stick), rotated into NE.
        a_max = self.pilot_accel_max_m_s2()
        fwd, right = -pitch_s, roll_s
        n = math.hypot(fwd, right)
        if n > 1.0:
            fwd, right = fwd / n, right / n
        cy, sy = math.cos(ctx.yaw_rad), math.sin(ctx.yaw_rad)
        dn_acc = a_max * (fwd * cy - right * sy)
        de_acc = a_max * (fwd * sy + right * cy)
        centred = dn_acc == 0.0 and de_acc == 0.0
        k = min(1.0, dt / PILOT_ACCEL_TC_S)
        an = self._accel_ne[0] + (dn_acc - self._accel_ne[0]) * k
        ae = self._accel_ne[1] + (de_acc - self._accel_ne[1]) * k
        self._accel_ne = (an, ae)

        v_old = self.vel_ne_m_s
        vn, ve = v_old[0] + an * dt, v_old[1] + ae * dt
        speed = math.hypot(vn, ve)
        speed_max = max(self.params.speed * 0.01, 0.2)
        p = self.params
        jerk = p.brk_jerk * 0.01
        if speed > 0.0:
            un, ue = vn / speed, ve / speed
            drag = a_max * speed / speed_max
            brake_target = 0.0
            if centred:
                if now - self._brake_timer_us > p.brk_delay * US_PER_S:
                    gain = _BRAKE_GAIN_OF_VEL_P * self.psc.vel_xy_p
                    brake_target = min(max(sqrt_controller(speed, gain, jerk, dt), 0.0), p.brk_accel * 0.01)
            else:
                self._brake_timer_us = now
            self._brake_m_s2 += min(max(brake_target - self._brake_m_s2, -jerk * dt), jerk * dt)
            speed = max(speed - (drag + self._brake_m_s2) * dt, 0.0)
            speed = min(speed, speed_max)
            vn, ve = un * speed, ue * speed
        else:
            self._brake_m_s2 = 0.0
            if not centred:
                self._brake_timer_us = now
        self.vel_ne_m_s = (vn, ve)
        acc_n = (vn - v_old[0]) / dt if dt > 0.0 else 0.0
        acc_e = (ve - v_old[1]) / dt if dt > 0.0 else 0.0
        pn, pe = self.pos_ne_m[0] + vn * dt, self.pos_ne_m[1] + ve * dt
        self.pos_ne_m = _clamp_near2(pn, pe, e.pos_ned_m[0], e.pos_ned_m[1], POS_ERROR_MAX_M)

        pd, vd, ad = self.vertical.step(climb, self.pilot.accel_z * 0.01, e.pos_ned_m[2], dt)
        yaw = self.heading.step(yaw_rate, ctx.yaw_rad, dt)
        sp = TrajectorySetpoint(now, (self.pos_ne_m[0], self.pos_ne_m[1], pd), (vn, ve, vd), (acc_n, acc_e, ad),
                                ZERO3, yaw, yaw_rate)
        self._last_sp = sp
        return sp


def _brake_speed(speed: float, decel: float, decel_max: float, jerk: float, dt: float) -> tuple[float, float]:
    """One step of a jerk-limited stop: (new speed m/s, new deceleration m/s²), both ≥ 0.

    The deceleration rises at ``jerk`` to ``decel_max`` and falls as √(2·jerk·speed) near
    the end, so the speed reaches zero in finite time with the deceleration going to zero
    at ``jerk`` too (a trapezoidal deceleration profile).
    """
    if speed <= 0.0:
        return 0.0, 0.0
    target = min(max(sqrt_controller(speed, 0.0, jerk, dt), 0.0), decel_max)
    decel += min(max(target - decel, -jerk * dt), jerk * dt)
    return max(speed - decel * dt, 0.0), decel


class BrakeMode:
    """BRAKE: stop from the entry velocity at a fixed deceleration, then hold that position and heading."""

    number = BRAKE
    name = "BRAKE"
    requires_position = True
    allows_arming = True  # unlike ArduCopter: MAVSDK's Action.arm() switches to BRAKE before arming
    manual_throttle = False
    is_landing = False

    def __init__(self, psc: PosControlParams) -> None:
        self.psc = psc
        self.pos_ned_m: Vec3 = ZERO3
        self.yaw_rad = 0.0
        self._dir_ne = (1.0, 0.0)
        self._speed = 0.0
        self._decel = 0.0
        self._climb = 0.0  # vertical speed, up positive
        self._decel_z = 0.0
        self._last_us: int | None = None

    def decel_m_s2(self) -> float:
        """Horizontal deceleration: BRAKE_DECEL_M_S2 within BRAKE_LEAN_FRACTION of g·tan(ANGLE_MAX), m/s²."""
        lean_accel = GRAVITY_M_S2 * math.tan(self.psc.angle_max * CDEG_TO_RAD)
        return min(BRAKE_DECEL_M_S2, BRAKE_LEAN_FRACTION * lean_accel)

    def enter(self, ctx: ModeContext) -> None:
        e = ctx.est
        finite = _finite_state(ctx)
        self.pos_ned_m = e.pos_ned_m if finite else self.pos_ned_m
        self.yaw_rad = ctx.yaw_rad if math.isfinite(ctx.yaw_rad) else self.yaw_rad
        vn, ve = (e.vel_ned_m_s[0], e.vel_ned_m_s[1]) if finite and ctx.flying else (0.0, 0.0)
        self._speed = math.hypot(vn, ve)
        self._dir_ne = (vn / self._speed, ve / self._speed) if self._speed > 0.0 else (1.0, 0.0)
        self._climb = -e.vel_ned_m_s[2] if finite and ctx.flying else 0.0
        self._decel = 0.0
        self._decel_z = 0.0
        self._last_us = ctx.now_us

    def exit(self, ctx: ModeContext) -> None:
        self._last_us = None

    def wants_flight(self, ctx: ModeContext) -> bool:
        return ctx.flying

    @property
    def stopped(self) -> bool:
        """The reference has come to rest."""
        return self._speed == 0.0 and self._climb == 0.0

    def update(self, ctx: ModeContext) -> TrajectorySetpoint:
        now = ctx.now_us
        dt = mode_dt(self._last_us, now)
        self._last_us = now
        if not ctx.flying:  # on the ground: hold where the vehicle is
            self.enter(ctx)
            return TrajectorySetpoint(now, self.pos_ned_m, ZERO3, ZERO3, ZERO3, self.yaw_rad, 0.0)
        if dt <= 0.0:
            return TrajectorySetpoint(now, self.pos_ned_m,
                                      (self._dir_ne[0] * self._speed, self._dir_ne[1] * self._speed, -self._climb),
                                      ZERO3, ZERO3, self.yaw_rad, 0.0)
        a = self.decel_m_s2()
        old_speed, old_climb = self._speed, self._climb
        self._speed, self._decel = _brake_speed(old_speed, self._decel, a, a / BRAKE_JERK_TIME_S, dt)
        sgn = 1.0 if old_climb >= 0.0 else -1.0
        mag, self._decel_z = _brake_speed(abs(old_climb), self._decel_z, BRAKE_DECEL_Z_M_S2,
                                          BRAKE_DECEL_Z_M_S2 / BRAKE_JERK_TIME_S, dt)
        self._climb = sgn * mag
        un, ue = self._dir_ne
        vn, ve, vd = un * self._speed, ue * self._speed, -self._climb
        acc_h = (self._speed - old_speed) / dt
        acc_d = -(self._climb - old_climb) / dt
        pn, pe, pd = self.pos_ned_m
        self.pos_ned_m = (pn + vn * dt, pe + ve * dt, pd + vd * dt)
        return TrajectorySetpoint(now, self.pos_ned_m, (vn, ve, vd), (un * acc_h, ue * acc_h, acc_d), ZERO3,
                                  self.yaw_rad, 0.0)
