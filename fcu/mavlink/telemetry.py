"""Telemetry: encoders from :class:`~fcu.status.VehicleStatus` to MAVLink messages, and their schedule.

Every encoder is ``encode_x(status, ch) -> message | None`` (None: nothing to say, as
ArduPilot sends no HOME_POSITION before home is set). They are total: a NaN or an
infinity in the status becomes the field's "unknown" value or a clamped integer, never
an exception, because a ground station must keep hearing the vehicle whatever the
estimator says.

What each message carries follows ArduPilot (``libraries/GCS_MAVLink/GCS_Common.cpp``,
``ArduCopter/GCS_Mavlink.cpp``, ``AP_GPS::send_mavlink_gps_raw``,
``NavEKF3_core::send_status_report``); the differences are said where they are.

:class:`StreamScheduler` keeps, per channel and per message, the interval at which it is
sent: the rate of the message's stream group (ArduCopter's groups, from the SRn_*
parameters or REQUEST_DATA_STREAM), or a per-message interval from
SET_MESSAGE_INTERVAL. HEARTBEAT goes at 1 Hz on every channel. :meth:`StreamScheduler.update`
runs every 400 Hz tick and costs one comparison per channel when nothing is due: no
message is built before its time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from fcu.geo import GeoPoint, ned_to_geo
from fcu.geometry import is_finite3, quat_rotate_inv, quat_to_euler
from fcu.mavlink.link import Channel, GcsLink
from fcu.mavlink.link import mavlink as mav
from fcu.status import STATUSTEXT_MAX_CHARS, StatusTextQueue, VehicleStatus

Message = mav.MAVLink_message
Encoder = Callable[[VehicleStatus, Channel], Message | None]

UINT16_MAX = 0xFFFF
INT16_MAX = 0x7FFF
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
UINT32_MASK = 0xFFFFFFFF
FLOAT32_MAX = 3.4028234663852886e38
US_PER_S = 1_000_000
HEARTBEAT_INTERVAL_US = 1_000_000  # 1 Hz on every channel, as ArduPilot
MAX_INTERVAL_US = 60_000_000  # ArduPilot caps every interval at 60 s
MAIN_LOOP_PERIOD_US = 2500  # the FCU tick; nothing can be sent more often than once a tick
MAX_RATE_FRACTION = 0.8  # ArduPilot refuses intervals faster than 0.8 × the loop rate (cap_message_interval)

# ArduCopter mode numbers in which base_mode carries MAV_MODE_FLAG_GUIDED_ENABLED
# (GCS_MAVLINK_Copter::base_mode): AUTO, GUIDED, LOITER, RTL, CIRCLE, POSHOLD, BRAKE,
# AVOID_ADSB, SMART_RTL, FOLLOW.
GUIDED_FLAG_MODES = frozenset({3, 4, 5, 6, 7, 16, 17, 19, 21, 23})
MODE_AUTO = 3  # ArduCopter AUTO: the mode that runs the mission (MISSION_CURRENT.mission_mode = 1)

# AUTOPILOT_VERSION.capabilities. ArduCopter sets MISSION_FLOAT, MISSION_INT, COMMAND_INT,
# SET_POSITION_TARGET_LOCAL_NED / GLOBAL_INT, FLIGHT_TERMINATION, SET_ATTITUDE_TARGET, and
# from GCS_Common PARAM_FLOAT, COMPASS_CALIBRATION, MAVLINK2, and FENCE / RALLY / FTP when
# built with them. Here only what this vehicle does: the fence (MISSION_FENCE: the mission
# protocol's FENCE type, which QGroundControl looks for), no rally, FTP, compass
# calibration, attitude targets or termination; MISSION_ITEM (float) is served. PARAM_FLOAT is
# ArduPilot's (deprecated) bit for its C-cast parameter encoding; PARAM_ENCODE_C_CAST is
# the bit that now says so (common.xml). MAVSDK picks the encoding from HEARTBEAT.autopilot
# (ARDUPILOTMEGA → C cast), QGroundControl from the firmware type; both bits agree with that.
CAPABILITIES = (
    mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
)
# The ArduCopter release whose MAVLink behaviour this vehicle follows, reported as
# AUTOPILOT_VERSION.flight_sw_version (major, minor, patch, FIRMWARE_VERSION_TYPE).
# Ground stations gate ArduPilot features on it (QGroundControl's APM plugin, MAVProxy).
FLIGHT_SW_VERSION = (4, 5, 0, mav.FIRMWARE_VERSION_TYPE_DEV)
FLIGHT_CUSTOM_VERSION = b"quadarm\x00"  # 8 bytes where ArduPilot puts its git hash


# -- safe field conversion ---------------------------------------------------------
def _int(x: float, lo: int, hi: int, default: int) -> int:
    """``x`` rounded to an integer in [lo, hi]; ``default`` when it is not a finite number."""
    try:
        if not math.isfinite(x):
            return default
        v = round(x)
    except (TypeError, ValueError, OverflowError):
        return default
    return lo if v < lo else hi if v > hi else v


def _float(x: float) -> float:
    """``x`` as a float32 field takes it: NaN when it is not a number, ±inf beyond float32's range."""
    try:
        v = float(x)
    except (TypeError, ValueError, OverflowError):
        return math.nan
    if abs(v) > FLOAT32_MAX and math.isfinite(v):
        return math.copysign(math.inf, v)
    return v


