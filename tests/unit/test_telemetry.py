"""Telemetry encoders and their schedule, seen by a ground station's own pymavlink codec over in-memory links.

Expected values are worked out here from first principles (hand-built quaternions, the
textbook series for the length of a degree on the WGS-84 ellipsoid, MAVLink's enum
numbers), not with the FCU's own helpers.
"""

from __future__ import annotations

import math
from collections import Counter

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.estimation.interface import EstimatorHealth
from fcu.geo import GeoPoint
from fcu.mavlink.link import GcsLink
from fcu.mavlink.params import STREAM_RATE_GROUPS
from fcu.mavlink.telemetry import (
    ID,
    StreamScheduler,
    Timesync,
    send_statustext,
)
from fcu.messages import BatterySample, GnssSample
from fcu.status import StatusTextQueue, VehicleStatus

TICK_US = 2500
ORIGIN = GeoPoint(47.0, 8.0, 400.0)
ACCEPTED, DENIED = 0, 2


def deg_len_lat_m(lat_deg: float) -> float:
    """Length of one degree of latitude on WGS-84 (the usual cosine series, mm-accurate)."""
    p = math.radians(lat_deg)
    return 111132.92 - 559.82 * math.cos(2 * p) + 1.175 * math.cos(4 * p) - 0.0023 * math.cos(6 * p)


def deg_len_lon_m(lat_deg: float) -> float:
    """Length of one degree of longitude on WGS-84 at a latitude."""
    p = math.radians(lat_deg)
    return 111412.84 * math.cos(p) - 93.5 * math.cos(3 * p) + 0.118 * math.cos(5 * p)


def make_status(**kw) -> VehicleStatus:
    base = dict(
        t_us=5_500_000, mode=4, armed=False, flying=False, landed_state=1, system_status=3, valid=True,
        pos_ned_m=(0.0, 0.0, 0.0), vel_ned_m_s=(0.0, 0.0, 0.0), att_q=(1.0, 0.0, 0.0, 0.0),
        rate_frd_rad_s=(0.0, 0.0, 0.0), origin=ORIGIN, home_ned_m=None, home_yaw_rad=0.0, gnss=None,
        battery=None, ekf=EstimatorHealth(flags=0), throttle_frac=0.0, motor_pwm_us=(1000, 1000, 1000, 1000),
        servo_pwm_us=(), prearm_ok=False, prearm_reason="", mission_seq=0, mission_total=0, mission_state=0,
        gripper_state=0, manip_mode=-1, manip_stowed=True, payload_kg=0.0, sensors_present=0, sensors_enabled=0,
        sensors_health=0, boot_us=500_000,
    )
    base.update(kw)
    return VehicleStatus(**base)


class Wire:
    def __init__(self, n: int) -> None:
        self.rx = [bytearray() for _ in range(n)]
        self.tx = [bytearray() for _ in range(n)]

    def read(self, ch: int, max_bytes: int) -> bytes:
        data = bytes(self.rx[ch][:max_bytes])
        del self.rx[ch][:max_bytes]
        return data

    def write(self, ch: int, data: bytes) -> None:
        self.tx[ch] += data


class Gcs:
    def __init__(self, wire: Wire, ch: int) -> None:
        self.wire, self.ch = wire, ch
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True

    def send(self, msg) -> None:
        self.wire.rx[self.ch] += msg.pack(self.mav)

    def receive(self) -> list:
        data = bytes(self.wire.tx[self.ch])
        self.wire.tx[self.ch].clear()
        msgs = self.mav.parse_buffer(data) or []
        assert all(m.get_type() != "BAD_DATA" for m in msgs)
        return msgs


