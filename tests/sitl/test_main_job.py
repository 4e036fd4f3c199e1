"""The README's main job, end to end: the delivery mission through the quadarm command."""

import json

import pytest

from gcs_tools.cli import main

pytestmark = pytest.mark.sitl


def test_delivery_mission_main_job(tmp_path, capsys):
    out = tmp_path / "delivery"
    assert main(["delivery", "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    result = json.loads(printed[-2])
    assert result["landed_and_disarmed"] and result["package"]["released"]
    assert not any("internal error" in t for t in result["statustext"]), result["statustext"]
    assert result["estimator"] == "eskf"
    # the package lies on the ground at the destination: path 1 ends 7 m east, 2 m north of home
    east, north, up = result["package"]["position_enu_m"]
    assert abs(east - 7.0) < 0.3 and abs(north - 2.0) < 0.3 and up < 0.1
    assert max(result["rms_m"].values()) < 0.05
    for name in ("summary.md", "flight_log.csv", "delivery_path.png", "delivery_error.png"):
        assert (out / name).stat().st_size > 0
    log = (out / "flight_log.csv").read_text()
    assert "FMT,PSC" in log and "FMT,ARM" in log and "\nARM," in log