def _time_boot_ms(status: VehicleStatus) -> int:
    """Milliseconds since boot, wrapped to uint32 as ArduPilot's AP_HAL::millis()."""
    return _int((status.t_us - status.boot_us) // 1000, 0, 2**63, 0) & UINT32_MASK


def _time_boot_us(status: VehicleStatus) -> int:
    return _int(status.t_us - status.boot_us, 0, 2**63, 0)


def _cdeg_heading(yaw_rad: float) -> int:
    """Heading in centidegrees 0..35999 (GLOBAL_POSITION_INT.hdg), UINT16_MAX when unknown."""
    try:
        if not math.isfinite(yaw_rad):
            return UINT16_MAX
        return round(math.degrees(yaw_rad) * 100.0) % 36000
    except (TypeError, ValueError, OverflowError):
        return UINT16_MAX


def _yaw(status: VehicleStatus) -> float:
    try:
        return quat_to_euler(status.att_q)[2]
    except (TypeError, ValueError, IndexError):
        return math.nan


def _deg_e7(deg: float) -> int:
    return _int(deg * 1e7, INT32_MIN, INT32_MAX, 0)


def _geo(origin: GeoPoint | None, ned_m: Sequence[float] | None) -> GeoPoint | None:
    """The geodetic point of a local NED position, or None when it cannot be said."""
    if origin is None or ned_m is None:
        return None
    try:
        if not is_finite3(ned_m):
            return None
        point = ned_to_geo(origin, (ned_m[0], ned_m[1], ned_m[2]))
    except (TypeError, ValueError, IndexError, OverflowError, ZeroDivisionError):
        return None
    if not (math.isfinite(point.lat_deg) and math.isfinite(point.lon_deg) and math.isfinite(point.alt_amsl_m)):
        return None
    return point


# -- encoders ------------------------------------------------------------------------
def base_mode(status: VehicleStatus) -> int:
    """HEARTBEAT.base_mode as ArduCopter fills it: custom mode, stabilize, manual input, guided, armed."""
    flags = (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
             | mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
    if status.mode in GUIDED_FLAG_MODES:
        flags |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
    if status.armed:
        flags |= mav.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def encode_heartbeat(status: VehicleStatus, ch: Channel) -> Message:
    """HEARTBEAT: quadrotor, ArduPilot autopilot, ArduCopter mode number as custom_mode, MAV_STATE."""
    return ch.mav.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode(status),
                                   _int(status.mode, 0, UINT32_MASK, 0),
                                   _int(status.system_status, 0, 255, mav.MAV_STATE_UNINIT))


def sensor_bits(status: VehicleStatus) -> tuple[int, int, int]:
    """SYS_STATUS present / enabled / health, with MAV_SYS_STATUS_PREARM_CHECK.

    As ArduPilot: the pre-arm bit is present and enabled always, healthy when the arming
    checks pass (QGroundControl's "Ready to fly", MAVSDK's ``health.is_armable``). Once
    armed the checks passed, so the bit stays healthy while armed.
    """
    prearm = mav.MAV_SYS_STATUS_PREARM_CHECK
    present = (_int(status.sensors_present, 0, UINT32_MASK, 0) | prearm) & UINT32_MASK
    enabled = (_int(status.sensors_enabled, 0, UINT32_MASK, 0) | prearm) & UINT32_MASK
    health = _int(status.sensors_health, 0, UINT32_MASK, 0) & ~prearm
    if status.prearm_ok or status.armed:
        health |= prearm
    return present, enabled, health & UINT32_MASK


def _battery_fields(status: VehicleStatus) -> tuple[int, int, int]:
    """(voltage mV, current cA, remaining %) with MAVLink's unknowns (UINT16_MAX, -1, -1)."""
    b = status.battery
    if b is None:
        return UINT16_MAX, -1, -1
    return (_int(b.voltage_v * 1000.0, 0, UINT16_MAX - 1, UINT16_MAX),
            _int(b.current_a * 100.0, -INT16_MAX, INT16_MAX, -1),
            _int(b.remaining_frac * 100.0, 0, 100, -1))


def encode_sys_status(status: VehicleStatus, ch: Channel) -> Message:
    """SYS_STATUS: sensor bitmasks, battery, and this link's receive errors (as ArduPilot's errors_comm) and
    drop rate (``drop_rate_comm``, c%: messages dropped by the link's input budget over those received since
    boot; ArduPilot sends 0)."""
    present, enabled, health = sensor_bits(status)
    mv, ca, pct = _battery_fields(status)
    st = ch.stats
    errors_comm = _int(st.rx_bad, 0, UINT16_MAX, 0)
    received = st.rx_msgs + st.rx_dropped
    drop_rate = _int(10_000 * st.rx_dropped / received, 0, 10_000, 0) if received else 0
    return ch.mav.sys_status_encode(present, enabled, health, 0, mv, ca, pct, drop_rate, errors_comm, 0, 0, 0, 0)


def encode_attitude(status: VehicleStatus, ch: Channel) -> Message:
    """ATTITUDE: ZYX Euler angles of the estimate (rad) and body rates (rad/s)."""
    try:
        roll, pitch, yaw = quat_to_euler(status.att_q)
    except (TypeError, ValueError, IndexError):
        roll = pitch = yaw = math.nan
    p, q, r = (_float(w) for w in status.rate_frd_rad_s)
    return ch.mav.attitude_encode(_time_boot_ms(status), _float(roll), _float(pitch), _float(yaw), p, q, r)


def encode_simstate(status: VehicleStatus, ch: Channel) -> Message | None:
    """SIMSTATE (ArduPilot's SITL message): the simulator's true attitude (rad), the specific force the
    accelerometer would read (m/s², body FRD), the body rates (rad/s) and the position (degE7); none
    without a simulator, as on a board."""
    t = status.truth
    if t is None or status.origin is None:
        return None
    try:
        roll, pitch, yaw = quat_to_euler(t.att_q)
        a = t.accel_ned_m_s2
        f = quat_rotate_inv(t.att_q, (a[0], a[1], a[2] - 9.80665))
    except (TypeError, ValueError, IndexError):
        return None
    point = _geo(status.origin, t.pos_ned_m)
    lat, lon = (0, 0) if point is None else (_deg_e7(point.lat_deg), _deg_e7(point.lon_deg))
    p, q, r = (_float(w) for w in t.rate_frd_rad_s)
    return ch.mav.simstate_encode(_float(roll), _float(pitch), _float(yaw), _float(f[0]), _float(f[1]),
                                  _float(f[2]), p, q, r, lat, lon)


def encode_vibration(status: VehicleStatus, ch: Channel) -> Message:
    """VIBRATION: the accelerometer's vibration levels (m/s², fcu/vibration.py) and the clip count of IMU 0."""
    x, y, z = (_float(v) for v in status.vibration_m_s2)
    clip = _int(status.clipping, 0, 2**32 - 1, 0)
    return ch.mav.vibration_encode(status.t_us, x, y, z, clip, 0, 0)


def encode_attitude_quaternion(status: VehicleStatus, ch: Channel) -> Message:
    """ATTITUDE_QUATERNION: the body-to-NED quaternion (w, x, y, z) and body rates."""
    w, x, y, z = (_float(c) for c in status.att_q)
    p, q, r = (_float(c) for c in status.rate_frd_rad_s)
    return ch.mav.attitude_quaternion_encode(_time_boot_ms(status), w, x, y, z, p, q, r, (0.0, 0.0, 0.0, 0.0))


def encode_local_position_ned(status: VehicleStatus, ch: Channel) -> Message | None:
    """LOCAL_POSITION_NED about the EKF origin; none while the estimate is not valid (as ArduPilot)."""
    if not status.valid:
        return None
    x, y, z = (_float(c) for c in status.pos_ned_m)
    vx, vy, vz = (_float(c) for c in status.vel_ned_m_s)
    return ch.mav.local_position_ned_encode(_time_boot_ms(status), x, y, z, vx, vy, vz)


def encode_global_position_int(status: VehicleStatus, ch: Channel) -> Message:
    """GLOBAL_POSITION_INT: origin + NED estimate as degE7, AMSL and above-home altitude in mm, cm/s, cdeg.

    Like ArduPilot it is always sent; before there is an origin the position is 0, 0 (a
    Location that was never set) and the altitudes are about the local origin.
    """
    point = _geo(status.origin, status.pos_ned_m)
    pos_d = _float(status.pos_ned_m[2])
    if point is None:
        lat = lon = 0
        alt_mm = _int(-pos_d * 1000.0, INT32_MIN, INT32_MAX, 0)
    else:
        lat, lon = _deg_e7(point.lat_deg), _deg_e7(point.lon_deg)
        alt_mm = _int(point.alt_amsl_m * 1000.0, INT32_MIN, INT32_MAX, 0)
    home_d = 0.0 if status.home_ned_m is None else _float(status.home_ned_m[2])
    rel_mm = _int((home_d - pos_d) * 1000.0, INT32_MIN, INT32_MAX, 0)
    vx, vy, vz = (_int(c * 100.0, -INT16_MAX, INT16_MAX, 0) for c in status.vel_ned_m_s)
    return ch.mav.global_position_int_encode(_time_boot_ms(status), lat, lon, alt_mm, rel_mm, vx, vy, vz,
                                             _cdeg_heading(_yaw(status)))


def encode_gps_raw_int(status: VehicleStatus, ch: Channel) -> Message:
    """GPS_RAW_INT from the newest GNSS fix (which is NED about the origin: converted back to degE7).

    eph / epv: the receiver gives no DOP, so they carry the 1-σ accuracies in cm (the
    fields' original "HDOP in cm" definition; an accuracy of 1.2 m reads as HDOP 1.2). The
    accuracies proper are in h_acc / v_acc (mm) and vel_acc (mm/s). No receiver: fix type
    NO_GPS, as ArduPilot.
    """
    g = status.gnss
    if g is None:
        return ch.mav.gps_raw_int_encode(0, mav.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, UINT16_MAX, UINT16_MAX,
                                         UINT16_MAX, UINT16_MAX, 255)
    fix = _int(g.fix_type, 0, 255, mav.GPS_FIX_TYPE_NO_FIX)
    point = _geo(status.origin, g.pos_ned_m)
    if point is None:
        lat = lon = alt_mm = 0
        fix = min(fix, mav.GPS_FIX_TYPE_NO_FIX)
    else:
        lat, lon = _deg_e7(point.lat_deg), _deg_e7(point.lon_deg)
        alt_mm = _int(point.alt_amsl_m * 1000.0, INT32_MIN, INT32_MAX, 0)
    vn, ve = _float(g.vel_ned_m_s[0]), _float(g.vel_ned_m_s[1])
    vel_cm_s = _int(math.hypot(vn, ve) * 100.0, 0, UINT16_MAX - 1, UINT16_MAX)
    cog = _cdeg_heading(math.atan2(ve, vn)) if math.isfinite(vn) and math.isfinite(ve) else UINT16_MAX
    return ch.mav.gps_raw_int_encode(
        _int(g.t_us - status.boot_us, 0, 2**64 - 1, 0), fix, lat, lon, alt_mm,
        _int(g.h_acc_m * 100.0, 0, UINT16_MAX - 1, UINT16_MAX), _int(g.v_acc_m * 100.0, 0, UINT16_MAX - 1, UINT16_MAX),
        vel_cm_s, cog, _int(g.num_sats, 0, 254, 255), 0,
        _int(g.h_acc_m * 1000.0, 0, UINT32_MASK, 0), _int(g.v_acc_m * 1000.0, 0, UINT32_MASK, 0),
        _int(g.s_acc_m_s * 1000.0, 0, UINT32_MASK, 0), 0, 0)


def encode_vfr_hud(status: VehicleStatus, ch: Channel) -> Message:
    """VFR_HUD: ground speed as airspeed too (no airspeed sensor, as ArduPilot), heading, throttle %, AMSL, climb."""
    vn, ve, vd = (_float(c) for c in status.vel_ned_m_s)
    ground = math.hypot(vn, ve) if math.isfinite(vn) and math.isfinite(ve) else math.nan
    heading = _cdeg_heading(_yaw(status))
    heading_deg = 0 if heading == UINT16_MAX else heading // 100
    point = _geo(status.origin, status.pos_ned_m)
    alt = point.alt_amsl_m if point is not None else -_float(status.pos_ned_m[2])
    throttle = _int(abs(_float(status.throttle_frac)) * 100.0, 0, 100, 0)
    return ch.mav.vfr_hud_encode(_float(ground), _float(ground), heading_deg, throttle, _float(alt), _float(-vd))


def encode_battery_status(status: VehicleStatus, ch: Channel) -> Message | None:
    """BATTERY_STATUS of battery 0; none without a battery monitor (as ArduPilot).

    No per-cell voltages: the pack voltage goes in the first cell and the rest are
    UINT16_MAX ("no cell"), as ArduPilot does for monitors without cells.
    """
    b = status.battery
    if b is None:
        return None
    mv, ca, pct = _battery_fields(status)
    cells = [UINT16_MAX] * 10
    cells[0] = UINT16_MAX if mv == UINT16_MAX else min(mv, UINT16_MAX - 1)
    consumed = _int(b.consumed_mah, 0, INT32_MAX, -1)
    return ch.mav.battery_status_encode(0, mav.MAV_BATTERY_FUNCTION_UNKNOWN, mav.MAV_BATTERY_TYPE_UNKNOWN,
                                        INT16_MAX, cells, ca, consumed, -1, pct, 0,
                                        mav.MAV_BATTERY_CHARGE_STATE_UNDEFINED, (0, 0, 0, 0), 0, 0)


def encode_home_position(status: VehicleStatus, ch: Channel) -> Message | None:
    """HOME_POSITION (degE7, mm AMSL, NED about the origin, heading quaternion); none until home is set."""
    home = status.home_ned_m
    point = _geo(status.origin, home)
    if point is None or home is None:
        return None
    yaw = _float(status.home_yaw_rad)
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)) if math.isfinite(yaw) else (math.nan,) * 4
    return ch.mav.home_position_encode(_deg_e7(point.lat_deg), _deg_e7(point.lon_deg),
                                       _int(point.alt_amsl_m * 1000.0, INT32_MIN, INT32_MAX, 0),
                                       _float(home[0]), _float(home[1]), _float(home[2]), q, 0.0, 0.0, 0.0,
                                       _time_boot_us(status))


