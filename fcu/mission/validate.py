"""Checks of mission items before they are stored: one item at a time, then the whole mission.

:func:`check_item` answers with a ``MAV_MISSION_RESULT`` (the code a ground station shows
next to the item) and a short reason for a STATUSTEXT; :func:`check_mission` adds the
checks that need the whole list (DO_JUMP targets). Both are pure and total: any
:class:`~fcu.mission.items.MissionItem`, however hostile its fields, gets an answer and
never an exception.

Rules (the order is the order of the result codes a GCS expects: command, frame,
param1..param4, x, y, z; the first failure is reported):

* The command must be in :data:`~fcu.mission.items.SUPPORTED_COMMANDS`.
* Frames: commands with a position (:data:`POSITION_COMMANDS`, and DO_SET_HOME with
  param1 = 0) need a global frame (0, 3, 5, 6); commands without one also take frame 2
  (MISSION), since ground stations send 0 or 3 for them as often as 2. The terrain frame
  (10) is refused everywhere: there is no terrain database.
* A parameter the command uses must be finite, except where MAVLink gives NaN a meaning
  ("unused, keep the current value", e.g. the yaw of NAV_WAYPOINT). Parameters the
  command does not use are not looked at: ground stations fill them with 0 or NaN.
* Positions: latitude within ±90°, longitude within ±180°; (0, 0) means "here" (ArduPilot's
  convention) and is accepted. Altitude finite and within ±:data:`MAX_ALT_M`.
* x and y of frames that are not global are plain integers (MISSION_ITEM_INT carries
  them so); in global frames they are scaled by 1e7 whatever the command, as ground
  stations send them. :func:`param5_value` undoes the scaling for commands that use
  param5 as a number (MANIP_REACH's elbow).
* Item 0 is home: ArduPilot ignores its contents on upload, so only the frame is checked.

A reason is at most :data:`REASON_MAX_CHARS` characters, key words first, so that
"Item 123: <reason>" fits a 50-character STATUSTEXT.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from fcu.control.mixer import N_MOTORS
from fcu.hal import SERVO_ARM_J1, SERVO_GRIPPER
from fcu.mission.items import (
    CONDITION_DELAY,
    CONDITION_YAW,
    DEG_E7,
    DO_CHANGE_SPEED,
    DO_GRIPPER,
    DO_JUMP,
    DO_SET_HOME,
    DO_SET_ROI,
    DO_SET_ROI_LOCATION,
    DO_SET_SERVO,
    FRAME_GLOBAL_TERRAIN_ALT,
    FRAME_MISSION,
    GLOBAL_FRAMES,
    MANIP_REACH,
    MANIP_STOW,
    MAV,
    NAV_COMMANDS,
    NAV_DELAY,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_LOITER_TURNS,
    NAV_LOITER_UNLIM,
    NAV_PAYLOAD_PLACE,
    NAV_RETURN_TO_LAUNCH,
    NAV_SPLINE_WAYPOINT,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    SUPPORTED_COMMANDS,
    MissionItem,
)

ACCEPTED = MAV.MAV_MISSION_ACCEPTED
INVALID = MAV.MAV_MISSION_INVALID
INVALID_SEQUENCE = MAV.MAV_MISSION_INVALID_SEQUENCE
UNSUPPORTED = MAV.MAV_MISSION_UNSUPPORTED
UNSUPPORTED_FRAME = MAV.MAV_MISSION_UNSUPPORTED_FRAME
INVALID_PARAM = {
    "param1": MAV.MAV_MISSION_INVALID_PARAM1,
    "param2": MAV.MAV_MISSION_INVALID_PARAM2,
    "param3": MAV.MAV_MISSION_INVALID_PARAM3,
    "param4": MAV.MAV_MISSION_INVALID_PARAM4,
    "x": MAV.MAV_MISSION_INVALID_PARAM5_X,
    "y": MAV.MAV_MISSION_INVALID_PARAM6_Y,
    "z": MAV.MAV_MISSION_INVALID_PARAM7,
}

REASON_MAX_CHARS = 40  # "Item 1023: " (11) + reason fits STATUSTEXT's 50 characters

MAX_ALT_M = 10_000.0  # |altitude| of any positional item, m (AMSL or above home)
MAX_LAT_E7 = 90 * DEG_E7  # degrees × 1e7
MAX_LON_E7 = 180 * DEG_E7  # degrees × 1e7
MAX_HOLD_S = 3600.0  # hold / loiter time at a waypoint, s
MAX_DELAY_S = 86_400.0  # NAV_DELAY / CONDITION_DELAY: a day; longer is a typing error, not a plan, s
MAX_LOITER_TURNS = 255.0  # ArduPilot keeps the turn count in one byte
MAX_LOITER_RADIUS_M = 1000.0  # |radius| of NAV_LOITER_TURNS (sign = direction), m
MAX_YAW_DEG = 360.0  # |yaw| of a nav item, deg
MAX_YAW_RATE_DEG_S = 360.0  # CONDITION_YAW rate (0 = default rate), deg/s
MIN_SPEED_M_S = 0.1  # DO_CHANGE_SPEED, m/s (-1 = no change)
MAX_SPEED_M_S = 20.0  # DO_CHANGE_SPEED, m/s
SPEED_NO_CHANGE = -1.0  # DO_CHANGE_SPEED param2 value meaning "keep the speed"
MAX_JUMP_REPEAT = 32_767  # DO_JUMP repeat count (ArduPilot: int16); -1 = for ever
SERVO_CHANNEL_MAX = 16  # SERVO1..16
SERVO_PWM_MIN_US = 500.0  # DO_SET_SERVO pulse width, µs
SERVO_PWM_MAX_US = 2500.0
# Outputs a mission must not drive: the motors (SERVO1..N_MOTORS) and the arm joints and gripper,
# which the servo manager and the gripper own (as ArduPilot refuses DO_SET_SERVO on an output
# that has a function).
RESERVED_SERVO_CHANNELS = frozenset(range(1, N_MOTORS + 1)) | frozenset(range(SERVO_ARM_J1, SERVO_GRIPPER + 1))
MANIP_REACH_MAX_M = 1.5  # distance of a MANIP_REACH target from the arm mount, m
MANIP_APPROACH_MAX_DEG = 180.0  # |approach angle ψ| of MANIP_REACH, deg (NaN = 90, straight down)
ROI_MODES = frozenset({MAV.MAV_ROI_NONE, MAV.MAV_ROI_LOCATION})  # DO_SET_ROI param1: 0 cancels, 3 = at x/y/z

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1

# Commands whose x / y / z are a position in a global frame.
POSITION_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_LAND,
                               NAV_TAKEOFF, NAV_SPLINE_WAYPOINT, NAV_PAYLOAD_PLACE, DO_SET_ROI_LOCATION, DO_SET_ROI})
NO_POSITION_FRAMES = GLOBAL_FRAMES | {FRAME_MISSION}
HOME_FRAMES = NO_POSITION_FRAMES


@dataclass(frozen=True, slots=True)
class Rule:
    """What one parameter of a command may be.

    field: ``param1`` .. ``param4`` (``x`` / ``y`` / ``z`` have their own checks). label: the
    name a user knows it by (first in the reason). lo, hi: allowed closed range, in ``unit``.
    above_lo: the lower bound itself is excluded. integer: only whole numbers. nan_ok:
    NaN means "unused / keep current". also: single values allowed outside the range
    (e.g. -1 = no change). allowed: the range as the reason shows it.
    """

    field: str
    label: str
    lo: float
    hi: float
    unit: str = ""
    integer: bool = False
    nan_ok: bool = False
    above_lo: bool = False
    also: tuple[float, ...] = ()

    def allowed(self) -> str:
        if self.integer and self.hi - self.lo <= 2 and not self.also:
            span = "/".join(f"{v:g}" for v in range(int(self.lo), int(self.hi) + 1))
        else:
            span = f"{'>' if self.above_lo else ''}{self.lo:g}..{self.hi:g}"
        extra = "".join(f"{v:g} or " for v in self.also)
        return f"{extra}{span}{self.unit}"

    def check(self, value: object) -> str | None:
        """None when ``value`` passes, else the reason."""
        v = _number(value)
        if v is None:
            return f"{self.label} not a number"
        if math.isnan(v):
            return None if self.nan_ok else f"{self.label} is NaN"
        if v in self.also:
            return None
        if not math.isfinite(v):
            return f"{self.label} not finite"
        in_range = (self.lo < v if self.above_lo else self.lo <= v) and v <= self.hi
        if not in_range:
            return f"{self.label} {v:g} not {self.allowed()}"
        if self.integer and v != math.floor(v):
            return f"{self.label} {v:g} not whole"
        return None


def _yaw(field: str) -> Rule:
    return Rule(field, "yaw", -MAX_YAW_DEG, MAX_YAW_DEG, " deg", nan_ok=True)


def _hold(label: str) -> Rule:
    return Rule("param1", label, 0.0, MAX_HOLD_S, " s")


def _time_of_day(field: str, label: str, hi: float) -> Rule:
    return Rule(field, label, 0.0, hi, integer=True, also=(-1.0,))


# Parameter rules per command (only the parameters the command uses).
RULES: dict[int, tuple[Rule, ...]] = {
    NAV_WAYPOINT: (_hold("hold time"), _yaw("param4")),
    NAV_LOITER_UNLIM: (_yaw("param4"),),
    NAV_LOITER_TURNS: (Rule("param1", "loiter turns", 0.0, MAX_LOITER_TURNS, above_lo=True),
                       Rule("param3", "loiter radius", -MAX_LOITER_RADIUS_M, MAX_LOITER_RADIUS_M, " m")),
    NAV_LOITER_TIME: (_hold("loiter time"),),
    NAV_RETURN_TO_LAUNCH: (),
    NAV_LAND: (_yaw("param4"),),
    NAV_TAKEOFF: (_yaw("param4"),),
    NAV_SPLINE_WAYPOINT: (_hold("hold time"),),
    NAV_DELAY: (Rule("param1", "delay", 0.0, MAX_DELAY_S, " s", also=(-1.0,)),),  # -1: time of day, below
    NAV_PAYLOAD_PLACE: (Rule("param1", "max descent", 0.0, MAX_ALT_M, " m"),),
    CONDITION_DELAY: (Rule("param1", "delay", 0.0, MAX_DELAY_S, " s"),),
    CONDITION_YAW: (Rule("param1", "yaw angle", 0.0, 360.0, " deg"),
                    Rule("param2", "yaw rate", 0.0, MAX_YAW_RATE_DEG_S, " deg/s"),
                    Rule("param3", "yaw direction", -1.0, 1.0, integer=True),
                    Rule("param4", "yaw relative", 0.0, 1.0, integer=True)),
    DO_JUMP: (Rule("param1", "jump target", 1.0, 65_535.0, integer=True),
              Rule("param2", "jump repeat", -1.0, MAX_JUMP_REPEAT, integer=True)),
    DO_CHANGE_SPEED: (Rule("param1", "speed type", 0.0, 3.0, integer=True),
                      Rule("param2", "speed", MIN_SPEED_M_S, MAX_SPEED_M_S, " m/s", also=(SPEED_NO_CHANGE,))),
    DO_SET_HOME: (Rule("param1", "set home use current", 0.0, 1.0, integer=True),),
    DO_SET_SERVO: (Rule("param1", "servo ch", 1.0, SERVO_CHANNEL_MAX, integer=True),
                   Rule("param2", "servo pwm", SERVO_PWM_MIN_US, SERVO_PWM_MAX_US, " us")),
    DO_SET_ROI_LOCATION: (),
    DO_SET_ROI: (),  # param1 (ROI mode) checked below
    DO_GRIPPER: (Rule("param2", "gripper action", 0.0, 1.0, integer=True),),
    MANIP_REACH: (Rule("param1", "reach x", -MANIP_REACH_MAX_M, MANIP_REACH_MAX_M, " m"),
                  Rule("param2", "reach y", -MANIP_REACH_MAX_M, MANIP_REACH_MAX_M, " m"),
                  Rule("param3", "reach z", -MANIP_REACH_MAX_M, MANIP_REACH_MAX_M, " m"),
                  Rule("param4", "approach", -MANIP_APPROACH_MAX_DEG, MANIP_APPROACH_MAX_DEG, " deg", nan_ok=True)),
    MANIP_STOW: (),
}
assert set(RULES) == SUPPORTED_COMMANDS, "every supported command needs its rules"

_DELAY_TIME_OF_DAY = (_time_of_day("param2", "delay hour", 23.0), _time_of_day("param3", "delay minute", 59.0),
                      _time_of_day("param4", "delay second", 59.0))


def _number(value: object) -> float | None:
    """``value`` as a float, or None when it is not a real number (bool counts as not)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        return float(value)
    except OverflowError:  # an int too large for a float
        return math.inf if value > 0 else -math.inf


