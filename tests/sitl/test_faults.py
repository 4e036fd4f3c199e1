"""Lost and corrupt state estimates in flight: the FCU reacts, reports and keeps control."""

import math

import pytest

from fcu.copter import CommandError
from fcu.modes.land import LandMode
from fcu.trajectory import Waypoint
from sitl.runner import SimConfig, Simulation

pytestmark = pytest.mark.sitl


@pytest.fixture
def hovering():
    sim = Simulation(SimConfig(sensors=True, seed=4))
    c = sim.fcu
    sim.run_until(lambda: c.health().arm_ready, 10.0)
    c.arm()
    c.takeoff(5.0)
    sim.run_until(lambda: c.flying and c.guided.done(sim.t_us), 30.0)
    sim.run_for(1.0)
    yield sim
    sim.close()


def test_imu_loss_in_flight_triggers_a_blind_descent_not_a_frozen_command(hovering):
    sim, c = hovering, hovering.fcu
    sim.hal.read_imu = lambda: None  # the IMU dies
    sim.run_for(0.3)
    assert any("EKF failsafe" in t for _, t in c.statustext)
    assert isinstance(c.mode, LandMode)
    weight = (c.psc.mass + c.payload_kg) * 9.80665
    assert c.act_sp.thrust_n == pytest.approx(c.sup.fs_ekf_thrust * weight)
    assert c.act_sp.torque_frd_nm == (0.0, 0.0, 0.0)
    sim.run_until(lambda: not c.armed, c.sup.fs_ekf_time + 2.0)
    assert any("blind descent ended" in t for _, t in c.statustext)
    assert sim.physics.truth().pos_ned_m[2] > -sim.physics.rest_height_m - 0.3  # it came down
    assert {n: st.last_error for n, st in c.scheduler.stats().items() if st.errors} == {}


def test_nan_in_the_rate_estimate_is_counted_and_does_not_drop_the_vehicle(hovering):
    sim, c = hovering, hovering.fcu
    real = c.estimator.update
    t_end = sim.t_us + 100_000

    def corrupt(inputs):
        est = real(inputs)
        return est._replace(rate_frd_rad_s=(0.0, math.nan, 0.0)) if inputs.t_us < t_end else est

    c.estimator.update = corrupt
    z0 = sim.physics.truth().pos_ned_m[2]
    worst = [0.0]
    sim.observers.append(lambda s: worst.__setitem__(0, max(worst[0], abs(s.physics.truth().pos_ned_m[2] - z0))))
    sim.run_for(2.0)
    assert c.ahrs.nonfinite_estimates >= 30  # 0.1 s of 400 Hz ticks, each counted
    assert worst[0] < 0.05
    assert all(math.isfinite(v) for v in c.est.rate_frd_rad_s)


def test_bad_guided_commands_are_refused_with_reasons(hovering):
    c = hovering.fcu
    here = c.ref.pos_ned_m
    for speed in (-1.0, 0.0, math.nan):
        with pytest.raises(CommandError, match="speed"):
            c.fly_waypoints([Waypoint(here)], speed)
    with pytest.raises(CommandError, match="non-finite"):
        c.fly_waypoints([Waypoint((math.nan, 0.0, -5.0))])
    with pytest.raises(CommandError, match="no waypoints"):
        c.fly_waypoints([])
    assert c.flying and c.armed


def _gnss_loss_flight(action: int) -> tuple[Simulation, dict]:
    """Fly east at 3 m/s in GUIDED, cut the GNSS receiver (SIM_GPS1_ENABLE 0) 2 s into the leg."""
    sim = Simulation(SimConfig(sensors=True, seed=8))
    c = sim.fcu
    c.params.set("FS_EKF_ACTION", action)
    sim.run_until(lambda: c.health().arm_ready, 20.0)
    c.arm()
    c.takeoff(5.0)
    sim.run_until(lambda: c.flying and c.guided.done(sim.t_us), 30.0)
    start = sim.physics.truth().pos_ned_m
    c.fly_waypoints([Waypoint((start[0], start[1] + 40.0, start[2]))], 3.0)
    sim.run_for(2.0)
    cut = sim.physics.truth().pos_ned_m
    c.params.set("SIM_GPS1_ENABLE", 0)
    worst = [0.0]
    sim.observers.append(lambda s: worst.__setitem__(0, max(worst[0], math.dist(s.physics.truth().pos_ned_m[:2],
                                                                                 cut[:2]))))
    return sim, {"cut": cut, "worst": worst}


def test_gnss_loss_in_flight_lands_level_without_a_fly_away():
    sim, info = _gnss_loss_flight(action=1)
    c = sim.fcu
    try:
        sim.run_until(lambda: isinstance(c.mode, LandMode), 3.0)  # the flags drop 1 s after the last fix
        texts = [t for _, t in c.statustext]
        assert "EKF failsafe: position lost" in texts and "Failsafe: LAND" in texts
        assert not c.position_ok
        sim.run_until(lambda: not c.armed, 14.0)  # 5 m at LAND_SPEED 0.5 m/s, then the land detector's 1 s
        truth = sim.physics.truth()
        assert truth.pos_ned_m[2] > -sim.physics.rest_height_m - 0.2  # on the ground
        # It was doing 3 m/s east when the fixes stopped: 3 m before the loss is declared (1 s), about as far
        # again braking on its dead-reckoned velocity, then down; without the failsafe it chased the leg's
        # end on a frozen position and was 1 km away a minute later (measured: 7.3 m here).
        assert info["worst"][0] < 10.0
        assert {n: st.last_error for n, st in c.scheduler.stats().items() if st.errors} == {}
    finally:
        sim.close()


def test_gnss_loss_with_fs_ekf_action_0_only_reports_and_position_modes_are_refused():
    sim, _ = _gnss_loss_flight(action=0)
    c = sim.fcu
    try:
        sim.run_until(lambda: "EKF failsafe: position lost" in [t for _, t in c.statustext], 3.0)
        assert c.modes.number == 4  # still GUIDED: report only, as the user asked
        with pytest.raises(CommandError):
            c.set_mode(5)  # LOITER needs a position
        c.set_mode(9)  # LAND needs none
        assert isinstance(c.mode, LandMode)
        c.params.set("SIM_GPS1_ENABLE", 1)
        sim.run_until(lambda: "EKF failsafe cleared: position back" in [t for _, t in c.statustext], 10.0)
        assert c.position_ok
    finally:
        sim.close()
