"""The pilot modes STABILIZE (0) and ALT_HOLD (2), and the stick laws they share with LOITER.

Both read the sticks from ``ctx.rc`` and return a :class:`~fcu.modes.base.ManualSetpoint`
that :func:`fcu.control.manual.manual_step` flies:

- lean angles: stick × ANGLE_MAX each, limited to ANGLE_MAX together, and the lateral tilt
  turned into an Euler roll, roll = atan(cos pitch · tan roll) (ArduCopter
  ``Mode::get_pilot_desired_lean_angles``); positive pitch stick is nose up;
- heading: the yaw stick × PILOT_Y_RATE is a heading rate, integrated into the held heading
  (:class:`HeadingHold`), which is kept within :data:`YAW_LEAD_MAX_RAD` of the vehicle's
  heading so it cannot run away from a vehicle that turns slower than asked;
- STABILIZE passes the throttle stick through (mid-stick is hover, see manual.py);
- ALT_HOLD turns the throttle stick into a climb rate (ArduCopter
  ``Copter::get_pilot_desired_climb_rate``): zero within THR_DZ of mid-stick, rising
  linearly to PILOT_SPEED_UP at full stick and to −PILOT_SPEED_DN (0: PILOT_SPEED_UP) at
  zero stick; changes of the demand are limited to PILOT_ACCEL_Z.

Without valid RC (the RC failsafe; the vehicle's failsafe action is decided elsewhere) both
level out with the heading held; STABILIZE gives the mid-stick (hover) collective while
flying, ALT_HOLD holds altitude. On the ground ALT_HOLD asks for a descent until the stick
rises above the dead band (ArduCopter takes off only on a positive climb demand), and both
modes keep the held heading on the vehicle's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcu.control.position import PosControlParams
from fcu.geometry import wrap_pi
from fcu.modes.base import ALT_HOLD, STABILIZE, ManualSetpoint, ModeContext, RcInput
from fcu.params import param

CDEG_TO_RAD = math.pi / 18000.0
THROTTLE_MID = 0.5  # the stick's centre (ArduCopter's get_throttle_mid with a centred trim)
THROTTLE_ZERO = 0.05  # a STABILIZE throttle at or below this does not spool the motors up
FAILSAFE_THROTTLE = THROTTLE_MID  # STABILIZE without RC while flying: the hover collective
YAW_LEAD_MAX_RAD = math.radians(30.0)  # the held heading stays within this of the vehicle's
DT_MAX_S = 0.1  # a longer gap between updates counts as this much


@dataclass
class PilotParams:
    """PILOT_* and THR_DZ (ArduCopter names, units and defaults)."""

    speed_up: float = param("PILOT_SPEED_UP", 250, "cm/s", 50, 500,
                            "Largest climb rate the pilot can ask for (ALT_HOLD, LOITER).")
    speed_dn: float = param("PILOT_SPEED_DN", 0, "cm/s", 0, 500,
                            "Largest descent rate the pilot can ask for; 0 uses PILOT_SPEED_UP.")
    accel_z: float = param("PILOT_ACCEL_Z", 250, "cm/s²", 50, 500,
                           "Vertical acceleration of the pilot's climb-rate changes (ALT_HOLD, LOITER).")
    y_rate: float = param("PILOT_Y_RATE", 202.5, "deg/s", 1, 500, "Heading rate at full yaw stick.")
    thr_dz: int = param("THR_DZ", 100, "PWM", 0, 300,
                        "Dead band about mid throttle in which ALT_HOLD and LOITER hold altitude, in thousandths of "
                        "the throttle range (ArduCopter applies it on its 0-1000 throttle scale).", integer=True)


def speed_dn_m_s(p: PilotParams) -> float:
    """The pilot's largest descent rate (m/s): PILOT_SPEED_DN, or PILOT_SPEED_UP when that is 0."""
    return (p.speed_dn if p.speed_dn > 0 else p.speed_up) * 0.01


