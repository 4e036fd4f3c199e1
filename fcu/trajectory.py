"""Trajectory generator: waypoints + limits -> smooth time-parameterised reference.

Each leg between waypoints is flown rest to rest along the straight line, with a
velocity profile that ramps by the quintic smoothstep S(τ) = 10τ³ − 15τ⁴ + 6τ⁵: the
velocity, acceleration and jerk are continuous and the jerk is zero at the ends of each
ramp, so the reference is C³ (position to jerk) everywhere. The ramp time comes from
the acceleration limit (peak of S' is 15/8), the cruise speed from the speed limits
(total, horizontal, climb, descent). Yaw turns with the same profile over the leg (or on
the spot, with its own rate and acceleration limits, when a leg has no length).

The same generator serves take-off, GUIDED goto and, later, AUTO missions.
Frames: NED, metres, seconds, radians.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from fcu.geometry import wrap_pi
from fcu.messages import TrajectorySetpoint, Vec3
from fcu.params import param

_PEAK_S_PRIME = 15.0 / 8.0  # max of dS/dτ for the quintic smoothstep


@dataclass
class WpnavParams:
    """WPNAV_* limits (ArduCopter names and units: cm/s, cm/s²)."""

    speed: float = param("WPNAV_SPEED", 500, "cm/s", 10, 2000, "Horizontal speed limit between waypoints.")
    speed_up: float = param("WPNAV_SPEED_UP", 250, "cm/s", 10, 1000, "Climb speed limit.")
    speed_dn: float = param("WPNAV_SPEED_DN", 150, "cm/s", 10, 500, "Descent speed limit.")
    accel: float = param("WPNAV_ACCEL", 250, "cm/s²", 50, 500, "Acceleration limit along a leg.")
    yaw_rate: float = param("WPNAV_YAW_RATE", 60, "deg/s", 5, 360, "Yaw rate limit for turns on the spot.")


@dataclass(frozen=True, slots=True)
class Limits:
    """Limits of one trajectory in SI units (m/s, m/s², rad/s)."""

    speed_m_s: float = 5.0
    speed_xy_m_s: float = 5.0
    speed_up_m_s: float = 2.5
    speed_dn_m_s: float = 1.5
    accel_m_s2: float = 2.5
    yaw_rate_rad_s: float = math.radians(60.0)
    yaw_accel_rad_s2: float = math.radians(90.0)

    @staticmethod
    def from_params(p: WpnavParams, speed_m_s: float | None = None) -> Limits:
        """Limits from WPNAV_* parameters; ``speed_m_s`` caps the total speed (e.g. a mission's speed)."""
        vxy = p.speed * 0.01
        return Limits(
            speed_m_s=min(vxy, speed_m_s) if speed_m_s else max(vxy, p.speed_up * 0.01, p.speed_dn * 0.01),
            speed_xy_m_s=vxy,
            speed_up_m_s=p.speed_up * 0.01,
            speed_dn_m_s=p.speed_dn * 0.01,
            accel_m_s2=p.accel * 0.01,
            yaw_rate_rad_s=math.radians(p.yaw_rate),
            yaw_accel_rad_s2=math.radians(2.0 * p.yaw_rate),
        )


@dataclass(frozen=True, slots=True)
class Waypoint:
    """A point to pass through (stopping), with the yaw to hold there, a hold time (s) and an
    optional speed cap (m/s) for the leg that ends here (a mission's DO_CHANGE_SPEED)."""

    pos_ned_m: Vec3
    yaw_rad: float = 0.0
    hold_s: float = 0.0
    speed_m_s: float | None = None


@dataclass(frozen=True, slots=True)
class _Leg:
    t0: float
    p0: Vec3
    unit: Vec3
    length: float
    v: float
    ta: float
    tc: float
    yaw0: float
    dyaw: float
    yaw_only: bool

    @property
    def duration(self) -> float:
        return 2.0 * self.ta + self.tc


def _profile(length: float, v: float, ta: float, tc: float, t: float) -> tuple[float, float, float, float]:
    """Distance, speed, acceleration, jerk at time t (s) into a rest-to-rest leg."""
    total = 2.0 * ta + tc
    if t <= 0.0 or ta <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if t >= total:
        return length, 0.0, 0.0, 0.0
    if t < ta:
        u = t / ta
        sign = 1.0
        dist_ramp = v * ta * u**4 * (2.5 - 3.0 * u + u * u)
    elif t <= ta + tc:
        return v * ta * 0.5 + v * (t - ta), v, 0.0, 0.0
    else:
        u = (total - t) / ta
        sign = -1.0
        dist_ramp = v * ta * u**4 * (2.5 - 3.0 * u + u * u)
    s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
    ds = 30.0 * u * u * (1.0 - 2.0 * u + u * u)
    dds = 60.0 * u - 180.0 * u * u + 120.0 * u * u * u
    dist = dist_ramp if sign > 0.0 else length - dist_ramp
    return dist, v * s, sign * v / ta * ds, v / (ta * ta) * dds


def _timing(length: float, v_max: float, a_max: float) -> tuple[float, float, float]:
    """Cruise speed, ramp time and cruise time of a rest-to-rest leg of ``length``."""
    if length <= 0.0:
        return 0.0, 0.0, 0.0
    v = v_max
    ta = _PEAK_S_PRIME * v / a_max
    if v * ta > length:  # cannot reach cruise speed: shorten
        v = math.sqrt(length * a_max / _PEAK_S_PRIME)
        ta = _PEAK_S_PRIME * v / a_max
    tc = (length - v * ta) / v
    return v, ta, max(0.0, tc)


class Trajectory:
    """Smooth reference through waypoints; sample it with :meth:`sample` (time from its start)."""

    def __init__(self, start: Waypoint, waypoints: list[Waypoint], limits: Limits, t0_us: int = 0) -> None:
        for wp in [start, *waypoints]:
            if not all(math.isfinite(c) for c in (*wp.pos_ned_m, wp.yaw_rad, wp.hold_s)) or wp.hold_s < 0:
                raise ValueError(f"waypoint {wp} has a non-finite coordinate or a negative hold")
            if wp.speed_m_s is not None and not (math.isfinite(wp.speed_m_s) and wp.speed_m_s > 0.0):
                raise ValueError(f"waypoint {wp} has a speed that is not a positive number")
        self.t0_us = t0_us
        self.limits = limits
        self._legs: list[_Leg] = []
        t = start.hold_s
        prev = start
        for wp in waypoints:
            d = (wp.pos_ned_m[0] - prev.pos_ned_m[0], wp.pos_ned_m[1] - prev.pos_ned_m[1],
                 wp.pos_ned_m[2] - prev.pos_ned_m[2])
            length = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
            dyaw = wrap_pi(wp.yaw_rad - prev.yaw_rad)
            if length > 1e-6:
                unit = (d[0] / length, d[1] / length, d[2] / length)
                v_cap = limits.speed_m_s if wp.speed_m_s is None else min(limits.speed_m_s, wp.speed_m_s)
                h = math.hypot(unit[0], unit[1])
                if h > 1e-9:
                    v_cap = min(v_cap, limits.speed_xy_m_s / h)
                if unit[2] < -1e-9:
                    v_cap = min(v_cap, limits.speed_up_m_s / -unit[2])
                elif unit[2] > 1e-9:
                    v_cap = min(v_cap, limits.speed_dn_m_s / unit[2])
                v, ta, tc = _timing(length, v_cap, limits.accel_m_s2)
                # Slow the leg if the yaw turn would exceed its rate limit.
                if abs(dyaw) > 0 and abs(dyaw) / length * v > limits.yaw_rate_rad_s:
                    v, ta, tc = _timing(length, limits.yaw_rate_rad_s * length / abs(dyaw), limits.accel_m_s2)
                leg = _Leg(t, prev.pos_ned_m, unit, length, v, ta, tc, prev.yaw_rad, dyaw, False)
            elif abs(dyaw) > 1e-9:
                v, ta, tc = _timing(abs(dyaw), limits.yaw_rate_rad_s, limits.yaw_accel_rad_s2)
                leg = _Leg(t, prev.pos_ned_m, (0.0, 0.0, 0.0), abs(dyaw), v, ta, tc, prev.yaw_rad, dyaw, True)
            else:
                leg = _Leg(t, prev.pos_ned_m, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0, prev.yaw_rad, 0.0, False)
            self._legs.append(leg)
            t += leg.duration + wp.hold_s
            prev = wp
        self._end = prev
        self.duration_s = t
        self._starts = [leg.t0 for leg in self._legs]
        self._start = start

    @property
    def end(self) -> Waypoint:
        return self._end

    def sample(self, t_us: int) -> TrajectorySetpoint:
        """Reference at absolute time t_us (µs); holds the start before t0 and the end after."""
        t = (t_us - self.t0_us) * 1e-6
        i = bisect.bisect_right(self._starts, t) - 1
        if i < 0:
            p = self._start
            return TrajectorySetpoint(t_us, p.pos_ned_m, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                      p.yaw_rad, 0.0)
        leg = self._legs[i]
        dist, v, a, j = _profile(leg.length, leg.v, leg.ta, leg.tc, t - leg.t0)
        if leg.yaw_only:
            sgn = 1.0 if leg.dyaw > 0 else -1.0
            return TrajectorySetpoint(t_us, leg.p0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                      wrap_pi(leg.yaw0 + sgn * dist), sgn * v)
        u = leg.unit
        frac = dist / leg.length if leg.length > 0 else 1.0
        yaw_rate = leg.dyaw * v / leg.length if leg.length > 0 else 0.0
        return TrajectorySetpoint(
            t_us,
            (leg.p0[0] + u[0] * dist, leg.p0[1] + u[1] * dist, leg.p0[2] + u[2] * dist),
            (u[0] * v, u[1] * v, u[2] * v),
            (u[0] * a, u[1] * a, u[2] * a),
            (u[0] * j, u[1] * j, u[2] * j),
            wrap_pi(leg.yaw0 + leg.dyaw * frac),
            yaw_rate,
        )

    def done(self, t_us: int) -> bool:
        return (t_us - self.t0_us) * 1e-6 >= self.duration_s


def rest_to_rest_timing(length: float, v_max: float, a_max: float) -> tuple[float, float, float]:
    """(cruise speed, ramp time s, cruise time s) of a rest-to-rest move of ``length`` (any unit: m or rad)
    within the speed and acceleration limits; the profile every leg uses."""
    return _timing(length, v_max, a_max)


def rest_to_rest_profile(length: float, v: float, ta: float, tc: float, t: float) -> tuple[float, float, float, float]:
    """(distance, speed, acceleration, jerk) at ``t`` s into a move timed by :func:`rest_to_rest_timing`."""
    return _profile(length, v, ta, tc, t)
