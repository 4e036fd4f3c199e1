"""LAND (9): hold the horizontal position where it started and descend at LAND_SPEED.

Without a horizontal position (GNSS lost: the position failsafe's LAND) it descends at the same
speed on the altitude controller, holding its heading. While the estimator still dead-reckons a
velocity (the first seconds after the loss, before it falls back to a constant position) the lean
brakes that velocity (a first-order stop, ``BRAKE_TIME_S``, at most ``BRAKE_MAX_LEAN_RAD``); after
that it descends level and drifts with the air, as ArduCopter's LAND does without GPS. When the
position comes back it holds the point it is over.

The land detector (:mod:`fcu.supervisor`) declares the landing and the vehicle disarms.
:class:`Descent` is the vertical law, shared with RTL's final stage and AUTO's NAV_LAND
and NAV_PAYLOAD_PLACE: the reference position follows the vehicle vertically (pure
velocity control downwards) with the descent speed ramping in over LAND_RAMP_TIME.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcu.messages import TrajectorySetpoint
from fcu.modes.base import LAND, ManualSetpoint, ModeContext
from fcu.params import param

ZERO3 = (0.0, 0.0, 0.0)
GRAVITY_M_S2 = 9.80665
BRAKE_TIME_S = 1.0  # time constant of the velocity brake of a descent without position, s
BRAKE_MAX_LEAN_RAD = math.radians(15.0)  # its steepest lean, rad


@dataclass
class LandParams:
    """LAND_* parameters (ArduCopter names and units)."""

    speed: float = param("LAND_SPEED", 50, "cm/s", 30, 200, "Descent speed of the final stage of a landing.")
    ramp_s: float = param("LAND_RAMP_TIME", 1.0, "s", 0.0, 5.0,
                          "Time over which the descent speed ramps in when LAND starts.")


class Descent:
    """Vertical descent at a speed over a fixed horizontal point and heading."""

    def __init__(self, params: LandParams) -> None:
        self.params = params
        self.entry_us = 0
        self.xy = (0.0, 0.0)
        self.yaw = 0.0

    def start(self, now_us: int, xy: tuple[float, float], yaw_rad: float) -> None:
        self.entry_us = now_us
        self.xy = xy
        self.yaw = yaw_rad

    def setpoint(self, now_us: int, down_pos_m: float, speed_m_s: float | None = None) -> TrajectorySetpoint:
        """Reference for this tick; ``speed_m_s`` overrides LAND_SPEED (e.g. a payload place)."""
        ramp = self.params.ramp_s
        v_full = self.params.speed * 0.01 if speed_m_s is None else speed_m_s
        k = 1.0 if ramp <= 0 else min(1.0, (now_us - self.entry_us) * 1e-6 / ramp)
        v_d = v_full * k
        a_d = v_full / ramp if 0 < k < 1 else 0.0
        return TrajectorySetpoint(now_us, (self.xy[0], self.xy[1], down_pos_m), (0.0, 0.0, v_d),
                                  (0.0, 0.0, a_d), ZERO3, self.yaw, 0.0)

    def level(self, now_us: int, vel_ned_m_s: tuple[float, ...] | None = None,
              speed_m_s: float | None = None) -> ManualSetpoint:
        """The same descent without a horizontal position, the heading held: leaning to brake
        ``vel_ned_m_s`` (m/s, a dead-reckoned velocity) when given, else level."""
        ramp = self.params.ramp_s
        v_full = self.params.speed * 0.01 if speed_m_s is None else speed_m_s
        k = 1.0 if ramp <= 0 else min(1.0, (now_us - self.entry_us) * 1e-6 / ramp)
        roll = pitch = 0.0
        if vel_ned_m_s is not None and math.isfinite(vel_ned_m_s[0]) and math.isfinite(vel_ned_m_s[1]):
            a_n, a_e = -vel_ned_m_s[0] / BRAKE_TIME_S, -vel_ned_m_s[1] / BRAKE_TIME_S
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            a_fwd, a_right = c * a_n + s * a_e, -s * a_n + c * a_e
            lim = BRAKE_MAX_LEAN_RAD
            pitch = min(max(-math.atan2(a_fwd, GRAVITY_M_S2), -lim), lim)
            roll = min(max(math.atan2(a_right, GRAVITY_M_S2), -lim), lim)
        return ManualSetpoint(now_us, roll, pitch, 0.0, self.yaw, climb_rate_m_s=-v_full * k)


class LandMode:
    """LAND: hold horizontal position, descend at LAND_SPEED."""

    number = LAND
    name = "LAND"
    requires_position = False
    allows_arming = False
    manual_throttle = False
    is_landing = True

    def __init__(self, params: LandParams) -> None:
        self.params = params
        self.descent = Descent(params)
        self._had_position = True

    def enter(self, ctx: ModeContext) -> None:
        self.descent.start(ctx.now_us, (ctx.est.pos_ned_m[0], ctx.est.pos_ned_m[1]), ctx.yaw_rad)
        self._had_position = ctx.position_ok

    def exit(self, ctx: ModeContext) -> None:
        pass

    def wants_flight(self, ctx: ModeContext) -> bool:
        return ctx.flying

    def update(self, ctx: ModeContext) -> TrajectorySetpoint | ManualSetpoint:
        if not ctx.position_ok:
            self._had_position = False
            return self.descent.level(ctx.now_us, ctx.est.vel_ned_m_s if ctx.velocity_ok else None)
        if not self._had_position:  # the position is back: hold the point it is over now
            self._had_position = True
            self.descent.xy = (ctx.est.pos_ned_m[0], ctx.est.pos_ned_m[1])
        return self.descent.setpoint(ctx.now_us, ctx.est.pos_ned_m[2])
