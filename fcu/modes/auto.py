"""AUTO (3): fly the stored mission, as ArduCopter's AUTO does, through the vehicle's start / verify callbacks.

The mission runner (:mod:`fcu.mission.runner`, AP_Mission's semantics) decides which item
runs; this mode says what each command means for the vehicle (``_start_*`` / ``_verify_*``)
and flies it with a GUIDED engine of its own (smooth trajectories from the current
reference), a :class:`~fcu.modes.land.Descent` for landings, and an RTL for
NAV_RETURN_TO_LAUNCH. It reaches the rest of the vehicle only through the
:class:`AutoServices` protocol (locations, gripper, manipulator, servos, home).

Differences from ArduCopter, on purpose:

- every leg waits, holding, while a payload action (gripper, manipulator) is under way or
  the manipulator is unfolded, so that a DO_GRIPPER or a reach between two waypoints
  completes in hover before the vehicle moves on (ArduCopter moves off at once);
- DO_GRIPPER and the manipulator commands verify only when the hardware confirms;
- NAV_SPLINE_WAYPOINT is flown as a NAV_WAYPOINT (straight legs, stopping at each point);
- DO_CHANGE_SPEED applies from the next leg on, not to the leg being flown;
- NAV_DELAY by time of day (param1 = -1) is refused: the vehicle has no UTC clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from fcu.arm.gripper import GripResult, GripState
from fcu.geometry import wrap_pi
from fcu.messages import TrajectorySetpoint, Vec3
from fcu.mission import items as mi
from fcu.mission.items import MissionItem
from fcu.mission.runner import MissionRunner
from fcu.modes.base import AUTO, ModeContext
from fcu.modes.guided import GuidedMode, hold_setpoint
from fcu.modes.land import Descent, LandParams
from fcu.modes.rtl import RtlMode, RtlParams
from fcu.params import param
from fcu.trajectory import Waypoint, WpnavParams, rest_to_rest_profile, rest_to_rest_timing

PAYLOAD_COMMANDS = frozenset({mi.DO_GRIPPER, mi.MANIP_REACH, mi.MANIP_STOW})
YAW_DONE_RAD = math.radians(2.0)  # CONDITION_YAW is reached within this of the target heading
LOITER_TURNS_MIN_RADIUS_M = 1.0  # NAV_LOITER_TURNS with a smaller radius circles at this radius


@dataclass
class AutoParams:
    """Mission-flight parameters (ArduCopter names and units where it has them)."""

    restart: int = param("MIS_RESTART", 0, "", 0, 1,
                         "Entering AUTO: 0 resumes the mission at its current item, 1 restarts it from item 1.",
                         integer=True, values=((0, "resume"), (1, "restart")))
    wp_radius: float = param("WPNAV_RADIUS", 200, "cm", 5, 1000,
                             "A waypoint is reached when the vehicle is this close (and its reference has arrived).")
    yaw_behavior: int = param("WP_YAW_BEHAVIOR", 0, "", 0, 1,
                              "Heading on mission legs: 0 keeps the heading (ArduCopter's default 2 faces the next "
                              "waypoint), 1 faces the next waypoint.", integer=True,
                              values=((0, "never change yaw"), (1, "face next waypoint")))
    pldp_thresh: float = param("PLDP_THRESH", 0.9, "", 0.1, 1.0,
                               "NAV_PAYLOAD_PLACE: touch-down when the collective falls below this fraction of the "
                               "thrust of the descent's start.")
    pldp_speed_dn: float = param("PLDP_SPEED_DN", 50, "cm/s", 10, 200, "NAV_PAYLOAD_PLACE descent speed.")
    pldp_delay: float = param("PLDP_DELAY", 2.0, "s", 0.0, 120.0,
                              "NAV_PAYLOAD_PLACE: wait after the release before climbing back.")


class AutoServices(Protocol):
    """What AUTO needs from the vehicle."""

    def location_ned(self, item: MissionItem) -> Vec3 | None:
        """The item's x/y/z as local NED (m); None when it cannot be placed (no origin or home)."""
        ...

    def takeoff_allowed(self) -> tuple[bool, str]: ...

    def grip(self, grab: bool) -> GripResult: ...

    def gripper_state(self) -> GripState: ...

    def manip_reach(self, target_arm_m: Vec3, psi_rad: float, elbow: int) -> None: ...

    def manip_stow(self) -> None: ...

    def manip_result(self) -> str:
        """'' while the last manipulator command runs; 'holding', 'stowed' or a failure reason after."""
        ...

    def set_servo(self, channel: int, pwm_us: int) -> str:
        """'' when done, else why not."""
        ...

    def set_home_at(self, pos_ned_m: Vec3 | None) -> None:
        """Home at a point (None: here)."""
        ...

    def thrust_n(self) -> float:
        """The collective thrust demanded now, N."""
        ...

    def mission_statustext(self, text: str) -> None: ...


