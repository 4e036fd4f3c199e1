"""Mission item checks: every rule, every result code, the reasons a user sees.

The expected codes are written out from the MAVLink MAV_MISSION_RESULT enum (param1..4 →
INVALID_PARAM1..4, x → PARAM5_X, y → PARAM6_Y, z → PARAM7) and the rules in the brief, not
computed from the validator's tables.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from fcu.mission.items import MissionItem
from fcu.mission.validate import REASON_MAX_CHARS, check_item, check_mission, param5_value

NAN = math.nan
INF = math.inf
LAT, LON = 473_977_240, 85_455_675  # degrees × 1e7 (Zürich)

OK = mav.MAV_MISSION_ACCEPTED
CMD = mav.MAV_MISSION_UNSUPPORTED
FRAME = mav.MAV_MISSION_UNSUPPORTED_FRAME
P1, P2, P3, P4 = (mav.MAV_MISSION_INVALID_PARAM1, mav.MAV_MISSION_INVALID_PARAM2, mav.MAV_MISSION_INVALID_PARAM3,
                  mav.MAV_MISSION_INVALID_PARAM4)
PX, PY, PZ = mav.MAV_MISSION_INVALID_PARAM5_X, mav.MAV_MISSION_INVALID_PARAM6_Y, mav.MAV_MISSION_INVALID_PARAM7
INVALID = mav.MAV_MISSION_INVALID

WP, LOITER_UNLIM, TURNS, LOITER_TIME, RTL, LAND, TAKEOFF = 16, 17, 18, 19, 20, 21, 22
SPLINE, NAV_DELAY, PLACE = 82, 93, 94
COND_DELAY, COND_YAW = 112, 115
JUMP, SPEED, SET_HOME, SERVO, ROI_LOC, ROI, GRIPPER = 177, 178, 179, 183, 195, 201, 211
REACH, STOW = 31010, 31011


def it(command: int, frame: int = 3, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0, p4: float = 0.0,
       x: int = LAT, y: int = LON, z: float = 10.0, seq: int = 1, auto: int = 1) -> MissionItem:
    return MissionItem(seq, frame, command, p1, p2, p3, p4, x, y, z, auto)


def do(command: int, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0, p4: float = 0.0, frame: int = 2,
       x: int = 0) -> MissionItem:
    """A command without a position, in frame MISSION unless told."""
    return it(command, frame, p1, p2, p3, p4, x=x, y=0, z=0.0)


REJECTED = [
    # (id, item, code, words the reason must contain)
    ("unknown command", it(999), CMD, "command 999"),
    ("DO_SET_MODE not in the set", do(176, 1, 4), CMD, "command 176"),
    ("waypoint in LOCAL_NED", it(WP, frame=1), FRAME, "frame 1"),
    ("waypoint in frame MISSION", it(WP, frame=2), FRAME, "frame 2"),
    ("waypoint in terrain frame", it(WP, frame=10), FRAME, "terrain"),
    ("speed in terrain frame", do(SPEED, 1, 5, frame=10), FRAME, "terrain"),
    ("speed in LOCAL_NED", do(SPEED, 1, 5, frame=1), FRAME, "frame 1"),
    ("ROI location in frame MISSION", it(ROI_LOC, frame=2), FRAME, "frame 2"),
    ("set home at a place in frame MISSION", it(SET_HOME, frame=2, p1=0), FRAME, "frame 2"),
    ("home in terrain frame", it(WP, frame=10, seq=0), FRAME, "terrain"),
    ("home in LOCAL_NED", it(WP, frame=1, seq=0), FRAME, "frame 1"),
    ("hold time negative", it(WP, p1=-1), P1, "hold time"),
    ("hold time above an hour", it(WP, p1=3601), P1, "hold time"),
    ("hold time NaN", it(WP, p1=NAN), P1, "hold time"),
    ("hold time inf", it(WP, p1=INF), P1, "hold time"),
    ("waypoint yaw inf", it(WP, p4=INF), P4, "yaw"),
    ("waypoint yaw 400", it(WP, p4=400), P4, "yaw"),
    ("latitude just beyond 90", it(WP, x=900_000_001), PX, "latitude 90.0000001"),
    ("latitude -95", it(WP, x=-950_000_000), PX, "latitude"),
    ("longitude 180.5", it(WP, y=1_805_000_000), PY, "longitude"),
    ("altitude NaN", it(WP, z=NAN), PZ, "altitude"),
    ("altitude -inf", it(WP, z=-INF), PZ, "altitude"),
    ("altitude above 10 km", it(WP, z=10_000.5), PZ, "altitude"),
    ("altitude below -10 km", it(WP, z=-10_001.0), PZ, "altitude"),
    ("loiter unlim yaw inf", it(LOITER_UNLIM, p4=-INF), P4, "yaw"),
    ("zero turns", it(TURNS, p1=0), P1, "turns"),
    ("256 turns", it(TURNS, p1=256), P1, "turns"),
    ("turns NaN", it(TURNS, p1=NAN), P1, "turns"),
    ("loiter radius beyond a km", it(TURNS, p1=2, p3=1000.5), P3, "radius"),
    ("loiter radius NaN", it(TURNS, p1=2, p3=NAN), P3, "radius"),
    ("loiter time negative", it(LOITER_TIME, p1=-1), P1, "loiter time"),
    ("loiter time above an hour", it(LOITER_TIME, p1=3600.5), P1, "loiter time"),
    ("land yaw inf", it(LAND, p4=INF), P4, "yaw"),
    ("land latitude 100", it(LAND, x=1_000_000_000), PX, "latitude"),
    ("take-off altitude NaN", it(TAKEOFF, x=0, y=0, z=NAN), PZ, "altitude"),
    ("spline hold 4000 s", it(SPLINE, p1=4000), P1, "hold time"),
    ("nav delay -2", do(NAV_DELAY, -2), P1, "delay"),
    ("nav delay NaN", do(NAV_DELAY, NAN), P1, "delay"),
    ("nav delay over a day", do(NAV_DELAY, 86_401), P1, "delay"),
    ("nav delay hour 24", do(NAV_DELAY, -1, 24, -1, -1), P2, "hour"),
    ("nav delay minute 60", do(NAV_DELAY, -1, 10, 60, -1), P3, "minute"),
    ("nav delay second 1.5", do(NAV_DELAY, -1, 10, 5, 1.5), P4, "second"),
    ("payload place descent negative", it(PLACE, p1=-1), P1, "max descent"),
    ("payload place descent NaN", it(PLACE, p1=NAN), P1, "max descent"),
    ("condition delay negative", do(COND_DELAY, -0.5), P1, "delay"),
    ("condition delay inf", do(COND_DELAY, INF), P1, "delay"),
    ("yaw angle 361", do(COND_YAW, 361, 10, 0, 0), P1, "yaw angle"),
    ("yaw angle negative", do(COND_YAW, -1, 10, 0, 0), P1, "yaw angle"),
    ("yaw rate negative", do(COND_YAW, 90, -5, 0, 0), P2, "yaw rate"),
    ("yaw direction 2", do(COND_YAW, 90, 10, 2, 0), P3, "direction"),
    ("yaw direction 0.5", do(COND_YAW, 90, 10, 0.5, 0), P3, "direction"),
    ("yaw relative 2", do(COND_YAW, 90, 10, 1, 2), P4, "relative"),
    ("yaw relative NaN", do(COND_YAW, 90, 10, 1, NAN), P4, "relative"),
    ("jump to home", do(JUMP, 0, 1), P1, "jump target"),
    ("jump target 1.5", do(JUMP, 1.5, 1), P1, "jump target"),
    ("jump repeat -2", do(JUMP, 1, -2), P2, "repeat"),
    ("jump repeat 1.5", do(JUMP, 1, 1.5), P2, "repeat"),
    ("speed type 4", do(SPEED, 4, 5), P1, "speed type"),
    ("speed 0.05", do(SPEED, 1, 0.05), P2, "speed"),
    ("speed 20.5", do(SPEED, 1, 20.5), P2, "speed"),
    ("speed -2", do(SPEED, 1, -2), P2, "speed"),
    ("speed NaN", do(SPEED, 1, NAN), P2, "speed"),
    ("servo channel 0", do(SERVO, 0, 1500), P1, "servo ch"),
    ("servo channel 17", do(SERVO, 17, 1500), P1, "servo ch"),
    ("servo channel 10.5", do(SERVO, 10.5, 1500), P1, "servo ch"),
    ("servo channel of motor 1", do(SERVO, 1, 1500), P1, "motors"),
    ("servo channel of motor 4", do(SERVO, 4, 1500), P1, "motors"),
    ("servo channel of arm joint 1", do(SERVO, 5, 1500), P1, "arm"),
    ("servo channel of the gripper", do(SERVO, 9, 1500), P1, "gripper"),
    ("servo pwm 499", do(SERVO, 10, 499), P2, "servo pwm"),
    ("servo pwm 2501", do(SERVO, 10, 2501), P2, "servo pwm"),
    ("servo pwm NaN", do(SERVO, 10, NAN), P2, "servo pwm"),
    ("gripper action 2", do(GRIPPER, 1, 2), P2, "gripper action"),
    ("gripper action NaN", do(GRIPPER, 1, NAN), P2, "gripper action"),
    ("ROI location latitude 91", it(ROI_LOC, x=910_000_000), PX, "latitude"),
    ("ROI mode next waypoint", it(ROI, p1=1), P1, "ROI mode"),
    ("set home param1 2", do(SET_HOME, 2), P1, "set home"),
    ("set home at latitude 95", it(SET_HOME, p1=0, x=950_000_000), PX, "latitude"),
    ("reach x beyond 1.5 m", do(REACH, 1.6, 0, 0.5), P1, "reach x"),
    ("reach beyond 1.5 m from the mount", do(REACH, 1.0, 1.0, 1.0), P1, "reach 1.73"),
    ("reach z NaN", do(REACH, 0.5, 0, NAN), P3, "reach z"),
    ("reach approach 200 deg", do(REACH, 0.5, 0, 0.5, 200), P4, "approach"),
    ("reach approach inf", do(REACH, 0.5, 0, 0.5, INF), P4, "approach"),
    ("reach elbow 2", do(REACH, 0.5, 0, 0.5, NAN, x=2), PX, "elbow"),
    ("reach elbow 2 in a global frame (x × 1e7)", do(REACH, 0.5, 0, 0.5, NAN, frame=3, x=20_000_000), PX, "elbow"),
    ("reach elbow 1 unscaled in a global frame", do(REACH, 0.5, 0, 0.5, NAN, frame=3, x=1), PX, "elbow"),
    # fields that no MAVLink message could carry (a caller's bug must get an answer, not an exception)
    ("param1 a string", it(WP, p1="3"), P1, "param1"),  # type: ignore[arg-type]
    ("x a float", it(WP, x=1.5), PX, "x"),  # type: ignore[arg-type]
    ("x beyond int32", it(WP, x=2**31), PX, "x"),
    ("y None", it(WP, y=None), PY, "y"),  # type: ignore[arg-type]
    ("z a huge int", it(WP, z=10**400), PZ, "altitude"),
    ("frame 300", it(WP, frame=300), FRAME, "frame 300"),
    ("frame a string", it(WP, frame="3"), FRAME, "frame str"),  # type: ignore[arg-type]
    ("command -1", it(-1), CMD, "command -1"),
    ("autocontinue 256", it(WP, auto=256), INVALID, "autocontinue"),
]


@pytest.mark.parametrize(("item", "code", "words"), [r[1:] for r in REJECTED], ids=[r[0] for r in REJECTED])
def test_bad_items_get_their_result_code_and_a_reason(item, code, words):
    result, reason = check_item(item)
    assert result == code, reason
    assert words in reason
    assert len(reason) <= REASON_MAX_CHARS and len(f"Item 1023: {reason}") <= 50


def test_every_result_code_the_validator_can_give_is_exercised():
    codes = {r[2] for r in REJECTED}
    assert codes == {CMD, FRAME, P1, P2, P3, P4, PX, PY, PZ, INVALID}


ACCEPTED_ITEMS = [
    ("waypoint", it(WP)),
    ("waypoint hold 0 s and 3600 s", it(WP, p1=3600)),
    ("waypoint yaw NaN (keep heading)", it(WP, p4=NAN)),
    ("waypoint unused params NaN", it(WP, p2=NAN, p3=NAN)),
    ("waypoint at 0, 0 (here)", it(WP, x=0, y=0)),
    ("waypoint at the poles and the date line", it(WP, x=-900_000_000, y=1_800_000_000)),
    ("waypoint at ±10 km", it(WP, z=-10_000.0)),
    ("waypoint in frame GLOBAL", it(WP, frame=0, z=500.0)),
    ("waypoint in frame GLOBAL_INT", it(WP, frame=5, z=500.0)),
    ("waypoint in frame GLOBAL_RELATIVE_ALT_INT", it(WP, frame=6)),
    ("loiter unlim yaw NaN", it(LOITER_UNLIM, p4=NAN)),
    ("loiter half a turn", it(TURNS, p1=0.5, p3=0.0)),
    ("loiter 255 turns counter-clockwise", it(TURNS, p1=255, p3=-1000.0)),
    ("loiter time an hour", it(LOITER_TIME, p1=3600)),
    ("RTL in frame MISSION", do(RTL)),
    ("RTL in frame GLOBAL_RELATIVE_ALT with NaN params", do(RTL, NAN, NAN, NAN, NAN, frame=3)),
    ("land here, yaw NaN", it(LAND, x=0, y=0, z=0.0, p4=NAN)),
    ("take-off, lat/lon 0", it(TAKEOFF, x=0, y=0, z=5.0)),
    ("spline waypoint", it(SPLINE, p1=2)),
    ("nav delay 0 s", do(NAV_DELAY, 0)),
    ("nav delay a day", do(NAV_DELAY, 86_400)),
    ("nav delay until 23:59:59", do(NAV_DELAY, -1, 23, 59, 59)),
    ("nav delay until any hour, minute 0", do(NAV_DELAY, -1, -1, 0, -1)),
    ("nav delay, time fields unused", do(NAV_DELAY, 5, NAN, NAN, NAN)),
    ("payload place, no descent limit", it(PLACE, p1=0)),
    ("condition delay 0", do(COND_DELAY, 0)),
    ("yaw 0 deg, shortest, absolute", do(COND_YAW, 0, 0, 0, 0)),
    ("yaw 360 deg counter-clockwise relative", do(COND_YAW, 360, 360, -1, 1)),
    ("yaw in frame GLOBAL", do(COND_YAW, 90, 10, 1, 0, frame=0)),
    ("jump to 1 for ever", do(JUMP, 1, -1)),
    ("speed -1 (no change)", do(SPEED, 1, -1)),
    ("speed 0.1 m/s climb", do(SPEED, 2, 0.1)),
    ("speed 20 m/s descent", do(SPEED, 3, 20)),
    ("speed in frame GLOBAL_RELATIVE_ALT", do(SPEED, 0, 5, frame=3)),
    ("servo 10 at 500 us", do(SERVO, 10, 500)),
    ("servo 16 at 2500 us, unused NaN", do(SERVO, 16, 2500, NAN, NAN)),
    ("gripper release", do(GRIPPER, 1, 0)),
    ("gripper grab, instance NaN", do(GRIPPER, NAN, 1)),
    ("ROI location", it(ROI_LOC)),
    ("ROI location 0, 0 (cancel)", it(ROI_LOC, x=0, y=0, z=0.0)),
    ("ROI mode none", it(ROI, p1=0)),
    ("ROI mode location", it(ROI, p1=3)),
    ("set home here", do(SET_HOME, 1)),
    ("set home there", it(SET_HOME, p1=0)),
    ("reach, elbow default", do(REACH, 0.5, 0.0, 0.8)),
    ("reach, approach NaN, elbow -1", do(REACH, 0.3, -0.2, 0.6, NAN, x=-1)),
    ("reach at 1.5 m, elbow +1 in a global frame", do(REACH, 0.0, 0.0, 1.5, 90, frame=3, x=10_000_000)),
    ("stow", do(STOW)),
    ("stow in frame GLOBAL", do(STOW, frame=0)),
    ("home with an unknown command", it(999, frame=0, seq=0)),
    ("home nowhere (ignored on upload)", it(WP, frame=0, x=950_000_000, z=NAN, seq=0)),
    ("home in frame MISSION", it(WP, frame=2, seq=0)),
]


@pytest.mark.parametrize("item", [r[1] for r in ACCEPTED_ITEMS], ids=[r[0] for r in ACCEPTED_ITEMS])
def test_good_items_are_accepted(item):
    assert check_item(item) == (OK, "")


def test_param5_value_undoes_the_scaling_of_global_frames():
    assert param5_value(do(REACH, x=-1)) == -1.0
    assert param5_value(do(REACH, frame=3, x=-10_000_000)) == -1.0
    assert param5_value(it(WP, frame=0, x=473_977_240)) == pytest.approx(47.397724, abs=1e-12)


def mission(*rest: MissionItem) -> list[MissionItem]:
    home = it(WP, frame=0, z=488.0, seq=0)
    return [home, *(item.with_seq(k) for k, item in enumerate(rest, start=1))]


def test_a_good_mission_passes():
    m = mission(it(TAKEOFF, x=0, y=0, z=5.0), it(WP), do(JUMP, 2, 3), it(LAND, x=0, y=0, z=0.0))
    assert check_mission(m) == (OK, "", -1)
    assert check_mission([]) == (OK, "", -1)


@pytest.mark.parametrize(("items", "code", "seq", "words"), [
    (mission(it(WP), do(JUMP, 5, 1)), P1, 2, "beyond last 2"),
    (mission(it(WP), do(JUMP, 2, 1)), P1, 2, "itself"),
    (mission(it(WP), do(SPEED, 1, 5), do(JUMP, 2, -1)), P1, 3, "no nav"),
    (mission(it(WP), it(WP, p1=-3)), P1, 2, "hold time"),
    (mission(it(WP), do(999)), CMD, 2, "command 999"),
    ([it(WP, seq=0), it(WP, seq=2)], mav.MAV_MISSION_INVALID_SEQUENCE, 1, "seq 2"),
], ids=["jump beyond the end", "jump to itself", "loop without nav", "bad item", "unsupported item", "seq gap"])
def test_mission_checks_name_the_offending_item(items, code, seq, words):
    result, reason, where = check_mission(items)
    assert (result, where) == (code, seq), reason
    assert words in reason and len(reason) <= REASON_MAX_CHARS


def test_forward_jump_and_loop_around_a_waypoint_are_fine():
    forward = mission(do(JUMP, 3, 0), it(WP), it(WP))
    loop = mission(it(WP), do(SPEED, 1, 5), do(JUMP, 1, 2))
    assert check_mission(forward)[0] == OK and check_mission(loop)[0] == OK
