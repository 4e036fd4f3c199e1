"""The simulator's SIM_* parameters: registered with the vehicle's, effective at once in flight, scheduled.

Each fault is set through the vehicle's parameter registry (what a PARAM_SET does) while the real
PyBullet vehicle hovers, and checked where it acts: the samples the FCU reads, the rotors' thrust,
the air, the battery.
"""

from __future__ import annotations

import math

import pytest

from fcu.copter import CommandError
from fcu.geometry import quat_rotate
from fcu.params import ParamError
from sitl.faults import FaultEvent
from sitl.physics import PhysicsConfig
from sitl.runner import SimConfig, Simulation
from sitl.sensors import isa_altitude_m

pytestmark = pytest.mark.sitl


@pytest.fixture(scope="module")
def hovering():
    sim = Simulation(SimConfig(seed=5))
    c = sim.fcu
    c.params.set("SIM_PRESET", 0)  # the fault mechanisms measured exactly: no vibration or thrust realism on top
    sim.run_until(lambda: c.health().arm_ready, 20.0)
    c.arm()
    c.takeoff(4.0)
    sim.run_until(lambda: c.flying and c.guided.done(sim.t_us), 30.0)
    sim.run_for(1.0)
    yield sim
    sim.close()


def test_sim_parameters_are_listed_with_the_vehicles_and_answer_to_older_spellings(hovering):
    names = hovering.fcu.params.names()
    for n in ("SIM_WIND_SPD", "SIM_WIND_TURB", "SIM_GPS1_ENABLE", "SIM_GPS1_GLTCH_X", "SIM_ENGINE_MUL",
              "SIM_ACC1_BIAS_X", "SIM_GYR1_BIAS_Z", "SIM_BARO_DRIFT", "SIM_MAG1_OFS_X", "SIM_BATT_VOLTAGE",
              "SIM_BATT_CAP_AH", "SIM_SPEEDUP", "SIM_GYR_RND"):
        assert n in names
    reg = hovering.fcu.params
    for old, new in (("SIM_GPS_GLITCH_X", "SIM_GPS1_GLTCH_X"), ("SIM_GPS_NUMSATS", "SIM_GPS1_NUMSATS"),
                     ("SIM_GPS_HZ", "SIM_GPS1_HZ"), ("SIM_GPS_ENABLE", "SIM_GPS1_ENABLE")):
        assert old in reg and old not in names and reg.canonical(old) == new


def _spy(faults, kind: str) -> list:
    """Record (sample from the sensor model, sample the FCU got) of one sensor's fault stage."""
    real = getattr(faults, kind)
    seen: list = []

    def spy(sample):
        out = real(sample)
        seen.append((sample, out))
        return out

    setattr(faults, kind, spy)
    return seen


def test_a_gps_glitch_in_degrees_moves_the_fix_by_its_metres_and_disable_cuts_it(hovering):
    sim, reg = hovering, hovering.fcu.params
    faults = sim.hal.faults
    seen = _spy(faults, "gnss")
    reg.set("FS_EKF_ACTION", 0)  # keep hovering through the second without fixes (tests/sitl/test_faults.py lands)
    try:
        reg.set("SIM_GPS_GLITCH_X", 1e-4)  # the older spelling: 1e-4 deg of latitude ≈ 11.1 m north
        reg.set("SIM_GPS1_GLTCH_Z", 2.0)  # 2 m up
        sim.run_until(lambda: any(raw is not None for raw, _ in seen), 1.0)
        raw, got = next((r, g) for r, g in seen if r is not None)
        assert got.pos_ned_m[0] - raw.pos_ned_m[0] == pytest.approx(math.radians(1e-4) * 6_378_137.0)
        assert got.pos_ned_m[2] - raw.pos_ned_m[2] == pytest.approx(-2.0)
        reg.set("SIM_GPS1_GLTCH_X", 0.0)
        reg.set("SIM_GPS1_GLTCH_Z", 0.0)
        reg.set("SIM_GPS_DISABLE", 1)
        seen.clear()
        sim.run_for(1.0)
        assert sum(raw is not None for raw, _ in seen) >= 9 and all(got is None for _, got in seen)
    finally:
        del faults.gnss  # the spy was an instance attribute over the method
        reg.set("SIM_GPS_DISABLE", 0)
        reg.set("SIM_GPS1_GLTCH_X", 0.0)
        reg.set("SIM_GPS1_GLTCH_Z", 0.0)
        sim.run_for(3.0)  # the estimator takes the fixes back
        reg.set("FS_EKF_ACTION", 1)