def pilot_lean_angles(roll_stick: float, pitch_stick: float, angle_max_rad: float) -> tuple[float, float]:
    """Sticks in [-1, 1] -> (roll, pitch) Euler angles (rad), within ``angle_max_rad`` together."""
    roll = min(max(roll_stick, -1.0), 1.0) * angle_max_rad
    pitch = min(max(pitch_stick, -1.0), 1.0) * angle_max_rad
    total = math.hypot(roll, pitch)
    if total > angle_max_rad > 0.0:
        k = angle_max_rad / total
        roll *= k
        pitch *= k
    # A lateral tilt of `roll` at this pitch is an Euler roll of atan(cos pitch · tan roll).
    return math.atan(math.cos(pitch) * math.tan(roll)), pitch


def pilot_climb_rate(throttle: float, p: PilotParams) -> float:
    """Throttle stick 0..1 -> climb-rate demand (m/s, up positive) with the THR_DZ dead band about mid-stick."""
    u = min(max(throttle, 0.0), 1.0)
    dz = min(max(p.thr_dz, 0), 400) * 0.001
    top = THROTTLE_MID + dz
    bottom = THROTTLE_MID - dz
    if u > top:
        return p.speed_up * 0.01 * (u - top) / (1.0 - top)
    if u < bottom:
        return speed_dn_m_s(p) * (u - bottom) / bottom
    return 0.0


def pilot_yaw_rate(yaw_stick: float, p: PilotParams) -> float:
    """Yaw stick in [-1, 1] -> heading rate (rad/s, clockwise from above positive)."""
    return min(max(yaw_stick, -1.0), 1.0) * math.radians(p.y_rate)


def slew(value: float, target: float, rate: float, dt: float) -> float:
    """Move ``value`` towards ``target`` by at most ``rate``·``dt``."""
    step = rate * dt
    return min(max(target, value - step), value + step)


def mode_dt(last_us: int | None, now_us: int) -> float:
    """Seconds since the last update, within [0, DT_MAX_S] (0 on the first)."""
    if last_us is None:
        return 0.0
    return min(max((now_us - last_us) * 1e-6, 0.0), DT_MAX_S)


class HeadingHold:
    """A held heading that integrates a heading rate and never leads the vehicle by more than YAW_LEAD_MAX_RAD."""

    def __init__(self) -> None:
        self.yaw_rad = 0.0

    def reset(self, yaw_rad: float) -> None:
        if math.isfinite(yaw_rad):  # a non-finite heading keeps the old one
            self.yaw_rad = wrap_pi(yaw_rad)

    def step(self, rate_rad_s: float, yaw_now_rad: float, dt: float) -> float:
        """Advance by rate·dt and return the held heading (rad); a non-finite input leaves it unchanged."""
        if not (math.isfinite(yaw_now_rad) and math.isfinite(rate_rad_s) and math.isfinite(dt)):
            return self.yaw_rad
        target = self.yaw_rad + rate_rad_s * dt
        lead = wrap_pi(target - yaw_now_rad)
        lead = min(max(lead, -YAW_LEAD_MAX_RAD), YAW_LEAD_MAX_RAD)
        self.yaw_rad = wrap_pi(yaw_now_rad + lead)
        return self.yaw_rad


def _finite_sticks(rc: RcInput) -> bool:
    return rc.valid and all(math.isfinite(v) for v in (rc.roll, rc.pitch, rc.yaw, rc.throttle))


