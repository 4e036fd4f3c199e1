"""The vehicle's MAVLink protocol over real sockets: pymavlink clients on 127.0.0.1, TCP and UDP.

Every test talks to a :class:`~sitl.server.SitlServer` through pymavlink's ``mavutil``
(``tcp:`` to the server's ephemeral TCP port, ``udpin:`` on an ephemeral UDP port that
the server sends to), as MAVProxy or QGroundControl would. The server is stepped by the
test's thread (:class:`tests.sitl.mavclient.Bench`), each client polled after every FCU
tick, so every deadline and every measured rate is in simulated time (the arrival
``t_us`` of each message, or the vehicle's own ``time_boot_ms``) and the results do not
depend on how busy the machine is. One test runs the server loop in its own thread instead,
with a stock pymavlink client on wall-clock waits, as a real session is arranged.

Vehicles: one shared on the ground for the tests that do not disturb each other
(identity, streams, parameters, missions, ground commands), and fresh ones for boot,
reboot, persistence, system-id change, flights and the gripper.
"""

from __future__ import annotations

import itertools
import math
import random
import struct
import threading
import time
from pathlib import Path

import pytest

from fcu.params import STORAGE_NAME
from sitl.runner import DEFAULT_HOME
from sitl.server import SitlOptions, SitlServer, build_simulation
from tests.sitl.mavclient import (
    GCS_COMPID,
    GCS_SYSID,
    LOOPBACK,
    MAV,
    WALL_LIMIT_S,
    Bench,
    Gcs,
    MissionUpload,
    WaitTimeoutError,
    item_int,
    item_tuple,
    load_waypoints,
    mavutil,
    to_int_item,
    to_legacy_item,
)

pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[2]
DELIVERY_FILE = ROOT / "missions" / "delivery_path1.waypoints"
TICK_US = 2500  # the FCU's main-loop period: replies and stream slots fall on its multiples
# Arrival times are read after the tick that sent a message (and its physics steps, up to 1 ms later); allow
# one more tick in case the kernel hands the loopback bytes over a poll late.
JITTER_US = 2 * TICK_US
PREARM = MAV.MAV_SYS_STATUS_PREARM_CHECK
ARMED_FLAG = MAV.MAV_MODE_FLAG_SAFETY_ARMED
GUIDED, AUTO, LOITER, RTL, LAND = 4, 3, 5, 6, 9  # ArduCopter mode numbers
FORCE = 21196
HOME_LAT, HOME_LON = DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg
GCS_UPDATE_US = 20_000  # upload time-outs and deferred acknowledgements are looked at 50 times a second
RATE_TOL = 0.05  # achieved stream rates within 5 % of the requested (slots fall on 2.5 ms ticks)
ALIGN_TIMEOUT_S = 10.0  # simulated seconds within which the EKF must have aligned (it takes 2-3 s)


# ---------------------------------------------------------------------- helpers
def rigid(storage: Path, **kw) -> SitlOptions:
    """The rigid build (arm and package one block): the cheapest full vehicle."""
    return SitlOptions(vehicle="rigid", storage=storage, speedup=0.0, **kw)


def ready(gcs: Gcs) -> int:
    """Run until SYS_STATUS says the pre-arm checks pass; returns the arrival time, µs."""
    return gcs.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM,
                    timeout_s=ALIGN_TIMEOUT_S).t_us


def heartbeat(gcs: Gcs, cond=None, timeout_s: float = 2.5):
    """The next HEARTBEAT from the vehicle's autopilot (matching ``cond``)."""
    return gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and (cond is None or cond(m)),
                    timeout_s=timeout_s).msg


def rate_hz(rxs, field: str = "time_boot_ms") -> float:
    """Messages per second of the vehicle's own clock (``time_boot_ms`` in the messages)."""
    stamps = [getattr(rx.msg, field) for rx in rxs]
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-3)


def arrival_rate_hz(rxs) -> float:
    """Messages per second of simulated time, from their arrival times (for messages without a time field)."""
    return (len(rxs) - 1) / ((rxs[-1].t_us - rxs[0].t_us) * 1e-6)


def count_in(gcs: Gcs, mtype: str, t0_us: int, t1_us: int) -> int:
    return sum(1 for rx in gcs.received(mtype) if t0_us <= rx.t_us < t1_us)


def ack_result(gcs: Gcs, command: int, since: int) -> int:
    return gcs.ack(command, since).result


def lat_lon(m) -> tuple[float, float]:
    """(lat, lon) in degrees of a message with degE7 fields (lat / lon, or HOME_POSITION's latitude / longitude)."""
    if hasattr(m, "latitude"):
        return m.latitude * 1e-7, m.longitude * 1e-7
    return m.lat * 1e-7, m.lon * 1e-7


def set_mode(gcs: Gcs, mode: int, base: int = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) -> int:
    return gcs.long(MAV.MAV_CMD_DO_SET_MODE, base, mode)


def small_mission(north_m: float = 6.0, alt_m: float = 3.0) -> list:
    """Home, take-off to ``alt_m``, a waypoint ``north_m`` north of home, land there (MISSION_ITEM_INT)."""
    dlat = north_m / 111_195.0
    return [item_int(0, MAV.MAV_CMD_NAV_WAYPOINT, HOME_LAT, HOME_LON, 488.0, frame=MAV.MAV_FRAME_GLOBAL),
            item_int(1, MAV.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, alt_m),
            item_int(2, MAV.MAV_CMD_NAV_WAYPOINT, HOME_LAT + dlat, HOME_LON, alt_m),
            item_int(3, MAV.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0)]


# ---------------------------------------------------------------------- the shared ground vehicle
class Ground:
    """The shared vehicle: a UDP client (channel 0) and a TCP client, aligned and ready to arm."""

    def __init__(self, bench: Bench) -> None:
        self.bench = bench
        self.udp = bench.udp_client
        self.tcp = bench.tcp("tcp")


@pytest.fixture(scope="module")
def ground(tmp_path_factory):
    bench = Bench(rigid(tmp_path_factory.mktemp("ground")), udp=True)
    try:
        g = Ground(bench)
        ready(g.tcp)
        yield g
    finally:
        bench.close()


@pytest.fixture
def fresh(tmp_path):
    """A vehicle just powered on, one TCP client (``bench.clients[0]``)."""
    bench = Bench(rigid(tmp_path / "storage"))
    try:
        bench.tcp("tcp")
        yield bench
    finally:
        bench.close()


