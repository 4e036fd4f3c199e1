"""LAND (9): hold the horizontal position where it started and descend at LAND_SPEED.

The land detector (:mod:`fcu.supervisor`) declares the landing and the vehicle disarms.
:class:`Descent` is the vertical law, shared with RTL's final stage and AUTO's NAV_LAND
and NAV_PAYLOAD_PLACE: the reference position follows the vehicle vertically (pure
velocity control downwards) with the descent speed ramping in over LAND_RAMP_TIME.
"""

from __future__ import annotations

from dataclasses import dataclass

from fcu.messages import TrajectorySetpoint
from fcu.modes.base import LAND, ModeContext
from fcu.params import param

ZERO3 = (0.0, 0.0, 0.0)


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


class LandMode:
    """LAND: hold horizontal position, descend at LAND_SPEED."""

    number = LAND
    name = "LAND"
    requires_position = True
    allows_arming = False
    manual_throttle = False
    is_landing = True

    def __init__(self, params: LandParams) -> None:
        self.params = params
        self.descent = Descent(params)

    def enter(self, ctx: ModeContext) -> None:
        self.descent.start(ctx.now_us, (ctx.est.pos_ned_m[0], ctx.est.pos_ned_m[1]), ctx.yaw_rad)

    def exit(self, ctx: ModeContext) -> None:
        pass

    def wants_flight(self, ctx: ModeContext) -> bool:
        return ctx.flying

    def update(self, ctx: ModeContext) -> TrajectorySetpoint:
        return self.descent.setpoint(ctx.now_us, ctx.est.pos_ned_m[2])