def encode_gps_global_origin(status: VehicleStatus, ch: Channel) -> Message | None:
    """GPS_GLOBAL_ORIGIN: the EKF origin; none before there is one."""
    o = status.origin
    if o is None or not (math.isfinite(o.lat_deg) and math.isfinite(o.lon_deg)):
        return None
    return ch.mav.gps_global_origin_encode(_deg_e7(o.lat_deg), _deg_e7(o.lon_deg),
                                           _int(o.alt_amsl_m * 1000.0, INT32_MIN, INT32_MAX, 0),
                                           _time_boot_us(status))


def encode_extended_sys_state(status: VehicleStatus, ch: Channel) -> Message:
    """EXTENDED_SYS_STATE: multicopter (ArduCopter's vtol_state) and MAV_LANDED_STATE."""
    return ch.mav.extended_sys_state_encode(mav.MAV_VTOL_STATE_MC,
                                            _int(status.landed_state, 0, 255, mav.MAV_LANDED_STATE_UNDEFINED))


def encode_mission_current(status: VehicleStatus, ch: Channel) -> Message:
    """MISSION_CURRENT: seq, total (without home, as ArduPilot), MISSION_STATE, mission_mode (1 in AUTO)."""
    return ch.mav.mission_current_encode(_int(status.mission_seq, 0, UINT16_MAX, 0),
                                         _int(status.mission_total, 0, UINT16_MAX, 0),
                                         _int(status.mission_state, 0, 255, mav.MISSION_STATE_UNKNOWN),
                                         1 if status.mode == MODE_AUTO else 0)


