"""GUIDED (4): take-off, go-to, waypoint runs and velocity control, commanded by a ground station.

Targets come from commands (MAV_CMD_NAV_TAKEOFF, MAV_CMD_DO_REPOSITION,
SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT) and are flown as smooth trajectories
(:mod:`fcu.trajectory`) from the current reference, so a new target never steps the
reference. A velocity target (position mask ignored) integrates its own reference position
and stops if it is not refreshed within :data:`VELOCITY_TIMEOUT_US` (ArduCopter: 3 s).

Take-off sequencing lives here: :meth:`GuidedMode.takeoff` asks for flight; the vehicle
spools the motors up and sets ``ctx.flying`` once they have full authority, and the climb
trajectory starts on that tick. A new leg never starts while the manipulator is unfolded
or a payload action is under way: it waits, holding, and starts when they are done.
"""

from __future__ import annotations

import math
from dataclasses import replace

from fcu.geometry import wrap_pi
from fcu.messages import TrajectorySetpoint, Vec3
from fcu.modes.base import GUIDED, ModeContext
from fcu.trajectory import Limits, Trajectory, Waypoint, WpnavParams

ZERO3 = (0.0, 0.0, 0.0)
VELOCITY_TIMEOUT_US = 3_000_000  # a velocity target not refreshed for this long: stop (ArduCopter GUIDED)


def hold_setpoint(t_us: int, pos_ned_m: Vec3, yaw_rad: float) -> TrajectorySetpoint:
    """A setpoint that holds a position and heading."""
    return TrajectorySetpoint(t_us, pos_ned_m, ZERO3, ZERO3, ZERO3, yaw_rad, 0.0)


class TakeoffSequencer:
    """Vertical take-off to ``alt_m`` above where the climb starts: asked for, then flown."""

    def __init__(self) -> None:
        self.pending_alt_m: float | None = None
        self.climbing = False

    def request(self, alt_m: float) -> None:
        self.pending_alt_m = alt_m
        self.climbing = False

    def cancel(self) -> None:
        self.pending_alt_m = None
        self.climbing = False

    def start(self, ctx: ModeContext, limits: Limits) -> Trajectory | None:
        """The climb trajectory, once the vehicle flies (motors at full authority); else None."""
        if self.pending_alt_m is None or not ctx.flying:
            return None
        p = ctx.est.pos_ned_m
        alt, self.pending_alt_m = self.pending_alt_m, None
        self.climbing = True
        start = Waypoint(p, ctx.yaw_rad)
        return Trajectory(start, [Waypoint((p[0], p[1], p[2] - alt), ctx.yaw_rad)], limits, ctx.now_us)