class Rig:
    """A two-channel link, a scheduler with SR groups for both, two ground stations, a fake clock."""

    def __init__(self, rates: list | None = None) -> None:
        self.t = 0
        self.wire = Wire(2)
        self.link = GcsLink(2, self.wire.read, self.wire.write, lambda: self.t)
        self.rates = rates if rates is not None else [STREAM_RATE_GROUPS[0](), STREAM_RATE_GROUPS[1]()]
        self.sched = StreamScheduler(lambda: self.t, self.rates)
        self.sched.register(self.link)
        Timesync(lambda: self.t).register(self.link)
        self.gcs = [Gcs(self.wire, 0), Gcs(self.wire, 1)]
        self.status = make_status()

    @property
    def ch(self):
        return self.link.channels

    def run(self, seconds: float, ch: int = 0) -> Counter:
        """Step the loop for ``seconds`` of fake clock; count what GCS ``ch`` received, by type."""
        return self.run_all(seconds)[ch]

    def run_all(self, seconds: float) -> list[Counter]:
        """Step the loop for ``seconds`` of fake clock; what each GCS received, by type."""
        counts = [Counter() for _ in self.gcs]
        for _ in range(round(seconds * 1e6 / TICK_US)):
            self.link.service()
            self.sched.update(self.status._replace(t_us=self.t), self.link.channels)
            self.t += TICK_US
            for c, g in zip(counts, self.gcs, strict=True):
                c.update(m.get_type() for m in g.receive())
        return counts

    def one(self, name: str, status: VehicleStatus, ch: int = 0):
        """Encode ``name`` from ``status``, send it, and return what the ground station decoded (or None)."""
        msg = self.sched.encode(name, status, self.ch[ch])
        if msg is None:
            return None
        self.ch[ch].send(msg)
        (got,) = self.gcs[ch].receive()
        assert got.get_type() == name
        return got


@pytest.fixture
def rig() -> Rig:
    return Rig()


# -- encoders ------------------------------------------------------------------------------
@pytest.mark.parametrize(("mode", "armed", "base"), [
    (4, True, 1 + 16 + 64 + 8 + 128),  # GUIDED armed: custom, stabilize, manual input, guided, armed
    (4, False, 1 + 16 + 64 + 8),
    (9, False, 1 + 16 + 64),  # LAND: no guided flag
    (3, True, 1 + 16 + 64 + 8 + 128),  # AUTO
    (0, True, 1 + 16 + 64 + 128),  # STABILIZE
])
def test_heartbeat(rig, mode, armed, base):
    m = rig.one("HEARTBEAT", make_status(mode=mode, armed=armed, system_status=4))
    assert (m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status) == (2, 3, base, mode, 4)
    assert m.get_srcSystem() == 1 and m.get_srcComponent() == 1


def test_global_position_int_from_origin_ned_and_home(rig):
    half = math.radians(-90.0) / 2  # yaw -90°: heading 270°
    st_ = make_status(pos_ned_m=(100.0, -50.0, -20.0), vel_ned_m_s=(1.5, -2.25, 0.5), home_ned_m=(0.0, 0.0, -2.0),
                      att_q=(math.cos(half), 0.0, 0.0, math.sin(half)))
    m = rig.one("GLOBAL_POSITION_INT", st_)
    assert abs(m.lat - round((47.0 + 100.0 / deg_len_lat_m(47.0)) * 1e7)) <= 1
    assert abs(m.lon - round((8.0 - 50.0 / deg_len_lon_m(47.0)) * 1e7)) <= 1
    assert (m.alt, m.relative_alt) == (420_000, 18_000)  # 400 m + 20 m AMSL; 20 m up less home's 2 m
    assert (m.vx, m.vy, m.vz, m.hdg) == (150, -225, 50, 27000)
    assert m.time_boot_ms == 5000


def test_global_position_int_without_origin_or_home(rig):
    m = rig.one("GLOBAL_POSITION_INT", make_status(origin=None, pos_ned_m=(3.0, 4.0, -7.5)))
    assert (m.lat, m.lon, m.alt, m.relative_alt) == (0, 0, 7500, 7500)


def test_heading_wraps_to_0_35999(rig):
    half = math.radians(359.996) / 2
    m = rig.one("GLOBAL_POSITION_INT", make_status(att_q=(math.cos(half), 0.0, 0.0, math.sin(half))))
    assert m.hdg == 0


