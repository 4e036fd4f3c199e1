"""SIMSTATE (ArduPilot's SITL message) on request over MAVLink: the simulator's truth, beside the estimate."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.geometry import quat_to_euler
from tests.sitl.test_mavlink_flight import guided_hover, vehicle

pytestmark = pytest.mark.sitl
MAV = mavlink


def test_simstate_streams_on_request_and_matches_the_truth_and_the_estimate(tmp_path):
    with vehicle(tmp_path) as gcs:
        guided_hover(gcs, 4.0)
        gcs.set_interval(MAV.MAVLINK_MSG_ID_SIMSTATE, 20.0)
        gcs.wait("SIMSTATE", sim_s=1.0)
        gcs.run_for(1.0)
        n = sum(1 for t, m in gcs.msgs if m.get_type() == "SIMSTATE" and t > gcs.sim.t_us - 1_000_000)
        assert 18 <= n <= 22  # 20 Hz
        s = gcs.last("SIMSTATE")
        truth = gcs.sim.physics.truth()
        roll, pitch, yaw = quat_to_euler(truth.att_q)
        assert (s.roll, s.pitch) == (pytest.approx(roll, abs=0.01), pytest.approx(pitch, abs=0.01))
        assert math.remainder(s.yaw - yaw, 2 * math.pi) == pytest.approx(0.0, abs=0.01)
        assert s.zacc == pytest.approx(-9.81, abs=0.5)  # hovering: the accelerometer reads -g along body z
        g = gcs.last("GLOBAL_POSITION_INT")  # the estimate: within a few cm of the truth with RTK
        assert abs(s.lat - g.lat) < 20 and abs(s.lng - g.lon) < 30  # 1e-7 deg: 20 ≈ 2.2 cm of latitude