def test_imu_bias_and_failure_reach_the_fcu_and_the_estimator_failsafe_is_not_needed_for_a_bias(hovering):
    sim, reg, hal = hovering, hovering.fcu.params, hovering.hal
    real = hal.sensors.imu
    raw = []
    hal.sensors.imu = lambda truth, dt: raw.append(real(truth, dt)) or raw[-1]
    try:
        reg.set("SIM_ACC1_BIAS_X", 0.3)
        reg.set("SIM_GYR1_BIAS_Z", 0.01)
        s = hal.read_imu()
        assert s.accel_frd_m_s2[0] - raw[-1].accel_frd_m_s2[0] == pytest.approx(0.3)
        assert s.gyro_frd_rad_s[2] - raw[-1].gyro_frd_rad_s[2] == pytest.approx(0.01)
        reg.set("SIM_IMU1_FREEZE", 1)
        sim.step()
        frozen = hal.read_imu()
        assert frozen.gyro_frd_rad_s == s.gyro_frd_rad_s and frozen.t_us > s.t_us
        reg.set("SIM_IMU1_FREEZE", 0)
        reg.set("SIM_ACC_FAIL_MSK", 1)
        assert hal.read_imu() is None
    finally:
        hal.sensors.imu = real
        for n in ("SIM_ACC_FAIL_MSK", "SIM_IMU1_FREEZE", "SIM_ACC1_BIAS_X", "SIM_GYR1_BIAS_Z"):
            reg.set(n, 0)


@pytest.fixture
def on_the_ground():
    sim = Simulation(SimConfig(seed=6))  # its own: a baro offset stays, and would move the hover of the others
    sim.run_for(1.0)
    yield sim
    sim.close()


def test_baro_drift_accumulates_and_stays_and_the_compass_fails_or_freezes(on_the_ground):
    sim, reg, hal = on_the_ground, on_the_ground.fcu.params, on_the_ground.hal
    faults = hal.faults
    start = faults.baro_offset_m
    reg.set("SIM_BARO_DRIFT", 0.5)
    sim.run_for(2.0)
    reg.set("SIM_BARO_DRIFT", 0.0)
    assert faults.baro_offset_m - start == pytest.approx(1.0, abs=0.05)
    sim.run_for(0.5)
    assert faults.baro_offset_m - start == pytest.approx(1.0, abs=0.05)  # stays when cleared
    seen = _spy(faults, "baro")
    sim.run_until(lambda: any(raw is not None for raw, _ in seen), 1.0)
    del faults.baro
    raw, got = next((r, g) for r, g in seen if r is not None)
    assert isa_altitude_m(got.pressure_pa) - isa_altitude_m(raw.pressure_pa) == pytest.approx(
        faults.baro_offset_m, abs=1e-3)
    seen = _spy(faults, "mag")
    try:
        reg.set("SIM_MAG1_OFS_X", 100.0)  # mGauss
        sim.run_for(0.1)
        raw, got = next((r, g) for r, g in seen if r is not None)
        assert got.field_frd_gauss[0] - raw.field_frd_gauss[0] == pytest.approx(0.1)
        last = [g for _, g in seen if g is not None][-1]
        reg.set("SIM_MAG1_FAIL", 2)
        seen.clear()
        sim.run_for(0.2)
        frozen = [g for r, g in seen if r is not None]
        assert len(frozen) >= 5 and all(g.field_frd_gauss == last.field_frd_gauss for g in frozen)
        reg.set("SIM_MAG1_FAIL", 1)
        seen.clear()
        sim.run_for(0.2)
        assert sum(r is not None for r, _ in seen) >= 5 and all(g is None for _, g in seen)
    finally:
        del faults.mag
        for n in ("SIM_MAG1_FAIL", "SIM_MAG1_OFS_X"):
            reg.set(n, 0)