def test_local_position_ned_only_when_valid(rig):
    m = rig.one("LOCAL_POSITION_NED", make_status(pos_ned_m=(1.0, 2.0, -3.0), vel_ned_m_s=(0.5, 0.0, -0.25)))
    assert (m.x, m.y, m.z, m.vx, m.vy, m.vz) == (1.0, 2.0, -3.0, 0.5, 0.0, -0.25)
    assert rig.one("LOCAL_POSITION_NED", make_status(valid=False)) is None


def test_gps_raw_int_from_the_ned_sample(rig):
    fix = GnssSample(t_us=4_500_000, pos_ned_m=(-200.0, 300.0, -12.0), vel_ned_m_s=(3.0, 4.0, -1.0), h_acc_m=0.7,
                     v_acc_m=1.25, s_acc_m_s=0.3, fix_type=3, num_sats=14)
    m = rig.one("GPS_RAW_INT", make_status(gnss=fix))
    assert abs(m.lat - round((47.0 - 200.0 / deg_len_lat_m(47.0)) * 1e7)) <= 1
    assert abs(m.lon - round((8.0 + 300.0 / deg_len_lon_m(47.0)) * 1e7)) <= 1
    assert (m.alt, m.fix_type, m.satellites_visible) == (412_000, 3, 14)
    assert (m.vel, m.cog) == (500, round(math.degrees(math.atan2(4.0, 3.0)) * 100))  # 5 m/s at 53.13°
    assert (m.eph, m.epv, m.h_acc, m.v_acc, m.vel_acc) == (70, 125, 700, 1250, 300)
    assert m.time_usec == 4_000_000


def test_gps_raw_int_without_receiver(rig):
    m = rig.one("GPS_RAW_INT", make_status())
    assert (m.fix_type, m.lat, m.lon, m.eph, m.epv, m.satellites_visible) == (0, 0, 0, 65535, 65535, 255)


def test_sys_status_bitmasks_prearm_and_battery(rig):
    prearm = 0x10000000
    bat = BatterySample(t_us=0, voltage_v=22.2, current_a=12.34, consumed_mah=1500.0, remaining_frac=0.56)
    st_ = make_status(sensors_present=0b1111, sensors_enabled=0b0111, sensors_health=0b0011, battery=bat)
    m = rig.one("SYS_STATUS", st_._replace(prearm_ok=False))
    assert (m.onboard_control_sensors_present, m.onboard_control_sensors_enabled,
            m.onboard_control_sensors_health) == (0b1111 | prearm, 0b0111 | prearm, 0b0011)
    assert (m.voltage_battery, m.current_battery, m.battery_remaining) == (22200, 1234, 56)
    m = rig.one("SYS_STATUS", st_._replace(prearm_ok=True))
    assert m.onboard_control_sensors_health == 0b0011 | prearm
    m = rig.one("SYS_STATUS", make_status())  # no battery monitor: the unknowns
    assert (m.voltage_battery, m.current_battery, m.battery_remaining) == (65535, -1, -1)


def test_attitude_from_a_hand_built_quaternion(rig):
    roll = math.radians(10.0)
    m = rig.one("ATTITUDE", make_status(att_q=(math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0),
                                        rate_frd_rad_s=(0.1, -0.2, 0.3)))
    assert m.roll == pytest.approx(roll, abs=1e-6) and abs(m.pitch) < 1e-6 and abs(m.yaw) < 1e-6
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx((0.1, -0.2, 0.3), abs=1e-6)
    pitch = math.radians(-20.0)
    m = rig.one("ATTITUDE", make_status(att_q=(math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0)))
    assert m.pitch == pytest.approx(pitch, abs=1e-6) and abs(m.roll) < 1e-6


def test_vfr_hud(rig):
    half = math.radians(-90.0) / 2
    m = rig.one("VFR_HUD", make_status(vel_ned_m_s=(3.0, 4.0, -1.0), throttle_frac=0.42, pos_ned_m=(0.0, 0.0, -30.0),
                                       att_q=(math.cos(half), 0.0, 0.0, math.sin(half))))
    assert (m.airspeed, m.groundspeed, m.heading, m.throttle) == (5.0, 5.0, 270, 42)
    assert (m.alt, m.climb) == (430.0, 1.0)