class _Stage:
    """What the current nav command is doing (free-form per command)."""

    def __init__(self, name: str, t_us: int) -> None:
        self.name = name
        self.t_us = t_us
        self.target: Vec3 | None = None
        self.aux = 0.0


class AutoMode:
    """AUTO: run the mission."""

    number = AUTO
    name = "AUTO"
    requires_position = True
    allows_arming = False
    manual_throttle = False

    def __init__(self, params: AutoParams, wpnav: WpnavParams, land: LandParams, rtl: RtlParams,
                 items, services: AutoServices) -> None:
        self.p = params
        self.wpnav = wpnav
        self.svc = services
        self.engine = GuidedMode(wpnav)
        self.descent = Descent(land)
        self.rtl = RtlMode(rtl, wpnav, land)
        # At the end the vehicle holds (the engine keeps its last target); the runner reports COMPLETE itself.
        self.runner = MissionRunner(items, self._start, self._verify, lambda: None, services.mission_statustext,
                                    restart_on_resume=bool(params.restart))
        self.ctx: ModeContext | None = None
        self._stage: _Stage | None = None
        self._do_stage: _Stage | None = None
        self._ref = hold_setpoint(0, (0.0, 0.0, 0.0), 0.0)
        self._roi: Vec3 | None = None
        self._yaw_override: float | None = None
        self._yaw_target: tuple[float, float] | None = None  # CONDITION_YAW: heading (rad), rate (rad/s)
        self._yaw_reached = False
        self._last_us: int | None = None

    # ---------------------------------------------------------------- protocol
    @property
    def is_landing(self) -> bool:
        st = self._stage
        if st is not None and st.name == "rtl_land":
            return self.rtl.is_landing
        return st is not None and st.name in ("land", "place_descend")

    @property
    def taking_off(self) -> bool:
        return self._stage is not None and self._stage.name == "takeoff" and self.engine.taking_off

    def hovering(self, now_us: int) -> bool:
        """No leg is being flown (held, loitering, or a leg waits): the manipulator may reach."""
        traj = self.engine.trajectory
        moving_leg = traj is not None and not traj.done(now_us)
        return not moving_leg and self._stage is not None and self._stage.name in (
            "wp_hold", "loiter", "delay", "wp_fly", "takeoff")

    def wants_flight(self, ctx: ModeContext) -> bool:
        return ctx.flying or (self._stage is not None and self._stage.name == "takeoff"
                              and self.engine.takeoff_seq.pending_alt_m is not None)

    def enter(self, ctx: ModeContext) -> None:
        self.ctx = ctx
        self.engine.enter(ctx)
        self._ref = self.engine.reference
        self._stage = None
        self._do_stage = None
        self.runner.restart_on_resume = bool(self.p.restart)
        self.runner.resume()

    def exit(self, ctx: ModeContext) -> None:
        self.runner.stop()
        self.engine.exit(ctx)
        self._stage = None

    def pause(self, pause: bool) -> None:
        """DO_PAUSE_CONTINUE: hold where the vehicle is (the mission waits), or go on."""
        if pause:
            self.runner.stop()
            ref = self.engine.reference
            self._hold_here_at(ref.pos_ned_m)
            self._stage = None
        else:
            self.runner.resume()

    def start_mission(self, first_seq: int | None = None) -> bool:
        """MISSION_START: from item 1 (or ``first_seq``)."""
        ok = self.runner.start()
        if ok and first_seq is not None and first_seq > 1:
            ok = self.runner.set_current(first_seq)
        return ok

    def update(self, ctx: ModeContext) -> TrajectorySetpoint:
        self.ctx = ctx
        landing = self._stage is not None and self._stage.name in ("land", "rtl_land")
        if ctx.armed or landing:  # disarmed, the mission waits (AUTO cannot be armed), but a landing completes
            self.runner.update()
        st = self._stage
        if st is not None and st.name == "rtl_land":
            self._ref = self.rtl.update(ctx)
        elif st is not None and st.name in ("land", "place_descend"):
            speed = self.p.pldp_speed_dn * 0.01 if st.name == "place_descend" else None
            if ctx.payload_busy or not ctx.manip_stowed or self._engine_ctx(ctx).payload_busy:
                self.descent.start(ctx.now_us, self.descent.xy, self.descent.yaw)  # hold until the payload is done
                self._ref = self._ref._replace(t_us=ctx.now_us, vel_ned_m_s=(0.0, 0.0, 0.0),
                                               accel_ned_m_s2=(0.0, 0.0, 0.0))
            else:
                self._ref = self.descent.setpoint(ctx.now_us, ctx.est.pos_ned_m[2], speed)
        elif st is not None and st.name == "circle":
            self._ref = self._circle(ctx, st)
        else:
            self._ref = self.engine.update(self._engine_ctx(ctx))
            if self._yaw_target is not None:
                dt = 0.0 if self._last_us is None else max(0.0, (ctx.now_us - self._last_us) * 1e-6)
                self._yaw_reached = self.engine.slew_yaw(ctx.now_us, *self._yaw_target, dt)
                self._ref = self.engine.reference
        self._last_us = ctx.now_us
        return self._ref

    def _engine_ctx(self, ctx: ModeContext) -> ModeContext:
        """The context the engine sees: a payload command still to run on this leg counts as under way,
        so that no leg starts between two of them (release, reach, grab, stow in hover)."""
        if ctx.payload_busy or not any(it.command in PAYLOAD_COMMANDS for it in self.runner.do_pending):
            return ctx
        return ModeContext(ctx.now_us, ctx.est, ctx.yaw_rad, ctx.rc, ctx.home_ned_m, ctx.flying, True,
                           ctx.manip_stowed, ctx.armed)

    # ---------------------------------------------------------------- helpers
    def _leg_yaw(self, here: Vec3, there: Vec3, yaw_param_deg: float) -> float:
        if math.isfinite(yaw_param_deg) and yaw_param_deg != 0.0 and self._roi is None:
            return wrap_pi(math.radians(yaw_param_deg))
        if self._roi is not None:
            dn, de = self._roi[0] - there[0], self._roi[1] - there[1]
            if math.hypot(dn, de) > 0.5:
                return math.atan2(de, dn)
        if self._yaw_override is not None:
            return self._yaw_override
        if self.p.yaw_behavior == 1:
            dn, de = there[0] - here[0], there[1] - here[1]
            if math.hypot(dn, de) > 1.0:
                return math.atan2(de, dn)
        return self.engine.reference.yaw_rad

    def _fly_to(self, target: Vec3, yaw_deg: float = math.nan) -> None:
        here = self.engine.reference.pos_ned_m
        yaw = self._leg_yaw(here, target, yaw_deg)
        self.engine.fly_waypoints([Waypoint(target, yaw)])

    def _location(self, item: MissionItem) -> Vec3 | None:
        """Where the item points; 0, 0 means "here" horizontally; altitude 0 in a relative frame
        with 0, 0 means "at the current altitude" (ArduPilot's conventions)."""
        ctx = self.ctx
        assert ctx is not None
        here = self.engine.reference.pos_ned_m
        if item.x == 0 and item.y == 0:
            if item.frame in mi.RELATIVE_FRAMES and item.z == 0.0:
                return here
            p = self.svc.location_ned(MissionItem(item.seq, item.frame, item.command, x=1, y=1, z=item.z))
            return None if p is None else (here[0], here[1], p[2])
        return self.svc.location_ned(item)

    def _arrived(self, target: Vec3, now: int) -> bool:
        traj = self.engine.trajectory
        if traj is None or not traj.done(now) or not self.engine.done(now):
            return False
        ctx = self.ctx
        assert ctx is not None
        p = ctx.est.pos_ned_m
        return math.dist(p, target) <= max(self.p.wp_radius * 0.01, 0.05)

    # ---------------------------------------------------------------- start / verify
    def _start(self, item: MissionItem) -> bool:
        ctx = self.ctx
        assert ctx is not None
        now = ctx.now_us
        cmd = item.command
        if item.is_nav:
            self._stage = None
            return self._start_nav(item, ctx, now)
        handler = _DO_START.get(cmd)
        if handler is None:
            self.svc.mission_statustext(f"Mission: {item.name()} not supported")
            return False
        return handler(self, item, ctx, now)

    def _verify(self, item: MissionItem) -> bool:
        ctx = self.ctx
        assert ctx is not None
        if item.is_nav:
            return self._verify_nav(item, ctx, ctx.now_us)
        handler = _DO_VERIFY.get(item.command)
        return True if handler is None else handler(self, item, ctx, ctx.now_us)

    # ---- nav commands
    def _start_nav(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        cmd = item.command
        if cmd == mi.NAV_TAKEOFF:
            target = self.svc.location_ned(MissionItem(item.seq, item.frame, cmd, x=1, y=1, z=item.z))
            if target is None:
                return False
            st = _Stage("takeoff", now)
            self._stage = st
            if not ctx.flying:
                ok, reason = self.svc.takeoff_allowed()
                if not ok:
                    self.svc.mission_statustext(reason)
                    self._stage = None
                    return False
                climb = ctx.est.pos_ned_m[2] - target[2]
                self.engine.takeoff(max(climb, 0.5))
            else:
                here = self.engine.reference.pos_ned_m
                if target[2] < here[2]:  # below the take-off altitude: climb to it
                    self._fly_to((here[0], here[1], target[2]))
            return True
        if not ctx.flying:
            # On the ground nothing but a take-off flies: a landing is already done, the rest waits.
            if cmd in (mi.NAV_LAND, mi.NAV_RETURN_TO_LAUNCH):
                self._stage = _Stage("landed", now)
                return True
            self.svc.mission_statustext(f"Mission: {item.name()} on the ground: take off first")
            return False
        if cmd == mi.NAV_RETURN_TO_LAUNCH:
            if ctx.home_ned_m is None:
                self.svc.mission_statustext("Mission: RTL needs home")
                return False
            self.rtl.enter(ctx)
            self._stage = _Stage("rtl_land", now)
            return True
        if cmd == mi.NAV_DELAY:
            if item.param1 < 0:
                self.svc.mission_statustext("Mission: NAV_DELAY by time of day needs UTC")
                return False
            st = _Stage("delay", now)
            st.aux = item.param1
            self._stage = st
            self._hold_here()
            return True
        target = self._location(item)
        if target is None:
            self.svc.mission_statustext(f"Mission: item {item.seq} has no location (no GNSS origin)")
            return False
        if cmd == mi.NAV_LAND or cmd == mi.NAV_PAYLOAD_PLACE:
            here = self.engine.reference.pos_ned_m
            st = _Stage("land_fly" if cmd == mi.NAV_LAND else "place_fly", now)
            st.target = (target[0], target[1], here[2])  # fly over it at the current altitude first
            st.aux = item.param1  # NAV_PAYLOAD_PLACE: largest descent, m (0: no limit)
            self._stage = st
            if math.hypot(target[0] - here[0], target[1] - here[1]) > 0.1:
                self._fly_to(st.target, item.param4)
            else:
                st.target = here
                self._hold_here()
            return True
        yaw_param = item.param4 if cmd in (mi.NAV_WAYPOINT, mi.NAV_SPLINE_WAYPOINT) else math.nan
        st = _Stage("wp_fly", now)
        st.target = target
        self._stage = st
        self._fly_to(target, yaw_param)
        if cmd == mi.NAV_LOITER_TURNS:
            st.aux = max(item.param1, 0.0)
        return True

    def _hold_here(self) -> None:
        ref = self.engine.reference
        self.engine.fly_waypoints([Waypoint(ref.pos_ned_m, ref.yaw_rad)])

    def _verify_nav(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        st = self._stage
        if st is None:
            return True
        cmd = item.command
        if st.name == "landed":
            return True
        if st.name == "takeoff":
            return ctx.flying and self.engine.done(now) and not self.engine.taking_off
        if st.name == "rtl_land":
            return not ctx.flying or self.rtl.stage.name == "HOLD"
        if st.name == "delay":
            return (now - st.t_us) * 1e-6 >= st.aux
        if st.name in ("land_fly", "place_fly"):
            assert st.target is not None
            if self._arrived(st.target, now):
                p = self.engine.reference
                self.descent.start(now, (st.target[0], st.target[1]), p.yaw_rad)
                if st.name == "land_fly":
                    self._stage = _Stage("land", now)
                else:
                    d = _Stage("place_descend", now)
                    d.target = ctx.est.pos_ned_m
                    d.aux = st.aux
                    self._stage = d
                    self._place_thrust0 = self.svc.thrust_n()
            return False
        if st.name == "land":
            return not ctx.flying
        if st.name == "place_descend":
            return self._verify_place_descend(ctx, now, st)
        if st.name == "place_release":
            g = self.svc.gripper_state()
            if g == GripState.RELEASED or g == GripState.IDLE:
                if g == GripState.IDLE:
                    self.svc.mission_statustext("PayloadPlace: release failed")
                nxt = _Stage("place_wait", now)
                nxt.target = st.target
                self._stage = nxt
            return False
        if st.name == "place_wait":
            if (now - st.t_us) * 1e-6 >= self.p.pldp_delay:
                assert st.target is not None
                self._fly_to(st.target)
                nxt = _Stage("place_climb", now)
                self._stage = nxt
            return False
        if st.name == "place_climb":
            return self.engine.done(now)
        if st.name == "circle":
            return st.aux <= 0.0
        if st.name == "wp_fly":
            assert st.target is not None
            if not self._arrived(st.target, now):
                return False
            if cmd == mi.NAV_LOITER_TURNS:
                turns = st.aux
                center = st.target
                c = _Stage("circle", now)
                radius = max(abs(item.param3), LOITER_TURNS_MIN_RADIUS_M)
                c.target = center
                c.aux = 1.0
                self._start_circle(c, center, radius, turns, item.param3 < 0, ctx)
                self._stage = c
                return False
            hold = {mi.NAV_WAYPOINT: item.param1, mi.NAV_SPLINE_WAYPOINT: item.param1,
                    mi.NAV_LOITER_TIME: item.param1}.get(cmd, 0.0)
            if cmd == mi.NAV_LOITER_UNLIM:
                self._stage = _Stage("loiter", now)
                return False
            if hold > 0.0:
                h = _Stage("wp_hold", now)
                h.aux = hold
                self._stage = h
                return False
            return True
        if st.name == "wp_hold":
            return (now - st.t_us) * 1e-6 >= st.aux
        # NAV_LOITER_UNLIM loiters until the mission is changed or the mode is left.
        return st.name != "loiter"

    def _verify_place_descend(self, ctx: ModeContext, now: int, st: _Stage) -> bool:
        """Touch-down: the collective falls below PLDP_THRESH of the descent's; then release."""
        if ctx.payload_busy or not ctx.manip_stowed:
            return False
        assert st.target is not None
        descended = ctx.est.pos_ned_m[2] - st.target[2]
        thrust0 = getattr(self, "_place_thrust0", 0.0)
        settled = (now - st.t_us) > 1_000_000  # after the descent speed has ramped in
        touched = settled and thrust0 > 0 and self.svc.thrust_n() < self.p.pldp_thresh * thrust0
        if touched or not ctx.flying:
            self.svc.mission_statustext("PayloadPlace: touch-down, releasing")
            self.svc.grip(False)
            nxt = _Stage("place_release", now)
            nxt.target = st.target
            self._stage = nxt
            self._hold_here_at(ctx.est.pos_ned_m)
            return False
        if st.aux > 0.0 and descended > st.aux:
            self.svc.mission_statustext("PayloadPlace: no touch-down within max descent")
            self._fly_to(st.target)
            self._stage = _Stage("place_climb", now)
        return False

    def _hold_here_at(self, pos: Vec3) -> None:
        ctx = self.ctx
        assert ctx is not None
        e = self.engine
        speeds = (e.speed_xy, e.speed_up, e.speed_dn)  # a hold keeps the mission's DO_CHANGE_SPEED
        e.enter(ModeContext(ctx.now_us, ctx.est._replace(pos_ned_m=pos), ctx.yaw_rad, ctx.rc, ctx.home_ned_m,
                            ctx.flying))
        e.speed_xy, e.speed_up, e.speed_dn = speeds

    # ---- circles (NAV_LOITER_TURNS)
    def _start_circle(self, st: _Stage, center: Vec3, radius: float, turns: float, ccw: bool,
                      ctx: ModeContext) -> None:
        """Circle ``turns`` times about the point, starting where the vehicle is (it is at the centre:
        first move out to the radius, north of it, then go round)."""
        p = self.engine.reference.pos_ned_m
        self._circle_center = center
        self._circle_r = radius
        self._circle_dir = -1.0 if ccw else 1.0
        lim = self.engine.limits()
        v = min(lim.speed_xy_m_s, math.sqrt(lim.accel_m_s2 * radius))
        angle = 2.0 * math.pi * turns
        self._circle_timing = rest_to_rest_timing(angle, v / radius, lim.accel_m_s2 / radius)
        self._circle_angle = angle
        self._circle_t0 = None
        st.aux = 1.0
        # Out to the edge first (north of the centre), a straight leg.
        self.engine.fly_waypoints([Waypoint((center[0] + radius, center[1], p[2]), self.engine.reference.yaw_rad)])

    def _circle(self, ctx: ModeContext, st: _Stage) -> TrajectorySetpoint:
        now = ctx.now_us
        if self._circle_t0 is None:
            ref = self.engine.update(ctx)
            if self.engine.done(now):
                self._circle_t0 = now
            return ref
        v, ta, tc = self._circle_timing
        t = (now - self._circle_t0) * 1e-6
        th, om, al, _jerk = rest_to_rest_profile(self._circle_angle, v, ta, tc, t)
        if t >= 2 * ta + tc:
            st.aux = 0.0
        d = self._circle_dir
        r, c = self._circle_r, self._circle_center
        th, om, al = d * th, d * om, d * al
        cs, sn = math.cos(th), math.sin(th)
        z = self.engine.reference.pos_ned_m[2]
        pos = (c[0] + r * cs, c[1] + r * sn, z)
        vel = (-r * om * sn, r * om * cs, 0.0)
        acc = (-r * (al * sn + om * om * cs), r * (al * cs - om * om * sn), 0.0)
        sp = TrajectorySetpoint(now, pos, vel, acc, (0.0, 0.0, 0.0), self.engine.reference.yaw_rad, 0.0)
        if st.aux <= 0.0:
            self._hold_here_at(pos)
        return sp

    # ---- do commands
    def _start_gripper(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        res = self.svc.grip(item.param2 == 1.0)
        if res == GripResult.DENIED:
            self.svc.mission_statustext("Mission: gripper disabled (GRIP_ENABLE)")
            return False
        return True

    def _verify_gripper(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        g = self.svc.gripper_state()
        goal = GripState.GRABBED if item.param2 == 1.0 else GripState.RELEASED
        if g == GripState.IDLE:
            self.svc.mission_statustext(f"Mission: gripper {'grab' if item.param2 == 1.0 else 'release'} failed")
            return True
        return g == goal

    def _start_servo(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        why = self.svc.set_servo(round(item.param1), round(item.param2))
        if why:
            self.svc.mission_statustext(f"Mission: {why}")
            return False
        return True

    def _start_change_speed(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        kind, speed = round(item.param1), item.param2
        if speed == -1.0 or speed < 0:
            return True
        self.engine.change_speed(kind, speed)
        return True

    def _start_set_home(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        if item.param1 == 1.0:
            self.svc.set_home_at(None)
            return True
        p = self.svc.location_ned(item)
        if p is None:
            return False
        self.svc.set_home_at(p)
        return True

    def _start_roi(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        if (item.command == mi.DO_SET_ROI and round(item.param1) == 0) or (item.x == 0 and item.y == 0):
            self._roi = None  # cancel
            return True
        self._roi = self.svc.location_ned(item)
        return self._roi is not None

    def _start_delay(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        self._do_stage = _Stage("cond_delay", now)
        self._do_stage.aux = item.param1
        return True

    def _verify_delay(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        st = self._do_stage
        return st is None or (now - st.t_us) * 1e-6 >= st.aux

    def _start_yaw(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        """CONDITION_YAW: param1 angle (deg), param2 rate (deg/s; 0: WPNAV_YAW_RATE), param3 direction
        (-1 counter-clockwise, 1 clockwise; for relative turns), param4 1 relative, 0 absolute. The held
        heading turns while the vehicle holds; legs after it start from the new heading."""
        angle = math.radians(item.param1)
        if round(item.param4) == 1:  # relative
            target = wrap_pi(self.engine.reference.yaw_rad + (-angle if item.param3 < 0 else angle))
        else:
            target = wrap_pi(angle)
        rate = item.param2 if item.param2 > 0 else self.wpnav.yaw_rate
        self._yaw_target = (target, math.radians(rate))
        self._yaw_override = target
        return True

    def _verify_yaw(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        if self._yaw_target is None:
            return True
        target = self._yaw_target[0]
        if self._yaw_reached and abs(wrap_pi(ctx.yaw_rad - target)) < YAW_DONE_RAD:
            self._yaw_target = None
            return True
        return False

    def _manip_fitted(self) -> bool:
        if self.svc.manip_result() == "not fitted":
            self.svc.mission_statustext("Mission: no arm fitted (ARM_ENABLE 0)")
            return False
        return True

    def _start_reach(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        if not self._manip_fitted():
            return False
        psi = math.pi / 2 if not math.isfinite(item.param4) else math.radians(item.param4)
        elbow = -1 if item.x < 0 else 1
        self.svc.manip_reach((item.param1, item.param2, item.param3), psi, elbow)
        return True

    def _verify_manip(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        res = self.svc.manip_result()
        if res in ("", "moving"):
            return False
        if res not in ("holding", "stowed"):
            self.svc.mission_statustext(f"Mission: arm: {res}"[:50])
        return True

    def _start_stow(self, item: MissionItem, ctx: ModeContext, now: int) -> bool:
        if not self._manip_fitted():
            return False
        self.svc.manip_stow()
        return True


_DO_START = {
    mi.DO_GRIPPER: AutoMode._start_gripper,
    mi.DO_SET_SERVO: AutoMode._start_servo,
    mi.DO_CHANGE_SPEED: AutoMode._start_change_speed,
    mi.DO_SET_HOME: AutoMode._start_set_home,
    mi.DO_SET_ROI: AutoMode._start_roi,
    mi.DO_SET_ROI_LOCATION: AutoMode._start_roi,
    mi.CONDITION_DELAY: AutoMode._start_delay,
    mi.CONDITION_YAW: AutoMode._start_yaw,
    mi.MANIP_REACH: AutoMode._start_reach,
    mi.MANIP_STOW: AutoMode._start_stow,
}
_DO_VERIFY = {
    mi.DO_GRIPPER: AutoMode._verify_gripper,
    mi.CONDITION_DELAY: AutoMode._verify_delay,
    mi.CONDITION_YAW: AutoMode._verify_yaw,
    mi.MANIP_REACH: AutoMode._verify_manip,
    mi.MANIP_STOW: AutoMode._verify_manip,
}