def encode_servo_output_raw(status: VehicleStatus, ch: Channel) -> Message:
    """SERVO_OUTPUT_RAW: motors on outputs 1-4, the servos by their 1-based channel up to 16; 0 = unused."""
    out = [0] * 16
    for i, pwm in enumerate(status.motor_pwm_us[:4]):
        out[i] = _int(pwm, 0, UINT16_MAX, 0)
    for item in status.servo_pwm_us:
        try:
            channel, pwm = item
        except (TypeError, ValueError):
            continue
        if isinstance(channel, int) and 1 <= channel <= 16:
            out[channel - 1] = _int(pwm, 0, UINT16_MAX, 0)
    return ch.mav.servo_output_raw_encode(_time_boot_us(status) & UINT32_MASK, 0, *out)


def _variance(test_ratio: float) -> float:
    """EKF_STATUS_REPORT's "variance": the square root of the innovation test ratio, as ArduPilot's getVariances."""
    try:
        if not math.isfinite(test_ratio):
            return math.nan
        return _float(math.sqrt(max(0.0, test_ratio)))
    except (TypeError, ValueError, OverflowError):
        return math.nan


def encode_ekf_status_report(status: VehicleStatus, ch: Channel) -> Message:
    """EKF_STATUS_REPORT: EKF_STATUS_FLAGS and √(test ratio) for velocity, position, height, compass."""
    e = status.ekf
    return ch.mav.ekf_status_report_encode(_int(e.flags, 0, UINT16_MAX, mav.EKF_UNINITIALIZED) & UINT16_MAX,
                                           _variance(e.velocity_ratio), _variance(e.pos_horiz_ratio),
                                           _variance(e.pos_vert_ratio), _variance(e.mag_ratio), 0.0, 0.0)


