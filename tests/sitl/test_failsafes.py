"""The GCS, battery and geofence failsafes in SITL: the fault set as a ground station sets it (PARAM_SET over
a real TCP socket, or the registry a PARAM_SET writes), the mode change, the STATUSTEXT and the landing.

The vehicle is served in the test's thread at full speed (tests/sitl/test_mavlink_flight.py's ``vehicle``),
so every deadline is in simulated time.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.sitl.test_mavlink_flight import GUIDED, LAND, RTL, Gcs, geo_of, guided_hover, vehicle

pytestmark = pytest.mark.sitl
MAV = mavlink


def _heartbeats(gcs: Gcs, state: dict) -> None:
    """Send the ground station's HEARTBEAT at 1 Hz of simulated time while ``state["on"]``."""
    def tick(now_us: int) -> None:
        if state["on"] and now_us >= state["next"]:
            state["next"] = now_us + 1_000_000
            gcs.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    gcs.every_tick.append(tick)


def _dist_from_home(gcs: Gcs) -> float:
    m = gcs.last("LOCAL_POSITION_NED")
    h = gcs.sim.fcu.home_ned_m
    return math.hypot(m.x - h[0], m.y - h[1])


def test_gcs_heartbeat_loss_returns_home_and_lands_within_the_timeout(tmp_path):
    with vehicle(tmp_path) as gcs:
        hb = {"on": True, "next": 0}
        _heartbeats(gcs, hb)
        gcs.set_param("FS_GCS_ENABLE", 1)
        gcs.set_param("FS_GCS_TIMEOUT", 3)
        guided_hover(gcs, 5.0)
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, 0xDF8, 20.0, 0.0, -5.0,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
        gcs.run_for(8.0)
        assert _dist_from_home(gcs) > 15.0
        hb["on"] = False
        silent_from = hb["next"] - 1_000_000  # the last heartbeat sent
        rtl = gcs.wait("HEARTBEAT", lambda m: m.custom_mode == RTL, 6.0, "RTL after the heartbeats stop")
        reaction_s = (gcs.msgs[-1][0] - silent_from) / 1e6
        assert reaction_s <= 3.0 + 1.0, reaction_s  # FS_GCS_TIMEOUT + 1 s
        assert rtl is not None and any("GCS failsafe: no heartbeat for 3 s" in t for t in gcs.texts())
        gcs.wait("HEARTBEAT", lambda m: not m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, 60.0, "landed, disarmed")
        assert _dist_from_home(gcs) < 1.0  # it came home


def test_battery_low_then_critical_returns_then_lands_and_a_low_battery_refuses_to_arm(tmp_path):
    with vehicle(tmp_path) as gcs:
        c = gcs.sim.fcu
        assert (c.params.get("BATT_LOW_VOLT"), c.params.get("BATT_FS_LOW_ACT")) == (44.4, 2)  # the SITL defaults
        gcs.set_param("BATT_LOW_TIMER", 2)
        guided_hover(gcs, 5.0)
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, 0xDF8, 15.0, 0.0, -5.0,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
        gcs.run_for(6.0)
        gcs.set_param("SIM_BATT_VOLTAGE", 44.0)  # the open-circuit voltage drops below BATT_LOW_VOLT
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == RTL, 5.0, "RTL on low battery")
        assert any("Battery failsafe: low" in t for t in gcs.texts())
        gcs.set_param("SIM_BATT_VOLTAGE", 41.5)  # below BATT_CRT_VOLT
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == LAND, 5.0, "LAND on critical battery")
        assert any("Battery failsafe: critical" in t for t in gcs.texts())
        gcs.wait("HEARTBEAT", lambda m: not m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, 40.0, "landed, disarmed")
        # On the ground, still low: arming is refused with the reason, until the battery is reset.
        gcs.set_param("SIM_BATT_VOLTAGE", 52.8)
        gcs.set_mode(GUIDED)
        gcs.run_for(1.0)
        assert gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_FAILED
        assert any("PreArm: battery failsafe on" in t for t in gcs.texts())
        assert gcs.command(MAV.MAV_CMD_BATTERY_RESET, 1, 100) == MAV.MAV_RESULT_ACCEPTED
        assert gcs.command(MAV.MAV_CMD_BATTERY_RESET, 1, 50) == MAV.MAV_RESULT_DENIED  # only to full
        assert gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED


