"""Every shipped mission flown by `quadarm fly` against `quadarm sitl` in its own process, over TCP.

The vehicle records its truth (`--record`): the tests judge where it went and where the package is from
that, never from what the vehicle says.
"""

import csv
import json
import math
import socket
from pathlib import Path

import pytest

from fcu.geo import GeoPoint, geo_to_ned
from gcs_tools.cli import main
from gcs_tools.delivery import DeliveryOptions, free_port, vehicle_process
from gcs_tools.mission import load_plan

pytestmark = pytest.mark.sitl
MISSIONS = Path(__file__).resolve().parents[2] / "missions"
HOME = GeoPoint(47.3977240337, 8.5455674582, 488.0)



def fly(tmp_path: Path, mission: str, vehicle: str, package: str) -> tuple[int, dict, list[dict]]:
    """Fly ``mission`` with ``quadarm fly``; (exit code, sim.json, truth rows)."""
    record, tcp = tmp_path / "record", free_port(socket.SOCK_STREAM)
    opts = DeliveryOptions(vehicle=vehicle)
    with vehicle_process(opts, package, record, tmp_path / "storage", tcp, free_port(socket.SOCK_DGRAM)):
        code = main(["fly", str(MISSIONS / mission), "--connect", f"tcp:127.0.0.1:{tcp}", "--flight-time", "200"])
    with (record / "truth.csv").open() as f:
        rows = list(csv.DictReader(f))
    return code, json.loads((record / "sim.json").read_text()), rows


def test_survey_covers_its_passes_and_returns_home(tmp_path):
    code, _sim, rows = fly(tmp_path, "survey.waypoints", "rigid", "none")
    assert code == 0
    plan = load_plan(MISSIONS / "survey.waypoints")
    corners = [geo_to_ned(HOME, it.lat_deg, it.lon_deg, HOME.alt_amsl_m) for it in plan.items[1:]
               if it.command == 16]
    track = [(float(r["n_m"]), float(r["e_m"]), float(r["d_m"])) for r in rows]
    for n, e, _ in corners:  # flown through every corner of the lawnmower at 5 m
        assert min(math.hypot(p[0] - n, p[1] - e) + abs(-p[2] - 5.35) for p in track) < 0.3, (n, e)
    last = track[-1]
    assert math.hypot(last[0], last[1]) < 0.5 and last[2] > -0.4  # back on the ground at home (RTL)


def test_payload_place_sets_the_package_down_at_its_point(tmp_path):
    code, sim, _rows = fly(tmp_path, "payload_place.waypoints", "arm", "held")
    assert code == 0
    plan = load_plan(MISSIONS / "payload_place.waypoints")
    place = next(it for it in plan.items if it.command == 94)
    n, e, _ = geo_to_ned(HOME, place.lat_deg, place.lon_deg, HOME.alt_amsl_m)
    pkg = sim["package"]
    east, north, up = pkg["rest_enu_m"]
    assert not pkg["held"] and pkg["releases"] == 1
    assert math.hypot(north - n, east - e) < 0.3 and up < 0.1


def test_the_plan_file_of_the_delivery_flies_as_its_waypoints_twin(tmp_path):
    code, sim, _rows = fly(tmp_path, "delivery.plan", "arm", "3.0,5.35")
    assert code == 0
    pkg = sim["package"]
    assert pkg["grasps"] == 1 and pkg["releases"] == 1 and not pkg["held"]
    east, north, up = pkg["rest_enu_m"]
    assert math.hypot(north - -3.0, east - 8.0) < 0.5 and up < 0.1  # the drop point, 3 m S and 8 m E of home