def test_battery_status(rig):
    assert rig.one("BATTERY_STATUS", make_status()) is None
    bat = BatterySample(t_us=0, voltage_v=48.6, current_a=30.5, consumed_mah=2100.4, remaining_frac=0.73)
    m = rig.one("BATTERY_STATUS", make_status(battery=bat))
    assert m.voltages[0] == 48600 and set(m.voltages[1:]) == {65535}
    assert (m.current_battery, m.current_consumed, m.battery_remaining, m.temperature) == (3050, 2100, 73, 32767)


def test_home_position_and_origin(rig):
    assert rig.one("HOME_POSITION", make_status()) is None
    half = math.radians(90.0) / 2
    m = rig.one("HOME_POSITION", make_status(home_ned_m=(10.0, 0.0, -1.0), home_yaw_rad=math.radians(90.0)))
    assert abs(m.latitude - round((47.0 + 10.0 / deg_len_lat_m(47.0)) * 1e7)) <= 1
    assert (m.longitude, m.altitude, m.x, m.y, m.z) == (80_000_000, 401_000, 10.0, 0.0, -1.0)
    assert list(m.q) == pytest.approx([math.cos(half), 0.0, 0.0, math.sin(half)], abs=1e-6)
    m = rig.one("GPS_GLOBAL_ORIGIN", make_status())
    assert (m.latitude, m.longitude, m.altitude) == (470_000_000, 80_000_000, 400_000)
    assert rig.one("GPS_GLOBAL_ORIGIN", make_status(origin=None)) is None


def test_extended_sys_state_mission_current_servo_ekf_time(rig):
    m = rig.one("EXTENDED_SYS_STATE", make_status(landed_state=2))
    assert (m.vtol_state, m.landed_state) == (3, 2)  # MAV_VTOL_STATE_MC, IN_AIR
    m = rig.one("MISSION_CURRENT", make_status(mode=3, mission_seq=4, mission_total=9, mission_state=3))
    assert (m.seq, m.total, m.mission_state, m.mission_mode) == (4, 9, 3, 1)
    assert rig.one("MISSION_CURRENT", make_status(mode=4)).mission_mode == 0
    m = rig.one("SERVO_OUTPUT_RAW", make_status(motor_pwm_us=(1100, 1200, 1300, 1400),
                                                servo_pwm_us=((5, 1500), (9, 1900), (16, 1234), (17, 1000))))
    assert [getattr(m, f"servo{i}_raw") for i in range(1, 17)] == \
        [1100, 1200, 1300, 1400, 1500, 0, 0, 0, 1900, 0, 0, 0, 0, 0, 0, 1234]
    ekf = EstimatorHealth(flags=0b1_0000_0111, velocity_ratio=0.25, pos_horiz_ratio=0.64, pos_vert_ratio=1.44,
                          mag_ratio=0.0)
    m = rig.one("EKF_STATUS_REPORT", make_status(ekf=ekf))
    assert m.flags == 0b1_0000_0111
    assert (m.velocity_variance, m.pos_horiz_variance, m.pos_vert_variance, m.compass_variance) == \
        pytest.approx((0.5, 0.8, 1.2, 0.0), abs=1e-6)
    m = rig.one("SYSTEM_TIME", make_status())
    assert (m.time_unix_usec, m.time_boot_ms) == (0, 5000)


def test_autopilot_version(rig):
    m = rig.one("AUTOPILOT_VERSION", make_status())
    caps = m.capabilities
    for bit in (4, 8, 128, 256, 8192, 2, 131072, 1, 16384):  # MISSION_INT, COMMAND_INT, SET_POSITION_TARGET_
        assert caps & bit, bit  # LOCAL_NED and GLOBAL_INT, MAVLINK2, PARAM_FLOAT, PARAM_ENCODE_C_CAST, MISSION_FLOAT,
        # MISSION_FENCE
    for bit in (16, 32, 32768):  # not: BYTEWISE, FTP, MISSION_RALLY
        assert not caps & bit, bit
    assert m.flight_sw_version >> 8 == 0x040500


