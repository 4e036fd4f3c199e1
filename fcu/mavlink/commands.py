"""MAVLink commands (COMMAND_LONG and COMMAND_INT), SET_MODE, and GUIDED position targets.

Every command is acknowledged with a COMMAND_ACK on the channel it came from: ACCEPTED,
TEMPORARILY_REJECTED (not now: wrong phase or mode), DENIED (never in this state),
FAILED (tried and could not), UNSUPPORTED (this vehicle has no such command), or
IN_PROGRESS followed by the final result for commands whose effect takes time:

- DO_GRIPPER answers IN_PROGRESS at once and ACCEPTED only when the gripper confirms
  (jaw switch or timer), FAILED if it gives up; ArduPilot acknowledges before anything moved;
- the manipulator commands (MAV_CMD_USER_1 reach, MAV_CMD_USER_2 stow) likewise, when the
  arm holds the pose or has folded.

A refusal also sends a STATUSTEXT that says why, as ArduPilot does for pre-arm failures.
The command table maps each MAV_CMD to a handler; a handler returns the result (and may
leave a deferred acknowledgement). Nothing here raises into the loop: bad numbers give
DENIED or FAILED with a reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.arm.gripper import GripResult, GripState
from fcu.geo import valid_lat_lon
from fcu.mavlink.link import Channel, GcsLink, is_finite
from fcu.mission import items as mi
from fcu.modes.base import AUTO, GUIDED, LAND, MODE_NAMES, RTL

if TYPE_CHECKING:
    from fcu.copter import Copter

MAV = mavlink
ACCEPTED = MAV.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = MAV.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = MAV.MAV_RESULT_DENIED
UNSUPPORTED = MAV.MAV_RESULT_UNSUPPORTED
FAILED = MAV.MAV_RESULT_FAILED
IN_PROGRESS = MAV.MAV_RESULT_IN_PROGRESS

FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: arm or disarm regardless of checks (MAVLink common.xml)
CUSTOM_MODE_FLAG = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
DEFERRED_TIMEOUT_US = 30_000_000  # a deferred command not finished by then is answered FAILED
PROGRESS_UNKNOWN = 255
# SET_POSITION_TARGET type_mask bits (POSITION_TARGET_TYPEMASK)
IGNORE_POS = 0x7
IGNORE_VEL = 0x38
IGNORE_ACC = 0x1C0
IGNORE_YAW = 0x400
IGNORE_YAW_RATE = 0x800
LOCAL_FRAMES = {MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_LOCAL_OFFSET_NED, MAV.MAV_FRAME_BODY_NED,
                MAV.MAV_FRAME_BODY_OFFSET_NED}
# Where a GUIDED target, a reposition or a home may be: within MAX_TARGET_DIST_M of the EKF origin horizontally
# (ArduCopter refuses a home farther than 50 km from it, far_from_EKF_origin) and MAX_TARGET_ALT_M of its
# altitude (a mission item's limit, fcu.mission.validate.MAX_ALT_M). A finite 1e30 m or an altitude of 1e38 m
# would otherwise be flown toward for ever.
MAX_TARGET_DIST_M = 50_000.0
MAX_TARGET_ALT_M = 10_000.0


def within_reach(pos_ned_m: tuple[float, float, float]) -> bool:
    """A local NED point (m, about the EKF origin) a vehicle may be sent to: finite, at most
    :data:`MAX_TARGET_DIST_M` from the origin horizontally and :data:`MAX_TARGET_ALT_M` vertically."""
    n, e, d = pos_ned_m
    return is_finite(n, e, d) and math.hypot(n, e) <= MAX_TARGET_DIST_M and abs(d) <= MAX_TARGET_ALT_M


class Command(NamedTuple):
    """One command as received: params 1-4 always floats; 5-7 as floats (COMMAND_LONG) or, for
    COMMAND_INT, x / y as integers (degrees × 1e7 in global frames) and z in metres."""

    command: int
    p1: float
    p2: float
    p3: float
    p4: float
    p5: float
    p6: float
    p7: float
    frame: int  # COMMAND_INT's frame; COMMAND_LONG: MAV_FRAME_GLOBAL_RELATIVE_ALT (ArduPilot's assumption)
    is_int: bool
    confirmation: int = 0

    def lat_lon(self) -> tuple[float, float]:
        """Latitude, longitude (deg) of params 5 and 6."""
        if self.is_int:
            return self.p5 / mi.DEG_E7, self.p6 / mi.DEG_E7
        return self.p5, self.p6


@dataclass(slots=True)
class _Deferred:
    """A command answered IN_PROGRESS whose final result is still to come."""

    ch: Channel
    peer: tuple[int, int]
    command: int
    started_us: int
    check: Callable[[], int | None]  # None while running, else the final MAV_RESULT


class CommandRefusedError(Exception):
    """A handler refuses: the result code and a reason for STATUSTEXT."""

    def __init__(self, result: int, reason: str = "") -> None:
        super().__init__(reason)
        self.result = result
        self.reason = reason


class CommandHandler:
    """The command table of the vehicle."""

    def __init__(self, vehicle: Copter, link: GcsLink, now_us: Callable[[], int],
                 statustext: Callable[[int, str], None], streams) -> None:
        self.v = vehicle
        self.link = link
        self.now_us = now_us
        self.statustext = statustext
        self.streams = streams
        self.deferred: list[_Deferred] = []
        self.counts: dict[int, int] = {}
        self.table: dict[int, Callable[[Channel, Command], int | None]] = {
            MAV.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            MAV.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            MAV.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            MAV.MAV_CMD_NAV_LAND: self._land,
            MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._rtl,
            MAV.MAV_CMD_MISSION_START: self._mission_start,
            MAV.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_mission_current,
            MAV.MAV_CMD_DO_PAUSE_CONTINUE: self._pause_continue,
            MAV.MAV_CMD_DO_GRIPPER: self._gripper,
            MAV.MAV_CMD_DO_SET_SERVO: self._set_servo,
            MAV.MAV_CMD_DO_REPOSITION: self._reposition,
            MAV.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            MAV.MAV_CMD_DO_SET_HOME: self._set_home,
            MAV.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            MAV.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
            MAV.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._request_capabilities,
            MAV.MAV_CMD_PREFLIGHT_STORAGE: self._preflight_storage,
            MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._reboot,
            MAV.MAV_CMD_BATTERY_RESET: self._battery_reset,
            mi.MANIP_REACH: self._manip_reach,
            mi.MANIP_STOW: self._manip_stow,
        }

    def register(self, link: GcsLink) -> None:
        link.register("COMMAND_LONG", self.handle_long)
        link.register("COMMAND_INT", self.handle_int)
        link.register("SET_MODE", self.handle_set_mode)
        link.register("SET_POSITION_TARGET_LOCAL_NED", self.handle_target_local)
        link.register("SET_POSITION_TARGET_GLOBAL_INT", self.handle_target_global)

    # ---------------------------------------------------------------- entry points
    def handle_long(self, ch: Channel, msg) -> None:
        cmd = Command(int(msg.command), float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                      float(msg.param5), float(msg.param6), float(msg.param7), MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                      False, int(msg.confirmation))
        self.execute(ch, cmd)

    def handle_int(self, ch: Channel, msg) -> None:
        cmd = Command(int(msg.command), float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                      float(msg.x), float(msg.y), float(msg.z), int(msg.frame), True)
        self.execute(ch, cmd)

    def handle_set_mode(self, ch: Channel, msg) -> None:
        """The SET_MODE message (MAVProxy's ``mode``): answered with a COMMAND_ACK of DO_SET_MODE, as ArduPilot."""
        cmd = Command(MAV.MAV_CMD_DO_SET_MODE, float(msg.base_mode), float(msg.custom_mode), 0.0, 0.0, 0.0, 0.0,
                      0.0, 0, False)
        self.execute(ch, cmd)

    def execute(self, ch: Channel, cmd: Command) -> None:
        """Run one command and acknowledge it."""
        self.counts[cmd.command] = self.counts.get(cmd.command, 0) + 1
        handler = self.table.get(cmd.command)
        if handler is None:
            self._ack(ch, cmd.command, UNSUPPORTED)
            return
        try:
            result = handler(ch, cmd)
        except CommandRefusedError as r:
            if r.reason:
                self.statustext(MAV.MAV_SEVERITY_WARNING, r.reason)
            result = r.result
        except _command_errors() as err:
            self.statustext(MAV.MAV_SEVERITY_WARNING, str(err))
            result = TEMPORARILY_REJECTED if getattr(err, "temporary", True) else DENIED
        if result is not None:
            self._ack(ch, cmd.command, result)

    def _ack(self, ch: Channel, command: int, result: int, progress: int = 0,
             peer: tuple[int, int] | None = None) -> None:
        sysid, compid = peer if peer is not None else (ch.peer or (0, 0))
        ch.send(MAV.MAVLink_command_ack_message(command, result, progress, 0, sysid, compid))

    def _defer(self, ch: Channel, cmd: Command, check: Callable[[], int | None], progress: bool = True) -> None:
        """Answer IN_PROGRESS now (unless ``progress`` is False) and the final result when ``check`` gives
        one (see :meth:`update`). A client that re-sends the command while it runs gets one final answer."""
        for d in self.deferred:  # the same command again from the same GCS replaces the old wait
            if d.command == cmd.command and d.ch is ch:
                self.deferred.remove(d)
                break
        if progress:
            self._ack(ch, cmd.command, IN_PROGRESS, PROGRESS_UNKNOWN)
        self.deferred.append(_Deferred(ch, ch.peer or (0, 0), cmd.command, self.now_us(), check))

    def update(self) -> None:
        """Send the final acknowledgement of every deferred command that has finished (each tick)."""
        if not self.deferred:
            return
        now = self.now_us()
        keep = []
        for d in self.deferred:
            result = d.check()
            if result is None and now - d.started_us > DEFERRED_TIMEOUT_US:
                result = FAILED
                self.statustext(MAV.MAV_SEVERITY_WARNING, f"Command {d.command} timed out")
            if result is None:
                keep.append(d)
            else:
                self._ack(d.ch, d.command, result, 100 if result == ACCEPTED else 0, d.peer)
        self.deferred = keep

    # ---------------------------------------------------------------- helpers
    @staticmethod
    def _finite(*values: float) -> None:
        if not is_finite(*values):
            raise CommandRefusedError(DENIED, "Command refused: a parameter is not finite")

    def _location_ned(self, cmd: Command, alt_m: float) -> tuple[float, float, float]:
        """Params 5-7 as local NED; 0, 0 keeps the current horizontal position."""
        lat, lon = cmd.lat_lon()
        frame = cmd.frame if cmd.is_int else MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT
        here = self.v.guided.reference.pos_ned_m if self.v.flying else self.v.est.pos_ned_m
        if lat == 0.0 and lon == 0.0:
            item = mi.MissionItem(0, frame, 0, x=1, y=1, z=alt_m)
            p = self.v.location_ned(item)
            if p is None:
                raise CommandRefusedError(FAILED, "Command refused: no GNSS origin")
            return (here[0], here[1], p[2])
        if not valid_lat_lon(lat, lon):
            raise CommandRefusedError(DENIED, "Command refused: bad latitude/longitude")
        if frame not in mi.GLOBAL_FRAMES:
            raise CommandRefusedError(DENIED, f"Command refused: frame {frame} not supported")
        item = mi.MissionItem(0, frame, 0, x=round(lat * mi.DEG_E7), y=round(lon * mi.DEG_E7), z=alt_m)
        p = self.v.location_ned(item)
        if p is None:
            raise CommandRefusedError(FAILED, "Command refused: no GNSS origin")
        return p

    # ---------------------------------------------------------------- handlers
    def _arm_disarm(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p1, cmd.p2)
        force = round(cmd.p2) == FORCE_MAGIC
        if cmd.p1 == 1.0:
            if self.v.armed:
                return ACCEPTED
            try:
                self.v.arm(force=force)
            except _command_errors() as err:
                raise CommandRefusedError(FAILED, str(err)) from None
            return ACCEPTED
        if cmd.p1 == 0.0:
            if not self.v.armed:
                return ACCEPTED
            if self.v.flying and not force:
                raise CommandRefusedError(FAILED, "Disarm refused: flying (use force)")
            self.v.disarm("commanded", force=force)
            return ACCEPTED
        raise CommandRefusedError(DENIED, "ARM_DISARM param1 must be 0 or 1")

    def _do_set_mode(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p1, cmd.p2)
        base = round(cmd.p1)
        if not base & CUSTOM_MODE_FLAG:
            raise CommandRefusedError(DENIED, "Mode: base mode needs the custom-mode flag")
        number = round(cmd.p2)
        if number not in self.v.modes.modes:
            raise CommandRefusedError(UNSUPPORTED if number not in MODE_NAMES else DENIED,
                          f"Mode {number} not available")
        try:
            self.v.set_mode(number)
        except _command_errors() as err:
            raise CommandRefusedError(FAILED, f"Mode change failed: {err}"[:50]) from None
        return ACCEPTED

    def _takeoff(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p7)
        if self.v.modes.number != GUIDED:
            raise CommandRefusedError(TEMPORARILY_REJECTED, "Takeoff: needs GUIDED mode")
        self.v.takeoff(cmd.p7)
        return ACCEPTED

    def _land(self, ch: Channel, cmd: Command) -> int:
        self.v.set_mode(LAND)
        return ACCEPTED

    def _rtl(self, ch: Channel, cmd: Command) -> int:
        self.v.set_mode(RTL)
        return ACCEPTED

    def _mission_start(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p1, cmd.p2)
        if self.v.gcs.mission_nav_items() == 0:
            raise CommandRefusedError(FAILED, "Mission start: no mission")
        if self.v.modes.number != AUTO:
            self.v.set_mode(AUTO)
        first = round(cmd.p1)
        if not self.v.auto.start_mission(first if first > 0 else None):
            raise CommandRefusedError(FAILED, "Mission start failed")
        return ACCEPTED

    def _set_mission_current(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p1, cmd.p2)
        if not self.v.auto.runner.set_current(round(cmd.p1), reset_jumps=round(cmd.p2) == 1):
            raise CommandRefusedError(DENIED, f"Mission: no item {round(cmd.p1)}")
        return ACCEPTED

    def _pause_continue(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p1)
        if self.v.modes.number != AUTO:
            raise CommandRefusedError(TEMPORARILY_REJECTED, "Pause/continue: not in AUTO")
        self.v.auto.pause(cmd.p1 == 0.0)
        return ACCEPTED

    def _gripper(self, ch: Channel, cmd: Command) -> int | None:
        self._finite(cmd.p1, cmd.p2)
        if cmd.p2 not in (0.0, 1.0):
            raise CommandRefusedError(DENIED, "Gripper: action must be 0 or 1")
        grab = cmd.p2 == 1.0
        res = self.v.grip(grab)
        if res == GripResult.DENIED:
            raise CommandRefusedError(DENIED, "Gripper: disabled (GRIP_ENABLE 0)")
        goal = GripState.GRABBED if grab else GripState.RELEASED
        if res == GripResult.ACCEPTED:  # already there
            return ACCEPTED

        def check() -> int | None:  # the gripper itself says "Gripper Grabbed" / "Released" / gave up
            state = self.v.gripper.state
            if state == goal:
                return ACCEPTED
            if state in (GripState.GRABBING, GripState.RELEASING):
                return None
            return FAILED

        self._defer(ch, cmd, check, progress=bool(self.v.grip_params.ack_progress))
        return None

    def _set_servo(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p1, cmd.p2)
        why = self.v.set_servo(round(cmd.p1), round(cmd.p2))
        if why:
            raise CommandRefusedError(DENIED, f"Servo: {why}"[:50])
        return ACCEPTED

    def _reposition(self, ch: Channel, cmd: Command) -> int:
        """DO_REPOSITION: fly to a point in GUIDED (switching to GUIDED when param2 bit 0 asks)."""
        self._finite(cmd.p1, cmd.p2, cmd.p5, cmd.p6, cmd.p7)  # p2 is a bitmask: round(inf) would raise
        if not self.v.flying:
            raise CommandRefusedError(TEMPORARILY_REJECTED, "Reposition: not flying")
        if self.v.modes.number != GUIDED:
            if round(cmd.p2) & MAV.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                self.v.set_mode(GUIDED)
            else:
                raise CommandRefusedError(TEMPORARILY_REJECTED, "Reposition: needs GUIDED mode")
        target = self._location_ned(cmd, cmd.p7)
        if not within_reach(target):
            raise CommandRefusedError(DENIED, "Reposition: target too far from the origin")
        speed = cmd.p1 if cmd.p1 > 0 else None
        yaw = math.radians(cmd.p4) if math.isfinite(cmd.p4) else None
        self.v.guided.goto(target, yaw, speed)
        return ACCEPTED

    def _change_speed(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p1, cmd.p2)
        kind, speed = round(cmd.p1), cmd.p2
        if speed == -1.0:
            return ACCEPTED
        if not 0.1 <= speed <= 20.0 or kind not in (0, 1, 2, 3):
            raise CommandRefusedError(DENIED, "Speed: type 0..3, speed 0.1..20 m/s")
        # As ArduCopter's GUIDED and AUTO: the speed holds until changed again or the mode is re-entered;
        # the WPNAV_* parameters stay as configured (and as saved).
        mode = self.v.auto.engine if self.v.modes.number == AUTO else self.v.guided
        mode.change_speed(kind, speed)
        return ACCEPTED

    def _set_home(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p1)
        if cmd.p1 == 1.0:
            self.v.set_home_here()
        else:
            self._finite(cmd.p5, cmd.p6, cmd.p7)
            lat, lon = cmd.lat_lon()
            if not valid_lat_lon(lat, lon) or (lat == 0.0 and lon == 0.0):
                raise CommandRefusedError(DENIED, "Home: bad latitude/longitude")
            frame = cmd.frame if cmd.is_int else MAV.MAV_FRAME_GLOBAL
            if frame not in mi.ABSOLUTE_FRAMES:
                frame = MAV.MAV_FRAME_GLOBAL  # DO_SET_HOME's altitude is AMSL (MAVLink common.xml)
            item = mi.MissionItem(0, frame, 0, x=round(lat * mi.DEG_E7), y=round(lon * mi.DEG_E7), z=cmd.p7)
            p = self.v.location_ned(item)
            if p is None:
                raise CommandRefusedError(FAILED, "Home: no GNSS origin")
            if not within_reach(p):
                raise CommandRefusedError(DENIED, "Home: too far from the EKF origin")
            self.v.set_home(p)
        self.streams.request_once(MAV.MAVLINK_MSG_ID_HOME_POSITION)
        return ACCEPTED

    def _battery_reset(self, ch: Channel, cmd: Command) -> int:
        """MAV_CMD_BATTERY_RESET: param1 the bitmask of batteries (bit 0: ours), param2 the charge in % (only
        100, a full battery, is accepted: the vehicle integrates what it draws, it cannot be told a level)."""
        self._finite(cmd.p1, cmd.p2)
        if not round(cmd.p1) & 1:
            raise CommandRefusedError(DENIED, "Battery reset: no such battery")
        if round(cmd.p2) != 100:
            raise CommandRefusedError(DENIED, "Battery reset: only to 100 %")
        self.v.reset_battery()
        self.statustext(MAV.MAV_SEVERITY_INFO, "Battery reset: full")
        return ACCEPTED

    def _set_message_interval(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p1, cmd.p2, cmd.p7)
        msg_id, interval = round(cmd.p1), cmd.p2
        target = ch.index
        result = self.streams.set_interval(target, msg_id, interval)
        return result

    def _get_message_interval(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p1)
        msg_id = round(cmd.p1)
        if not 0 <= msg_id <= 0xFFFF:  # MESSAGE_INTERVAL.message_id is a uint16
            ch.send(MAV.MAVLink_message_interval_message(0, 0))
            return FAILED
        ch.send(MAV.MAVLink_message_interval_message(msg_id, self.streams.get_interval(ch.index, msg_id)))
        return ACCEPTED

    def _request_message(self, ch: Channel, cmd: Command) -> int:
        self._finite(cmd.p1)
        msg_id = round(cmd.p1)
        msg = self.streams.encode(msg_id, self.v.gcs.status(), ch)
        if msg is None:
            known = msg_id in mavlink.mavlink_map
            raise CommandRefusedError(FAILED if known else UNSUPPORTED, "")
        ch.send(msg)
        return ACCEPTED

    def _request_capabilities(self, ch: Channel, cmd: Command) -> int:
        msg = self.streams.encode(MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION, self.v.gcs.status(), ch)
        if msg is None:
            return FAILED
        ch.send(msg)
        return ACCEPTED

    def _preflight_storage(self, ch: Channel, cmd: Command) -> int:
        """Param1: 0 read parameters from storage, 1 write them, 2 reset to defaults; param2 the same for
        the mission (2 erases it). Only while disarmed."""
        self._finite(cmd.p1, cmd.p2)
        if self.v.armed:
            raise CommandRefusedError(TEMPORARILY_REJECTED, "Storage: disarm first")
        p_act, m_act = round(cmd.p1), round(cmd.p2)
        if p_act not in (-1, 0, 1, 2) or m_act not in (-1, 0, 1, 2):
            raise CommandRefusedError(DENIED, "Storage: actions are 0 read, 1 write, 2 reset")
        if p_act == 0:
            problems = self.v.params.load(self.v.hal)
            for text in problems[:3]:
                self.statustext(MAV.MAV_SEVERITY_WARNING, text[:50])
        elif p_act == 1:
            self.v.params.save(self.v.hal)
        elif p_act == 2:
            self.v.params.reset_defaults()
            self.v.params.save(self.v.hal)
        if m_act == 0:
            self.v.mission.load()
            self.v.auto.runner.mission_changed()
        elif m_act == 1:
            self.v.mission.replace(self.v.mission.items)
        elif m_act == 2:
            self.v.mission.clear()
            self.v.auto.runner.mission_changed()
        return ACCEPTED

    def _reboot(self, ch: Channel, cmd: Command) -> int:
        """Param1 1: reboot the autopilot (disarmed only). The FCU saves its parameters and starts
        afresh (estimator, modes, mission state, home); in SITL the simulated world goes on."""
        self._finite(cmd.p1)
        if round(cmd.p1) != 1:
            raise CommandRefusedError(UNSUPPORTED, "Reboot: only param1 = 1 (reboot) is supported")
        if self.v.armed:
            raise CommandRefusedError(TEMPORARILY_REJECTED, "Reboot: disarm first")
        self.v.request_reboot()
        return ACCEPTED

    def _manip_reach(self, ch: Channel, cmd: Command) -> int | None:
        """MAV_CMD_USER_1: param1-3 the gripper target x, y, z in the arm frame (m), param4 the
        approach angle (deg; NaN = 90, straight down), param5 elbow (-1 or +1; 0 = +1)."""
        self._finite(cmd.p1, cmd.p2, cmd.p3)
        if not self.v.arm_params.enable:
            raise CommandRefusedError(DENIED, "Arm: not fitted (ARM_ENABLE 0)")
        psi = math.pi / 2 if not math.isfinite(cmd.p4) else math.radians(cmd.p4)
        elbow = -1 if math.isfinite(cmd.p5) and cmd.p5 < 0 else 1
        self.v.manip_reach((cmd.p1, cmd.p2, cmd.p3), psi, elbow)
        self._defer(ch, cmd, self._manip_check("holding"))
        return None

    def _manip_stow(self, ch: Channel, cmd: Command) -> int | None:
        if not self.v.arm_params.enable:
            raise CommandRefusedError(DENIED, "Arm: not fitted (ARM_ENABLE 0)")
        self.v.manip_stow()
        self._defer(ch, cmd, self._manip_check("stowed"))
        return None

    def _manip_check(self, goal: str) -> Callable[[], int | None]:
        def check() -> int | None:
            res = self.v.manip_result()
            if res in ("", "moving"):
                return None
            if res == goal:
                return ACCEPTED
            if "temporarily_rejected" in res:
                self.statustext(MAV.MAV_SEVERITY_WARNING, "Arm: refused (hover first)")
                return TEMPORARILY_REJECTED
            self.statustext(MAV.MAV_SEVERITY_WARNING, f"Arm: {res}"[:50])
            return FAILED
        return check

    # ---------------------------------------------------------------- GUIDED targets
    def handle_target_local(self, ch: Channel, msg) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in GUIDED: position, velocity and yaw masks (ArduCopter's subset)."""
        v = self.v
        if v.modes.number != GUIDED or not v.flying:
            return
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        if frame not in LOCAL_FRAMES:
            self.statustext(MAV.MAV_SEVERITY_WARNING, f"Target: frame {frame} not supported")
            return
        pos = (float(msg.x), float(msg.y), float(msg.z))
        vel = (float(msg.vx), float(msg.vy), float(msg.vz))
        yaw = None if mask & IGNORE_YAW else float(msg.yaw)
        yaw_rate = None if mask & IGNORE_YAW_RATE else float(msg.yaw_rate)
        use_pos, use_vel = not mask & IGNORE_POS, not mask & IGNORE_VEL
        if (use_pos and not is_finite(*pos)) or (use_vel and not is_finite(*vel)) or \
                (yaw is not None and not is_finite(yaw)) or (yaw_rate is not None and not is_finite(yaw_rate)):
            self.statustext(MAV.MAV_SEVERITY_WARNING, "Target: not finite, ignored")
            return
        here = v.est.pos_ned_m
        from fcu.geometry import quat_to_euler

        heading = quat_to_euler(v.est.att_q)[2]
        if frame in (MAV.MAV_FRAME_BODY_NED, MAV.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(heading), math.sin(heading)
            vel = (c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2])
            if frame == MAV.MAV_FRAME_BODY_OFFSET_NED:
                pos = (c * pos[0] - s * pos[1], s * pos[0] + c * pos[1], pos[2])
        if frame in (MAV.MAV_FRAME_LOCAL_OFFSET_NED, MAV.MAV_FRAME_BODY_OFFSET_NED):
            pos = (here[0] + pos[0], here[1] + pos[1], here[2] + pos[2])
        if use_pos:
            if not within_reach(pos):
                self.statustext(MAV.MAV_SEVERITY_WARNING, "Target: too far from the origin, ignored")
                return
            v.guided.goto(pos, yaw)
        elif use_vel:
            v.guided.set_velocity(self.now_us(), vel, yaw, yaw_rate)
        elif yaw is not None:
            ref = v.guided.reference
            v.guided.goto(ref.pos_ned_m, yaw)

    def handle_target_global(self, ch: Channel, msg) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT in GUIDED: a position (lat/lon × 1e7, alt in the frame) or velocity."""
        v = self.v
        if v.modes.number != GUIDED or not v.flying:
            return
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        yaw = None if mask & IGNORE_YAW else float(msg.yaw)
        if not mask & IGNORE_POS:
            lat, lon, alt = int(msg.lat_int) / mi.DEG_E7, int(msg.lon_int) / mi.DEG_E7, float(msg.alt)
            if frame not in (MAV.MAV_FRAME_GLOBAL_INT, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                             MAV.MAV_FRAME_GLOBAL, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT):
                self.statustext(MAV.MAV_SEVERITY_WARNING, f"Target: frame {frame} not supported")
                return
            if not valid_lat_lon(lat, lon) or not is_finite(alt) or (yaw is not None and not is_finite(yaw)):
                self.statustext(MAV.MAV_SEVERITY_WARNING, "Target: bad location, ignored")
                return
            item = mi.MissionItem(0, frame, 0, x=int(msg.lat_int), y=int(msg.lon_int), z=alt)
            p = v.location_ned(item)
            if p is not None and not within_reach(p):
                self.statustext(MAV.MAV_SEVERITY_WARNING, "Target: too far from the origin, ignored")
            elif p is not None:
                v.guided.goto(p, yaw)
        elif not mask & IGNORE_VEL:
            vel = (float(msg.vx), float(msg.vy), float(msg.vz))
            yaw_rate = None if mask & IGNORE_YAW_RATE else float(msg.yaw_rate)
            # the yaw and yaw rate too: a NaN yaw flown as the reference's heading makes NaN attitudes
            if not is_finite(*vel) or (yaw is not None and not is_finite(yaw)) or \
                    (yaw_rate is not None and not is_finite(yaw_rate)):
                self.statustext(MAV.MAV_SEVERITY_WARNING, "Target: not finite, ignored")
                return
            v.guided.set_velocity(self.now_us(), vel, yaw, yaw_rate)


def _command_errors() -> tuple[type[Exception], ...]:
    from fcu.copter import CommandError

    return (CommandError, ValueError)
