"""Typed messages that cross the seams of the FCU.

Every message is an immutable record (see below) with the sample timestamp in integer
microseconds of the injected clock (``t_us``) and the frame and unit of each field in
its name: ``_ned`` (North-East-Down, world), ``_frd`` (Forward-Right-Down, body),
``_m``, ``_m_s``, ``_rad_s``, ``_pa``, ``_gauss``, ``_us`` (PWM microseconds).

Quaternions are tuples ``(w, x, y, z)`` (Hamilton convention) that rotate a vector
from the body FRD frame into the NED frame.

The messages are ``typing.NamedTuple`` records: immutable, typed and named like frozen
dataclasses, and three times cheaper to build (0.29 µs against 0.89 µs for six fields,
measured in CPython 3.11), which matters for the eight or so built every 2.5 ms tick.
"""

from __future__ import annotations

from typing import NamedTuple

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class ImuSample(NamedTuple):
    """One IMU sample.

    gyro_frd_rad_s: body angular rate, rad/s, FRD.
    accel_frd_m_s2: specific force (acceleration minus gravity), m/s², FRD; reads
        about (0, 0, -9.81) when level and at rest.
    dt_us: integration interval this sample covers, µs.
    clipped: how many axes (accelerometer and gyro) were at the sensor's range in this sample, as
        the driver reports it (0: none).
    """

    t_us: int
    gyro_frd_rad_s: Vec3
    accel_frd_m_s2: Vec3
    dt_us: int
    clipped: int = 0


class GnssSample(NamedTuple):
    """One GNSS fix, converted to the local NED frame about the EKF origin.

    t_us is the time of validity (the time the measurement describes), not the time
    it arrived; the HAL delivers it ``delay`` later, as a real receiver does.
    fix_type follows MAVLink GPS_FIX_TYPE (0 none, 3 3D, 5 RTK float, 6 RTK fixed).
    """

    t_us: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    h_acc_m: float
    v_acc_m: float
    s_acc_m_s: float
    fix_type: int
    num_sats: int


class BaroSample(NamedTuple):
    """Barometer: static pressure (Pa), temperature (°C) and derived altitude (m, up)."""

    t_us: int
    pressure_pa: float
    temperature_c: float
    alt_m: float


class MagSample(NamedTuple):
    """Magnetometer field in body FRD, gauss."""

    t_us: int
    field_frd_gauss: Vec3


class BatterySample(NamedTuple):
    """Battery: terminal voltage (V), current (A), consumed charge (mAh), remaining (0..1)."""

    t_us: int
    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining_frac: float


class JointSample(NamedTuple):
    """Arm servo feedback: joint angles θ1..θ4 (rad), rates (rad/s), gripper jaw state.

    jaw_gap_m: measured opening between the jaws (m); jaw_holding: the jaws are closed on
    an object (the servo's current or a contact switch says so).
    """

    t_us: int
    q_rad: tuple[float, float, float, float]
    qd_rad_s: tuple[float, float, float, float]
    jaw_gap_m: float
    jaw_holding: bool


class VehicleState(NamedTuple):
    """Estimated (or truth) vehicle state at the body origin (IMU location).

    pos_ned_m / vel_ned_m_s / accel_ned_m_s2 relative to the local origin; att_q
    body-to-NED; rate_frd_rad_s body rates.
    """

    t_us: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    accel_ned_m_s2: Vec3
    att_q: Quat
    rate_frd_rad_s: Vec3
    valid: bool = True


class TrajectorySetpoint(NamedTuple):
    """Reference from the trajectory generator (NED, SI units, yaw in rad)."""

    t_us: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    accel_ned_m_s2: Vec3
    jerk_ned_m_s3: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float


class AttitudeSetpoint(NamedTuple):
    """Attitude demand: q_d body-to-NED, collective thrust (N, along -z body), body-rate feed-forward.

    thrust_ned_n is the demanded thrust vector (N, NED); the attitude loop, which runs
    faster than the position loop, re-projects it on the current thrust axis each tick.
    """

    t_us: int
    q_d: Quat
    thrust_n: float
    rate_ff_frd_rad_s: Vec3
    thrust_ned_n: Vec3 = (0.0, 0.0, 0.0)


class RateSetpoint(NamedTuple):
    """Body-rate demand (rad/s, FRD) and collective thrust (N)."""

    t_us: int
    rate_frd_rad_s: Vec3
    thrust_n: float


class ActuatorSetpoint(NamedTuple):
    """Wrench demand for the mixer: collective thrust (N) and body torque (N·m, FRD)."""

    t_us: int
    thrust_n: float
    torque_frd_nm: Vec3


class MixerSaturation(NamedTuple):
    """Which demand directions the mixer could not meet in the last allocation.

    ``*_pos`` means more positive demand could not be delivered (integrators must
    not grow in that direction), ``*_neg`` likewise for negative demand.
    """

    roll_pos: bool = False
    roll_neg: bool = False
    pitch_pos: bool = False
    pitch_neg: bool = False
    yaw_pos: bool = False
    yaw_neg: bool = False
    thrust_pos: bool = False
    thrust_neg: bool = False


NO_SATURATION = MixerSaturation()