# ====================================================================== 1. identity
def test_boot_identity_prearm_arming_and_home(fresh):
    gcs = fresh.clients[0]
    hb = heartbeat(gcs)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == MAV.MAV_TYPE_QUADROTOR and hb.autopilot == MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.base_mode & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & ARMED_FLAG
    assert hb.custom_mode == GUIDED and hb.system_status == MAV.MAV_STATE_STANDBY
    assert hb.mavlink_version == 3

    # before the EKF has aligned: refused, and told why
    mark = gcs.command_long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack_result(gcs, MAV.MAV_CMD_COMPONENT_ARM_DISARM, mark) == MAV.MAV_RESULT_FAILED
    text = gcs.wait_text("PreArm:", since=mark)
    assert text.msg.severity <= MAV.MAV_SEVERITY_WARNING
    first = gcs.wait("SYS_STATUS", since=0)
    assert not first.msg.onboard_control_sensors_health & PREARM
    assert first.msg.onboard_control_sensors_present & PREARM

    t_ready = ready(gcs)
    assert 1.0e6 <= t_ready <= 4.0e6, f"EKF aligned at {t_ready * 1e-6:.2f} s"

    # HEARTBEAT at 1 Hz of simulated time, one per second exactly (to the tick)
    beats = [rx.t_us for rx in gcs.received("HEARTBEAT")]
    assert len(beats) >= 3
    assert all(abs(b - a - 1_000_000) <= JITTER_US for a, b in itertools.pairwise(beats)), beats

    # home is set once the estimator is ready (as ArduCopter's), before arming, and sent to every GCS
    mark = gcs.command_long(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack_result(gcs, MAV.MAV_CMD_REQUEST_MESSAGE, mark) == MAV.MAV_RESULT_ACCEPTED
    assert lat_lon(gcs.wait("HOME_POSITION", since=mark).msg) == pytest.approx((HOME_LAT, HOME_LON), abs=1e-6)

    assert gcs.long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
    hb = heartbeat(gcs, lambda m: m.base_mode & ARMED_FLAG)
    assert hb.system_status == MAV.MAV_STATE_ACTIVE
    mark = gcs.command_long(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack_result(gcs, MAV.MAV_CMD_REQUEST_MESSAGE, mark) == MAV.MAV_RESULT_ACCEPTED
    home = gcs.wait("HOME_POSITION", since=mark).msg
    assert lat_lon(home) == pytest.approx((HOME_LAT, HOME_LON), abs=1e-6)
    assert home.altitude * 1e-3 == pytest.approx(DEFAULT_HOME.alt_amsl_m, abs=1.0)

    assert gcs.long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0) == MAV.MAV_RESULT_ACCEPTED
    hb = heartbeat(gcs, lambda m: not m.base_mode & ARMED_FLAG)
    assert hb.system_status == MAV.MAV_STATE_STANDBY


def test_udp_out_carries_telemetry_and_the_vehicle_answers_on_udp(ground):
    udp, tcp = ground.udp, ground.tcp
    hb = heartbeat(udp)
    assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type, hb.custom_mode) == (1, 1, MAV.MAV_TYPE_QUADROTOR,
                                                                                   GUIDED)
    tcp_mark = tcp.mark()
    mark = udp.command_long(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    ack = udp.ack(MAV.MAV_CMD_REQUEST_MESSAGE, mark)
    assert ack.result == MAV.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (GCS_SYSID, GCS_COMPID)
    udp.wait("AUTOPILOT_VERSION", since=mark)
    ground.bench.run_for(0.1)
    assert not tcp.received(("COMMAND_ACK", "AUTOPILOT_VERSION"), since=tcp_mark)  # the reply went to UDP only
    beats = [rx.t_us for rx in udp.received("HEARTBEAT")]
    assert all(abs(b - a - 1_000_000) <= JITTER_US for a, b in itertools.pairwise(beats)), beats


def test_two_tcp_clients_both_get_telemetry_and_each_its_own_replies(ground):
    a = ground.tcp
    b = ground.bench.tcp("second")
    try:
        mark_a, mark_b = a.mark(), b.mark()
        ground.bench.run_for(1.1)
        for gcs, mark in ((a, mark_a), (b, mark_b)):
            for mtype in ("HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS"):
                assert gcs.received(mtype, since=mark), f"{gcs.name} got no {mtype}"
        mark_a, mark_b = a.mark(), b.mark()
        a.mav.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
        b.mav.param_request_read_send(1, 1, b"RTL_ALT", -1)
        a.command_long(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        b.command_long(MAV.MAV_CMD_GET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE)
        ground.bench.run_for(0.2)
        assert [rx.msg.param_id for rx in a.received("PARAM_VALUE", since=mark_a)] == ["WPNAV_SPEED"]
        assert [rx.msg.param_id for rx in b.received("PARAM_VALUE", since=mark_b)] == ["RTL_ALT"]
        assert [rx.msg.command for rx in a.received("COMMAND_ACK", since=mark_a)] == [MAV.MAV_CMD_REQUEST_MESSAGE]
        assert [rx.msg.command for rx in b.received("COMMAND_ACK", since=mark_b)] == [
            MAV.MAV_CMD_GET_MESSAGE_INTERVAL]
        assert a.received("AUTOPILOT_VERSION", since=mark_a) and not b.received("AUTOPILOT_VERSION", since=mark_b)
        assert b.received("MESSAGE_INTERVAL", since=mark_b) and not a.received("MESSAGE_INTERVAL", since=mark_a)
        # a parameter set by one is announced to every ground station (ArduPilot's send_parameter_value)
        old = a.param_read("RTL_ALT").param_value
        mark_b = b.mark()
        mark_a = a.param_set("RTL_ALT", old + 100.0)
        assert a.param_value("RTL_ALT", mark_a).param_value == old + 100.0
        assert b.param_value("RTL_ALT", mark_b).param_value == old + 100.0
        mark_a = a.param_set("RTL_ALT", old)
        assert a.param_value("RTL_ALT", mark_a).param_value == old
    finally:
        ground.bench.drop(b)


def test_a_stock_pymavlink_client_against_the_server_in_its_own_thread(tmp_path):
    """The arrangement of a real session: the server loop in its own thread, a plain pymavlink client
    using its own ArduCopter helpers (mode names from the HEARTBEAT, parameter fetch, arming)."""
    sim = build_simulation(rigid(tmp_path / "storage"))
    server = SitlServer(sim, tcp=(LOOPBACK, 0), udp_out=None, speedup=0.0)
    thread = threading.Thread(target=server.serve_forever, name="sitl-server", daemon=True)
    thread.start()
    conn = mavutil.mavlink_connection(f"tcp:{LOOPBACK}:{server.bound_tcp_port}", source_system=GCS_SYSID,
                                      retries=1)
    deadline = time.monotonic() + WALL_LIMIT_S

    def recv(mtype: str, cond=lambda m: True):
        while time.monotonic() < deadline:
            m = conn.recv_match(type=mtype, blocking=True, timeout=1.0)
            if m is not None and cond(m):
                return m
        raise AssertionError(f"no {mtype} within the wall-clock safety limit")

    try:
        assert conn.wait_heartbeat(timeout=WALL_LIMIT_S) is not None
        assert conn.target_system == 1
        assert conn.flightmode == "GUIDED"  # pymavlink reads the custom mode as ArduCopter's
        conn.param_fetch_all()
        first = recv("PARAM_VALUE")
        while len(conn.params) < first.param_count:
            recv("PARAM_VALUE")
        assert len(conn.params) == first.param_count and conn.params["SYSID_THISMAV"] == 1.0
        recv("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM)  # LOITER needs a position
        conn.set_mode("LOITER")
        assert recv("COMMAND_ACK").result == MAV.MAV_RESULT_ACCEPTED
        recv("HEARTBEAT", lambda m: conn.flightmode == "LOITER")
        conn.arducopter_arm()
        recv("HEARTBEAT", lambda m: conn.motors_armed())
        conn.arducopter_disarm()
        recv("HEARTBEAT", lambda m: not conn.motors_armed())
    finally:
        conn.close()
        server.stop()
        thread.join(10.0)
        assert not thread.is_alive(), "the server loop did not stop"
        server.close()
        sim.close()


# ====================================================================== 2. streams
STREAMED = ("SYS_STATUS", "MISSION_CURRENT", "GPS_RAW_INT", "SERVO_OUTPUT_RAW", "GLOBAL_POSITION_INT",
            "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD", "SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT")


def test_request_data_stream_all_sets_every_rate_and_start_stop_0_stops_them(ground):
    gcs, bench = ground.tcp, ground.bench
    try:
        gcs.mav.request_data_stream_send(1, 1, MAV.MAV_DATA_STREAM_ALL, 10, 1)  # as MAVProxy does
        bench.run_for(0.3)
        t0 = bench.sim.t_us
        mark = gcs.mark()
        bench.run_for(5.0)
        t1 = bench.sim.t_us
        for mtype in STREAMED:
            n = count_in(gcs, mtype, t0, t1)
            assert n == pytest.approx(50, rel=RATE_TOL), f"{mtype}: {n} in 5 s at 10 Hz"
        assert rate_hz(gcs.received("ATTITUDE", since=mark)) == pytest.approx(10.0, rel=RATE_TOL)
        assert rate_hz(gcs.received("GLOBAL_POSITION_INT", since=mark)) == pytest.approx(10.0, rel=RATE_TOL)
        assert count_in(gcs, "HEARTBEAT", t0, t1) == 5

        gcs.mav.request_data_stream_send(1, 1, MAV.MAV_DATA_STREAM_ALL, 0, 0)
        bench.run_for(0.1)
        mark = gcs.mark()
        bench.run_for(2.0)
        assert {rx.type for rx in gcs.received(STREAMED, since=mark)} == set()
        assert len(gcs.received("HEARTBEAT", since=mark)) == 2  # HEARTBEAT is never stopped

        gcs.mav.request_data_stream_send(1, 1, MAV.MAV_DATA_STREAM_EXTRA1, 2, 1)  # one group alone
        bench.run_for(0.1)
        mark = gcs.mark()
        bench.run_for(2.0)
        assert {rx.type for rx in gcs.received(STREAMED, since=mark)} == {"ATTITUDE"}
        assert len(gcs.received("ATTITUDE", since=mark)) == 4
    finally:
        gcs.mav.request_data_stream_send(1, 1, MAV.MAV_DATA_STREAM_ALL, 4, 1)  # back to the defaults
        bench.run_for(0.1)


def test_a_stream_rate_parameter_re_times_its_own_link_only(ground):
    tcp, udp, bench = ground.tcp, ground.udp, ground.bench
    assert ground.bench.server.client_channels().keys() == {1}  # the TCP client is link 1, UDP is link 0
    try:
        mark = tcp.param_set("SR1_EXTRA1", 10, MAV.MAV_PARAM_TYPE_INT8)
        assert tcp.param_value("SR1_EXTRA1", mark).param_value == 10.0
        bench.run_for(0.1)
        mark_tcp, mark_udp = tcp.mark(), udp.mark()
        bench.run_for(3.0)
        assert rate_hz(tcp.received("ATTITUDE", since=mark_tcp)) == pytest.approx(10.0, rel=RATE_TOL)
        assert rate_hz(udp.received("ATTITUDE", since=mark_udp)) == pytest.approx(4.0, rel=RATE_TOL)
        assert arrival_rate_hz(tcp.received("VFR_HUD", since=mark_tcp)) == pytest.approx(4.0, rel=RATE_TOL)
    finally:
        mark = tcp.param_set("SR1_EXTRA1", 4, MAV.MAV_PARAM_TYPE_INT8)
        tcp.param_value("SR1_EXTRA1", mark)


def test_set_and_get_message_interval(ground):
    gcs, bench = ground.tcp, ground.bench
    att = MAV.MAVLINK_MSG_ID_ATTITUDE
    try:
        assert gcs.long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, att, 50_000) == MAV.MAV_RESULT_ACCEPTED
        bench.run_for(0.1)
        mark = gcs.mark()
        bench.run_for(5.0)
        assert rate_hz(gcs.received("ATTITUDE", since=mark)) == pytest.approx(20.0, rel=RATE_TOL)
        assert len(gcs.received("ATTITUDE", since=mark)) == pytest.approx(100, abs=2)

        mark = gcs.command_long(MAV.MAV_CMD_GET_MESSAGE_INTERVAL, att)
        assert ack_result(gcs, MAV.MAV_CMD_GET_MESSAGE_INTERVAL, mark) == MAV.MAV_RESULT_ACCEPTED
        reply = gcs.wait("MESSAGE_INTERVAL", since=mark).msg
        assert (reply.message_id, reply.interval_us) == (att, 50_000)

        assert gcs.long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1) == MAV.MAV_RESULT_ACCEPTED
        bench.run_for(0.05)
        mark = gcs.mark()
        bench.run_for(2.0)
        assert not gcs.received("ATTITUDE", since=mark)
        assert gcs.received("GLOBAL_POSITION_INT", since=mark)  # only ATTITUDE stopped
        mark = gcs.command_long(MAV.MAV_CMD_GET_MESSAGE_INTERVAL, att)
        assert gcs.wait("MESSAGE_INTERVAL", since=mark).msg.interval_us == -1

        # HEARTBEAT cannot be stopped, a message the vehicle has not is refused, faster than the loop too
        hb_id = MAV.MAVLINK_MSG_ID_HEARTBEAT
        assert gcs.long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, hb_id, -1) == MAV.MAV_RESULT_DENIED
        assert gcs.long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_RAW_IMU, 100_000) != \
            MAV.MAV_RESULT_ACCEPTED
        assert gcs.long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, att, 1000) == MAV.MAV_RESULT_DENIED

        # 0: back to the default (the EXTRA1 group's 4 Hz)
        assert gcs.long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0) == MAV.MAV_RESULT_ACCEPTED
        mark = gcs.command_long(MAV.MAV_CMD_GET_MESSAGE_INTERVAL, att)
        assert gcs.wait("MESSAGE_INTERVAL", since=mark).msg.interval_us == 250_000
    finally:
        gcs.command_long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0)
        bench.run_for(0.05)


