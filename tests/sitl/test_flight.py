"""SITL: the PyBullet vehicle (DIRECT) flown by the FCU through its command interface."""

import math

import pytest

from bench.common import DELIVERY_PATH_1
from fcu.copter import CommandError
from sitl.physics import PhysicsConfig
from sitl.runner import SimConfig, Simulation
from sitl.scenarios import DeliveryConfig, fly_path

pytestmark = pytest.mark.sitl


@pytest.fixture
def sim():
    s = Simulation(SimConfig(physics=PhysicsConfig(payload=True), sensors=True, seed=3))
    yield s
    s.close()


def test_vehicle_rests_on_its_gear_and_pybullet_damping_is_off(sim):
    import pybullet as pb

    sim.run_for(1.0)
    z = sim.physics.truth().pos_ned_m[2]
    assert z == pytest.approx(-sim.physics.rest_height_m, abs=0.01)
    info = pb.getDynamicsInfo(sim.physics.body, -1, physicsClientId=sim.physics.client)
    assert info[0] == pytest.approx(6.3)
    assert sim.physics.total_mass_kg() == pytest.approx(8.732)


@pytest.mark.parametrize(("preset", "hold_m"), [(0, 0.05), (1, 0.10)])
def test_take_off_hover_land_disarm(sim, preset: int, hold_m: float):
    """Both presets: "ideal" holds the hover within 5 cm as it always has, "realistic" (the default) within 10."""
    c = sim.fcu
    c.params.set("SIM_PRESET", preset)
    sim.run_until(lambda: c.health().arm_ready, 10.0)
    c.arm()
    assert c.armed
    c.takeoff(5.0)
    sim.run_until(lambda: c.flying and c.guided.done(sim.t_us), 30.0)
    target = c.ref.pos_ned_m
    assert target[2] == pytest.approx(-sim.physics.rest_height_m - 5.0, abs=0.05)
    worst = [0.0]

    def watch(s):
        worst[0] = max(worst[0], math.dist(s.physics.truth().pos_ned_m, target))

    sim.observers.append(watch)
    sim.run_for(10.0)
    sim.observers.remove(watch)
    assert worst[0] < hold_m, worst[0]
    assert not sim.physics.collisions_enabled  # culled 5 m up: nothing to touch
    c.land()
    assert sim.run_until(lambda: not c.armed, 30.0)
    assert sim.physics.truth().pos_ned_m[2] == pytest.approx(-sim.physics.rest_height_m, abs=0.02)
    assert sim.physics.collisions_enabled  # back on for the landing: it stands on its gear
    assert any("Landed" in text for _, text in c.statustext)
    assert {name: st.errors for name, st in c.scheduler.stats().items() if st.errors} == {}
    sim.run_for(1.0)
    assert max(sim.physics.omega) < 5.0  # rotors spun down after disarm (0.05 s lag)
    assert sim.hal.motor_pwm == (1000,) * 4


def test_commands_refused_with_reasons(sim):
    c = sim.fcu
    with pytest.raises(CommandError, match="not armed"):
        c.takeoff(5.0)
    sim.run_until(lambda: c.health().arm_ready, 10.0)
    c.arm()
    with pytest.raises(CommandError, match="within"):
        c.takeoff(float("nan"))
    with pytest.raises(CommandError, match="not available"):
        c.set_mode(99)
    # Armed on the ground without take-off: auto-disarm after DISARM_DELAY.
    c.params.set("DISARM_DELAY", 2)
    sim.run_for(2.5)
    assert not c.armed


def test_delivery_path_regression():
    """Tracking with the package on truth state stays well inside the paper's figures."""
    rec, s = fly_path(DeliveryConfig(DELIVERY_PATH_1, speed_m_s=1.0, payload=True, sensors=False, estimator="truth"))
    rms = rec.rms()
    s.close()
    assert rms["x"] < 0.005 and rms["y"] < 0.005 and rms["z"] < 0.004, rms
    assert max(rec.max_abs().values()) < 0.03
    assert sum(rec.scored) > 20 * 400  # the path really was flown
    assert {n: st.last_error for n, st in s.fcu.scheduler.stats().items() if st.errors} == {}


def test_speedup_paces_simulated_time_against_the_wall_clock():
    import time

    s = Simulation(SimConfig(sensors=False, speedup=2.0))
    try:
        t0 = time.perf_counter()
        s.run_for(0.6)
        assert time.perf_counter() - t0 >= 0.25  # 0.6 s at 2x takes 0.3 s of wall time, never less
    finally:
        s.close()


def test_same_seed_same_flight_other_seed_other_noise():
    def fly(seed):
        s = Simulation(SimConfig(sensors=True, seed=seed))
        try:
            c = s.fcu
            s.run_until(lambda: c.health().arm_ready, 10.0)
            c.arm()
            c.takeoff(2.0)
            s.run_for(4.0)
            return s.physics.truth().pos_ned_m, c.est.pos_ned_m
        finally:
            s.close()

    a, b, other = fly(5), fly(5), fly(6)
    assert a == b  # bit for bit
    assert a != other


def test_nav_land_away_from_the_last_waypoint_is_flown_to_first():
    from gcs_tools.mission import LocalMission, LocalWaypoint
    from sitl.scenarios import fly_mission

    mission = LocalMission((0.0, 0.0, 0.0), 2.0, (LocalWaypoint((0.0, 0.0, -2.0), 1.0, 0.0),
                                                  LocalWaypoint((4.0, 0.0, 0.0), 1.0, 0.0)), land=True)
    _rec, s = fly_mission(mission, DeliveryConfig(((0.0, 0.0, 0.0),), sensors=False, estimator="truth"))
    try:
        n, e, _ = s.physics.truth().pos_ned_m
        assert n == pytest.approx(4.0, abs=0.1) and e == pytest.approx(0.0, abs=0.1)
        assert not s.fcu.armed
    finally:
        s.close()


def test_prearm_refuses_inverted_pwm_range(sim):
    c = sim.fcu
    sim.run_until(lambda: c.health().arm_ready, 10.0)
    c.params.set("MOT_PWM_MIN", 2100)
    with pytest.raises(CommandError, match="MOT_PWM_MIN"):
        c.arm()
