"""RTL (6): climb to RTL_ALT, return above home, loiter, then land (or hold at RTL_ALT_FINAL).

As ArduCopter's RTL: the return altitude is RTL_ALT above home, or the current altitude
plus RTL_CLIMB_MIN if that is higher; the vehicle climbs on the spot, flies straight to
above home at RTL_SPEED (0: WPNAV_SPEED), waits RTL_LOIT_TIME, then descends at
LAND_SPEED and the land detector disarms it. With RTL_ALT_FINAL above zero it descends
to that height and holds instead of landing. Home must be set (it is, from arming).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from fcu.messages import TrajectorySetpoint
from fcu.modes.base import RTL, ModeContext
from fcu.modes.guided import hold_setpoint
from fcu.modes.land import Descent, LandParams
from fcu.params import param
from fcu.trajectory import Limits, Trajectory, Waypoint, WpnavParams


@dataclass
class RtlParams:
    """RTL_* parameters (ArduCopter names and units)."""

    alt: float = param("RTL_ALT", 1500, "cm", 200, 300000, "Altitude above home at which to return.")
    alt_final: float = param("RTL_ALT_FINAL", 0, "cm", 0, 100000,
                             "Height above home to hold at the end of the return; 0 lands.")
    loit_time: float = param("RTL_LOIT_TIME", 5000, "ms", 0, 60000, "Time spent above home before the descent.")
    speed: float = param("RTL_SPEED", 0, "cm/s", 0, 2000, "Speed of the return; 0 uses WPNAV_SPEED.")
    climb_min: float = param("RTL_CLIMB_MIN", 0, "cm", 0, 3000, "Least climb before the return.")


class RtlStage(Enum):
    WAIT_STOW = "wait for the arm to fold"
    RETURN = "climb and return"
    LOITER = "loiter above home"
    FINAL_DESCENT = "final descent"
    LAND = "land"
    HOLD = "hold at RTL_ALT_FINAL"


class RtlMode:
    """RTL: return to home and land."""

    number = RTL
    name = "RTL"
    requires_position = True
    allows_arming = False
    manual_throttle = False

    def __init__(self, params: RtlParams, wpnav: WpnavParams, land: LandParams) -> None:
        self.params = params
        self.wpnav = wpnav
        self.descent = Descent(land)
        self.stage = RtlStage.WAIT_STOW
        self._traj: Trajectory | None = None
        self._hold = hold_setpoint(0, (0.0, 0.0, 0.0), 0.0)
        self._stage_us = 0
        # Highest return altitude above home (m), when a geofence caps it (ArduCopter keeps RTL
        # below FENCE_ALT_MAX less FENCE_MARGIN); None: no cap. Set by the vehicle.
        self.max_alt_m: float | None = None

    @property
    def is_landing(self) -> bool:
        return self.stage == RtlStage.LAND

    def enter(self, ctx: ModeContext) -> None:
        self.stage = RtlStage.WAIT_STOW
        self._traj = None
        self._hold = hold_setpoint(ctx.now_us, ctx.est.pos_ned_m, ctx.yaw_rad)
        self._stage_us = ctx.now_us

    def exit(self, ctx: ModeContext) -> None:
        self._traj = None

    def wants_flight(self, ctx: ModeContext) -> bool:
        return ctx.flying

    def _limits(self) -> Limits:
        speed = self.params.speed * 0.01 if self.params.speed > 0 else None
        return Limits.from_params(self.wpnav, speed)

    def update(self, ctx: ModeContext) -> TrajectorySetpoint:
        now = ctx.now_us
        home = ctx.home_ned_m if ctx.home_ned_m is not None else ctx.est.pos_ned_m
        if self.stage == RtlStage.WAIT_STOW:
            if not ctx.flying:
                return hold_setpoint(now, ctx.est.pos_ned_m, ctx.yaw_rad)
            if not ctx.manip_stowed:
                return self._hold._replace(t_us=now)
            here = self._hold.pos_ned_m
            alt_now = home[2] - here[2]
            ret_alt = max(self.params.alt * 0.01, alt_now + self.params.climb_min * 0.01)
            if self.max_alt_m is not None:
                ret_alt = min(ret_alt, self.max_alt_m)
            d_ret = home[2] - ret_alt
            yaw = self._hold.yaw_rad
            wps = [Waypoint((here[0], here[1], d_ret), yaw), Waypoint((home[0], home[1], d_ret), yaw)]
            self._traj = Trajectory(Waypoint(here, yaw), wps, self._limits(), now)
            self.stage = RtlStage.RETURN
        if self.stage == RtlStage.RETURN:
            assert self._traj is not None
            sp = self._traj.sample(now)
            if self._traj.done(now):
                self.stage, self._stage_us = RtlStage.LOITER, now
                self._hold = sp
            return sp
        if self.stage == RtlStage.LOITER:
            if now - self._stage_us >= self.params.loit_time * 1000:
                p = self._hold.pos_ned_m
                if self.params.alt_final > 0:
                    final = Waypoint((p[0], p[1], home[2] - self.params.alt_final * 0.01), self._hold.yaw_rad)
                    self._traj = Trajectory(Waypoint(p, self._hold.yaw_rad), [final], self._limits(), now)
                    self.stage = RtlStage.FINAL_DESCENT
                else:
                    self.descent.start(now, (p[0], p[1]), self._hold.yaw_rad)
                    self.stage = RtlStage.LAND
            return self._hold._replace(t_us=now)
        if self.stage == RtlStage.FINAL_DESCENT:
            assert self._traj is not None
            sp = self._traj.sample(now)
            if self._traj.done(now):
                self.stage, self._hold = RtlStage.HOLD, sp
            return sp
        if self.stage == RtlStage.LAND:
            return self.descent.setpoint(now, ctx.est.pos_ned_m[2])
        return self._hold._replace(t_us=now)