def test_request_message_and_autopilot_capabilities(ground):
    gcs = ground.tcp
    want = (MAV.MAV_PROTOCOL_CAPABILITY_MISSION_INT | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
    for command, params in ((MAV.MAV_CMD_REQUEST_MESSAGE, (MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)),
                            (MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,))):
        mark = gcs.command_long(command, *params)
        assert ack_result(gcs, command, mark) == MAV.MAV_RESULT_ACCEPTED
        version = gcs.wait("AUTOPILOT_VERSION", since=mark).msg
        assert version.capabilities & want == want, hex(version.capabilities)
        assert not version.capabilities & MAV.MAV_PROTOCOL_CAPABILITY_FTP
        assert version.flight_sw_version >> 24 == 4  # an ArduCopter 4.x, as ground stations gate on it
    # a message this vehicle does not send, and one that does not exist
    assert gcs.long(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_RAW_IMU) != MAV.MAV_RESULT_ACCEPTED
    assert gcs.long(MAV.MAV_CMD_REQUEST_MESSAGE, 65_000) == MAV.MAV_RESULT_UNSUPPORTED


def test_every_telemetry_message_has_sane_content_on_the_ground(ground):
    gcs, bench = ground.tcp, ground.bench
    ess = MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
    try:
        assert gcs.long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, ess, 500_000) == MAV.MAV_RESULT_ACCEPTED
        mark = gcs.mark()
        bench.run_for(1.5)

        def last(mtype: str):
            got = gcs.received(mtype, since=mark)
            assert got, f"no {mtype}"
            return got[-1].msg

        st = last("SYS_STATUS")
        assert st.onboard_control_sensors_health & PREARM
        gps_bit = MAV.MAV_SYS_STATUS_SENSOR_GPS
        assert st.onboard_control_sensors_present & gps_bit and st.onboard_control_sensors_health & gps_bit
        assert 20_000 < st.voltage_battery < 60_000 and 0 < st.battery_remaining <= 100

        att = last("ATTITUDE")
        assert abs(att.roll) < 0.05 and abs(att.pitch) < 0.05
        assert att.yaw == pytest.approx(math.pi / 2, abs=0.05)  # the SITL faces east
        assert max(abs(att.rollspeed), abs(att.pitchspeed), abs(att.yawspeed)) < 0.05

        gpi = last("GLOBAL_POSITION_INT")
        assert lat_lon(gpi) == pytest.approx((HOME_LAT, HOME_LON), abs=1e-6)
        assert gpi.alt * 1e-3 == pytest.approx(DEFAULT_HOME.alt_amsl_m, abs=1.0)
        assert abs(gpi.relative_alt) < 1000 and max(abs(gpi.vx), abs(gpi.vy), abs(gpi.vz)) < 10
        assert gpi.hdg == pytest.approx(9000, abs=300)

        lpn = last("LOCAL_POSITION_NED")
        assert math.hypot(lpn.x, lpn.y) < 0.1 and abs(lpn.vx) < 0.1

        gps = last("GPS_RAW_INT")
        assert gps.fix_type >= MAV.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible > 4
        assert lat_lon(gps) == pytest.approx((HOME_LAT, HOME_LON), abs=1e-5)

        hud = last("VFR_HUD")
        assert hud.groundspeed < 0.1 and hud.heading == pytest.approx(90, abs=3)
        assert hud.alt == pytest.approx(DEFAULT_HOME.alt_amsl_m, abs=1.0) and hud.throttle == 0

        bat = last("BATTERY_STATUS")
        assert 20_000 < bat.voltages[0] < 60_000 and 0 < bat.battery_remaining <= 100

        servo = last("SERVO_OUTPUT_RAW")
        assert all(800 <= getattr(servo, f"servo{i}_raw") <= 1200 for i in range(1, 5))  # disarmed: minimum

        ekf = last("EKF_STATUS_REPORT")
        need = MAV.EKF_ATTITUDE | MAV.EKF_VELOCITY_HORIZ | MAV.EKF_POS_HORIZ_ABS | MAV.EKF_POS_VERT_ABS
        assert ekf.flags & need == need, hex(ekf.flags)
        assert ekf.velocity_variance < 1.0 and ekf.pos_horiz_variance < 1.0

        ess_msg = last("EXTENDED_SYS_STATE")
        assert ess_msg.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND
        assert ess_msg.vtol_state == MAV.MAV_VTOL_STATE_MC

        mc = last("MISSION_CURRENT")
        assert mc.mission_mode == 0  # not in AUTO

        times = gcs.received("SYSTEM_TIME", since=mark)
        assert times and all(abs(rx.msg.time_boot_ms * 1000 - rx.t_us) <= 5000 for rx in times)

        mark = gcs.mark()
        gcs.mav.timesync_send(0, 123_456_789)
        reply = gcs.wait("TIMESYNC", since=mark)
        assert reply.msg.ts1 == 123_456_789
        assert 0 <= reply.t_us * 1000 - reply.msg.tc1 <= (TICK_US + JITTER_US) * 1000  # the vehicle's clock, ns
        gcs.mav.timesync_send(55, 66)  # a reply to someone else's request: not answered
        mark = gcs.mark()
        bench.run_for(0.1)
        assert not gcs.received("TIMESYNC", since=mark)
    finally:
        gcs.command_long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, ess, -1)
        bench.run_for(0.05)