def test_encode_by_id_and_unknown(rig):
    assert rig.sched.encode(0, make_status(), rig.ch[0]).get_type() == "HEARTBEAT"
    assert rig.sched.encode("NO_SUCH_MESSAGE", make_status(), rig.ch[0]) is None
    assert rig.sched.encode(9999, make_status(), rig.ch[0]) is None
    assert rig.sched.encode("RAW_IMU", make_status(), rig.ch[0]) is None  # a real message this vehicle lacks


finite_or_not = st.floats(allow_nan=True, allow_infinity=True)
vec3 = st.tuples(finite_or_not, finite_or_not, finite_or_not)


@settings(max_examples=60, deadline=None)
@given(pos=vec3, vel=vec3, rates=vec3, q=st.tuples(finite_or_not, finite_or_not, finite_or_not, finite_or_not),
       x=finite_or_not, mode=st.integers(-10, 2**40), n=st.integers(-(2**40), 2**40), home=st.none() | vec3)
def test_every_encoder_is_total(pos, vel, rates, q, x, mode, n, home):
    """Whatever the status holds, every encoder gives a message that packs and parses, or None."""
    r = Rig()
    st_ = make_status(
        mode=mode, pos_ned_m=pos, vel_ned_m_s=vel, rate_frd_rad_s=rates, att_q=q, home_ned_m=home, home_yaw_rad=x,
        throttle_frac=x, mission_seq=n, mission_total=n, landed_state=n, system_status=n, sensors_present=n,
        motor_pwm_us=(n, n, x, x), servo_pwm_us=((5, n), (n, 1500), (9, x)),
        gnss=GnssSample(0, pos, vel, x, x, x, n, n), battery=BatterySample(0, x, x, x, x),
        ekf=EstimatorHealth(n, x, x, x, x), origin=GeoPoint(x, x, x) if math.isfinite(x) else ORIGIN)
    for name in ID:
        msg = r.sched.encode(name, st_, r.ch[0])
        if msg is not None:
            r.ch[0].send(msg)
            assert [m.get_type() for m in r.gcs[0].receive()] == [name]
    assert r.sched.encode_errors == 0


# -- schedule ---------------------------------------------------------------------------------
def quiet_rates() -> list:
    rates = [STREAM_RATE_GROUPS[0](), STREAM_RATE_GROUPS[1]()]
    for g in rates:
        for attr in ("raw_sens", "ext_stat", "rc_chan", "position", "extra1", "extra2", "extra3"):
            setattr(g, attr, 0)
    return rates


def test_defaults_heartbeat_1hz_and_sr_groups():
    r = Rig()
    counts = r.run(10.0)
    assert counts["HEARTBEAT"] == 10
    for name in ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "SYS_STATUS", "GPS_RAW_INT",
                 "MISSION_CURRENT", "SERVO_OUTPUT_RAW", "VFR_HUD", "SYSTEM_TIME", "EKF_STATUS_REPORT"):
        assert counts[name] == 40, name  # SRn_* default 4 Hz
    assert counts["BATTERY_STATUS"] == 0  # no battery monitor in this status
    for name in ("HOME_POSITION", "EXTENDED_SYS_STATE", "AUTOPILOT_VERSION", "ATTITUDE_QUATERNION"):
        assert counts[name] == 0, name  # in no stream group (as ArduPilot)


def test_all_groups_off_leaves_heartbeat_only():
    r = Rig(quiet_rates())
    assert r.run(10.0) == Counter({"HEARTBEAT": 10})


def test_channel_without_sr_group_streams_heartbeat_only():
    r = Rig([STREAM_RATE_GROUPS[0]()])
    assert r.run(5.0, ch=1) == Counter({"HEARTBEAT": 5})