class GuidedMode:
    """GUIDED: fly the current target, or hold."""

    number = GUIDED
    name = "GUIDED"
    requires_position = True
    allows_arming = True
    manual_throttle = False
    is_landing = False

    def __init__(self, wpnav: WpnavParams) -> None:
        self.wpnav = wpnav
        self.trajectory: Trajectory | None = None
        self.takeoff_seq = TakeoffSequencer()
        self._pending: tuple[list[Waypoint], float | None, float] | None = None  # waypoints, speed, hold
        self._ref: TrajectorySetpoint = hold_setpoint(0, ZERO3, 0.0)
        self._vel_target: Vec3 | None = None
        self._vel_yaw_rate = 0.0
        self._vel_yaw: float | None = None
        self._vel_us = 0
        self._last_us = 0
        # DO_CHANGE_SPEED (m/s): ground, climb and descent speeds that hold until changed again or
        # the mode is re-entered; the WPNAV_* parameters themselves stay as configured.
        self.speed_xy: float | None = None
        self.speed_up: float | None = None
        self.speed_dn: float | None = None

    def limits(self, speed_m_s: float | None = None) -> Limits:
        """The trajectory limits: WPNAV_* with the DO_CHANGE_SPEED overrides; ``speed_m_s`` caps the leg."""
        lim = Limits.from_params(self.wpnav, speed_m_s if speed_m_s is not None else self.speed_xy)
        if self.speed_xy is not None:
            lim = replace(lim, speed_xy_m_s=self.speed_xy)
        if self.speed_up is not None:
            lim = replace(lim, speed_up_m_s=self.speed_up)
        if self.speed_dn is not None:
            lim = replace(lim, speed_dn_m_s=self.speed_dn)
        return lim

    def change_speed(self, kind: int, speed_m_s: float) -> None:
        """DO_CHANGE_SPEED: type 0 or 1 ground speed, 2 climb, 3 descent (m/s)."""
        if kind in (0, 1):
            self.speed_xy = speed_m_s
        elif kind == 2:
            self.speed_up = speed_m_s
        elif kind == 3:
            self.speed_dn = speed_m_s

    # ---------------------------------------------------------------- protocol
    def enter(self, ctx: ModeContext) -> None:
        self.speed_xy = self.speed_up = self.speed_dn = None
        self.trajectory = None
        self._pending = None
        self._vel_target = None
        self.takeoff_seq.cancel()
        self._ref = hold_setpoint(ctx.now_us, ctx.est.pos_ned_m, ctx.yaw_rad)
        self._last_us = ctx.now_us

    def exit(self, ctx: ModeContext) -> None:
        self.takeoff_seq.cancel()
        self._pending = None
        self._vel_target = None

    def wants_flight(self, ctx: ModeContext) -> bool:
        return ctx.flying or self.takeoff_seq.pending_alt_m is not None

    @property
    def taking_off(self) -> bool:
        """Climbing to the take-off altitude (or waiting to)."""
        return self.takeoff_seq.pending_alt_m is not None or (self.takeoff_seq.climbing and self.trajectory is not None)

    def update(self, ctx: ModeContext) -> TrajectorySetpoint:
        now = ctx.now_us
        dt = max(0.0, (now - self._last_us) * 1e-6)
        self._last_us = now
        climb = self.takeoff_seq.start(ctx, self.limits())
        if climb is not None:
            self.trajectory = climb
        if not ctx.flying:
            self._ref = hold_setpoint(now, ctx.est.pos_ned_m, ctx.yaw_rad)
            return self._ref
        if self._pending is not None and ctx.manip_stowed and not ctx.payload_busy:
            wps, speed, hold = self._pending
            self._pending = None
            here = self._ref
            try:
                self.trajectory = Trajectory(Waypoint(here.pos_ned_m, here.yaw_rad, hold), wps,
                                             self.limits(speed), now)
            except ValueError:
                self.trajectory = None  # validated by the caller; a bad leg holds
            self.takeoff_seq.climbing = False
        if self._vel_target is not None:
            self._ref = self._velocity_step(now, dt)
        elif self.trajectory is not None:
            self._ref = self.trajectory.sample(now)
            if self.takeoff_seq.climbing and self.trajectory.done(now):
                self.takeoff_seq.climbing = False
        else:
            self._ref = self._ref._replace(t_us=now)
        return self._ref

    # ---------------------------------------------------------------- commands
    def takeoff(self, alt_m: float) -> None:
        """Climb ``alt_m`` above the current position once the motors have spooled up."""
        self.trajectory = None
        self._pending = None
        self._vel_target = None
        self.takeoff_seq.request(alt_m)

    def fly_waypoints(self, waypoints: list[Waypoint], speed_m_s: float | None = None, hold_start_s: float = 0.0,
                      now_us: int | None = None) -> None:
        """Fly through ``waypoints`` (NED), stopping at each, from the current reference.

        The run starts at the next update when the manipulator is stowed and no payload
        action is under way. Raises ValueError for a non-finite point or speed.
        """
        # Validate now (the caller reports the error); the trajectory itself is built when it starts.
        Trajectory(Waypoint(self._ref.pos_ned_m, self._ref.yaw_rad, hold_start_s), waypoints,
                   self.limits(speed_m_s), 0)
        self._vel_target = None
        self.trajectory = None
        self.takeoff_seq.climbing = False
        self._pending = (list(waypoints), speed_m_s, hold_start_s)

    def goto(self, pos_ned_m: Vec3, yaw_rad: float | None = None, speed_m_s: float | None = None) -> None:
        """Fly to one point (DO_REPOSITION, a position target); keeps the heading when yaw is None."""
        yaw = self._ref.yaw_rad if yaw_rad is None or not math.isfinite(yaw_rad) else wrap_pi(yaw_rad)
        self.fly_waypoints([Waypoint(pos_ned_m, yaw)], speed_m_s)

    def set_velocity(self, now_us: int, vel_ned_m_s: Vec3, yaw_rad: float | None = None,
                     yaw_rate_rad_s: float | None = None) -> None:
        """Fly a velocity (NED, m/s), limited to the WPNAV speeds, and a yaw (rad) or a yaw rate (rad/s, limited
        to WPNAV_YAW_RATE: a hostile 1e38 rad/s would spin the reference); refresh within 3 s or it stops."""
        lim = self.limits()
        vn, ve, vd = vel_ned_m_s
        h = math.hypot(vn, ve)
        if h > lim.speed_xy_m_s:
            vn, ve = vn * lim.speed_xy_m_s / h, ve * lim.speed_xy_m_s / h
        vd = min(max(vd, -lim.speed_up_m_s), lim.speed_dn_m_s)
        if self._vel_target is None:
            self.trajectory = None
            self._pending = None
        self._vel_target = (vn, ve, vd)
        self._vel_yaw = None if yaw_rad is None else wrap_pi(yaw_rad)
        rate_max = math.radians(self.wpnav.yaw_rate)
        rate = 0.0 if yaw_rate_rad_s is None or math.isnan(yaw_rate_rad_s) else yaw_rate_rad_s
        self._vel_yaw_rate = min(max(rate, -rate_max), rate_max)
        self._vel_us = now_us

    def _velocity_step(self, now: int, dt: float) -> TrajectorySetpoint:
        """Move the reference toward the velocity target at WPNAV_ACCEL, integrating its position."""
        target = self._vel_target if now - self._vel_us <= VELOCITY_TIMEOUT_US else ZERO3
        assert target is not None
        r = self._ref
        a_max = self.wpnav.accel * 0.01
        v0 = r.vel_ned_m_s
        dv = (target[0] - v0[0], target[1] - v0[1], target[2] - v0[2])
        n = math.sqrt(dv[0] ** 2 + dv[1] ** 2 + dv[2] ** 2)
        step = a_max * dt
        if n > step > 0.0:
            k = step / n
            dv = (dv[0] * k, dv[1] * k, dv[2] * k)
        acc = (dv[0] / dt, dv[1] / dt, dv[2] / dt) if dt > 0 else ZERO3
        v = (v0[0] + dv[0], v0[1] + dv[1], v0[2] + dv[2])
        p = r.pos_ned_m
        pos = (p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt)
        if self._vel_yaw is not None:
            yaw, rate = self._vel_yaw, 0.0
        else:
            rate = self._vel_yaw_rate if target is self._vel_target else 0.0
            yaw = wrap_pi(r.yaw_rad + rate * dt)
        if target == ZERO3 and v == ZERO3:
            self._vel_target = None  # stopped after a time-out: hold here
        return TrajectorySetpoint(now, pos, v, acc, ZERO3, yaw, rate)

    def slew_yaw(self, now_us: int, target_rad: float, rate_rad_s: float, dt: float) -> bool:
        """Turn the held heading toward ``target_rad`` at ``rate_rad_s`` while holding (CONDITION_YAW);
        a leg being flown is left alone. True once the held heading is the target."""
        traj = self.trajectory
        if self._vel_target is not None or (traj is not None and not traj.done(now_us)):
            return False
        if traj is not None:  # a finished leg: hold its end from now on
            self._ref = traj.sample(now_us)
            self.trajectory = None
        yaw = self._ref.yaw_rad
        err = wrap_pi(target_rad - yaw)
        step = abs(rate_rad_s) * dt
        if abs(err) <= step:
            self._ref = self._ref._replace(t_us=now_us, yaw_rad=wrap_pi(target_rad), yaw_rate_rad_s=0.0)
            return True
        sign = 1.0 if err > 0 else -1.0
        self._ref = self._ref._replace(t_us=now_us, yaw_rad=wrap_pi(yaw + sign * step),
                                       yaw_rate_rad_s=sign * abs(rate_rad_s))
        return False

    # ---------------------------------------------------------------- queries
    def done(self, now_us: int) -> bool:
        """True when the current trajectory has been flown (or there is none and none is waiting)."""
        if self._pending is not None or self.takeoff_seq.pending_alt_m is not None:
            return False
        return self.trajectory is None or self.trajectory.done(now_us)

    @property
    def reference(self) -> TrajectorySetpoint:
        return self._ref