# ====================================================================== 3. parameters
def request_list(gcs: Gcs, timeout_s: float = 10.0) -> list:
    """PARAM_REQUEST_LIST and every PARAM_VALUE of the list (those with an index)."""
    mark = gcs.mark()
    gcs.mav.param_request_list_send(1, 1)
    first = gcs.wait("PARAM_VALUE", since=mark, timeout_s=1.0).msg
    total = first.param_count

    def listed():
        return [rx.msg for rx in gcs.received("PARAM_VALUE", since=mark) if rx.msg.param_index != 65535]

    gcs.bench.run_until(lambda: len(listed()) >= total, timeout_s)
    gcs.bench.run_for(0.1)  # nothing more is to come
    return listed()


def test_param_list_sends_every_parameter_exactly_once(ground):
    gcs = ground.tcp
    values = request_list(gcs)
    count = values[0].param_count
    assert count > 100 and all(v.param_count == count for v in values)
    assert sorted(v.param_index for v in values) == list(range(count))  # each index once, none missing
    names = [v.param_id for v in values]
    assert len(set(names)) == count
    assert set(names) == set(ground.bench.fcu.params.names())  # every parameter of the vehicle
    by_index = {v.param_index: v for v in values}

    # read by name (index echoed as -1) and by index
    speed = gcs.param_read("WPNAV_SPEED")
    assert speed.param_index == 65535 and speed.param_count == count
    assert speed.param_value == next(v.param_value for v in values if v.param_id == "WPNAV_SPEED")
    assert speed.param_type == MAV.MAV_PARAM_TYPE_REAL32
    for index in (0, 17, count - 1):
        got = gcs.param_read(index=index)
        assert (got.param_id, got.param_index, got.param_value) == (
            by_index[index].param_id, index, by_index[index].param_value)
    sysid = next(v for v in values if v.param_id == "SYSID_THISMAV")
    assert sysid.param_value == 1.0 and sysid.param_type in (MAV.MAV_PARAM_TYPE_INT8, MAV.MAV_PARAM_TYPE_INT16,
                                                            MAV.MAV_PARAM_TYPE_UINT8)
    mark = gcs.mark()
    gcs.mav.param_request_read_send(1, 1, b"", count + 5)  # past the end
    gcs.bench.run_for(0.1)
    assert not gcs.received("PARAM_VALUE", since=mark)


def test_param_set_in_range_refusals_and_unknown_names(ground):
    gcs, bench = ground.tcp, ground.bench
    old = gcs.param_read("WPNAV_SPEED").param_value
    try:
        mark = gcs.param_set("WPNAV_SPEED", 432.5)
        reply = gcs.param_value("WPNAV_SPEED", mark)
        assert reply.param_value == 432.5
        assert gcs.param_read("WPNAV_SPEED").param_value == 432.5

        for bad, why in ((1e9, "not in"), (-5.0, "not in"), (math.nan, "finite"), (math.inf, "finite"),
                         (-math.inf, "finite")):
            mark = gcs.param_set("WPNAV_SPEED", bad)
            reply = gcs.param_value("WPNAV_SPEED", mark)
            assert reply.param_value == 432.5, f"{bad}: value changed"
            text = gcs.wait_text("WPNAV_SPEED", since=mark)
            assert why in text.msg.text and text.msg.severity == MAV.MAV_SEVERITY_WARNING, text.msg.text
        assert gcs.param_read("WPNAV_SPEED").param_value == 432.5

        # an integer parameter takes whole numbers only
        mark = gcs.param_set("SR1_EXTRA2", 2.5, MAV.MAV_PARAM_TYPE_INT8)
        reply = gcs.param_value("SR1_EXTRA2", mark)
        assert reply.param_value == 4.0
        assert "integer" in gcs.wait_text("SR1_EXTRA2", since=mark).msg.text

        # the vehicle's own type decides, not the one sent; but a type that is no MAV_PARAM_TYPE is refused
        mark = gcs.param_set("SR1_EXTRA2", 3.0, MAV.MAV_PARAM_TYPE_REAL32)
        assert gcs.param_value("SR1_EXTRA2", mark).param_value == 3.0
        mark = gcs.param_set("SR1_EXTRA2", 4.0, 0)
        assert gcs.param_value("SR1_EXTRA2", mark).param_value == 3.0
        assert "bad param type" in gcs.wait_text("SR1_EXTRA2", since=mark).msg.text
        mark = gcs.param_set("SR1_EXTRA2", 4.0, MAV.MAV_PARAM_TYPE_INT8)
        assert gcs.param_value("SR1_EXTRA2", mark).param_value == 4.0

        # a name of all 16 characters (no NUL on the wire) is found
        assert len("ATC_RAT_RLL_IMAX") == 16
        got = gcs.param_read("ATC_RAT_RLL_IMAX")
        mark = gcs.param_set("ATC_RAT_RLL_IMAX", got.param_value)
        assert gcs.param_value("ATC_RAT_RLL_IMAX", mark).param_value == got.param_value

        mark = gcs.param_set("NO_SUCH_PARAM", 1.0)
        assert gcs.wait_text("Unknown parameter NO_SUCH_PARAM", since=mark)
        assert not gcs.received("PARAM_VALUE", since=mark)

        mark = gcs.param_set("WPNAV_SPEED", 777.0, target_system=42)  # for another vehicle
        bench.run_for(0.2)
        assert not gcs.received("PARAM_VALUE", since=mark)
        assert gcs.param_read("WPNAV_SPEED").param_value == 432.5
    finally:
        mark = gcs.param_set("WPNAV_SPEED", old)
        gcs.param_value("WPNAV_SPEED", mark)


def test_a_set_parameter_persists_in_the_vehicles_storage(tmp_path):
    storage = tmp_path / "storage"
    bench = Bench(rigid(storage))
    try:
        gcs = bench.tcp()
        mark = gcs.param_set("WPNAV_SPEED", 321.0)
        assert gcs.param_value("WPNAV_SPEED", mark).param_value == 321.0
        bench.run_for(1.2)  # the parameter-save task runs at 1 Hz
    finally:
        bench.close()
    again = Bench(rigid(storage))  # a new vehicle on the same storage
    try:
        assert again.tcp().param_read("WPNAV_SPEED").param_value == 321.0
    finally:
        again.close()


