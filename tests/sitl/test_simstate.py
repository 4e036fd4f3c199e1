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


def test_the_realistic_preset_shows_vibration_over_mavlink_and_thrust_follows_the_battery(tmp_path):
    with vehicle(tmp_path) as gcs:
        c = gcs.sim.fcu
        gcs.set_param("SIM_PRESET", 0)
        assert (c.params.get("SIM_VIB_ACC"), c.params.get("MOT_BAT_VOLT_MAX")) == (0.0, 0.0)
        gcs.set_param("SIM_PRESET", 1)  # back to the default, through the parameter as a ground station sets it
        assert (c.params.get("SIM_VIB_ACC"), c.params.get("SIM_MOT_VREF"), c.params.get("SIM_GND_EFFECT"),
                c.params.get("MOT_BAT_VOLT_MAX")) == (3.0, 52.5, 1, 52.5)
        guided_hover(gcs, 4.0)
        gcs.set_interval(MAV.MAVLINK_MSG_ID_VIBRATION, 5.0)
        gcs.run_for(3.0)
        v = gcs.last("VIBRATION")
        assert 1.0 < max(v.vibration_x, v.vibration_y, v.vibration_z) < 15.0  # "good" by ArduPilot's guide
        assert v.clipping_0 == 0
        z0 = gcs.sim.physics.truth().pos_ned_m[2]
        pwm0 = sum(gcs.sim.hal.motor_pwm) / 4
        gcs.set_param("SIM_BATT_VOLTAGE", 46.0)  # an older pack: lower voltage, less thrust per PWM
        gcs.run_for(5.0)
        assert sum(gcs.sim.hal.motor_pwm) / 4 > pwm0 + 15  # the compensation asks more to hold the height
        assert abs(gcs.sim.physics.truth().pos_ned_m[2] - z0) < 0.05
        assert gcs.sim.fcu._lift < 0.85  # (46/52.5)² ≈ 0.77 under load
        gcs.set_param("SIM_PRESET", 0)
        assert c.params.get("SIM_VIB_ACC") == 0.0


def test_quadarm_sitl_preset_option_sets_sim_preset_and_its_models(tmp_path):
    from sitl.server import SitlOptions, build_simulation

    sim = build_simulation(SitlOptions(vehicle="rigid", storage=tmp_path / "s", preset="realistic"))
    try:
        p = sim.fcu.params
        assert (p.get("SIM_PRESET"), p.get("SIM_VIB_ACC"), p.get("SIM_ROTOR_J")) == (1, 3.0, 0.0017)
    finally:
        sim.close()
    with pytest.raises(ValueError, match="preset 'kind' is not one of ideal, realistic"):
        build_simulation(SitlOptions(vehicle="rigid", storage=tmp_path / "t", preset="kind"))