def encode_system_time(status: VehicleStatus, ch: Channel) -> Message:
    """SYSTEM_TIME: time since boot; UNIX time 0 (unknown: the FCU has no real-time clock)."""
    return ch.mav.system_time_encode(0, _time_boot_ms(status))


def encode_autopilot_version(status: VehicleStatus, ch: Channel, capabilities: int = CAPABILITIES,
                             version: tuple[int, int, int, int] = FLIGHT_SW_VERSION) -> Message:
    """AUTOPILOT_VERSION: capabilities and flight_sw_version (major << 24 | minor << 16 | patch << 8 | type)."""
    major, minor, patch, kind = version
    sw = ((major & 0xFF) << 24) | ((minor & 0xFF) << 16) | ((patch & 0xFF) << 8) | (kind & 0xFF)
    return ch.mav.autopilot_version_encode(capabilities & (2**64 - 1), sw, 0, 0, 0, list(FLIGHT_CUSTOM_VERSION),
                                           [0] * 8, [0] * 8, 0, 0, 0, [0] * 18)


# -- stream groups ---------------------------------------------------------------------
ID = {name: getattr(mav, f"MAVLINK_MSG_ID_{name}") for name in (
    "HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME", "GPS_RAW_INT", "ATTITUDE", "ATTITUDE_QUATERNION",
    "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SERVO_OUTPUT_RAW", "MISSION_CURRENT", "GPS_GLOBAL_ORIGIN",
    "VFR_HUD", "AUTOPILOT_VERSION", "BATTERY_STATUS", "EKF_STATUS_REPORT", "HOME_POSITION", "EXTENDED_SYS_STATE",
    "SIMSTATE", "VIBRATION")}

# ArduCopter's stream groups (GCS_MAVLink_Parameters.cpp), as far as this vehicle has the
# messages. Not in any group, as in ArduPilot: HOME_POSITION and GPS_GLOBAL_ORIGIN (sent
# when home is set, and on request), EXTENDED_SYS_STATE, ATTITUDE_QUATERNION and
# AUTOPILOT_VERSION (on request or by SET_MESSAGE_INTERVAL).
STREAM_GROUPS: dict[str, tuple[int, ...]] = {
    "RAW_SENSORS": (),
    "EXTENDED_STATUS": (ID["SYS_STATUS"], ID["MISSION_CURRENT"], ID["GPS_RAW_INT"]),
    "RC_CHANNELS": (ID["SERVO_OUTPUT_RAW"],),
    "POSITION": (ID["GLOBAL_POSITION_INT"], ID["LOCAL_POSITION_NED"]),
    "EXTRA1": (ID["ATTITUDE"], ID["SIMSTATE"]),  # SIMSTATE only from a simulator, as ArduCopter's EXTRA1
    "EXTRA2": (ID["VFR_HUD"],),
    "EXTRA3": (ID["SYSTEM_TIME"], ID["BATTERY_STATUS"], ID["EKF_STATUS_REPORT"], ID["VIBRATION"]),
}
# REQUEST_DATA_STREAM.req_stream_id → group (MAV_DATA_STREAM_ALL sets every group).
DATA_STREAM_GROUP = {
    mav.MAV_DATA_STREAM_RAW_SENSORS: "RAW_SENSORS",
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: "EXTENDED_STATUS",
    mav.MAV_DATA_STREAM_RC_CHANNELS: "RC_CHANNELS",
    mav.MAV_DATA_STREAM_POSITION: "POSITION",
    mav.MAV_DATA_STREAM_EXTRA1: "EXTRA1",
    mav.MAV_DATA_STREAM_EXTRA2: "EXTRA2",
    mav.MAV_DATA_STREAM_EXTRA3: "EXTRA3",
}
# The SRn_* attribute of each group on a stream-rate parameter group (fcu.mavlink.params).
GROUP_RATE_ATTR = {"RAW_SENSORS": "raw_sens", "EXTENDED_STATUS": "ext_stat", "RC_CHANNELS": "rc_chan",
                   "POSITION": "position", "EXTRA1": "extra1", "EXTRA2": "extra2", "EXTRA3": "extra3"}
_GROUP_OF = {msg_id: group for group, ids in STREAM_GROUPS.items() for msg_id in ids}
_SR_NAME_GROUP = {"RAW_SENS": "RAW_SENSORS", "EXT_STAT": "EXTENDED_STATUS", "RC_CHAN": "RC_CHANNELS",
                  "POSITION": "POSITION", "EXTRA1": "EXTRA1", "EXTRA2": "EXTRA2", "EXTRA3": "EXTRA3"}