def test_sysid_thismav_change_moves_the_vehicle_to_the_new_system_id(fresh):
    gcs = fresh.clients[0]
    assert heartbeat(gcs).get_srcSystem() == 1
    mark = gcs.param_set("SYSID_THISMAV", 42, MAV.MAV_PARAM_TYPE_INT16)
    assert gcs.param_value("SYSID_THISMAV", mark).param_value == 42.0
    hb = gcs.wait("HEARTBEAT", since=mark, timeout_s=1.5).msg
    assert hb.get_srcSystem() == 42
    # addressed to the old id: ignored; to the new one: answered
    mark = gcs.command_long(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    fresh.run_for(0.2)
    assert not gcs.received("COMMAND_ACK", since=mark)
    gcs.target_system = 42
    assert gcs.long(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == MAV.MAV_RESULT_ACCEPTED


# ====================================================================== 4. missions
def delivery_items(home_shift_deg: float = 0.001) -> list:
    """The delivery mission from its QGC WPL file, with item 0 moved off the real home (a GCS's stale home)."""
    items = load_waypoints(DELIVERY_FILE)
    items[0].x += round(home_shift_deg * 1e7)
    return items


@pytest.fixture
def stored(ground):
    """The ground vehicle holding the delivery mission (uploaded over TCP); returns what was uploaded."""
    items = delivery_items()
    assert ground.tcp.upload(items).result == MAV.MAV_MISSION_ACCEPTED
    return items


def test_upload_of_a_waypoint_file_and_download_over_tcp(ground):
    gcs = ground.tcp
    items = delivery_items()
    assert len(items) == 10
    mark = gcs.mark()
    assert gcs.long(MAV.MAV_CMD_DO_SET_HOME, 1) == MAV.MAV_RESULT_ACCEPTED  # home here, as arming would
    home = gcs.wait("HOME_POSITION", since=mark, timeout_s=1.0).msg
    up = gcs.upload(items)
    assert up.result == MAV.MAV_MISSION_ACCEPTED
    assert [rx.msg.seq for rx in up.requests] == list(range(10))
    assert {rx.type for rx in up.requests} == {"MISSION_REQUEST_INT"}
    assert (up.ack.msg.target_system, up.ack.msg.target_component) == (GCS_SYSID, GCS_COMPID)
    assert up.ack.t_us - up.started_us <= 10 * TICK_US + JITTER_US  # one round trip per tick

    down = gcs.download()
    assert [item_tuple(m) for m in down[1:]] == [item_tuple(m) for m in items[1:]]
    assert (down[0].frame, down[0].command) == (MAV.MAV_FRAME_GLOBAL, MAV.MAV_CMD_NAV_WAYPOINT)
    assert (down[0].x, down[0].y) == (home.latitude, home.longitude)  # the real home, not the uploaded one
    assert down[0].x != items[0].x
    mc = gcs.wait("MISSION_CURRENT", timeout_s=1.0).msg
    assert mc.total == 9  # without home, as ArduPilot


def test_upload_and_download_over_udp_with_a_legacy_mission_item_client(ground, stored):
    udp = ground.udp
    items = small_mission()
    legacy = [to_legacy_item(m) for m in items]
    up = udp.upload(legacy, as_sent=True)  # answers every request with a float MISSION_ITEM
    assert up.result == MAV.MAV_MISSION_ACCEPTED
    kinds = [rx.type for rx in up.requests]
    assert kinds[0] == "MISSION_REQUEST_INT" and set(kinds[1:]) == {"MISSION_REQUEST"}  # it follows the client
    down = udp.download(legacy=True)
    assert [m.get_type() for m in down] == ["MISSION_ITEM"] * len(items)
    for got, sent in zip(down[1:], legacy[1:], strict=True):
        assert (got.seq, got.frame, got.command) == (sent.seq, sent.frame, sent.command)
        assert (got.x, got.y, got.z) == pytest.approx((sent.x, sent.y, sent.z), abs=1e-6)
    down_int = ground.tcp.download()  # the same mission, as every GCS sees it
    assert [item_tuple(m) for m in down_int[1:]] == [item_tuple(to_int_item(m)) for m in legacy[1:]]


def test_clear_all_and_set_current(ground):
    gcs = ground.tcp
    assert gcs.upload(delivery_items()).result == MAV.MAV_MISSION_ACCEPTED
    mark = gcs.mark()
    gcs.mav.mission_set_current_send(1, 1, 4)
    assert gcs.wait("MISSION_CURRENT", lambda m: m.seq == 4, since=mark, timeout_s=1.0)
    assert gcs.long(MAV.MAV_CMD_DO_SET_MISSION_CURRENT, 6) == MAV.MAV_RESULT_ACCEPTED
    assert gcs.wait("MISSION_CURRENT", lambda m: m.seq == 6, timeout_s=1.0).msg.total == 9
    assert gcs.long(MAV.MAV_CMD_DO_SET_MISSION_CURRENT, 40) != MAV.MAV_RESULT_ACCEPTED
    mark = gcs.mark()
    gcs.mav.mission_set_current_send(1, 1, 40)
    assert gcs.wait_text("set current 40", since=mark)

    mark = gcs.mark()
    gcs.mav.mission_clear_all_send(1, 1, MAV.MAV_MISSION_TYPE_MISSION)
    assert gcs.wait("MISSION_ACK", since=mark).msg.type == MAV.MAV_MISSION_ACCEPTED
    assert gcs.download() == []
    assert gcs.wait("MISSION_CURRENT", timeout_s=1.0).msg.total == 0


def mission_unchanged(gcs: Gcs, before: list) -> None:
    down = gcs.download()
    assert [item_tuple(m) for m in down[1:]] == [item_tuple(m) for m in before[1:]]


@pytest.mark.parametrize(("where", "value", "code"), [
    ("command", 31005, MAV.MAV_MISSION_UNSUPPORTED),
    ("param1", math.nan, MAV.MAV_MISSION_INVALID_PARAM1),
    ("z", math.nan, MAV.MAV_MISSION_INVALID_PARAM7),
    ("x", 95 * 10**7, MAV.MAV_MISSION_INVALID_PARAM5_X),
    ("frame", MAV.MAV_FRAME_GLOBAL_TERRAIN_ALT, MAV.MAV_MISSION_UNSUPPORTED_FRAME),
])
def test_a_bad_item_in_the_middle_refuses_the_upload_and_keeps_the_old_mission(ground, stored, where, value, code):
    gcs = ground.tcp
    items = delivery_items(home_shift_deg=0.0)
    bad = items[5]  # a NAV_WAYPOINT
    assert bad.command == MAV.MAV_CMD_NAV_WAYPOINT
    setattr(bad, where, value)
    up = gcs.upload(items)
    assert up.result == code
    assert [rx.msg.seq for rx in up.requests] == list(range(6))  # refused on arrival, no more requests
    assert gcs.wait_text("Item 5", since=0, timeout_s=0.5)
    mission_unchanged(gcs, stored)


def test_an_ignored_request_is_repeated_after_250_ms(ground, stored):
    gcs = ground.tcp
    items = small_mission()
    up = gcs.upload(items, ignore_once=frozenset({2}))
    assert up.result == MAV.MAV_MISSION_ACCEPTED
    asks = [rx.t_us for rx in up.requests if rx.msg.seq == 2]
    assert len(asks) == 2
    assert 250_000 - JITTER_US <= asks[1] - asks[0] <= 250_000 + GCS_UPDATE_US + JITTER_US, asks
    mission_unchanged(gcs, items)


def test_a_gcs_that_falls_silent_has_its_upload_cancelled_after_5_s(ground, stored):
    gcs = ground.tcp
    up = gcs.upload(small_mission(), silent_from=2)
    assert up.result == MAV.MAV_MISSION_OPERATION_CANCELLED
    last_progress = next(rx.t_us for rx in up.requests if rx.msg.seq == 2)
    assert 5_000_000 - JITTER_US <= up.ack.t_us - last_progress <= 5_000_000 + GCS_UPDATE_US + JITTER_US
    repeats = [rx.t_us for rx in up.requests if rx.msg.seq == 2]
    assert 18 <= len(repeats) - 1 <= 20  # asked again every 250 ms (+ up to 20 ms) meanwhile
    mission_unchanged(gcs, stored)


def test_out_of_order_and_repeated_items_are_asked_for_again_at_once(ground, stored):
    gcs = ground.tcp
    items = [to_int_item(m) for m in small_mission()]
    for m in items:
        m.target_system, m.target_component = 1, 1

    def send_and_next_request(item) -> object:
        mark = gcs.mark()
        gcs.mav.send(item)
        return gcs.wait("MISSION_REQUEST_INT", since=mark)

    mark = gcs.mark()
    gcs.mav.mission_count_send(1, 1, len(items), MAV.MAV_MISSION_TYPE_MISSION)
    gcs.wait("MISSION_REQUEST_INT", lambda m: m.seq == 0, since=mark)
    first = send_and_next_request(items[0])
    assert first.msg.seq == 1
    for wrong in (items[2], items[0]):  # one ahead, then a stale repeat: not stored, item 1 asked for at once
        again = send_and_next_request(wrong)
        assert again.msg.seq == 1 and again.t_us - first.t_us <= TICK_US + JITTER_US, "not at once"
        first = again
    for m in items[1:-1]:
        assert send_and_next_request(m).msg.seq == m.seq + 1
    mark = gcs.mark()
    gcs.mav.send(items[-1])
    assert gcs.wait("MISSION_ACK", since=mark).msg.type == MAV.MAV_MISSION_ACCEPTED
    # the GCS missed the ACK and sends the last item again: it gets the ACK again and no request
    mark = gcs.mark()
    gcs.mav.send(items[-1])
    assert gcs.wait("MISSION_ACK", since=mark).msg.type == MAV.MAV_MISSION_ACCEPTED
    assert not gcs.received(("MISSION_REQUEST_INT", "MISSION_REQUEST"), since=mark)
    mission_unchanged(gcs, items)


def test_a_mission_that_fails_the_whole_mission_check_is_refused_at_its_end(ground, stored):
    gcs = ground.tcp
    items = small_mission()
    items.insert(3, item_int(3, MAV.MAV_CMD_DO_JUMP, p1=40, p2=1, frame=MAV.MAV_FRAME_MISSION))  # to no item
    for seq, m in enumerate(items):
        m.seq = seq
    up = gcs.upload(items)
    assert up.result != MAV.MAV_MISSION_ACCEPTED
    assert [rx.msg.seq for rx in up.requests] == list(range(len(items)))  # refused after the last item
    mission_unchanged(gcs, stored)


def test_a_count_of_zero_clears_the_mission(ground, stored):
    gcs = ground.tcp
    up = gcs.upload([])
    assert up.result == MAV.MAV_MISSION_ACCEPTED and up.requests == []
    assert gcs.download() == []


def test_a_partial_write_is_refused(ground, stored):
    gcs = ground.tcp
    mark = gcs.mark()
    gcs.mav.mission_write_partial_list_send(1, 1, 2, 3, MAV.MAV_MISSION_TYPE_MISSION)
    assert gcs.wait("MISSION_ACK", since=mark).msg.type == MAV.MAV_MISSION_UNSUPPORTED
    assert gcs.wait_text("Partial", since=mark)
    mission_unchanged(gcs, stored)


def test_a_count_above_capacity_and_a_second_uploader_are_refused(ground, stored):
    tcp, udp = ground.tcp, ground.udp
    mark = tcp.mark()
    tcp.mav.mission_count_send(1, 1, 60_000, MAV.MAV_MISSION_TYPE_MISSION)
    assert tcp.wait("MISSION_ACK", since=mark).msg.type == MAV.MAV_MISSION_NO_SPACE
    up = MissionUpload(tcp, small_mission(), silent_from=1)  # TCP starts an upload and stops answering ...
    up.start()
    tcp.wait("MISSION_REQUEST_INT", lambda m: m.seq == 1, timeout_s=0.5)
    mark = udp.mark()
    udp.mav.mission_count_send(1, 1, 2, MAV.MAV_MISSION_TYPE_MISSION)  # ... UDP may not interleave its own
    assert udp.wait("MISSION_ACK", since=mark).msg.type == MAV.MAV_MISSION_DENIED
    assert not udp.received(("MISSION_REQUEST_INT", "MISSION_REQUEST"), since=mark)
    mark = udp.mark()
    udp.mav.mission_clear_all_send(1, 1, MAV.MAV_MISSION_TYPE_MISSION)  # nor clear it
    assert udp.wait("MISSION_ACK", since=mark).msg.type == MAV.MAV_MISSION_DENIED
    assert up.finish() == MAV.MAV_MISSION_OPERATION_CANCELLED
    mission_unchanged(tcp, stored)


# ====================================================================== 5. commands
def test_mode_changes_by_command_and_by_set_mode(ground):
    gcs = ground.tcp
    try:
        assert set_mode(gcs, LOITER, base=1) == MAV.MAV_RESULT_ACCEPTED
        assert heartbeat(gcs, lambda m: m.custom_mode == LOITER)
        assert set_mode(gcs, GUIDED, base=129) == MAV.MAV_RESULT_ACCEPTED  # the armed bit is not a request
        hb = heartbeat(gcs, lambda m: m.custom_mode == GUIDED)
        assert not hb.base_mode & ARMED_FLAG

        mark = gcs.mark()
        gcs.mav.set_mode_send(1, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER)  # MAVProxy's "mode loiter"
        assert ack_result(gcs, MAV.MAV_CMD_DO_SET_MODE, mark) == MAV.MAV_RESULT_ACCEPTED
        assert heartbeat(gcs, lambda m: m.custom_mode == LOITER)

        # COMMAND_INT takes it as well
        assert gcs.int_(MAV.MAV_CMD_DO_SET_MODE, p1=1, p2=GUIDED) == MAV.MAV_RESULT_ACCEPTED
        assert heartbeat(gcs, lambda m: m.custom_mode == GUIDED)

        for mode, base in ((99, 1), (1, 1), (LOITER, 0)):  # no such mode, ACRO not built, no custom flag
            mark = gcs.mark()
            assert set_mode(gcs, mode, base) != MAV.MAV_RESULT_ACCEPTED, (mode, base)
            assert gcs.wait("STATUSTEXT", since=mark, timeout_s=0.5)
    finally:
        set_mode(gcs, GUIDED)
        heartbeat(gcs, lambda m: m.custom_mode == GUIDED)


def test_set_servo_drives_a_free_output_and_refuses_a_motor(ground):
    gcs = ground.tcp
    assert gcs.long(MAV.MAV_CMD_DO_SET_SERVO, 10, 1700) == MAV.MAV_RESULT_ACCEPTED
    assert gcs.wait("SERVO_OUTPUT_RAW", lambda m: m.servo10_raw == 1700, timeout_s=0.5)
    assert gcs.int_(MAV.MAV_CMD_DO_SET_SERVO, p1=10, p2=1300) == MAV.MAV_RESULT_ACCEPTED
    assert gcs.wait("SERVO_OUTPUT_RAW", lambda m: m.servo10_raw == 1300, timeout_s=0.5)
    for channel, pwm in ((1, 1500), (4, 1500), (10, 9000), (17, 1500)):
        mark = gcs.command_long(MAV.MAV_CMD_DO_SET_SERVO, channel, pwm)
        assert ack_result(gcs, MAV.MAV_CMD_DO_SET_SERVO, mark) == MAV.MAV_RESULT_DENIED, (channel, pwm)
        assert gcs.wait_text("Servo", since=mark)
    servo = gcs.wait("SERVO_OUTPUT_RAW", timeout_s=0.5).msg
    assert servo.servo10_raw == 1300 and servo.servo1_raw < 1200


def test_do_change_speed_leaves_the_speed_parameter_as_configured(ground):
    gcs = ground.tcp
    configured = gcs.param_read("WPNAV_SPEED").param_value
    try:
        assert gcs.long(MAV.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0, -1) == MAV.MAV_RESULT_ACCEPTED
        assert gcs.param_read("WPNAV_SPEED").param_value == configured
        assert gcs.long(MAV.MAV_CMD_PREFLIGHT_STORAGE, 1, -1) == MAV.MAV_RESULT_ACCEPTED
        stored = (Path(ground.bench.fcu.hal.storage.dir) / STORAGE_NAME).read_text()
        assert f"WPNAV_SPEED,{configured:g}" in stored.replace(".0\n", "\n")
    finally:
        mark = gcs.param_set("WPNAV_SPEED", configured)
        gcs.param_value("WPNAV_SPEED", mark)
        gcs.command_long(MAV.MAV_CMD_PREFLIGHT_STORAGE, 1, -1)
        gcs.bench.run_for(0.05)


@pytest.mark.parametrize("command", [31_005, MAV.MAV_CMD_DO_FENCE_ENABLE, MAV.MAV_CMD_DO_SET_CAM_TRIGG_DIST])
def test_an_unknown_command_is_unsupported_both_ways(ground, command):
    gcs = ground.tcp
    assert gcs.long(command, 1) == MAV.MAV_RESULT_UNSUPPORTED
    assert gcs.int_(command, p1=1) == MAV.MAV_RESULT_UNSUPPORTED


@pytest.mark.parametrize(("command", "params"), [
    (MAV.MAV_CMD_COMPONENT_ARM_DISARM, (math.nan,)),
    (MAV.MAV_CMD_DO_SET_MODE, (1, math.nan)),
    (MAV.MAV_CMD_DO_SET_SERVO, (10, math.nan)),
    (MAV.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, math.inf)),
    (MAV.MAV_CMD_SET_MESSAGE_INTERVAL, (MAV.MAVLINK_MSG_ID_ATTITUDE, math.nan)),
    (MAV.MAV_CMD_REQUEST_MESSAGE, (math.nan,)),
    (MAV.MAV_CMD_DO_CHANGE_SPEED, (1, math.nan)),
    (MAV.MAV_CMD_PREFLIGHT_STORAGE, (math.nan, 0)),
])
def test_a_command_with_nan_params_is_denied_and_the_vehicle_goes_on(ground, command, params):
    gcs = ground.tcp
    mark = gcs.command_long(command, *params)
    assert ack_result(gcs, command, mark) == MAV.MAV_RESULT_DENIED
    p = [*params, *([0.0] * (7 - len(params)))]
    mark = gcs.command_int(command, *p[:4], z=p[6])
    assert ack_result(gcs, command, mark) == MAV.MAV_RESULT_DENIED
    assert heartbeat(gcs).custom_mode == GUIDED
    assert not ground.bench.fcu.armed


def test_preflight_storage_writes_and_reads_the_parameters(ground):
    gcs, bench = ground.tcp, ground.bench
    path = Path(bench.fcu.hal.storage.dir) / STORAGE_NAME
    old = gcs.param_read("RTL_ALT").param_value
    try:
        mark = gcs.param_set("RTL_ALT", 1234.0)
        gcs.param_value("RTL_ALT", mark)
        mark = gcs.command_long(MAV.MAV_CMD_PREFLIGHT_STORAGE, 1, -1)
        ack = gcs.ack(MAV.MAV_CMD_PREFLIGHT_STORAGE, mark)
        assert ack.result == MAV.MAV_RESULT_ACCEPTED
        assert "RTL_ALT,1234" in path.read_text()
        bench.run_for(1.2)  # past the 1 Hz save: nothing is pending
        # the file changes behind the vehicle's back (a parameter file loaded onto the board: plain
        # NAME,value lines as a ground station writes them, without the vehicle's checksummed header) ...
        body = path.read_text().split("\n", 1)[1]
        path.write_text(body.replace("RTL_ALT,1234", "RTL_ALT,2345"))
        assert gcs.param_read("RTL_ALT").param_value == 1234.0
        # ... and a storage read brings it in
        assert gcs.long(MAV.MAV_CMD_PREFLIGHT_STORAGE, 0, -1) == MAV.MAV_RESULT_ACCEPTED
        assert gcs.param_read("RTL_ALT").param_value == 2345.0
        assert gcs.long(MAV.MAV_CMD_PREFLIGHT_STORAGE, 7, -1) == MAV.MAV_RESULT_DENIED
    finally:
        mark = gcs.param_set("RTL_ALT", old)
        gcs.param_value("RTL_ALT", mark)


def test_reboot_when_disarmed_realigns_and_is_ready_again(fresh):
    gcs = fresh.clients[0]
    ready(gcs)
    mark = gcs.command_long(MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    assert ack_result(gcs, MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, mark) == MAV.MAV_RESULT_ACCEPTED
    assert gcs.wait_text("Rebooting", since=mark)
    down = gcs.wait("SYS_STATUS", lambda m: not m.onboard_control_sensors_health & PREARM, since=mark, timeout_s=1)
    assert heartbeat(gcs).custom_mode == GUIDED
    up = gcs.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM, timeout_s=ALIGN_TIMEOUT_S)
    assert 1.0e6 <= up.t_us - down.t_us <= 4.0e6, "the estimator aligns again"
    assert gcs.long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
    mark = gcs.command_long(MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    assert ack_result(gcs, MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, mark) != MAV.MAV_RESULT_ACCEPTED  # armed
    assert gcs.long(MAV.MAV_CMD_PREFLIGHT_STORAGE, 1, -1) != MAV.MAV_RESULT_ACCEPTED
    assert gcs.long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0) == MAV.MAV_RESULT_ACCEPTED


def test_reboot_restarts_the_time_since_boot(fresh):
    gcs = fresh.clients[0]
    fresh.run_for(3.0)
    mark = gcs.command_long(MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    assert ack_result(gcs, MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, mark) == MAV.MAV_RESULT_ACCEPTED
    after = gcs.wait("SYSTEM_TIME", since=mark, timeout_s=1.0)
    assert after.msg.time_boot_ms < 1000, f"time_boot_ms {after.msg.time_boot_ms} just after a reboot"


def landed_state(gcs: Gcs, state: int, timeout_s: float) -> object:
    return gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == state, timeout_s=timeout_s)


def test_a_guided_flight_by_command(fresh):
    """Take-off, disarm refused, change speed, reposition, return to launch, land, then a forced disarm."""
    gcs = fresh.clients[0]
    assert gcs.long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 200_000) == 0
    ready(gcs)
    assert landed_state(gcs, MAV.MAV_LANDED_STATE_ON_GROUND, 1.0)
    mark = gcs.command_long(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
    assert ack_result(gcs, MAV.MAV_CMD_NAV_TAKEOFF, mark) != MAV.MAV_RESULT_ACCEPTED  # not armed yet
    assert gcs.long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
    assert gcs.long(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == MAV.MAV_RESULT_ACCEPTED
    home = gcs.wait("HOME_POSITION", timeout_s=1.0, since=0).msg  # sent unasked when home is set at arming
    assert lat_lon(home) == pytest.approx((HOME_LAT, HOME_LON), abs=1e-6)
    assert abs(gcs.wait("GLOBAL_POSITION_INT", timeout_s=1.0).msg.relative_alt) < 50  # about home now
    mark = gcs.mark()
    assert gcs.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 4800, timeout_s=20.0)
    assert landed_state(gcs, MAV.MAV_LANDED_STATE_IN_AIR, 5.0)
    assert gcs.received("EXTENDED_SYS_STATE", lambda m: m.landed_state == MAV.MAV_LANDED_STATE_TAKEOFF, since=mark)
    fresh.run_for(1.0)  # hovering: what a ground station shows in flight
    hud = gcs.wait("VFR_HUD", timeout_s=0.5).msg
    assert 20 <= hud.throttle <= 80 and hud.climb == pytest.approx(0.0, abs=0.3)
    servo = gcs.wait("SERVO_OUTPUT_RAW", timeout_s=0.5).msg
    assert all(1150 <= getattr(servo, f"servo{i}_raw") <= 1850 for i in range(1, 5)), servo
    battery = gcs.wait("BATTERY_STATUS", timeout_s=0.5).msg
    assert battery.current_battery > 1000  # cA: over 10 A to hover a 9 kg vehicle
    assert heartbeat(gcs).system_status == MAV.MAV_STATE_ACTIVE

    mark = gcs.command_long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack_result(gcs, MAV.MAV_CMD_COMPONENT_ARM_DISARM, mark) == MAV.MAV_RESULT_FAILED
    assert gcs.wait_text("Disarm refused", since=mark)
    assert gcs.long(MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) != MAV.MAV_RESULT_ACCEPTED

    assert gcs.long(MAV.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0, -1) == MAV.MAV_RESULT_ACCEPTED
    north_m = 15.0
    target_lat = HOME_LAT + north_m / 111_195.0
    mark = gcs.command_int(MAV.MAV_CMD_DO_REPOSITION, p1=-1, p2=1, p4=math.nan, x=round(target_lat * 1e7),
                           y=round(HOME_LON * 1e7), z=5.0, frame=MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert ack_result(gcs, MAV.MAV_CMD_DO_REPOSITION, mark) == MAV.MAV_RESULT_ACCEPTED

    def at_target(m) -> bool:
        return abs(m.lat * 1e-7 - target_lat) * 111_195.0 < 0.5 and abs(m.relative_alt - 5000) < 500

    there = gcs.wait("GLOBAL_POSITION_INT", at_target, since=mark, timeout_s=30.0)
    speeds = [rx.msg.groundspeed for rx in gcs.received("VFR_HUD", since=mark) if rx.t_us <= there.t_us]
    assert 2.5 <= max(speeds) <= 3.3, f"top speed {max(speeds):.2f} m/s after DO_CHANGE_SPEED 3 m/s"

    mark = gcs.command_int(MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert ack_result(gcs, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, mark) == MAV.MAV_RESULT_ACCEPTED
    assert heartbeat(gcs, lambda m: m.custom_mode == RTL)

    def over_home(m) -> bool:
        return abs(m.lat * 1e-7 - HOME_LAT) * 111_195.0 < 0.5 and abs(m.lon * 1e-7 - HOME_LON) * 75_000 < 0.5

    assert gcs.wait("GLOBAL_POSITION_INT", over_home, since=mark, timeout_s=40.0)
    assert gcs.long(MAV.MAV_CMD_NAV_LAND) == MAV.MAV_RESULT_ACCEPTED
    assert heartbeat(gcs, lambda m: m.custom_mode == LAND)
    assert landed_state(gcs, MAV.MAV_LANDED_STATE_LANDING, 2.0)
    assert heartbeat(gcs, lambda m: not m.base_mode & ARMED_FLAG, timeout_s=60.0)
    assert landed_state(gcs, MAV.MAV_LANDED_STATE_ON_GROUND, 2.0)
    assert gcs.wait_text("Disarmed", since=mark)

    # once more, and forced down
    assert set_mode(gcs, GUIDED) == MAV.MAV_RESULT_ACCEPTED
    assert gcs.long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
    assert gcs.long(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5) == MAV.MAV_RESULT_ACCEPTED
    assert landed_state(gcs, MAV.MAV_LANDED_STATE_IN_AIR, 10.0)
    assert gcs.long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE) == MAV.MAV_RESULT_ACCEPTED
    hb = heartbeat(gcs, lambda m: not m.base_mode & ARMED_FLAG, timeout_s=1.5)
    assert hb.system_status == MAV.MAV_STATE_STANDBY


def test_an_auto_mission_reports_each_item_reached(fresh):
    gcs = fresh.clients[0]
    items = small_mission(north_m=6.0, alt_m=3.0)
    assert gcs.upload(items).result == MAV.MAV_MISSION_ACCEPTED
    ready(gcs)
    assert gcs.long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
    mark = gcs.command_long(MAV.MAV_CMD_MISSION_START, 0, 0)
    assert ack_result(gcs, MAV.MAV_CMD_MISSION_START, mark) == MAV.MAV_RESULT_ACCEPTED
    assert heartbeat(gcs, lambda m: m.custom_mode == AUTO)
    running = gcs.wait("MISSION_CURRENT", lambda m: m.mission_mode == 1, since=mark, timeout_s=1.0).msg
    assert (running.total, running.mission_state) == (3, MAV.MISSION_STATE_ACTIVE)
    gcs.wait("HEARTBEAT", lambda m: not m.base_mode & ARMED_FLAG, since=mark, timeout_s=60.0)
    assert gcs.wait("MISSION_CURRENT", timeout_s=1.0).msg.mission_state == MAV.MISSION_STATE_COMPLETE
    reached = [rx.msg.seq for rx in gcs.received("MISSION_ITEM_REACHED", since=mark)]
    assert reached == [1, 2, 3]
    seqs = [rx.msg.seq for rx in gcs.received("MISSION_CURRENT", since=mark)]
    assert [s for i, s in enumerate(seqs) if i == 0 or s != seqs[i - 1]][:3] == [1, 2, 3]
    top = max(rx.msg.relative_alt for rx in gcs.received("GLOBAL_POSITION_INT", since=mark))
    assert top == pytest.approx(3000, abs=300)
    last = gcs.received("GLOBAL_POSITION_INT")[-1].msg
    assert (last.lat * 1e-7 - HOME_LAT) * 111_195.0 == pytest.approx(6.0, abs=0.5)


def test_do_gripper_is_acknowledged_only_when_the_jaws_confirm(tmp_path):
    """Release, then grab again (the vehicle is on the ground: the package stays between the jaws).
    The SITL's grasp constraint is the jaws' truth: it must change between IN_PROGRESS and ACCEPTED."""
    bench = Bench(SitlOptions(vehicle="arm", storage=tmp_path / "storage", speedup=0.0))
    try:
        gcs = bench.tcp()
        jaws = bench.sim.arm_sim
        assert jaws.holding  # the package is in the jaws at power-on
        for action, holding_after, text in ((0, False, "Gripper Released"), (1, True, "Gripper Grabbed")):
            mark = gcs.command_long(MAV.MAV_CMD_DO_GRIPPER, 1, action)
            first = gcs.wait("COMMAND_ACK", lambda m: m.command == MAV.MAV_CMD_DO_GRIPPER, since=mark)
            assert first.msg.result == MAV.MAV_RESULT_IN_PROGRESS
            assert jaws.holding is not holding_after  # nothing has moved yet
            final = gcs.ack(MAV.MAV_CMD_DO_GRIPPER, mark, timeout_s=5.0)
            assert final.result == MAV.MAV_RESULT_ACCEPTED
            assert jaws.holding is holding_after, "acknowledged before the jaws confirmed"
            done = gcs.received("COMMAND_ACK", lambda m: m.command == MAV.MAV_CMD_DO_GRIPPER, since=mark)
            assert [rx.msg.result for rx in done] == [MAV.MAV_RESULT_IN_PROGRESS, MAV.MAV_RESULT_ACCEPTED]
            assert done[1].t_us - done[0].t_us >= 50_000  # the jaws took time to move
            said = gcs.wait_text(text, since=mark)
            assert said.msg.severity == MAV.MAV_SEVERITY_INFO and said.t_us <= done[1].t_us + JITTER_US
        # already grabbed: ACCEPTED at once, no IN_PROGRESS
        mark = gcs.command_long(MAV.MAV_CMD_DO_GRIPPER, 1, 1)
        assert gcs.wait("COMMAND_ACK", since=mark).msg.result == MAV.MAV_RESULT_ACCEPTED
        mark = gcs.command_long(MAV.MAV_CMD_DO_GRIPPER, 1, 7)  # no such action
        assert gcs.ack(MAV.MAV_CMD_DO_GRIPPER, mark).result == MAV.MAV_RESULT_DENIED
    finally:
        bench.close()


# ====================================================================== 6. robustness
def test_garbage_and_truncated_frames_do_not_stop_the_vehicle(ground):
    gcs, bench = ground.tcp, ground.bench
    rng = random.Random(7)
    sock = gcs.conn.port
    before = gcs.wait("SYS_STATUS", timeout_s=1.0).msg.errors_comm
    frame = gcs.mav.command_long_encode(1, 1, MAV.MAV_CMD_REQUEST_MESSAGE, 0, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                        0, 0, 0, 0, 0, 0).pack(gcs.mav)
    junk = bytes(rng.randrange(256) for _ in range(3000))
    truncated = frame[: len(frame) // 2]
    bad_crc = frame[:-2] + struct.pack("<H", (struct.unpack("<H", frame[-2:])[0] ^ 0xFFFF))
    for chunk in (junk, truncated, b"\x00" * 300, bad_crc, b"\xfd\xff" + b"\x00" * 300, junk[:500], b"\x00" * 300):
        sock.sendall(chunk)
        bench.run_for(0.01)
    mark = gcs.mark()
    bench.run_for(3.0)
    assert len(gcs.received("HEARTBEAT", since=mark)) == 3
    after = gcs.received("SYS_STATUS", since=mark)[-1].msg.errors_comm
    assert after > before
    assert gcs.long(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == MAV.MAV_RESULT_ACCEPTED
    assert not bench.fcu.armed


def test_wait_timeouts_say_what_was_missing(ground):
    with pytest.raises(WaitTimeoutError, match="no MISSION_ITEM_REACHED"):
        ground.tcp.wait("MISSION_ITEM_REACHED", timeout_s=0.05)
