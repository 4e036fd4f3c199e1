"""The README's main job, end to end: `quadarm delivery` flies the delivery mission through a real MAVLink socket.

The vehicle is `quadarm sitl` in its own process; the verdict must come from where the package body rests in
the simulator, so the test works the drop point out of the mission file itself and checks the tlog with
pymavlink.
"""

import json
import math
import os

import pytest
from pymavlink import mavwp

from fcu.geo import GeoPoint, geo_to_ned
from gcs_tools.cli import main
from gcs_tools.delivery import DEFAULT_MISSION

pytestmark = pytest.mark.sitl


def _drop_point_ne() -> tuple[float, float]:
    """North, east (m from home) of the NAV item before the last DO_GRIPPER release of the default mission."""
    wp = mavwp.MAVWPLoader()
    wp.load(str(DEFAULT_MISSION))
    items = [wp.wp(i) for i in range(wp.count())]
    home = GeoPoint(items[0].x, items[0].y, items[0].z)
    last_nav = None
    drop = None
    for it in items[1:]:
        if it.command == 211 and it.param2 == 0:
            drop = last_nav
        elif it.command in (16, 21, 22) and (it.x, it.y) != (0, 0):
            last_nav = geo_to_ned(home, it.x, it.y, home.alt_amsl_m)[:2]
    assert drop is not None
    return drop


def _run(capsys, *args: str) -> tuple[int, dict]:
    code = main(["delivery", *args])
    out = capsys.readouterr().out.splitlines()
    summary = next(json.loads(line) for line in reversed(out) if line.startswith("{"))
    return code, summary


def test_the_main_job_picks_the_package_up_delivers_it_and_lands(tmp_path, capsys):
    out = tmp_path / "delivery"
    code, s = _run(capsys, "--out", str(out))
    assert code == 0, s["verdict"]
    assert s["delivered"] and s["landed_and_disarmed"] and s["flight_error"] is None
    # the package: grasped once from the ground, released once, resting on the ground at the drop point
    v = s["verdict"]
    assert v["grasps"] == 1 and v["releases"] == 1 and not v["package_held"]
    east, north, up = v["package_rest_enu_m"]
    dn, de = _drop_point_ne()
    assert math.hypot(north - dn, east - de) <= 0.5 and up < 0.1
    # every NAV item of the mission reached, the final landing included
    wp = mavwp.MAVWPLoader()
    wp.load(str(DEFAULT_MISSION))
    nav = [i for i in range(1, wp.count()) if wp.wp(i).command in (16, 21, 22)]
    assert s["reached"] == nav
    texts = [t for _, t in s["statustext"]]
    assert "Gripper Grabbed" in texts and "Gripper Released" in texts
    assert not any("internal error" in t or "handler" in t for t in texts), texts
    assert 0.0 < s["tracking"]["rms_3d_m"] < 0.2 and s["energy_wh"] > 0 and s["flight_time_s"] > 20
    for name in ("summary.md", "summary.json", "flight.tlog", "fcu_log.csv", "truth.csv", "path_3d.png",
                 "path_top.png", "altitude.png", "attitude.png", "motors.png", "arm_joints.png"):
        assert (out / name).stat().st_size > 0, name
    assert "FMT,PSC" in (out / "fcu_log.csv").read_text()
    # the tlog is one pymavlink reads back: the vehicle's heartbeats and its reports of the items reached
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(out / "flight.tlog"))
    seen = {}
    while (m := log.recv_match()) is not None:
        seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
    log.close()
    assert seen.get("HEARTBEAT", 0) > 20 and seen.get("MISSION_ITEM_REACHED", 0) >= len(nav)


@pytest.mark.parametrize("build", ["--rigid", "--no-payload"])
def test_a_build_without_a_package_never_reports_a_delivery(tmp_path, capsys, build):
    code, s = _run(capsys, "--out", str(tmp_path / "d"), build)
    assert code == 1
    assert not s["delivered"] and "no package" in s["verdict"]["reason"]
    assert s["landed_and_disarmed"]  # it flew the mission and came back all the same