class StabilizeMode:
    """STABILIZE: sticks -> lean angles and heading rate; the throttle stick is the collective."""

    number = STABILIZE
    name = "STABILIZE"
    requires_position = False
    allows_arming = True
    manual_throttle = True
    is_landing = False

    def __init__(self, pilot: PilotParams, psc: PosControlParams) -> None:
        self.pilot = pilot
        self.psc = psc
        self.heading = HeadingHold()
        self._last_us: int | None = None

    def enter(self, ctx: ModeContext) -> None:
        self.heading.reset(ctx.yaw_rad)
        self._last_us = ctx.now_us

    def exit(self, ctx: ModeContext) -> None:
        self._last_us = None

    def wants_flight(self, ctx: ModeContext) -> bool:
        """Airborne, or the pilot has raised the throttle."""
        return ctx.flying or (_finite_sticks(ctx.rc) and ctx.rc.throttle > THROTTLE_ZERO)

    def update(self, ctx: ModeContext) -> ManualSetpoint:
        dt = mode_dt(self._last_us, ctx.now_us)
        self._last_us = ctx.now_us
        rc = ctx.rc
        if _finite_sticks(rc):
            roll, pitch = pilot_lean_angles(rc.roll, rc.pitch, self.psc.angle_max * CDEG_TO_RAD)
            yaw_rate = pilot_yaw_rate(rc.yaw, self.pilot)
            throttle = min(max(rc.throttle, 0.0), 1.0)
        else:
            roll = pitch = yaw_rate = 0.0
            throttle = FAILSAFE_THROTTLE if ctx.flying else 0.0
        if not ctx.flying:
            self.heading.reset(ctx.yaw_rad)
            yaw_rate = 0.0
        yaw = self.heading.step(yaw_rate, ctx.yaw_rad, dt)
        return ManualSetpoint(ctx.now_us, roll, pitch, yaw_rate, yaw, throttle_frac=throttle)


class AltHoldMode:
    """ALT_HOLD: sticks -> lean angles and heading rate; the throttle stick is a climb rate, centred holds."""

    number = ALT_HOLD
    name = "ALT_HOLD"
    requires_position = False
    allows_arming = True
    manual_throttle = False
    is_landing = False

    def __init__(self, pilot: PilotParams, psc: PosControlParams) -> None:
        self.pilot = pilot
        self.psc = psc
        self.heading = HeadingHold()
        self.climb_m_s = 0.0  # the shaped climb-rate demand, up positive
        self._last_us: int | None = None

    def enter(self, ctx: ModeContext) -> None:
        self.heading.reset(ctx.yaw_rad)
        up, dn = self.pilot.speed_up * 0.01, speed_dn_m_s(self.pilot)
        vd = ctx.est.vel_ned_m_s[2]
        self.climb_m_s = min(max(-vd, -dn), up) if ctx.flying and math.isfinite(vd) else 0.0
        self._last_us = ctx.now_us

    def exit(self, ctx: ModeContext) -> None:
        self._last_us = None

    def wants_flight(self, ctx: ModeContext) -> bool:
        """Airborne, or the pilot asks to climb (ArduCopter's take-off trigger)."""
        return ctx.flying or (_finite_sticks(ctx.rc) and pilot_climb_rate(ctx.rc.throttle, self.pilot) > 0.0)

    def update(self, ctx: ModeContext) -> ManualSetpoint:
        dt = mode_dt(self._last_us, ctx.now_us)
        self._last_us = ctx.now_us
        rc = ctx.rc
        if _finite_sticks(rc):
            roll, pitch = pilot_lean_angles(rc.roll, rc.pitch, self.psc.angle_max * CDEG_TO_RAD)
            yaw_rate = pilot_yaw_rate(rc.yaw, self.pilot)
            climb_target = pilot_climb_rate(rc.throttle, self.pilot)
        else:
            roll = pitch = yaw_rate = climb_target = 0.0
        if not ctx.flying:
            self.heading.reset(ctx.yaw_rad)
            yaw = self.heading.yaw_rad
            if climb_target <= 0.0:  # landed and not asked to climb: stay down
                self.climb_m_s = 0.0
                return ManualSetpoint(ctx.now_us, 0.0, 0.0, 0.0, yaw, climb_rate_m_s=-speed_dn_m_s(self.pilot))
        self.climb_m_s = slew(self.climb_m_s, climb_target, self.pilot.accel_z * 0.01, dt)
        yaw = self.heading.step(yaw_rate, ctx.yaw_rad, dt)
        return ManualSetpoint(ctx.now_us, roll, pitch, yaw_rate, yaw, climb_rate_m_s=self.climb_m_s)