def test_fence_breach_returns_inside_and_an_altitude_breach_is_capped(tmp_path):
    with vehicle(tmp_path) as gcs:
        gcs.set_param("FENCE_ENABLE", 1)
        gcs.set_param("FENCE_RADIUS", 30)
        gcs.set_param("FENCE_ALT_MAX", 12)
        guided_hover(gcs, 5.0)
        far = []
        gcs.every_tick.append(lambda now: far.append(_dist_from_home(gcs)) if gcs.msgs else None)
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, 0xDF8, 60.0, 0.0, -5.0,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == RTL, 40.0, "RTL at the fence")
        assert any("Fence breach:" in t and "from home > 30 m" in t for t in gcs.texts())
        gcs.wait("HEARTBEAT", lambda m: not m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, 80.0, "landed, disarmed")
        assert max(far) < 30.0 + 10.0  # overshoot at most 10 m
        assert _dist_from_home(gcs) < 1.0
        assert any("Fence breach cleared" in t for t in gcs.texts())
        # An altitude breach returns at the fence's height less its margin.
        gcs.set_mode(GUIDED)
        guided_hover(gcs, 5.0)
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, 0xDF8, 0.0, 0.0, -20.0,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == RTL, 20.0, "RTL at the altitude fence")
        assert any("Fence breach: altitude" in t and "> 12 m" in t for t in gcs.texts())
        top = []
        gcs.every_tick.append(lambda now: top.append(-gcs.last("LOCAL_POSITION_NED").z))
        gcs.wait("HEARTBEAT", lambda m: not m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, 80.0, "landed, disarmed")
        assert max(top) < 12.0 + 3.0
        # Outside the fence (home moved 40 m north of the vehicle), arming is refused with the reason.
        lat, lon = geo_of(gcs, gcs.sim.fcu.home_ned_m[0] + 40.0, gcs.sim.fcu.home_ned_m[1])
        alt = gcs.sim.cfg.home.alt_amsl_m
        assert gcs.command(MAV.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat / 1e7, lon / 1e7, alt) == MAV.MAV_RESULT_ACCEPTED
        gcs.set_mode(GUIDED)
        assert gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_FAILED
        gcs.run_for(0.5)
        assert any("PreArm: outside the fence" in t for t in gcs.texts())


@pytest.mark.parametrize(("options", "mode_after"), [(0, RTL), (8, LAND)])
def test_a_failsafe_interrupts_a_landing_unless_fs_options_says_continue(options: int, mode_after: int):
    from fcu.copter import Copter
    from sitl.runner import SimConfig, Simulation
    from sitl.server import sitl_defaults

    sim = Simulation(SimConfig(seed=3), copter_factory=lambda hal: Copter(hal, defaults=sitl_defaults(hal, "rtk")))
    c = sim.fcu
    try:
        c.params.set("FS_OPTIONS", options)
        c.params.set("BATT_LOW_TIMER", 1)
        sim.run_until(lambda: c.prearm_check()[0], 40.0)
        c.arm()
        c.takeoff(8.0)
        sim.run_until(lambda: c.flying and c.guided.done(sim.t_us), 30.0)
        c.set_mode(LAND)
        sim.run_for(1.0)
        c.params.set("SIM_BATT_VOLTAGE", 44.0)
        sim.run_until(lambda: any("Battery failsafe: low" in t for _, t in c.statustext), 5.0)
        sim.run_for(0.2)
        assert c.modes.number == mode_after and c.armed
        if options:
            assert any("continuing the landing" in t for _, t in c.statustext)
    finally:
        sim.close()