def _int_in(value: object, lo: int, hi: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi


def uses_position(item: MissionItem) -> bool:
    """True when x / y / z of ``item`` are a position (latitude, longitude, altitude)."""
    if item.command in POSITION_COMMANDS:
        return True
    return item.command == DO_SET_HOME and _number(item.param1) == 0.0


def uses_x(item: MissionItem) -> bool:
    """True when ``item``'s x means something (a latitude, or MANIP_REACH's elbow)."""
    return uses_position(item) or item.command == MANIP_REACH


def uses_y(item: MissionItem) -> bool:
    """True when ``item``'s y means something (a longitude)."""
    return uses_position(item)


def param5_value(item: MissionItem) -> float:
    """param5 as the number the user typed: x / 1e7 in a global frame, x itself otherwise."""
    if item.frame in GLOBAL_FRAMES or item.frame == FRAME_GLOBAL_TERRAIN_ALT:
        return item.x / DEG_E7
    return float(item.x)


def _check_frame(item: MissionItem) -> tuple[int, str]:
    frame = item.frame
    if frame == FRAME_GLOBAL_TERRAIN_ALT:
        return UNSUPPORTED_FRAME, "terrain frame 10 unsupported"
    if item.seq == 0:
        allowed = HOME_FRAMES
    elif uses_position(item):
        allowed = GLOBAL_FRAMES
    else:
        allowed = NO_POSITION_FRAMES
    if frame not in allowed:
        return UNSUPPORTED_FRAME, f"frame {frame} unsupported; use {_frame_list(allowed)}"
    return ACCEPTED, ""


def _frame_list(frames: frozenset[int]) -> str:
    return "/".join(str(f) for f in sorted(frames))


def _check_position(item: MissionItem) -> tuple[int, str]:
    if not _int_in(item.x, -MAX_LAT_E7, MAX_LAT_E7):
        return INVALID_PARAM["x"], f"latitude {_deg(item.x)} not within ±90 deg"
    if not _int_in(item.y, -MAX_LON_E7, MAX_LON_E7):
        return INVALID_PARAM["y"], f"longitude {_deg(item.y)} not within ±180 deg"
    z = _number(item.z)
    if z is None or not math.isfinite(z):
        return INVALID_PARAM["z"], "altitude not finite"
    if abs(z) > MAX_ALT_M:
        return INVALID_PARAM["z"], f"altitude {z:g} m not within ±{MAX_ALT_M:g} m"
    return ACCEPTED, ""


def _deg(value: object) -> str:
    """Degrees × 1e7 as degrees, all seven decimals when needed (90.0000001 is not 90)."""
    v = _number(value)
    return "?" if v is None else f"{v / DEG_E7:.7f}".rstrip("0").rstrip(".")


def _text(value: object) -> str:
    """A field for a reason: numbers as they are, anything else by its type (never a long repr)."""
    return str(value)[:12] if isinstance(value, int | float) else type(value).__name__


def check_fields(item: MissionItem) -> tuple[int, str]:
    """The field types of any stored item (mission or fence): each field fits MISSION_ITEM_INT and the
    store's record, whatever built the item. Returns (``MAV_MISSION_RESULT``, reason)."""
    if not _int_in(item.command, 0, 65_535):
        return UNSUPPORTED, f"command {_text(item.command)} unsupported"
    if not _int_in(item.frame, 0, 255):
        return UNSUPPORTED_FRAME, f"frame {_text(item.frame)} unsupported"
    if not _int_in(item.autocontinue, 0, 255):
        return INVALID, "autocontinue not 0..255"
    if not _int_in(item.x, INT32_MIN, INT32_MAX):
        return INVALID_PARAM["x"], "x not an int32"
    if not _int_in(item.y, INT32_MIN, INT32_MAX):
        return INVALID_PARAM["y"], "y not an int32"
    for field in ("param1", "param2", "param3", "param4", "z"):
        if _number(getattr(item, field)) is None:
            return INVALID_PARAM[field], f"{field} not a number"
    return ACCEPTED, ""


def check_item(item: MissionItem) -> tuple[int, str]:
    """Check one item; returns (``MAV_MISSION_RESULT``, reason; "" when accepted).

    Item 0 (home) is checked only for its frame and field types: the vehicle replaces it by
    its real home. The reason is at most :data:`REASON_MAX_CHARS` characters.
    """
    result = check_fields(item)
    if result[0] != ACCEPTED:
        return result
    if item.seq == 0:
        # ArduPilot ignores home's command on upload; any number is fine, but the frame must make sense.
        return _check_frame(item)

    if item.command not in SUPPORTED_COMMANDS:
        return UNSUPPORTED, f"command {item.command} unsupported"
    result = _check_frame(item)
    if result[0] != ACCEPTED:
        return result
    rules = RULES[item.command]
    if item.command == NAV_DELAY and _number(item.param1) == -1.0:
        rules = rules + _DELAY_TIME_OF_DAY
    for rule in rules:
        why = rule.check(getattr(item, rule.field))
        if why is not None:
            return INVALID_PARAM[rule.field], why[:REASON_MAX_CHARS]
    result = _check_command_specific(item)
    if result[0] != ACCEPTED:
        return result
    if uses_position(item):
        return _check_position(item)
    return ACCEPTED, ""


def _check_command_specific(item: MissionItem) -> tuple[int, str]:
    """Rules that a per-parameter range cannot say (sets, and several parameters together)."""
    if item.command == DO_SET_SERVO:
        channel = int(item.param1)
        if channel in RESERVED_SERVO_CHANNELS:
            owner = "motors" if channel <= N_MOTORS else "arm/gripper"
            return INVALID_PARAM["param1"], f"servo ch {channel} used by {owner}"
    elif item.command == DO_SET_ROI:
        if _number(item.param1) not in ROI_MODES:
            return INVALID_PARAM["param1"], f"ROI mode {item.param1:g} not 0 or 3"
    elif item.command == MANIP_REACH:
        reach = math.sqrt(item.param1**2 + item.param2**2 + item.param3**2)
        if reach > MANIP_REACH_MAX_M:
            # All three are to blame; param1 is the first of them, as the result code needs one.
            return INVALID_PARAM["param1"], f"reach {reach:.2f} m beyond {MANIP_REACH_MAX_M:g} m"
        elbow = param5_value(item)
        if elbow not in (-1.0, 0.0, 1.0):
            return INVALID_PARAM["x"], f"elbow {elbow:g} not -1/0/1"
    return ACCEPTED, ""


def check_each(items: Sequence[MissionItem],
               check: Callable[[MissionItem], tuple[int, str]]) -> tuple[int, str, int] | None:
    """The first item whose seq is not its index or that ``check`` refuses, as (``MAV_MISSION_RESULT``,
    reason, index); None when every item passes."""
    for index, item in enumerate(items):
        if item.seq != index:
            return INVALID_SEQUENCE, f"seq {item.seq} at index {index}", index
        result, why = check(item)
        if result != ACCEPTED:
            return result, why, index
    return None


def check_mission(items: Sequence[MissionItem]) -> tuple[int, str, int]:
    """Check a whole mission (home first); returns (``MAV_MISSION_RESULT``, reason, seq).

    Every item is checked as :func:`check_item` does, then the mission as a whole: each item's
    seq is its index, and a DO_JUMP lands on an item of this mission other than home or
    itself, and a backward jump encloses a navigation command (a loop of DO commands alone
    would spin the runner without flying). seq is the offending item's (-1 when accepted).
    """
    refused = check_each(items, check_item)
    if refused is not None:
        return refused
    for index, item in enumerate(items):
        if index == 0 or item.command != DO_JUMP:
            continue
        target = int(item.param1)
        if target >= len(items):
            return INVALID_PARAM["param1"], f"jump target {target} beyond last {len(items) - 1}", index
        if target == index:
            return INVALID_PARAM["param1"], "jump target is the jump itself", index
        if target < index and not any(it.command in NAV_COMMANDS for it in items[target:index]):
            return INVALID_PARAM["param1"], f"jump loop {target}..{index} has no nav", index
    return ACCEPTED, "", -1
