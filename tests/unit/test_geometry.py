"""Quaternions, rotations, and the PyBullet <-> FCU frame boundary."""

import math

import numpy as np
import pybullet as pb
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcu.geometry import (
    dcm_to_quat,
    quat_conj,
    quat_from_euler,
    quat_from_rotvec,
    quat_mul,
    quat_rotate,
    quat_rotate_inv,
    quat_to_dcm,
    quat_to_euler,
    quat_to_rotvec,
)
from sitl.frames import enu_to_ned, flu_to_frd, ned_frd_to_pb_quat, pb_quat_to_ned_frd

angles = st.floats(-math.pi + 1e-3, math.pi - 1e-3)
pitches = st.floats(-math.pi / 2 + 1e-2, math.pi / 2 - 1e-2)


def unit_quats():
    return st.tuples(angles, pitches, angles).map(lambda e: quat_from_euler(*e))


@settings(max_examples=200, deadline=None)
@given(angles, pitches, angles)
def test_euler_round_trip(r, p, y):
    assert quat_to_euler(quat_from_euler(r, p, y)) == pytest.approx((r, p, y), abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(unit_quats(), st.tuples(*[st.floats(-10, 10)] * 3))
def test_rotate_matches_dcm_and_inverse(q, v):
    m = np.array(quat_to_dcm(q))
    assert quat_rotate(q, v) == pytest.approx(tuple(m @ np.array(v)), abs=1e-9)
    assert quat_rotate_inv(q, quat_rotate(q, v)) == pytest.approx(v, abs=1e-9)
    assert np.allclose(m @ m.T, np.eye(3), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(unit_quats())
def test_dcm_quat_round_trip(q):
    q2 = dcm_to_quat(quat_to_dcm(q))
    assert abs(sum(a * b for a, b in zip(q, q2, strict=True))) == pytest.approx(1.0, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(unit_quats(), unit_quats())
def test_product_composes_rotations(a, b):
    v = (0.3, -1.2, 2.0)
    assert quat_rotate(quat_mul(a, b), v) == pytest.approx(quat_rotate(a, quat_rotate(b, v)), abs=1e-9)
    assert quat_mul(a, quat_conj(a)) == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.tuples(*[st.floats(-3.0, 3.0)] * 3))
def test_rotvec_round_trip(v):
    if math.sqrt(sum(x * x for x in v)) >= math.pi:
        return
    assert quat_to_rotvec(quat_from_rotvec(v)) == pytest.approx(v, abs=1e-9)


def test_yaw_is_about_down_and_positive_to_the_east():
    q = quat_from_euler(0.0, 0.0, math.pi / 2)
    assert quat_rotate(q, (1.0, 0.0, 0.0)) == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(angles, pitches, angles, st.tuples(*[st.floats(-5, 5)] * 3))
def test_pybullet_frame_boundary(r, p, y, v_flu):
    """The closed-form quaternion conversion agrees with converting vectors one by one."""
    q_pb = pb.getQuaternionFromEuler((r, p, y))
    m = np.array(pb.getMatrixFromQuaternion(q_pb)).reshape(3, 3)  # body FLU -> world ENU
    v_enu = tuple(m @ np.array(v_flu))
    q = pb_quat_to_ned_frd(q_pb)
    assert quat_rotate(q, flu_to_frd(v_flu)) == pytest.approx(enu_to_ned(v_enu), abs=1e-9)
    back = ned_frd_to_pb_quat(q)
    dot = sum(a * b for a, b in zip(back, q_pb, strict=True))
    assert abs(dot) == pytest.approx(1.0, abs=1e-9)


def test_identity_pybullet_pose_faces_east_in_ned():
    q = pb_quat_to_ned_frd((0.0, 0.0, 0.0, 1.0))
    assert quat_to_euler(q) == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-12)