@pytest.mark.parametrize(("msg", "interval_us", "expected"), [
    ("ATTITUDE", 20_000, 500),  # 50 Hz
    ("ATTITUDE", 100_000, 100),
    ("GLOBAL_POSITION_INT", 333_333, 30),  # 3 Hz from a non-tick-multiple interval
    ("EXTENDED_SYS_STATE", 1_000_000, 10),  # a message in no group
    ("ATTITUDE", 3_125, 3200),  # the fastest accepted: 320 Hz on a 400 Hz loop
])
def test_set_message_interval_achieved_rate(msg, interval_us, expected):
    r = Rig(quiet_rates())
    assert r.sched.set_interval(0, ID[msg], interval_us) == ACCEPTED
    assert r.sched.get_interval(0, ID[msg]) == interval_us
    counts = r.run(10.0)
    assert abs(counts[msg] - expected) <= 1
    assert r.run(1.0, ch=1)[msg] == 0  # per channel


def test_set_message_interval_semantics(rig):
    att = ID["ATTITUDE"]
    assert rig.sched.get_interval(0, att) == 250_000  # from SR0_EXTRA1 = 4
    assert rig.sched.set_interval(0, att, -1) == ACCEPTED
    assert rig.sched.get_interval(0, att) == -1
    assert rig.run(2.0)["ATTITUDE"] == 0
    assert rig.sched.set_interval(0, att, 0) == ACCEPTED  # back to the default: the group's rate
    assert rig.sched.get_interval(0, att) == 250_000
    assert abs(rig.run(2.0)["ATTITUDE"] - 8) <= 1
    assert rig.sched.set_interval(0, att, 120e6) == ACCEPTED and rig.sched.get_interval(0, att) == 60_000_000
    for bad in (-2, 1000, math.nan, math.inf):
        assert rig.sched.set_interval(0, att, bad) == DENIED
    assert rig.sched.set_interval(0, 9999, 100_000) == DENIED  # no such message here
    assert rig.sched.set_interval(0, ID["HEARTBEAT"], -1) == DENIED  # HEARTBEAT always goes
    assert rig.sched.get_interval(0, 9999) == 0  # not available
    assert rig.sched.get_interval(0, ID["HOME_POSITION"]) == -1  # available, not streamed
    assert rig.sched.get_interval(0, ID["HEARTBEAT"]) == 1_000_000
    assert rig.sched.set_interval(1, 30.0, 50_000.0) == ACCEPTED  # COMMAND_LONG floats
    assert rig.sched.get_interval(1, 30.0) == 50_000
    assert rig.sched.set_interval(1, 30.5, 50_000) == DENIED


def request_stream(rig: Rig, stream_id: int, rate: int, start: int = 1, ch: int = 0) -> None:
    g = rig.gcs[ch]
    g.send(g.mav.request_data_stream_encode(1, 1, stream_id, rate, start))


def test_request_data_stream_rates():
    r = Rig(quiet_rates())
    request_stream(r, mavlink.MAV_DATA_STREAM_POSITION, 3)
    request_stream(r, mavlink.MAV_DATA_STREAM_EXTRA1, 10)
    counts = r.run(10.0)
    assert abs(counts["GLOBAL_POSITION_INT"] - 30) <= 1 and abs(counts["LOCAL_POSITION_NED"] - 30) <= 1
    assert abs(counts["ATTITUDE"] - 100) <= 1
    assert counts["SYS_STATUS"] == 0 and counts["VFR_HUD"] == 0
    request_stream(r, mavlink.MAV_DATA_STREAM_EXTRA1, 10, start=0)
    request_stream(r, mavlink.MAV_DATA_STREAM_ALL, 2)
    counts = r.run(10.0)
    for name in ("GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS", "VFR_HUD", "SYSTEM_TIME", "SERVO_OUTPUT_RAW"):
        assert abs(counts[name] - 20) <= 1, name
    assert counts["HEARTBEAT"] == 10
    request_stream(r, mavlink.MAV_DATA_STREAM_ALL, 0, start=0)
    assert r.run(5.0) == Counter({"HEARTBEAT": 5})


def test_request_data_stream_retimes_a_set_message_interval(rig):
    """ArduPilot: a stream rate re-times every message in its group, whatever SET_MESSAGE_INTERVAL said."""
    rig.sched.set_interval(0, ID["ATTITUDE"], 20_000)
    request_stream(rig, mavlink.MAV_DATA_STREAM_EXTRA1, 5)
    rig.run(0.01)
    assert rig.sched.get_interval(0, ID["ATTITUDE"]) == 200_000
    request_stream(rig, mavlink.MAV_DATA_STREAM_EXTRA1, 5, start=7)  # not 0 or 1: ignored
    request_stream(rig, 99, 5)  # no such stream: ignored
    rig.run(0.01)
    assert rig.sched.get_interval(0, ID["ATTITUDE"]) == 200_000


