"""Mission files: parsing, checking, conversion to local NED, and clear errors."""

import json
from pathlib import Path

import pytest

from gcs_tools.mission import MissionError, load_mission

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
HOME = (47.3977240, 8.5455675, 488.0)


def wpl(tmp_path, rows, name="m.waypoints"):
    """Write a QGC WPL 110 file: home row, then (command, frame, p1..p4, lat, lon, alt) rows."""
    lines = ["QGC WPL 110", "\t".join(map(str, [0, 1, 0, 16, 0, 0, 0, 0, *HOME, 1]))]
    for k, (cmd, frame, p1, p2, p3, p4, lat, lon, alt) in enumerate(rows, start=1):
        lines.append("\t".join(map(str, [k, 0, frame, cmd, p1, p2, p3, p4, lat, lon, alt, 1])))
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_delivery_mission_file_converts_to_the_path():
    m = load_mission(MISSIONS / "delivery_path1.waypoints")
    assert m.takeoff_alt_m == pytest.approx(0.14) and m.land
    pts = [w.pos_ned_m for w in m.waypoints]
    # path 1 relative to its start (-2, -2): north = y + 2, east = x + 2, down = -z
    expect = [(0, 0, -0.14), (0, 0, -6), (2, 2, -6), (2, 4, -6), (2, 7, -0.14), (2, 7, 0)]
    for got, want in zip(pts, expect, strict=True):
        assert got == pytest.approx(want, abs=1e-5)
    assert all(w.speed_m_s == 1.0 for w in m.waypoints)
    assert m.waypoints[0].hold_s == 3.0 and m.waypoints[4].hold_s == 3.0


def test_plan_file_gives_the_same_mission(tmp_path):
    src = load_mission(MISSIONS / "delivery_path1.waypoints")
    from gcs_tools.mission import read_items

    home, items = read_items(MISSIONS / "delivery_path1.waypoints")
    plan = {"fileType": "Plan", "version": 1, "mission": {
        "plannedHomePosition": list(home), "items": [
            {"type": "SimpleItem", "command": it.command, "frame": it.frame, "autoContinue": True,
             "params": [*it.params, it.x, it.y, it.z]} for it in items]}}
    path = tmp_path / "m.plan"
    path.write_text(json.dumps(plan))
    assert load_mission(path) == src


@pytest.mark.parametrize(("rows", "match"), [
    ([(16, 3, 0, 0, 0, 0, HOME[0], HOME[1], 5)], "must start with NAV_TAKEOFF"),
    ([(22, 3, 0, 0, 0, 0, 0, 0, 5), (183, 3, 0, 0, 0, 0, 0, 0, 0)], "command 183 is not supported"),
    ([(22, 3, 0, 0, 0, 0, 0, 0, 5), (16, 3, 0, 0, 0, 0, 95.0, 8.5, 5)], "not a valid location"),
    ([(22, 3, 0, 0, 0, 0, 0, 0, 5), (21, 3, 0, 0, 0, 0, 0, 0, 0), (16, 3, 0, 0, 0, 0, 0, 0, 5)], "after NAV_LAND"),
    ([(22, 3, 0, 0, 0, 0, 0, 0, 5), (178, 3, 1, 99, -1, 0, 0, 0, 0)], "DO_CHANGE_SPEED speed 99"),
    ([(22, 3, 0, 0, 0, 0, 0, 0, 900)], "take-off altitude"),
    ([(22, 2, 0, 0, 0, 0, 0, 0, 5)], "frame 2 is not supported"),
    ([(22, 3, 0, 0, 0, 0, 0, 0, 5), (16, 3, -4, 0, 0, 0, 0, 0, 5)], "hold time"),
])
def test_bad_items_are_named(tmp_path, rows, match):
    with pytest.raises(MissionError, match=match) as err:
        load_mission(wpl(tmp_path, rows))
    assert "item" in str(err.value) or "NAV_TAKEOFF" in str(err.value)


def test_not_a_mission_file(tmp_path):
    bad = tmp_path / "x.waypoints"
    bad.write_text("hello\n")
    with pytest.raises(MissionError, match="not a valid QGC WPL 110"):
        load_mission(bad)
    with pytest.raises(MissionError, match="no such file"):
        load_mission(tmp_path / "missing.waypoints")
    plan = tmp_path / "x.plan"
    plan.write_text("{not json")
    with pytest.raises(MissionError, match=r"\.plan"):
        load_mission(plan)


def test_absolute_altitude_frame_is_relative_to_home(tmp_path):
    m = load_mission(wpl(tmp_path, [(22, 0, 0, 0, 0, 0, HOME[0], HOME[1], HOME[2] + 10.0)]))
    assert m.takeoff_alt_m == pytest.approx(10.0)


def test_cli_rejects_a_bad_mission_with_exit_code_2(tmp_path, capsys):
    from gcs_tools.cli import main

    path = wpl(tmp_path, [(16, 3, 0, 0, 0, 0, HOME[0], HOME[1], 5)])
    assert main(["delivery", "--mission", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "NAV_TAKEOFF" in capsys.readouterr().err


@pytest.mark.parametrize("item", [{"type": "SimpleItem", "params": [0] * 7},
                                  {"type": "SimpleItem", "command": 16, "params": ["x", 0, 0, 0, 0, 0, 0]},
                                  "not an object"])
def test_malformed_plan_items_are_named(tmp_path, item):
    plan = {"mission": {"plannedHomePosition": list(HOME), "items": [item]}}
    path = tmp_path / "m.plan"
    path.write_text(json.dumps(plan))
    with pytest.raises(MissionError, match="item 1"):
        load_mission(path)


def test_change_speed_no_change_and_unsupported_types(tmp_path):
    m = load_mission(wpl(tmp_path, [(22, 3, 0, 0, 0, 0, 0, 0, 5), (178, 3, 1, -1, -1, 0, 0, 0, 0),
                                    (16, 3, 0, 0, 0, 0, HOME[0], HOME[1], 5)]))
    assert m.waypoints[0].speed_m_s is None
    with pytest.raises(MissionError, match="climb or descent"):
        load_mission(wpl(tmp_path, [(22, 3, 0, 0, 0, 0, 0, 0, 5), (178, 3, 2, 1.0, -1, 0, 0, 0, 0)]))


def test_directory_is_not_a_mission(tmp_path):
    with pytest.raises(MissionError, match="no such file"):
        load_mission(tmp_path)
