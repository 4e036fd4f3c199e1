"""Attitude loop: the body-frame error split against a world-frame reference construction."""

import math

import numpy as np
import pytest

from fcu.control.attitude import AttitudeParams, attitude_error, attitude_step, sqrt_controller
from fcu.geometry import (
    quat_conj,
    quat_from_euler,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_to_rotvec,
)
from fcu.messages import AttitudeSetpoint, VehicleState


def reference_error(q, q_d, yaw_w):
    """Tilt-first error built in the world frame, step by step (the textbook construction)."""
    zb = quat_rotate(q, (0.0, 0.0, 1.0))
    zd = quat_rotate(q_d, (0.0, 0.0, 1.0))
    c = sum(a * b for a, b in zip(zb, zd, strict=True))
    ax = np.cross(zb, zd)
    q_tilt = quat_normalize((1.0 + c, *ax))
    q_red = quat_mul(q_tilt, q)
    q_mix = quat_mul(quat_conj(q_red), q_d)
    mw, mz = q_mix[0], q_mix[3]
    if mw < 0:
        mw, mz = -mw, -mz
    half = math.atan2(mz, mw) * yaw_w
    q_target = quat_mul(q_red, (math.cos(half), 0.0, 0.0, math.sin(half)))
    return quat_mul(quat_conj(q), q_target)


@pytest.mark.parametrize("seed", range(5))
def test_body_frame_split_equals_world_frame_construction(seed):
    rng = np.random.default_rng(seed)
    for _ in range(200):
        q = quat_from_euler(*rng.uniform(-0.8, 0.8, 2), rng.uniform(-math.pi, math.pi))
        q_d = quat_from_euler(*rng.uniform(-0.8, 0.8, 2), rng.uniform(-math.pi, math.pi))
        w = rng.uniform(0.1, 0.9)
        got, full = attitude_error(q, q_d, w)
        want = reference_error(q, q_d, w)
        assert quat_to_rotvec(got) == pytest.approx(quat_to_rotvec(want), abs=1e-9)
        assert quat_to_rotvec(full) == pytest.approx(quat_to_rotvec(quat_mul(quat_conj(q), q_d)), abs=1e-9)


def test_tilt_is_corrected_before_yaw():
    """With a yaw error too, the roll/pitch demand points along the tilt error."""
    q = (1.0, 0.0, 0.0, 0.0)
    q_d = quat_from_euler(0.1, 0.0, 0.3)
    sp = AttitudeSetpoint(0, q_d, 80.0, (0.0, 0.0, 0.0))
    est = VehicleState(0, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, q, (0.0,) * 3)
    out = attitude_step(AttitudeParams(), sp, est, 0.0025).rate_frd_rad_s
    zd = quat_rotate(q_d, (0.0, 0.0, 1.0))
    axis = (-zd[1], zd[0])  # e_z × z_d: the tilt axis, in the body (= world) frame
    cross = out[0] * axis[1] - out[1] * axis[0]
    dot = out[0] * axis[0] + out[1] * axis[1]
    # mostly along the tilt axis: the yaw fraction composed with it bends it by a few degrees
    assert dot > 0.0 and abs(math.atan2(cross, dot)) < math.radians(10.0)
    assert out[2] > 0.0


def test_sqrt_controller_is_continuous_and_limited():
    p, a = 9.0, 12.0
    edge = a / p**2
    assert sqrt_controller(edge - 1e-9, p, a, 0.0) == pytest.approx(sqrt_controller(edge + 1e-9, p, a, 0.0), abs=1e-6)
    assert sqrt_controller(0.01, p, a, 0.0) == pytest.approx(0.09)
    assert sqrt_controller(1.0, p, a, 0.0) == pytest.approx(math.sqrt(2 * a * (1.0 - edge / 2)))
    assert sqrt_controller(-1.0, p, a, 0.0) == -sqrt_controller(1.0, p, a, 0.0)
    assert sqrt_controller(0.001, 1000.0, 0.0, 0.0025) == pytest.approx(0.001 / 0.0025)  # no overshoot in a step