def test_sr_parameter_change_retimes_its_link(rig):
    rig.sched.param_changed("SR1_EXTRA1", 10)
    rig.sched.param_changed("SR9_NOPE", 10)
    rig.sched.param_changed("WPNAV_SPEED", 10)
    assert rig.sched.get_interval(1, ID["ATTITUDE"]) == 100_000
    assert rig.sched.get_interval(0, ID["ATTITUDE"]) == 250_000


def test_nothing_is_built_before_it_is_due():
    r = Rig(quiet_rates())
    calls: Counter = Counter()
    for msg_id, enc in list(r.sched.encoders.items()):
        def counting(status, ch, _enc=enc, _id=msg_id):
            calls[_id] += 1
            return _enc(status, ch)
        r.sched.encoders[msg_id] = counting
    r.sched.set_interval(0, ID["ATTITUDE"], 100_000)
    counts = r.run(3.0)
    assert calls == Counter({ID["HEARTBEAT"]: 6, ID["ATTITUDE"]: 30})  # 3 heartbeats on each of two links
    assert counts["ATTITUDE"] == 30


def test_due_says_when_an_update_would_send():
    r = Rig(quiet_rates())
    assert r.sched.due()  # before the first update
    r.run(0.01)  # the first HEARTBEAT went at t = 0
    assert not r.sched.due()
    r.t = 1_000_000
    assert r.sched.due()
    r.run(0.0025)
    assert not r.sched.due()
    r.sched.request_once(ID["SYSTEM_TIME"], 0)
    assert r.sched.due()


def test_home_being_set_sends_home_and_origin_once_to_every_link():
    r = Rig(quiet_rates())
    assert all(c["HOME_POSITION"] == 0 for c in r.run_all(0.5))
    r.status = r.status._replace(home_ned_m=(1.0, 2.0, 0.0))
    for counts in r.run_all(2.0):
        assert counts["HOME_POSITION"] == 1 and counts["GPS_GLOBAL_ORIGIN"] == 1
    r.status = r.status._replace(home_ned_m=(math.nan, 2.0, 0.0))  # not a home: nothing, and no resend each tick
    assert all(c["HOME_POSITION"] == 0 for c in r.run_all(1.0))


def test_request_once(rig):
    rig.run(0.1)
    assert rig.sched.request_once(ID["AUTOPILOT_VERSION"], 1)
    assert not rig.sched.request_once(9999, 1)
    counts = rig.run(1.0, ch=1)
    assert counts["AUTOPILOT_VERSION"] == 1


# -- other services ---------------------------------------------------------------------------
def test_timesync_replies_with_clock_in_ns(rig):
    rig.t = 1_234_567
    rig.gcs[0].send(rig.gcs[0].mav.timesync_encode(0, 987654321))
    rig.gcs[0].send(rig.gcs[0].mav.timesync_encode(55, 42))  # someone's reply: not ours to answer
    rig.link.service()
    (m,) = [m for m in rig.gcs[0].receive() if m.get_type() == "TIMESYNC"]
    assert (m.tc1, m.ts1) == (1_234_567_000, 987654321)


def test_statustext_drains_the_queue_to_every_link(rig):
    q = StatusTextQueue()
    q.push(1, 4, "PreArm: EKF not ready")
    q.push(2, 6, "Frame: QUAD/X é")
    q.push(3, 99, "x" * 60)
    assert send_statustext(q, rig.link) == 3 and not q.pending
    assert send_statustext(q, rig.link) == 0
    for ch in (0, 1):
        got = [(m.severity, m.text) for m in rig.gcs[ch].receive()]
        assert got == [(4, "PreArm: EKF not ready"), (6, "Frame: QUAD/X ?"), (6, "x" * 50)]
