"""Mission and parameter files for the ground station: errors that name the line or item and the field,
the vehicle's own checks, exact round trips; and the rules by which ``quadarm fly`` judges a flight."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.mission import items as mi
from gcs_tools.flight import AUTO, GUIDED, MissionFollower
from gcs_tools.mission import FlightPlan, load_plan
from gcs_tools.parmfile import ParmFileError, parm_text, read_parm
from gcs_tools.vehicle import (
    CommandResult,
    ParamValue,
    UnknownModeError,
    UsageError,
    format_value,
    mode_number,
)
from quadarm_common.missionfile import (
    MissionError,
    load_for_upload,
    read_mission_file,
    unchecked_vehicle_items,
    write_mission_file,
)

MAV = mavlink
MISSIONS = Path(__file__).resolve().parents[2] / "missions"
HOME = (47.3977240337, 8.5455674582, 488.0)
HOME_ROW = ["0", "1", "0", "16", "0", "0", "0", "0", *map(str, HOME), "1"]


def wpl(tmp_path: Path, rows: list[list[object]], name: str = "m.waypoints", header: str = "QGC WPL 110") -> Path:
    """A QGC WPL 110 file: the header, home, then (command, frame, p1..p4, lat, lon, alt) rows, seq from 1."""
    lines = [header, "\t".join(HOME_ROW)]
    for k, row in enumerate(rows, start=1):
        cmd, frame, *rest = row
        lines.append("\t".join(map(str, [k, 0, frame, cmd, *rest, 1])))
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


TAKEOFF = [22, 3, 0, 0, 0, 0, 0, 0, 5]


# ---------------------------------------------------------------------- reading
def test_the_delivery_file_reads_with_the_line_of_every_item():
    mf = read_mission_file(MISSIONS / "delivery_path1.waypoints")
    assert len(mf.items) == 10 and mf.home == HOME
    assert [it.where for it in mf.items] == [f"line {n}" for n in range(2, 12)]
    assert [it.command for it in mf.items[1:]] == [22, 178, 16, 16, 16, 16, 16, 211, 21]


@pytest.mark.parametrize(("lines", "says"), [
    (["QGC WPL 100", "\t".join(HOME_ROW)], "line 1 is 'QGC WPL 100', not 'QGC WPL 110'"),
    (["QGC WPL 110", "\t".join(HOME_ROW[:11])], "line 2: 11 columns, a QGC WPL 110 item has 12"),
    (["QGC WPL 110", "\t".join(HOME_ROW), "1\t0\t3\t22\tabc\t0\t0\t0\t0\t0\t5\t1"],
     "line 3: param1 'abc' is not a number"),
    (["QGC WPL 110", "\t".join(HOME_ROW), "1\t0\t3.0\t22\t0\t0\t0\t0\t0\t0\t5\t1"],
     "line 3: frame '3.0' is not a whole"),
    (["QGC WPL 110", "\t".join(HOME_ROW), "# a comment", "", "2\t0\t3\t22\t0\t0\t0\t0\t0\t0\t5\t1"],
     "line 5: seq 2 where 1 is expected"),
    (["QGC WPL 110", "\t".join(HOME_ROW), "1\t0\t3\t22\t0\t0\t0\t0\t0\tx\t5\t1"], "line 3: y (longitude) 'x'"),
    (["QGC WPL 110"], "holds no items"),
])
def test_a_malformed_wpl_line_is_named_with_its_field(tmp_path, lines, says):
    path = tmp_path / "bad.waypoints"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MissionError) as err:
        read_mission_file(path)
    assert says in str(err.value), err.value


def test_comments_and_blank_lines_do_not_shift_the_line_numbers(tmp_path):
    path = tmp_path / "m.waypoints"
    path.write_text("QGC WPL 110\n" + "\t".join(HOME_ROW) + "\n# take off\n\n"
                    "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t5\t1\n2\t0\t3\t16\t-4\t0\t0\t0\t47.39776\t8.54557\t5\t1\n")
    mf = read_mission_file(path)
    assert [it.where for it in mf.items] == ["line 2", "line 5", "line 6"]
    with pytest.raises(MissionError, match=r"m\.waypoints line 6: item 2 \(NAV_WAYPOINT\): param1: hold time -4"):
        load_for_upload(path)


# ---------------------------------------------------------------------- the vehicle's checks
@pytest.mark.parametrize(("row", "says"), [
    ([16, 3, -4, 0, 0, 0, 47.39776, 8.54557, 5], "line 4: item 2 (NAV_WAYPOINT): param1: hold time -4 not 0..3600 s "
                                                 "(MAV_MISSION_INVALID_PARAM1)"),
    ([999, 3, 0, 0, 0, 0, 0, 0, 0], "item 2 (command 999): command: command 999 unsupported "
                                    "(MAV_MISSION_UNSUPPORTED)"),
    ([16, 10, 0, 0, 0, 0, 47.39776, 8.54557, 5], "frame: terrain frame 10 unsupported (MAV_MISSION_UNSUPPORTED_FRAME)"),
    ([16, 3, 0, 0, 0, 0, 95.0, 8.5, 5], "x/param5 (latitude): latitude 95 not within ±90 deg"),
    ([16, 3, 0, 0, 0, 0, 47.39776, 8.54557, 1e5], "z/param7 (altitude): altitude 100000 m not within"),
    ([211, 2, 1, 7, 0, 0, 0, 0, 0], "param2: gripper action 7 not 0/1"),
    ([mi.MANIP_REACH, 2, 0.3, 0, 0.6, math.nan, 2, 0, 0], "MANIP_REACH (USER_1)): x/param5 (latitude): elbow 2"),
    ([177, 2, 9, 1, 0, 0, 0, 0, 0], "item 2 (DO_JUMP): param1: jump target 9 beyond last 2"),
])
def test_the_vehicle_checks_name_the_line_item_field_and_result(tmp_path, row, says):
    path = wpl(tmp_path, [TAKEOFF, row], name="bad.waypoints")
    with pytest.raises(MissionError) as err:
        load_for_upload(path)
    assert f"bad.waypoints {says}" in str(err.value) or says in str(err.value), err.value
    assert "line 4" in str(err.value)
    items = unchecked_vehicle_items(read_mission_file(path))  # --no-check hands them to the vehicle as they are
    assert len(items) == 3 and items[2].command == row[0]


def test_a_good_file_becomes_the_items_the_vehicle_stores(tmp_path):
    items = load_for_upload(MISSIONS / "delivery_path1.waypoints")
    assert items[0].frame == mi.FRAME_GLOBAL and items[0].x == 473977240 and items[0].y == 85455675
    assert items[5].x == 473977420 and items[5].y == 85455940 and items[5].z == 6.0
    reach = wpl(tmp_path, [TAKEOFF, [mi.MANIP_REACH, 3, 0.3, 0, 0.6, math.nan, -1, 0, 0]])
    item = load_for_upload(reach)[2]  # in a global frame, x carries the elbow × 1e7 as ground stations send it
    assert item.command == mi.MANIP_REACH and item.x == -10_000_000 and math.isnan(item.param4)


def test_int_frames_take_degrees_or_degrees_e7(tmp_path):
    path = wpl(tmp_path, [TAKEOFF, [16, 6, 0, 0, 0, 0, 473977600, 85455675, 5],
                          [16, 6, 0, 0, 0, 0, 47.39776, 8.5455675, 5]])
    items = load_for_upload(path)
    assert items[2].x == items[3].x == 473977600 and items[2].y == items[3].y == 85455675


# ---------------------------------------------------------------------- .plan
def plan(tmp_path: Path, items: list[object], home: object = None) -> Path:
    path = tmp_path / "m.plan"
    path.write_text(json.dumps({"fileType": "Plan", "mission": {
        "plannedHomePosition": list(HOME) if home is None else home, "items": items}}))
    return path


def simple(command: int, params: list[object], frame: int = 3) -> dict:
    return {"type": "SimpleItem", "command": command, "frame": frame, "autoContinue": True, "params": params}


@pytest.mark.parametrize(("items", "says"), [
    ([simple(22, [0, 0, 0, None, 0, 0, 5]), simple(16, ["x", 0, 0, None, 47.4, 8.5, 5])],
     "mission.items[1] (item 2): param1 'x' is not a number"),
    ([simple(22, [0, 0, 0, None, 0, 0])], "mission.items[0] (item 1): params must be a list of 7"),
    ([{"type": "ComplexItem", "complexItemType": "survey"}], "complex item 'survey' is not supported"),
    ([simple(22, [0, 0, 0, None, 0, 0, 5]), simple(16, [-4, 0, 0, None, 47.4, 8.5, 5])],
     "mission.items[1]: item 2 (NAV_WAYPOINT): param1: hold time -4"),
    ([simple(22, [0, 0, 0, None, 0, 0, 5], frame=True)], "frame True is not a whole number"),
])
def test_a_bad_plan_item_is_named_with_its_field(tmp_path, items, says):
    with pytest.raises(MissionError) as err:
        load_for_upload(plan(tmp_path, items))
    assert says in str(err.value), err.value


def test_a_plan_null_is_nan_as_qgroundcontrol_writes_it(tmp_path):
    items = load_for_upload(plan(tmp_path, [simple(22, [0, 0, 0, None, 0, 0, 5]),
                                            simple(16, [0, 0, 0, None, 47.39776, 8.5455675, 5])]))
    assert math.isnan(items[2].param4) and items[2].x == 473977600  # yaw NaN: "keep the heading"
    with pytest.raises(MissionError, match="plannedHomePosition must be"):
        load_for_upload(plan(tmp_path, [], home=[47.0, 8.0]))


# ---------------------------------------------------------------------- writing
@pytest.mark.parametrize("suffix", [".waypoints", ".plan"])
def test_written_files_read_back_bit_for_bit(tmp_path, suffix):
    items = load_for_upload(MISSIONS / "delivery_path1.waypoints")
    odd = mi.MissionItem(len(items), 3, 16, 0.1, 0.0, 0.0, math.nan, 473977241, 85455677, 6.07)  # 0.1 is no float32
    items = (*items, odd)
    path = write_mission_file(tmp_path / f"out{suffix}", items)
    back = load_for_upload(path)
    assert len(back) == len(items)
    for a, b in zip(items, back, strict=True):
        assert (a.seq, a.frame, a.command, a.x, a.y, a.autocontinue) == (b.seq, b.frame, b.command, b.x, b.y,
                                                                        b.autocontinue)
        for u, v in ((a.param1, b.param1), (a.param2, b.param2), (a.param3, b.param3), (a.param4, b.param4),
                     (a.z, b.z)):
            assert (math.isnan(u) and math.isnan(v)) or u == pytest.approx(v, rel=1e-7)
    text = path.read_text()
    assert "47.3977241" in text and "0.1" in text and "0.10000000149" not in text
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # the atomic write left nothing behind


def test_the_flight_plan_knows_its_take_off_and_landing():
    fp = load_plan(MISSIONS / "delivery_path1.waypoints")
    assert fp.takeoff is not None and fp.takeoff.z == pytest.approx(0.14) and fp.lands and fp.last_seq == 9
    assert [it.seq for it in fp.nav_items] == [1, 3, 4, 5, 6, 7, 9]


# ---------------------------------------------------------------------- .parm files
def test_parm_files_in_every_common_format(tmp_path):
    path = tmp_path / "p.parm"
    path.write_text("# Mission Planner\nWPNAV_SPEED,321\nANGLE_MAX 3000  # MAVProxy\n\n"
                    "1\t1\tGRIP_GRAB\t1900.000000000000000000\t4\nEK3_GPS_DELAY, 200.5\n")
    got = [(e.name, e.value, e.line) for e in read_parm(path)]
    assert got == [("WPNAV_SPEED", 321.0, 2), ("ANGLE_MAX", 3000.0, 3), ("GRIP_GRAB", 1900.0, 5),
                   ("EK3_GPS_DELAY", 200.5, 6)]


@pytest.mark.parametrize(("text", "says"), [
    ("WPNAV_SPEED,321\nANGLE_MAX,fast\n", "line 2: the value 'fast' of ANGLE_MAX is not a number"),
    ("A,1\nWPNAV_SPEED 1 2\n", "line 2: 'WPNAV_SPEED 1 2' is not NAME,VALUE"),
    ("THIS_NAME_IS_FAR_TOO_LONG,1\n", "line 1: 'THIS_NAME_IS_FAR_TOO_LONG' is not a parameter name"),
    ("A,1\nB,2\nA,3\n", "line 3: A is set twice (first on line 1)"),
    ("A,nan\n", "line 1: the value of A must be finite"),
])
def test_a_bad_parm_line_is_named(tmp_path, text, says):
    path = tmp_path / "p.parm"
    path.write_text(text)
    with pytest.raises(ParmFileError) as err:
        read_parm(path)
    assert f"p.parm {says}" in str(err.value), err.value
    assert isinstance(err.value, UsageError) and isinstance(err.value, ValueError)  # exit code 2


def test_parm_text_reads_back_and_keeps_integers_whole(tmp_path):
    values = [ParamValue("WPNAV_SPEED", 500.0, MAV.MAV_PARAM_TYPE_REAL32, 1, 3),
              ParamValue("GRIP_GRAB", 1900.0, MAV.MAV_PARAM_TYPE_INT16, 0, 3),
              ParamValue("ATC_RAT_RLL_P", 0.135000005364418, MAV.MAV_PARAM_TYPE_REAL32, 2, 3)]
    text = parm_text(values)
    assert text == "ATC_RAT_RLL_P,0.135\nGRIP_GRAB,1900\nWPNAV_SPEED,500\n"
    path = tmp_path / "p.parm"
    path.write_text(text)
    assert [(e.name, e.value) for e in read_parm(path)] == [("ATC_RAT_RLL_P", 0.135), ("GRIP_GRAB", 1900.0),
                                                            ("WPNAV_SPEED", 500.0)]
    assert format_value(0.10000000149011612) == "0.1" and format_value(321.0) == "321"


# ---------------------------------------------------------------------- names and messages
def test_mode_names_are_arducopters_in_any_case():
    assert mode_number("guided") == mode_number("GUIDED") == 4 and mode_number("Auto") == 3
    assert mode_number("9") == 9 and mode_number(16) == 16
    with pytest.raises(UnknownModeError, match="unknown mode 'cruise': ArduCopter's modes are STABILIZE"):
        mode_number("cruise")


def test_a_refusal_says_the_command_the_result_and_the_reason():
    r = CommandResult(MAV.MAV_CMD_COMPONENT_ARM_DISARM, MAV.MAV_RESULT_FAILED, 0,
                      ("PreArm: estimator not ready: GNSS settling",))
    assert r.describe() == ("COMMAND_ACK for MAV_CMD_COMPONENT_ARM_DISARM: FAILED "
                            "(PreArm: estimator not ready: GNSS settling)")
    assert CommandResult(mi.MANIP_REACH, MAV.MAV_RESULT_ACCEPTED, 100).describe() == \
        "COMMAND_ACK for MAV_CMD_USER_1 (MANIP_REACH): ACCEPTED"


# ---------------------------------------------------------------------- judging a flight
def _hb(mode: int, armed: bool):
    flags = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, flags, mode,
                                         MAV.MAV_STATE_ACTIVE, 3)


def _current(seq: int, state: int, total: int = 3):
    return MAV.MAVLink_mission_current_message(seq, total, state, 1)


def _reached(seq: int):
    return MAV.MAVLink_mission_item_reached_message(seq)


def _text(text: str, severity: int = MAV.MAV_SEVERITY_WARNING):
    return MAV.MAVLink_statustext_message(severity, text.encode(), 0, 0)


def _plan(tmp_path: Path, land: bool = True) -> FlightPlan:
    rows = [TAKEOFF, [16, 3, 0, 0, 0, 0, 47.39776, 8.5455675, 5]]
    if land:
        rows.append([21, 3, 0, 0, 0, 0, 0, 0, 0])
    return load_plan(wpl(tmp_path, rows))


def feed(follower: MissionFollower, *msgs) -> list[str]:
    lines: list[str] = []
    for m in msgs:
        lines += follower.feed(m)
    return lines


ACTIVE, COMPLETE = MAV.MISSION_STATE_ACTIVE, MAV.MISSION_STATE_COMPLETE


def test_a_mission_that_lands_is_done_when_complete_and_disarmed(tmp_path):
    f = MissionFollower(_plan(tmp_path))
    lines = feed(f, _hb(GUIDED, True), _hb(AUTO, True), _current(1, ACTIVE), _reached(1), _current(2, ACTIVE),
                 _reached(2), _current(3, ACTIVE), _reached(3), _current(3, COMPLETE))
    assert f.complete and not f.done  # still armed on the ground
    feed(f, _hb(AUTO, False))
    assert f.done and f.failure is None and f.reached == [1, 2, 3]
    assert "item 2/3: NAV_WAYPOINT" in lines and "reached item 3 (NAV_LAND)" in lines and "mission COMPLETE" in lines


def test_leaving_auto_before_the_end_fails_with_the_vehicles_reason(tmp_path):
    f = MissionFollower(_plan(tmp_path))
    feed(f, _hb(GUIDED, True), _hb(AUTO, True), _current(2, ACTIVE), _text("EKF failsafe: LAND"), _hb(9, True))
    assert f.failure == "the vehicle left AUTO for LAND at item 2 (the vehicle said: EKF failsafe: LAND)"
    assert not f.done


def test_a_stale_heartbeat_or_a_stale_complete_is_not_taken_for_the_flight(tmp_path):
    f = MissionFollower(_plan(tmp_path))
    feed(f, _hb(GUIDED, True), _current(3, COMPLETE))  # from before AUTO and before the mission started
    assert f.failure is None and not f.complete
    feed(f, _hb(AUTO, True), _current(1, ACTIVE))
    assert not f.done and f.failure is None


def test_disarming_before_the_end_is_early(tmp_path):
    f = MissionFollower(_plan(tmp_path))
    feed(f, _hb(AUTO, True), _current(2, ACTIVE), _hb(AUTO, False))
    assert f.disarmed_early and not f.done


def test_a_vehicle_without_mission_state_completes_at_the_last_nav_item(tmp_path):
    f = MissionFollower(_plan(tmp_path))
    unknown = MAV.MISSION_STATE_UNKNOWN
    feed(f, _hb(AUTO, True), _current(1, unknown), _reached(1), _reached(2))
    assert not f.complete
    feed(f, _reached(3), _hb(AUTO, False))
    assert f.done


def test_a_mission_without_a_landing_is_done_in_the_air(tmp_path):
    f = MissionFollower(_plan(tmp_path, land=False))
    feed(f, _hb(AUTO, True), _current(1, ACTIVE), _reached(1), _reached(2), _current(2, COMPLETE))
    assert f.done and f.armed
    assert not MissionFollower(_plan(tmp_path, land=False)).done
