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


# ---------------------------------------------------------------------- the polygon fence (FENCE_TYPE 4)
FENCE = MAV.MAV_MISSION_TYPE_FENCE


def _fence_items(gcs: Gcs, corners_ne: list[tuple[float, float]]) -> list[tuple]:
    """An inclusion polygon through local points (m about the EKF origin), as MISSION_ITEM_INT fields
    (seq, frame, command, param1..4, x, y, z) in QGroundControl's frame for fence items (GLOBAL)."""
    n = len(corners_ne)
    return [(k, MAV.MAV_FRAME_GLOBAL, MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, float(n), 0.0, 0.0, 0.0,
             *geo_of(gcs, *p), 0.0) for k, p in enumerate(corners_ne)]


def _square(n0: float, e0: float, half_m: float) -> list[tuple[float, float]]:
    return [(n0 - half_m, e0 - half_m), (n0 - half_m, e0 + half_m), (n0 + half_m, e0 + half_m),
            (n0 + half_m, e0 - half_m)]


def _fence_upload(gcs: Gcs, items: list[tuple]) -> int:
    """pymavlink's mission protocol with mission_type FENCE: MISSION_COUNT, the items asked for; the ACK's result."""
    gcs.mav.mission_count_send(1, 1, len(items), FENCE)
    seen = [len(gcs.msgs)]
    ack: list[int] = []

    def cond() -> bool:
        new = gcs.msgs[seen[0]:]
        seen[0] = len(gcs.msgs)
        for _, m in new:
            if m.get_type() == "MISSION_REQUEST_INT" and m.mission_type == FENCE:
                gcs.mav.mission_item_int_send(1, 1, *items[m.seq][:3], 0, 1, *items[m.seq][3:], FENCE)
            elif m.get_type() == "MISSION_ACK" and m.mission_type == FENCE:
                ack.append(m.type)
                return True
        return False

    gcs.run_until(cond, 5.0, "the fence upload's MISSION_ACK")
    return ack[0]


def _fence_download(gcs: Gcs) -> list[tuple]:
    """MISSION_REQUEST_LIST and MISSION_REQUEST_INT with mission_type FENCE; the items' fields."""
    gcs.mav.mission_request_list_send(1, 1, FENCE)
    count = gcs.wait("MISSION_COUNT", lambda m: m.mission_type == FENCE, 2.0).count
    out = []
    for seq in range(count):
        gcs.mav.mission_request_int_send(1, 1, seq, FENCE)
        m = gcs.wait("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s and m.mission_type == FENCE, 2.0)
        out.append((m.seq, m.frame, m.command, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z))
    gcs.mav.mission_ack_send(1, 1, MAV.MAV_MISSION_ACCEPTED, FENCE)
    return out


def test_polygon_fence_over_mavlink_refuses_arming_outside_and_a_breach_returns(tmp_path):
    with vehicle(tmp_path) as gcs:
        gcs.wait_prearm_ok()
        gcs.set_param("FENCE_ENABLE", 1)
        gcs.set_param("FENCE_TYPE", 4)  # the polygons only
        p0 = gcs.last("LOCAL_POSITION_NED")
        # A fence the vehicle is outside of: arming is refused, with the reason.
        away = _fence_items(gcs, _square(p0.x + 120.0, p0.y, 20.0))
        assert _fence_upload(gcs, away) == MAV.MAV_MISSION_ACCEPTED
        assert _fence_download(gcs) == away
        assert gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_FAILED
        gcs.run_for(0.3)
        assert any(t.startswith("PreArm: fence: polygon 1: ") and "m outside" in t for t in gcs.texts())
        # A self-intersecting polygon is refused and the stored fence stays as it was.
        bowtie = _fence_items(gcs, [(p0.x, p0.y), (p0.x, p0.y + 30), (p0.x + 30, p0.y), (p0.x + 30, p0.y + 30)])
        assert _fence_upload(gcs, bowtie) == MAV.MAV_MISSION_INVALID
        assert _fence_download(gcs) == away
        # A large fence about the vehicle: it arms and takes off; in the air a small one replaces it
        # (ArduPilot takes fence uploads while armed).
        assert _fence_upload(gcs, _fence_items(gcs, _square(p0.x, p0.y, 100.0))) == MAV.MAV_MISSION_ACCEPTED
        guided_hover(gcs, 5.0)
        box = _fence_items(gcs, _square(p0.x, p0.y, 15.0))
        assert _fence_upload(gcs, box) == MAV.MAV_MISSION_ACCEPTED
        assert _fence_download(gcs) == box
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, 0xDF8, p0.x + 40.0, p0.y, -5.0,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == RTL, 20.0, "RTL (FENCE_ACTION 1) at the polygon's edge")
        assert any(t.startswith("Fence breach: polygon 1: ") for t in gcs.texts()), gcs.texts()
        assert gcs.last("LOCAL_POSITION_NED").x - p0.x < 15.0 + 5.0  # caught near the edge
        gcs.wait("SYS_STATUS", lambda m: not m.onboard_control_sensors_health & MAV.MAV_SYS_STATUS_GEOFENCE, 2.0,
                 "SYS_STATUS: geofence unhealthy while breached")
        assert [kind for _, kind, _ in _fs_log(gcs)] == ["fence"]


def _fs_log(gcs: Gcs) -> list[tuple]:
    """The flight log's FS records (time µs, kind, action)."""
    return gcs.sim.fcu.log.rows("FS")
