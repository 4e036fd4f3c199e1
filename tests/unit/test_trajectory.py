"""Trajectory generator: endpoints, continuity, limits, yaw, bad input."""

import math

import numpy as np
import pytest

from fcu.trajectory import Limits, Trajectory, Waypoint, WpnavParams

PATH = [(0.0, 0.0, -0.5), (0.0, 0.0, -6.0), (2.0, 2.0, -6.0), (2.0, 4.0, -6.0), (0.0, 7.0, -0.5)]


DEFAULT_LIMITS = Limits(speed_m_s=1.0, accel_m_s2=2.5)


def make(limits=DEFAULT_LIMITS, yaws=None):
    yaws = yaws or [0.0] * len(PATH)
    start = Waypoint(PATH[0], yaws[0], hold_s=1.0)
    wps = [Waypoint(p, y) for p, y in zip(PATH[1:], yaws[1:], strict=True)]
    return Trajectory(start, wps, limits, t0_us=1_000_000)


def samples(traj, dt_s=0.001):
    n = int(traj.duration_s / dt_s) + 200
    return [traj.sample(traj.t0_us + round(k * dt_s * 1e6)) for k in range(-100, n)]


def test_starts_and_ends_at_rest_on_the_waypoints():
    traj = make()
    s = samples(traj)
    assert s[0].pos_ned_m == PATH[0] and s[-1].pos_ned_m == pytest.approx(PATH[-1], abs=1e-12)
    for sp in (s[0], s[-1]):
        assert sp.vel_ned_m_s == (0.0, 0.0, 0.0) and sp.accel_ned_m_s2 == (0.0, 0.0, 0.0)
    assert traj.done(traj.t0_us + round(traj.duration_s * 1e6) + 1)
    assert not traj.done(traj.t0_us + 1000)


def test_passes_through_every_waypoint_at_rest():
    s = samples(make())
    for wp in PATH[1:-1]:
        d = [math.dist(sp.pos_ned_m, wp) for sp in s]
        k = int(np.argmin(d))
        assert d[k] < 1e-9
        assert max(abs(v) for v in s[k].vel_ned_m_s) < 1e-6


@pytest.mark.parametrize("limits", [Limits(speed_m_s=1.0, accel_m_s2=2.5), Limits(speed_m_s=3.0, accel_m_s2=1.0,
                                                                                    speed_up_m_s=1.0)])
def test_speed_and_acceleration_limits_hold(limits):
    s = samples(make(limits))
    speed = [math.sqrt(sum(v * v for v in sp.vel_ned_m_s)) for sp in s]
    acc = [math.sqrt(sum(a * a for a in sp.accel_ned_m_s2)) for sp in s]
    climb = [-sp.vel_ned_m_s[2] for sp in s]
    assert max(speed) <= limits.speed_m_s + 1e-9
    assert max(acc) <= limits.accel_m_s2 + 1e-9
    assert max(climb) <= limits.speed_up_m_s + 1e-9
    assert max(speed) > 0.9 * min(limits.speed_m_s, limits.speed_up_m_s)  # the limit is actually used


def test_derivatives_are_consistent_and_continuous():
    """Velocity, acceleration and jerk are the numerical derivatives of the level below, with no jumps."""
    dt = 0.001
    s = samples(make(), dt)
    pos = np.array([sp.pos_ned_m for sp in s])
    vel = np.array([sp.vel_ned_m_s for sp in s])
    acc = np.array([sp.accel_ned_m_s2 for sp in s])
    jerk = np.array([sp.jerk_ned_m_s3 for sp in s])
    assert np.max(np.abs(np.gradient(pos, dt, axis=0) - vel)) < 2e-3
    assert np.max(np.abs(np.gradient(vel, dt, axis=0) - acc)) < 2e-2
    assert np.max(np.abs(np.gradient(acc, dt, axis=0) - jerk)) < 0.2
    # no step anywhere (samples 1 ms apart); jerk may change by snap·dt, snap ≤ 60 V / Ta³ ≈ 142 m/s⁴ here
    for series, tol in ((vel, 0.01), (acc, 0.05), (jerk, 0.3)):
        assert np.max(np.abs(np.diff(series, axis=0))) < tol


def test_yaw_turns_smoothly_and_takes_the_short_way():
    traj = make(yaws=[0.0, 0.0, math.radians(170), math.radians(-170), math.radians(-170)])
    s = samples(traj)
    yaws = np.unwrap([sp.yaw_rad for sp in s])
    steps = np.diff(yaws)
    assert np.max(np.abs(steps)) < 0.01
    # from +170° to -170° is 20° through ±180°, not 340° back through 0
    assert np.ptp(yaws) < math.radians(200)


def test_turn_on_the_spot():
    start = Waypoint((0.0, 0.0, -5.0), 0.0)
    traj = Trajectory(start, [Waypoint((0.0, 0.0, -5.0), math.pi / 2)], Limits(yaw_rate_rad_s=math.radians(30)))
    s = samples(traj)
    assert s[-1].yaw_rad == pytest.approx(math.pi / 2)
    assert max(abs(sp.yaw_rate_rad_s) for sp in s) <= math.radians(30) + 1e-9
    assert all(sp.pos_ned_m == (0.0, 0.0, -5.0) for sp in s)


@pytest.mark.parametrize("bad", [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0)])
def test_rejects_non_finite_waypoints(bad):
    with pytest.raises(ValueError, match="non-finite"):
        Trajectory(Waypoint((0.0, 0.0, 0.0)), [Waypoint(bad)], Limits())


def test_limits_from_arducopter_units():
    lim = Limits.from_params(WpnavParams(), speed_m_s=1.0)
    assert lim.speed_xy_m_s == pytest.approx(5.0) and lim.speed_m_s == pytest.approx(1.0)
    assert lim.accel_m_s2 == pytest.approx(2.5) and lim.speed_dn_m_s == pytest.approx(1.5)
