"""Arm kinematics: the paper's DH chain, closed-form IK round trips, reach and joint limits."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcu.arm.kinematics import (
    ArmGeometry,
    JointLimits,
    UnreachableError,
    approach_angle,
    arm_to_body,
    body_to_arm,
    dx,
    dz,
    effector_matrix,
    forward_kinematics,
    inverse_kinematics,
    planar_reach,
    tip_position,
    workspace,
    wrap_pi,
    wrist_angles,
)

GEOM = ArmGeometry()
ROUND_TRIP_TOL_M = 1e-9
ANGLE_TOL_RAD = 1e-9
LIMITS = JointLimits(
    tuple(math.radians(a) for a in (-180.0, -10.0, -175.0, -170.0)),
    tuple(math.radians(a) for a in (180.0, 190.0, 175.0, 170.0)),
)

angle = st.floats(-math.pi, math.pi, allow_nan=False)


def _target(theta1: float, psi: float, wrist_d: float, eta: float, geom: ArmGeometry = GEOM):
    """A reachable tip target (frame A) from its wrist point in the arm plane of θ1, and the reach sign.

    The inverse of the IK's construction: the planar reach r may come out negative (the arm
    reaching back over the base axis), which the IK's ``reach = −1`` solves in the same plane.
    """
    p3x, p3z = wrist_d * math.cos(eta), wrist_d * math.sin(eta)
    r = p3x + geom.l3_m * math.cos(psi)
    z = p3z + geom.l3_m * math.sin(psi)
    return (r * math.cos(theta1), r * math.sin(theta1), z), (1 if r >= 0.0 else -1), abs(r)


def test_dh_matrices_are_the_papers():
    a = 0.3
    assert np.allclose(
        dx(a, 0.2), [[1, 0, 0, 0.2], [0, math.cos(a), -math.sin(a), 0], [0, math.sin(a), math.cos(a), 0], [0, 0, 0, 1]]
    )
    assert np.allclose(
        dz(a, 0.2), [[math.cos(a), -math.sin(a), 0, 0], [math.sin(a), math.cos(a), 0, 0], [0, 0, 1, 0.2], [0, 0, 0, 1]]
    )


@settings(derandomize=True, max_examples=200, deadline=None)
@given(st.tuples(angle, angle, angle, angle))
def test_fourth_column_of_k_is_the_papers_closed_form(q):
    K = forward_kinematics(q, GEOM, (0.4, -0.2, 1.0))
    L, S = planar_reach(q, GEOM)
    assert np.allclose(K[:3, 3], (L * math.cos(q[0]), L * math.sin(q[0]), S), atol=1e-14)
    assert np.allclose(K[:3, 3], tip_position(q, GEOM), atol=1e-14)
    assert np.allclose(K[:3, :3] @ K[:3, :3].T, np.eye(3), atol=1e-12)


def test_frame_a_is_frd_aligned_and_the_arm_hangs_down():
    straight_down = (0.0, math.pi / 2, 0.0, 0.0)
    tip = tip_position(straight_down, GEOM)
    reach = GEOM.l1_m + GEOM.l2_m + GEOM.l3_m
    assert tip == pytest.approx((0.0, 0.0, reach), abs=1e-15)
    assert arm_to_body(tip, GEOM) == pytest.approx((0.0, 0.0, GEOM.mount_frd_m[2] + reach))
    # θ1 = +90° turns the horizontal arm from forward to the right (FRD +y), like yaw
    assert tip_position((math.pi / 2, 0.0, 0.0, 0.0), GEOM) == pytest.approx((0.0, reach, 0.0), abs=1e-15)
    p = (0.1, -0.2, 0.3)
    assert body_to_arm(arm_to_body(p, GEOM), GEOM) == pytest.approx(p)


@settings(derandomize=True, max_examples=400, deadline=None)
@given(
    theta1=angle,
    psi=angle,
    frac=st.floats(1e-6, 1.0 - 1e-6),
    eta=angle,
    elbow=st.sampled_from((1, -1)),
)
def test_fk_of_ik_reaches_the_target(theta1, psi, frac, eta, elbow):
    lo, hi = workspace(GEOM)
    target, reach, rho = _target(theta1, psi, lo + frac * (hi - lo), eta)
    q = inverse_kinematics(target, psi, GEOM, elbow=elbow, reach=reach, theta1_hint_rad=theta1)
    err = math.dist(tip_position(q, GEOM), target)
    assert err <= ROUND_TRIP_TOL_M
    assert abs(wrap_pi(approach_angle(q) - psi)) <= ANGLE_TOL_RAD
    assert elbow * q[2] >= 0.0
    if rho > 1e-9:  # θ1 is the plane's (mod 2π) unless the target is on the base axis
        assert abs(wrap_pi(q[0] - theta1)) <= ANGLE_TOL_RAD
    # the 4x4 chain agrees with the closed form
    assert math.dist(tuple(forward_kinematics(q, GEOM)[:3, 3]), target) <= ROUND_TRIP_TOL_M


def test_fk_of_ik_round_trip_sweep_both_elbows():
    """A seeded sweep of 20 000 targets, both elbows: the worst error stays far below 1e-9 m."""
    rng = np.random.default_rng(20240611)
    lo, hi = workspace(GEOM)
    worst = 0.0
    for _ in range(10_000):
        th1, psi, eta = rng.uniform(-math.pi, math.pi, 3)
        target, reach, _ = _target(th1, psi, rng.uniform(lo + 1e-6, hi - 1e-6), eta)
        for elbow in (1, -1):
            q = inverse_kinematics(target, psi, GEOM, elbow=elbow, reach=reach, theta1_hint_rad=th1)
            worst = max(worst, math.dist(tip_position(q, GEOM), target))
    assert worst <= ROUND_TRIP_TOL_M


@settings(derandomize=True, max_examples=400, deadline=None)
@given(st.tuples(angle, angle, angle, angle))
def test_ik_of_fk_recovers_the_joint_angles(q):
    L, _ = planar_reach(q, GEOM)
    if abs(math.sin(q[2])) < 1e-3 or abs(L) < 1e-3:
        return  # elbow straight (both elbows coincide) or target on the base axis (θ1 free)
    q_back = inverse_kinematics(
        tip_position(q, GEOM), approach_angle(q), GEOM, elbow=1 if q[2] > 0 else -1, reach=1 if L > 0 else -1
    )
    for a, b in zip(q, q_back, strict=True):
        assert abs(wrap_pi(a - b)) <= 1e-8


def test_target_on_the_base_axis_uses_the_theta1_hint():
    q = inverse_kinematics((0.0, 0.0, 0.9), math.pi / 2, GEOM, theta1_hint_rad=0.7)
    assert q[0] == pytest.approx(0.7)
    assert tip_position(q, GEOM) == pytest.approx((0.0, 0.0, 0.9), abs=1e-12)


@pytest.mark.parametrize(
    ("target", "psi"),
    [
        ((1.2, 0.0, 0.0), 0.0),  # beyond full stretch
        ((0.0, 0.0, 1.0 + 1e-6), math.pi / 2),  # just past straight down
        ((0.15, 0.0, 0.0), 0.0),  # wrist exactly at the shoulder: inside the 0.05 m hole
    ],
)
def test_unreachable_targets_raise_a_typed_error(target, psi):
    with pytest.raises(UnreachableError) as info:
        inverse_kinematics(target, psi, GEOM)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.joint is None
    lo, hi = workspace(GEOM)
    assert err.reach_m == pytest.approx((lo, hi))
    assert not lo <= err.distance_m <= hi
    assert "reaches" in str(err) and f"{hi:.3f}" in str(err)


def test_non_finite_target_is_unreachable():
    with pytest.raises(UnreachableError):
        inverse_kinematics((math.nan, 0.0, 0.5), 0.0, GEOM)


def test_boundary_target_is_reachable():
    q = inverse_kinematics((0.0, 0.0, 1.0), math.pi / 2, GEOM, elbow=1)
    assert tip_position(q, GEOM) == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)


def test_joint_limits_reject_a_solution_and_name_the_joint():
    # wrist above the shoulder level: the elbow-positive solution needs θ2 < −10°
    target, psi = (0.5, 0.0, -0.3), 0.0
    with pytest.raises(UnreachableError) as info:
        inverse_kinematics(target, psi, GEOM, LIMITS, elbow=1)
    assert info.value.joint == 2
    assert "joint 2" in str(info.value) and "limits" in str(info.value)
    q = inverse_kinematics(target, psi, GEOM, LIMITS, elbow=-1)  # the other elbow fits
    assert LIMITS.contains(q)
    assert tip_position(q, GEOM) == pytest.approx(target, abs=1e-12)


@settings(derandomize=True, max_examples=300, deadline=None)
@given(theta1=angle, psi=angle, frac=st.floats(1e-6, 1.0 - 1e-6), eta=angle, elbow=st.sampled_from((1, -1)))
def test_limited_solutions_are_inside_the_limits_and_still_reach(theta1, psi, frac, eta, elbow):
    lo, hi = workspace(GEOM)
    target, reach, _ = _target(theta1, psi, lo + frac * (hi - lo), eta)
    try:
        q = inverse_kinematics(target, psi, GEOM, LIMITS, elbow=elbow, reach=reach, theta1_hint_rad=theta1)
    except UnreachableError as err:
        assert err.joint in (1, 2, 3, 4)
        return
    assert LIMITS.contains(q)
    assert math.dist(tip_position(q, GEOM), target) <= ROUND_TRIP_TOL_M


def test_fold_shifts_by_whole_turns_only():
    q = (math.radians(350.0), math.radians(-200.0), 0.1, -0.2)
    folded = LIMITS.fold(q)
    assert folded[0] == pytest.approx(math.radians(-10.0))
    assert folded[1] == pytest.approx(math.radians(160.0))
    with pytest.raises(UnreachableError) as info:
        LIMITS.fold((0.0, 0.0, math.radians(178.0), 0.0))
    assert info.value.joint == 3
    with pytest.raises(ValueError):
        JointLimits((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 1.0, 1.0))


@settings(derandomize=True, max_examples=200, deadline=None)
@given(st.tuples(angle, angle, angle, angle), st.tuples(angle, st.floats(1e-3, math.pi - 1e-3), angle))
def test_end_effector_angles_from_r_inverse_t(q, phi):
    task = forward_kinematics(q, GEOM, phi)
    phi_back = wrist_angles(q, task, GEOM)
    for a, b in zip(phi, phi_back, strict=True):
        assert abs(wrap_pi(a - b)) <= 1e-8
    assert np.allclose(effector_matrix(phi_back), effector_matrix(phi), atol=1e-12)


@pytest.mark.parametrize("phi2", [0.0, math.pi])
def test_end_effector_gimbal_lock_still_reproduces_the_rotation(phi2):
    q = (0.2, 0.4, -0.6, 0.8)
    phi = (0.7, phi2, -0.3)
    phi_back = wrist_angles(q, forward_kinematics(q, GEOM, phi), GEOM)
    assert phi_back[2] == 0.0
    assert np.allclose(effector_matrix(phi_back), effector_matrix(phi), atol=1e-12)


def test_end_effector_rejects_a_task_away_from_the_tip():
    q = (0.0, 0.5, 0.5, 0.5)
    task = forward_kinematics(q, GEOM)
    task[0, 3] += 0.01
    with pytest.raises(UnreachableError):
        wrist_angles(q, task, GEOM)


def test_the_papers_worked_example_is_not_self_consistent():
    """(0°, 300°, 60°, 180°) cannot put the tip at (0.9, −0.38, 0): θ1 = 0 forces y = 0 for any lengths."""
    q = tuple(math.radians(a) for a in (0.0, 300.0, 60.0, 180.0))
    for geom in (GEOM, ArmGeometry(0.5, 0.5, 0.2), ArmGeometry(0.3, 0.6, 0.1)):
        _, y, z = tip_position(q, geom)
        assert y == pytest.approx(0.0, abs=1e-15)
        assert z == pytest.approx(-geom.l1_m * math.sin(math.radians(60.0)))