def _msg_id(x: object) -> int | None:
    """A message id from an int or an integral float (COMMAND_LONG carries it in a float param), else None."""
    if isinstance(x, bool):
        return None
    if isinstance(x, int):
        return x
    if isinstance(x, float) and math.isfinite(x) and x == int(x):
        return int(x)
    return None


def group_interval_us(rate_hz: float) -> int:
    """The interval (µs) of a stream group at ``rate_hz``; 0 (not sent) for 0, negative or non-finite rates."""
    try:
        if not math.isfinite(rate_hz) or rate_hz <= 0:
            return 0
        return min(MAX_INTERVAL_US, max(1, int(US_PER_S / rate_hz)))
    except (TypeError, ValueError, OverflowError):
        return 0


@dataclass(slots=True)
class _ChannelSchedule:
    """One channel's timetable: group rates (Hz), per-message overrides (µs, 0 = off), due times (µs)."""

    group_hz: dict[str, float]
    overrides: dict[int, int] = field(default_factory=dict)
    intervals: dict[int, int] = field(default_factory=dict)  # effective, > 0 only
    due: dict[int, int] = field(default_factory=dict)
    pushed: set[int] = field(default_factory=set)
    next_due: int = 0


class StreamScheduler:
    """Per-channel, per-message send intervals and the 400 Hz loop that keeps them.

    ``now_us``: the injected clock. ``rates``: one stream-rate parameter group per channel
    (SR0, SR1, ...; attributes as :data:`GROUP_RATE_ATTR`); channels beyond them start with
    every group off (HEARTBEAT only). ``capabilities`` / ``version`` go in AUTOPILOT_VERSION.
    """

    def __init__(self, now_us: Callable[[], int], rates: Sequence[object] = (),
                 capabilities: int = CAPABILITIES, version: tuple[int, int, int, int] = FLIGHT_SW_VERSION,
                 loop_period_us: int = MAIN_LOOP_PERIOD_US) -> None:
        self._now_us = now_us
        self._rates = list(rates)
        self._capabilities = capabilities
        self._version = version
        self.min_interval_us = math.ceil(loop_period_us / MAX_RATE_FRACTION)
        self.encoders: dict[int, Encoder] = {
            ID["HEARTBEAT"]: encode_heartbeat,
            ID["SYS_STATUS"]: encode_sys_status,
            ID["SYSTEM_TIME"]: encode_system_time,
            ID["GPS_RAW_INT"]: encode_gps_raw_int,
            ID["ATTITUDE"]: encode_attitude,
            ID["ATTITUDE_QUATERNION"]: encode_attitude_quaternion,
            ID["LOCAL_POSITION_NED"]: encode_local_position_ned,
            ID["GLOBAL_POSITION_INT"]: encode_global_position_int,
            ID["SERVO_OUTPUT_RAW"]: encode_servo_output_raw,
            ID["MISSION_CURRENT"]: encode_mission_current,
            ID["GPS_GLOBAL_ORIGIN"]: encode_gps_global_origin,
            ID["VFR_HUD"]: encode_vfr_hud,
            ID["AUTOPILOT_VERSION"]: self._encode_autopilot_version,
            ID["BATTERY_STATUS"]: encode_battery_status,
            ID["EKF_STATUS_REPORT"]: encode_ekf_status_report,
            ID["HOME_POSITION"]: encode_home_position,
            ID["EXTENDED_SYS_STATE"]: encode_extended_sys_state,
            ID["SIMSTATE"]: encode_simstate,
            ID["VIBRATION"]: encode_vibration,
        }
        self._channels: dict[int, _ChannelSchedule] = {}
        self._earliest_us = 0  # the earliest next_due of any channel (due() is one compare)
        self._last_home: tuple[float, ...] | None = None
        self.encode_errors = 0
        self.last_error = ""

    # -- wiring -----------------------------------------------------------------------
    def register(self, link: GcsLink) -> None:
        """Take REQUEST_DATA_STREAM on ``link``."""
        link.register("REQUEST_DATA_STREAM", self.handle_request_data_stream)

    # -- rates ------------------------------------------------------------------------
    def set_interval(self, channel_index: int, msg_id: int | float, interval_us: float) -> int:
        """SET_MESSAGE_INTERVAL on one channel; returns the MAV_RESULT for the COMMAND_ACK.

        -1 stops the message, 0 restores its default (its group's rate, or not sent),
        > 0 is the interval in µs (capped at 60 s). As ArduPilot: DENIED for a message this
        vehicle cannot send, for other negative values and for intervals shorter than the
        loop can keep (faster than 0.8 × 400 Hz); HEARTBEAT cannot be stopped. ``msg_id``
        may be the float of COMMAND_LONG.param1.
        """
        msg_id = _msg_id(msg_id)
        if msg_id is None or msg_id not in self.encoders:
            return mav.MAV_RESULT_DENIED
        if not isinstance(channel_index, int) or channel_index < 0:
            return mav.MAV_RESULT_FAILED
        try:
            if not math.isfinite(interval_us):
                return mav.MAV_RESULT_DENIED
            interval = int(interval_us)
        except (TypeError, ValueError, OverflowError):
            return mav.MAV_RESULT_DENIED
        sched = self._schedule(channel_index)
        if interval == 0:
            sched.overrides.pop(msg_id, None)
        elif interval == -1:
            if msg_id == ID["HEARTBEAT"]:
                return mav.MAV_RESULT_DENIED
            sched.overrides[msg_id] = 0
        elif interval < 0 or interval < self.min_interval_us:
            return mav.MAV_RESULT_DENIED
        else:
            sched.overrides[msg_id] = min(interval, MAX_INTERVAL_US)
        self._apply(sched, (msg_id,))
        return mav.MAV_RESULT_ACCEPTED

    def get_interval(self, channel_index: int, msg_id: int | float) -> int:
        """MESSAGE_INTERVAL.interval_us: the interval (µs), -1 when not being sent, 0 when not available."""
        msg_id = _msg_id(msg_id)
        if msg_id is None or msg_id not in self.encoders:
            return 0
        if not isinstance(channel_index, int) or channel_index < 0:
            return 0
        return self._schedule(channel_index).intervals.get(msg_id, -1)

    def set_group_rate(self, channel_index: int, group: str, rate_hz: float) -> None:
        """Set one stream group's rate (Hz, 0 = off) on a channel; per-message intervals of its messages are dropped.

        (ArduPilot's initialise_message_intervals_for_stream: a stream rate re-times every
        message of the group, whatever SET_MESSAGE_INTERVAL said before.)
        """
        if group not in STREAM_GROUPS or not isinstance(channel_index, int) or channel_index < 0:
            return
        sched = self._schedule(channel_index)
        sched.group_hz[group] = rate_hz if group_interval_us(rate_hz) > 0 else 0.0
        for msg_id in STREAM_GROUPS[group]:
            sched.overrides.pop(msg_id, None)
        self._apply(sched, STREAM_GROUPS[group])

    def handle_request_data_stream(self, ch: Channel, msg: object) -> None:
        """REQUEST_DATA_STREAM: start_stop 1 sets the group to req_message_rate Hz, 0 stops it, others are ignored."""
        start_stop = getattr(msg, "start_stop", None)
        if start_stop == 0:
            rate = 0.0
        elif start_stop == 1:
            rate = float(getattr(msg, "req_message_rate", 0) or 0)
        else:
            return
        stream_id = getattr(msg, "req_stream_id", None)
        if stream_id == mav.MAV_DATA_STREAM_ALL:
            for group in STREAM_GROUPS:
                self.set_group_rate(ch.index, group, rate)
        elif stream_id in DATA_STREAM_GROUP:
            self.set_group_rate(ch.index, DATA_STREAM_GROUP[stream_id], rate)

    def param_changed(self, name: str, value: float) -> None:
        """A registry listener: an SRn_* parameter set re-times that group on link n."""
        if not name.startswith("SR") or "_" not in name:
            return
        head, _, suffix = name.partition("_")
        if not head[2:].isdigit() or suffix not in _SR_NAME_GROUP:
            return
        self.set_group_rate(int(head[2:]), _SR_NAME_GROUP[suffix], value)

    def request_once(self, msg_id: int | float, channel_index: int | None = None) -> bool:
        """Send ``msg_id`` once at the next :meth:`update`, on one channel or (None) on every channel known.

        ArduPilot's ``send_message``: for events (home set, mission item changed) and for
        MAV_CMD_REQUEST_MESSAGE. False when this vehicle has no such message.
        """
        msg_id = _msg_id(msg_id)
        if msg_id is None or msg_id not in self.encoders:
            return False
        if channel_index is None:
            targets = list(self._channels.values())
        elif isinstance(channel_index, int) and channel_index >= 0:
            targets = [self._schedule(channel_index)]
        else:
            return False
        now = self._now_us()
        for sched in targets:
            sched.pushed.add(msg_id)
            sched.next_due = min(sched.next_due, now)
        self._earliest_us = min(self._earliest_us, now)
        return True

    # -- sending ----------------------------------------------------------------------
    def due(self) -> bool:
        """Something is to be sent at the next :meth:`update` (so the caller may skip building a status).

        True before the first update (the channels' timetables start there). A home set
        while nothing is due is noticed at the next due update (HEARTBEAT: within 1 s).
        """
        if not self._channels:
            return True
        return self._now_us() >= self._earliest_us

    def encode(self, msg: str | int | float, status: VehicleStatus, ch: Channel) -> Message | None:
        """The message named (``"HOME_POSITION"``) or numbered (242) for ``ch`` now, or None if not available."""
        if isinstance(msg, str):
            msg_id = ID.get(msg, getattr(mav, f"MAVLINK_MSG_ID_{msg}", None))
        else:
            msg_id = _msg_id(msg)
        encoder = self.encoders.get(msg_id) if isinstance(msg_id, int) else None
        if encoder is None:
            return None
        try:
            return encoder(status, ch)
        except Exception as err:  # an encoder bug must not stop the loop; count it
            self.encode_errors += 1
            self.last_error = f"{msg_id}: {type(err).__name__}: {err}"
            return None

    def update(self, status: VehicleStatus, channels: Iterable[Channel]) -> int:
        """Send every message that is due on each channel; returns how many were sent."""
        now = self._now_us()
        home = status.home_ned_m
        if home != self._last_home:
            self._home_changed(home)
        sent = 0
        earliest: int | None = None
        for ch in channels:
            sched = self._channels.get(ch.index)
            if sched is None:
                sched = self._schedule(ch.index)
            if now >= sched.next_due:
                sent += self._send_due(sched, status, ch, now)
            if earliest is None or sched.next_due < earliest:
                earliest = sched.next_due
        # Only the channels sent on count: one nobody listens on is not due (its caller says when it is).
        self._earliest_us = now + MAX_INTERVAL_US if earliest is None else earliest
        return sent

    def _send_due(self, sched: _ChannelSchedule, status: VehicleStatus, ch: Channel, now: int) -> int:
        sent = 0
        pushed = sched.pushed
        for msg_id, due in list(sched.due.items()):
            if now < due:
                continue
            message = self.encode(msg_id, status, ch)
            if message is not None:
                ch.send(message)
                sent += 1
            pushed.discard(msg_id)
            # keep a regular clock, but never try to catch up more than one interval
            interval = sched.intervals[msg_id]
            nxt = due + interval
            sched.due[msg_id] = nxt if nxt > now else now + interval
        for msg_id in sorted(pushed):
            message = self.encode(msg_id, status, ch)
            if message is not None:
                ch.send(message)
                sent += 1
        pushed.clear()
        sched.next_due = min(sched.due.values(), default=now + MAX_INTERVAL_US)
        return sent

    # -- internals --------------------------------------------------------------------
    def _schedule(self, channel_index: int) -> _ChannelSchedule:
        sched = self._channels.get(channel_index)
        if sched is None:
            group_hz = {g: 0.0 for g in STREAM_GROUPS}
            if channel_index < len(self._rates):
                rates = self._rates[channel_index]
                for g, attr in GROUP_RATE_ATTR.items():
                    rate = getattr(rates, attr, 0)
                    group_hz[g] = float(rate) if group_interval_us(rate) > 0 else 0.0
            sched = _ChannelSchedule(group_hz)
            self._channels[channel_index] = sched
            self._apply(sched, tuple(self.encoders))
        return sched

    def _default_interval(self, sched: _ChannelSchedule, msg_id: int) -> int:
        if msg_id == ID["HEARTBEAT"]:
            return HEARTBEAT_INTERVAL_US
        group = _GROUP_OF.get(msg_id)
        if group is None:
            return 0
        return max(group_interval_us(sched.group_hz[group]), self.min_interval_us) if sched.group_hz[group] else 0

    def _apply(self, sched: _ChannelSchedule, msg_ids: Iterable[int]) -> None:
        """Recompute the effective interval of ``msg_ids``; a newly started or re-timed message goes out next update."""
        now = self._now_us()
        for msg_id in msg_ids:
            interval = sched.overrides.get(msg_id)
            if interval is None:
                interval = self._default_interval(sched, msg_id)
            if interval > 0:
                if sched.intervals.get(msg_id) != interval:
                    sched.intervals[msg_id] = interval
                    sched.due[msg_id] = now
            else:
                sched.intervals.pop(msg_id, None)
                sched.due.pop(msg_id, None)
        sched.next_due = min(sched.due.values(), default=now + MAX_INTERVAL_US)
        self._earliest_us = min(self._earliest_us, sched.next_due)
        if sched.pushed:
            sched.next_due = min(sched.next_due, now)
        self._earliest_us = min(self._earliest_us, sched.next_due)

    def _home_changed(self, home: tuple[float, ...] | None) -> None:
        if home is not None and not is_finite3(home):
            home = None
        if home == self._last_home:
            return
        self._last_home = home
        if home is not None:  # ArduCopter's set_home sends HOME_POSITION and GPS_GLOBAL_ORIGIN to every GCS
            for sched in self._channels.values():
                sched.pushed.update((ID["HOME_POSITION"], ID["GPS_GLOBAL_ORIGIN"]))
                sched.next_due = min(sched.next_due, self._now_us())
                self._earliest_us = min(self._earliest_us, sched.next_due)

    def _encode_autopilot_version(self, status: VehicleStatus, ch: Channel) -> Message:
        return encode_autopilot_version(status, ch, self._capabilities, self._version)