def test_a_weak_motor_is_flown_on_and_the_others_take_its_load(hovering):
    sim, reg, c = hovering, hovering.fcu.params, hovering.fcu
    z0 = sim.physics.truth().pos_ned_m[2]
    sim.run_for(1.0)
    before = list(sim.hal.motor_pwm)
    reg.set("SIM_ENGINE_FAIL", 0b0001)
    reg.set("SIM_ENGINE_MUL", 0.8)
    sim.run_for(4.0)
    f = sim.physics.rotor_thrust_n
    w = sim.physics.omega
    k = sim.physics.af.k_f
    assert f[0] == pytest.approx(0.8 * k * w[0] ** 2, rel=1e-9)  # motor 1 gives 80 % of its speed's thrust
    assert f[1] == pytest.approx(k * w[1] ** 2, rel=1e-9)
    assert sim.hal.motor_pwm[0] > before[0] + 10  # the controller asks more of the weak motor
    assert abs(sim.physics.truth().pos_ned_m[2] - z0) < 0.3 and c.armed
    reg.set("SIM_ENGINE_FAIL", 0)
    reg.set("SIM_ENGINE_MUL", 1.0)
    sim.run_for(2.0)


def test_steady_wind_makes_the_vehicle_lean_into_it_and_hold_its_place(hovering):
    sim, reg = hovering, hovering.fcu.params
    p0 = sim.physics.truth().pos_ned_m
    reg.set("SIM_WIND_DIR", 90.0)  # from the east
    reg.set("SIM_WIND_SPD", 6.0)
    sim.run_for(8.0)
    we, wn, _ = sim.physics.wind_enu_m_s
    assert (round(wn, 6), we) == (0.0, -6.0)
    truth = sim.physics.truth()
    assert math.hypot(truth.pos_ned_m[0] - p0[0], truth.pos_ned_m[1] - p0[1]) < 0.5
    # Leaning into a wind from the east: the drag pushes west, so the thrust (along body −z) leans east and
    # the body's down axis points a little west.
    _, east_of_down, _ = quat_rotate(truth.att_q, (0.0, 0.0, 1.0))
    assert east_of_down < -0.02
    reg.set("SIM_WIND_SPD", 0.0)
    sim.run_for(4.0)


def test_battery_voltage_set_low_in_flight_is_what_the_fcu_reads(hovering):
    sim, reg, c = hovering, hovering.fcu.params, hovering.fcu
    sim.run_for(0.5)
    v0 = c.battery.voltage_v
    reg.set("SIM_BATT_VOLTAGE", 44.0)  # from 52.8 V full: every open-circuit voltage × 44/52.8
    sim.run_for(0.5)
    assert c.battery.voltage_v == pytest.approx(v0 * 44.0 / 52.8, rel=0.02)
    reg.set("SIM_BATT_VOLTAGE", 52.8)