# -- other services ------------------------------------------------------------------------
class Timesync:
    """TIMESYNC: answer a request (tc1 = 0) with tc1 = now in ns of the injected clock and ts1 echoed.

    A TIMESYNC with tc1 ≠ 0 is a reply to someone's request; this vehicle sends none of its
    own (ArduPilot's are for log analysis), so replies are ignored.
    """

    def __init__(self, now_us: Callable[[], int]) -> None:
        self._now_us = now_us

    def register(self, link: GcsLink) -> None:
        link.register("TIMESYNC", self.handle)

    def handle(self, ch: Channel, msg: object) -> None:
        tc1, ts1 = getattr(msg, "tc1", None), getattr(msg, "ts1", None)
        if tc1 != 0 or not isinstance(ts1, int):
            return
        ch.send(ch.mav.timesync_encode(self._now_us() * 1000, ts1))


def statustext_bytes(text: str) -> bytes:
    """``text`` as STATUSTEXT.text: printable ASCII ('?' for anything else), at most 50 bytes."""
    return "".join(c if " " <= c <= "~" else "?" for c in str(text))[:STATUSTEXT_MAX_CHARS].encode("ascii")


def send_statustext(queue: StatusTextQueue, link: GcsLink) -> int:
    """Drain ``queue.pending`` and send each message once on every channel (``GcsLink.send_all``); returns how many."""
    if not queue.pending:
        return 0
    pending = queue.drain()
    if not link.channels:
        return 0
    builder = link.channels[0].mav
    for item in pending:
        severity = item.severity
        if not isinstance(severity, int) or not 0 <= severity <= mav.MAV_SEVERITY_DEBUG:
            severity = mav.MAV_SEVERITY_INFO
        link.send_all(builder.statustext_encode(severity, statustext_bytes(item.text), 0, 0))
    return len(pending)