def test_a_fault_schedule_sets_parameters_and_starts_gusts_at_their_times(hovering):
    sim = hovering
    sim.fcu.params.set("SIM_WIND_DIR", 180.0)  # from the south
    t = sim.t_us * 1e-6
    with pytest.raises(ParamError, match="SIM_NOPE"):
        sim.add_faults([FaultEvent(t + 1.0, "SIM_NOPE", 1.0)])
    with pytest.raises(ValueError, match="gust"):
        sim.add_faults([FaultEvent(t + 1.0, "gust", (5.0, 0.0, 0.0))])
    with pytest.raises(ParamError, match="SIM_ENGINE_MUL: value 2 is outside"):
        sim.add_faults([FaultEvent(t + 1.0, "SIM_ENGINE_MUL", 2.0)])  # refused now, not mid-flight
    sim.add_faults([FaultEvent(t + 0.5, "SIM_WIND_SPD", 2.0), FaultEvent(t + 1.0, "gust", (4.0, 2.0, 0.0)),
                    FaultEvent(t + 3.5, "SIM_WIND_SPD", 0.0)])
    sim.run_for(0.49)
    assert sim.fcu.params.get("SIM_WIND_SPD") == 0.0
    sim.run_for(0.02)
    assert sim.fcu.params.get("SIM_WIND_SPD") == 2.0
    sim.run_for(1.5)  # the gust from the north at its peak (t + 2.0): 2 m/s steady from the south + 4 m/s
    wn = sim.physics.wind_enu_m_s[1]
    assert wn == pytest.approx(2.0 - 4.0, abs=0.05)
    sim.run_for(2.0)
    assert sim.fcu.params.get("SIM_WIND_SPD") == 0.0 and sim.physics.wind_enu_m_s == (0.0, 0.0, 0.0)
    assert [e.param for _, e in sim.schedule.applied][-3:] == ["SIM_WIND_SPD", "gust", "SIM_WIND_SPD"]


def test_too_few_satellites_or_a_poor_fix_refuse_arming_with_the_reason():
    """EKF3's pre-flight GPS checks: SIM_GPS1_NUMSATS 4 refuses with the count; back to 24, arming is allowed."""
    sim = Simulation(SimConfig(seed=6))
    try:
        c, reg = sim.fcu, sim.fcu.params
        sim.run_until(lambda: c.health().arm_ready, 20.0)
        reg.set("SIM_GPS1_NUMSATS", 4)
        sim.run_for(0.5)
        h = c.health()
        assert not h.arm_ready and h.reason == "GNSS: 4 sats, need 6", h.reason
        with pytest.raises(CommandError, match="GNSS: 4 sats, need 6"):
            c.arm()
        reg.set("SIM_GPS1_NUMSATS", 24)
        sim.run_until(lambda: c.health().arm_ready, 5.0)
        c.arm()
        assert c.armed
    finally:
        sim.close()


def test_a_thrust_loss_is_reported_and_arm_thrloss_act_stows_the_arm_and_releases_the_package():
    from sitl.scenarios import HELD_PACKAGE

    sim = Simulation(SimConfig(physics=PhysicsConfig(arm=True), seed=7, package=HELD_PACKAGE))
    try:
        c, reg = sim.fcu, sim.fcu.params
        reg.set("SIM_PRESET", 0)
        reg.set("ARM_THRLOSS_ACT", 2)
        c.grip(True)  # the package is in the gripper at power-on
        sim.run_until(lambda: c.health().arm_ready and c.arm_out is not None and c.arm_out.status.stowed, 30.0)
        c.arm()
        c.takeoff(4.0)
        sim.run_until(lambda: c.flying and c.guided.done(sim.t_us), 30.0)
        assert sim.arm_sim.holding
        reg.set("SIM_ENGINE_FAIL", 0b0001)
        reg.set("SIM_ENGINE_MUL", 0.45)
        sim.run_for(4.0)
        texts = [t for _, t in c.statustext]
        assert "Potential thrust loss (motor 1)" in texts, texts
        assert "Thrust loss: stowing the arm" in texts and "Thrust loss: releasing the package" in texts
        assert not sim.arm_sim.holding and c.payload_kg == 0.0  # released: the vehicle is 0.5 kg lighter
        assert c.flying and c.armed
    finally:
        sim.close()
