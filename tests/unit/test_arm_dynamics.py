"""Arm dynamics: closed form vs a sympy Lagrangian, vs PyBullet on the SITL URDF, and its invariants."""

import math

import numpy as np
import pybullet as p
import pytest
import sympy as sp

from fcu.arm import dynamics as dyn
from fcu.arm.kinematics import ArmGeometry
from fcu.arm.servo_manager import ArmParams, pwm_to_torque, torque_to_pwm
from sitl import arm_model

MODEL = dyn.DEFAULT_ARM
PAYLOADS_KG = (0.0, dyn.PAPER_PACKAGE_KG, 0.78)
PYBULLET_REL_TOL = 1e-6
G = dyn.STANDARD_GRAVITY_M_S2


def _rand_state(rng, n=3, rate=4.0, acc=20.0):
    return (
        tuple(rng.uniform(-math.pi, math.pi, n)),
        tuple(rng.uniform(-rate, rate, n)),
        tuple(rng.uniform(-acc, acc, n)),
    )


# -- independent derivation: Lagrange's equation with sympy --------------------------------------
@pytest.fixture(scope="module")
def sympy_dynamics():
    """τ(q, q̇, q̈, g, masses...) from T − V of thin rods + tip body, derived symbolically here."""
    q = sp.symbols("q1:4")
    qd = sp.symbols("qd1:4")
    qdd = sp.symbols("qdd1:4")
    l1, l2, l3, m1, m2, m3, mt, it, gx, gy = sp.symbols("l1 l2 l3 m1 m2 m3 mt it gx gy")
    lengths, masses = (l1, l2, l3), (m1, m2, m3)
    a = [q[0], q[0] + q[1], q[0] + q[1] + q[2]]  # absolute link angles in the arm plane
    ad = [qd[0], qd[0] + qd[1], qd[0] + qd[1] + qd[2]]
    joint = sp.Matrix([0, 0])
    T = 0
    V = 0
    for i in range(3):
        u = sp.Matrix([sp.cos(a[i]), sp.sin(a[i])])
        com = joint + lengths[i] / 2 * u
        vel = sp.Matrix([sum(sp.diff(c, qj) * qdj for qj, qdj in zip(q, qd, strict=True)) for c in com])
        T += (
            sp.Rational(1, 2) * masses[i] * (vel.T * vel)[0]
            + sp.Rational(1, 2) * (masses[i] * lengths[i] ** 2 / 12) * ad[i] ** 2
        )
        V -= masses[i] * (gx * com[0] + gy * com[1])
        joint = joint + lengths[i] * u
    vel = sp.Matrix([sum(sp.diff(c, qj) * qdj for qj, qdj in zip(q, qd, strict=True)) for c in joint])
    T += sp.Rational(1, 2) * mt * (vel.T * vel)[0] + sp.Rational(1, 2) * it * ad[2] ** 2
    V -= mt * (gx * joint[0] + gy * joint[1])
    L = T - V
    tau = []
    for i in range(3):
        dl_dqd = sp.diff(L, qd[i])
        ddt = sum(sp.diff(dl_dqd, q[j]) * qd[j] + sp.diff(dl_dqd, qd[j]) * qdd[j] for j in range(3))
        tau.append(ddt - sp.diff(L, q[i]))
    mass = sp.Matrix(3, 3, lambda i, j: sp.diff(T, qd[i], qd[j]))
    args = (*q, *qd, *qdd, l1, l2, l3, m1, m2, m3, mt, it, gx, gy)
    return sp.lambdify(args, tau, "math"), sp.lambdify(args, mass.tolist(), "math")


def test_closed_form_equals_sympy_lagrangian(sympy_dynamics):
    tau_fn, mass_fn = sympy_dynamics
    rng = np.random.default_rng(7)
    for _ in range(200):
        model = dyn.ArmInertia(
            *rng.uniform(0.1, 0.8, 3), 0.3, *rng.uniform(0.1, 1.0, 3), rng.uniform(0.0, 0.5), rng.uniform(0.0, 1e-3)
        )
        payload = rng.uniform(0.0, 1.0)
        g_plane = tuple(rng.uniform(-10.0, 10.0, 2))
        q, qd, qdd = _rand_state(rng)
        mt = model.m_tip_kg + payload
        it = model.i_tip_kgm2 + payload * model.pkg_side_m**2 / 6.0
        args = (
            *q,
            *qd,
            *qdd,
            model.l1_m,
            model.l2_m,
            model.l3_m,
            model.m1_kg,
            model.m2_kg,
            model.m3_kg,
            mt,
            it,
            *g_plane,
        )
        expect = np.array(tau_fn(*args), dtype=float)
        got = np.array(dyn.inverse_dynamics(q, qd, qdd, payload, model, g_plane))
        assert np.allclose(got, expect, rtol=1e-10, atol=1e-10)
        assert np.allclose(dyn.mass_matrix(q, model, payload), np.array(mass_fn(*args), dtype=float), atol=1e-12)


# -- PyBullet on the SITL's URDF --------------------------------------------------------------------
@pytest.fixture(scope="module", params=PAYLOADS_KG, ids=lambda m: f"payload{m:g}kg")
def bullet_arm(request, tmp_path_factory):
    payload = request.param
    path = tmp_path_factory.mktemp("arm") / "arm.urdf"
    path.write_text(arm_model.standalone_arm_urdf(payload))
    cid = p.connect(p.DIRECT)
    body = p.loadURDF(str(path), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
    for j in range(-1, p.getNumJoints(body, physicsClientId=cid)):
        p.changeDynamics(body, j, linearDamping=0, angularDamping=0, jointDamping=0, physicsClientId=cid)
    yield cid, body, payload
    p.disconnect(cid)


def _movable_joints(cid, body):
    out = []
    for j in range(p.getNumJoints(body, physicsClientId=cid)):
        info = p.getJointInfo(body, j, physicsClientId=cid)
        if info[2] != p.JOINT_FIXED:
            out.append(info[1].decode())
    return out


def test_urdf_names_and_degrees_of_freedom(bullet_arm):
    cid, body, _ = bullet_arm
    assert _movable_joints(cid, body) == [*arm_model.ARM_JOINT_NAMES, *arm_model.JAW_JOINT_NAMES]
    links = [
        p.getJointInfo(body, j, physicsClientId=cid)[12].decode()
        for j in range(p.getNumJoints(body, physicsClientId=cid))
    ]
    assert set(arm_model.ARM_LINK_NAMES) <= set(links)


def test_inverse_dynamics_matches_pybullet(bullet_arm):
    cid, body, payload = bullet_arm
    p.setGravity(0, 0, -G, physicsClientId=cid)
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(300):
        q, qd, qdd = _rand_state(rng)
        theta1 = rng.uniform(-math.pi, math.pi)
        jaws = list(rng.uniform(0.0, arm_model.JAW_HALF_GAP_MAX_M, 2))  # opening must not matter
        tau_pb = p.calculateInverseDynamics(
            body, [theta1, *q, *jaws], [0.0, *qd, 0.0, 0.0], [0.0, *qdd, 0.0, 0.0], physicsClientId=cid
        )
        expect = np.array(tau_pb[1:4])
        got = np.array(dyn.inverse_dynamics(q, qd, qdd, payload))
        worst = max(worst, float(np.linalg.norm(got - expect) / np.linalg.norm(expect)))
    assert worst <= PYBULLET_REL_TOL


def test_tilted_gravity_matches_pybullet(bullet_arm):
    """Gravity off the base axis (a tilted or accelerating vehicle) through gravity_in_arm_plane."""
    cid, body, payload = bullet_arm
    rng = np.random.default_rng(12)
    worst = 0.0
    for _ in range(100):
        g_world = rng.normal(size=3)
        g_world *= G / np.linalg.norm(g_world)
        p.setGravity(*g_world, physicsClientId=cid)
        g_arm = (g_world[0], -g_world[1], -g_world[2])  # world z-up -> frame A (a half turn about x)
        q, qd, qdd = _rand_state(rng)
        theta1 = rng.uniform(-math.pi, math.pi)
        tau_pb = p.calculateInverseDynamics(
            body, [theta1, *q, 0.0, 0.0], [0.0, *qd, 0.0, 0.0], [0.0, *qdd, 0.0, 0.0], physicsClientId=cid
        )
        got = dyn.inverse_dynamics(q, qd, qdd, payload, g_plane=dyn.gravity_in_arm_plane(theta1, g_arm))
        worst = max(worst, float(np.linalg.norm(np.array(got) - tau_pb[1:4]) / np.linalg.norm(tau_pb[1:4])))
    p.setGravity(0, 0, -G, physicsClientId=cid)
    assert worst <= PYBULLET_REL_TOL


def test_mass_matrix_and_yaw_inertia_match_pybullet(bullet_arm):
    cid, body, payload = bullet_arm
    rng = np.random.default_rng(13)
    for _ in range(50):
        q4 = tuple(rng.uniform(-math.pi, math.pi, 4))
        m_pb = np.array(p.calculateMassMatrix(body, [*q4, 0.0, 0.0], physicsClientId=cid))
        assert np.allclose(m_pb[1:4, 1:4], dyn.mass_matrix(q4[1:], MODEL, payload), rtol=1e-9, atol=1e-12)
        assert m_pb[0, 0] == pytest.approx(dyn.yaw_inertia(q4, MODEL, payload), rel=1e-9)


def test_yaw_gravity_torque_matches_pybullet(bullet_arm):
    cid, body, payload = bullet_arm
    rng = np.random.default_rng(14)
    for _ in range(30):
        g_world = rng.normal(size=3)
        g_world *= G / np.linalg.norm(g_world)
        p.setGravity(*g_world, physicsClientId=cid)
        q4 = tuple(rng.uniform(-math.pi, math.pi, 4))
        tau_pb = p.calculateInverseDynamics(body, [*q4, 0.0, 0.0], [0.0] * 6, [0.0] * 6, physicsClientId=cid)
        g_arm = (g_world[0], -g_world[1], -g_world[2])
        assert tau_pb[0] == pytest.approx(dyn.yaw_gravity_torque(q4, payload, MODEL, g_arm), abs=1e-9)
    p.setGravity(0, 0, -G, physicsClientId=cid)


def test_centre_of_mass_matches_pybullet(bullet_arm):
    cid, body, payload = bullet_arm
    rng = np.random.default_rng(15)
    n = p.getNumJoints(body, physicsClientId=cid)
    movable = [j for j in range(n) if p.getJointInfo(body, j, physicsClientId=cid)[2] != p.JOINT_FIXED]
    for _ in range(20):
        q4 = tuple(rng.uniform(-math.pi, math.pi, 4))
        for j, v in zip(movable, [*q4, 0.0, 0.0], strict=True):
            p.resetJointState(body, j, v, physicsClientId=cid)
        total, first = 0.0, np.zeros(3)
        for j in range(n):
            m = p.getDynamicsInfo(body, j, physicsClientId=cid)[0]
            pos = np.array(p.getLinkState(body, j, physicsClientId=cid)[0])
            total += m
            first += m * pos
        com_world = first / total
        com_arm, mass = dyn.com_and_mass(q4, payload)
        assert mass == pytest.approx(total)
        assert com_arm == pytest.approx((com_world[0], -com_world[1], -com_world[2]), abs=1e-12)


# -- the FCU's parameters describe the SITL's arm ---------------------------------------------------
def test_fcu_defaults_equal_the_sitl_truth():
    prm = ArmParams()
    assert (prm.l1, prm.l2, prm.l3) == (arm_model.L1_M, arm_model.L2_M, arm_model.L3_M)
    assert (prm.m0, prm.m1, prm.m2, prm.m3) == (arm_model.M_BASE_KG, arm_model.M1_KG, arm_model.M2_KG, arm_model.M3_KG)
    assert prm.m_tip == pytest.approx(arm_model.tip_mass_kg(), abs=1e-15)
    assert prm.i_tip == pytest.approx(arm_model.tip_inertia_kgm2(), rel=1e-12)
    assert prm.i_base == pytest.approx(arm_model.base_inertia_zz_kgm2(), rel=1e-12)
    assert prm.pkg_side == arm_model.PACKAGE_SIDE_M
    assert prm.tau_max() == arm_model.JOINT_TAU_MAX_NM
    lim = prm.limits()
    for i in range(4):
        assert lim.lo_rad[i] == pytest.approx(math.radians(arm_model.JOINT_LOWER_DEG[i]))
        assert lim.hi_rad[i] == pytest.approx(math.radians(arm_model.JOINT_UPPER_DEG[i]))
    assert arm_model.arm_mass_kg() == pytest.approx(1.92)  # the paper's arm
    assert prm.inertia().arm_mass_kg == pytest.approx(1.92)


def test_the_simulator_decodes_the_fcu_pwm():
    for joint, tau_max in enumerate(ArmParams().tau_max()):
        for tau in np.linspace(-1.2 * tau_max, 1.2 * tau_max, 25):
            pwm, sat = torque_to_pwm(float(tau), tau_max)
            assert 1100 <= pwm <= 1900
            assert sat == (abs(tau) > tau_max)
            assert arm_model.pwm_to_joint_torque(pwm, joint) == pytest.approx(pwm_to_torque(pwm, tau_max))
            assert abs(arm_model.pwm_to_joint_torque(pwm, joint) - np.clip(tau, -tau_max, tau_max)) <= tau_max / 800
    assert arm_model.jaw_half_gap_from_pwm(1900) == 0.0
    assert arm_model.jaw_half_gap_from_pwm(1100) == arm_model.JAW_HALF_GAP_MAX_M


def test_fragment_splices_under_a_parent_with_the_mount_offset():
    frag = arm_model.arm_urdf_fragment("body", (0.0, 0.0, -0.1))
    assert '<parent link="body"/>' in frag
    assert 'xyz="0 0 -0.10000000000000001"' in frag
    assert "<robot" not in frag


# -- invariants -----------------------------------------------------------------------------------------
def test_mass_matrix_is_symmetric_positive_definite():
    rng = np.random.default_rng(21)
    for _ in range(500):
        q, _, _ = _rand_state(rng)
        m = np.array(dyn.mass_matrix(q, MODEL, rng.uniform(0.0, 0.78)))
        assert np.array_equal(m, m.T)
        assert np.linalg.eigvalsh(m).min() > 0.0


def test_mdot_minus_2c_is_skew_symmetric_and_c_qdot_matches():
    rng = np.random.default_rng(22)
    eps = 1e-6
    for _ in range(200):
        q, qd, _ = _rand_state(rng)
        payload = rng.uniform(0.0, 0.78)
        q_plus = tuple(a + eps * b for a, b in zip(q, qd, strict=True))
        q_minus = tuple(a - eps * b for a, b in zip(q, qd, strict=True))
        mdot = (
            np.array(dyn.mass_matrix(q_plus, MODEL, payload)) - np.array(dyn.mass_matrix(q_minus, MODEL, payload))
        ) / (2 * eps)
        c = np.array(dyn.coriolis_matrix(q, qd, MODEL, payload))
        n = mdot - 2.0 * c
        assert np.allclose(n, -n.T, atol=1e-7)
        assert np.allclose(c @ np.array(qd), dyn.coriolis_vector(q, qd, MODEL, payload), atol=1e-12)


def test_forward_dynamics_inverts_inverse_dynamics():
    rng = np.random.default_rng(23)
    for _ in range(200):
        q, qd, qdd = _rand_state(rng)
        tau = dyn.inverse_dynamics(q, qd, qdd, 0.3)
        assert dyn.forward_dynamics(q, qd, tau, 0.3) == pytest.approx(qdd, rel=1e-9, abs=1e-9)


def _rk4(q, qd, tau, h, payload):
    def f(x):
        qq, vv = x[:3], x[3:]
        return np.array([*vv, *dyn.forward_dynamics(tuple(qq), tuple(vv), tau, payload)])

    x = np.array([*q, *qd])
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return tuple(x[:3]), tuple(x[3:])


def test_energy_is_conserved_without_torque():
    q, qd = (0.3, 1.2, -0.7), (1.0, -2.0, 3.0)
    payload = dyn.PAPER_PACKAGE_KG

    def energy(q, qd):
        return dyn.kinetic_energy(q, qd, MODEL, payload) + dyn.potential_energy(q, MODEL, payload)

    e0 = energy(q, qd)
    swing = 0.0
    for _ in range(2000):  # 1 s of free swinging at 0.5 ms
        q, qd = _rk4(q, qd, (0.0, 0.0, 0.0), 5e-4, payload)
        swing = max(swing, dyn.kinetic_energy(q, qd, MODEL, payload))
    assert swing > 1.0  # it really moved
    assert abs(energy(q, qd) - e0) <= 1e-6 * swing


def test_power_balance_with_torque():
    """dE/dt = q̇ᵀ τ along the motion."""
    rng = np.random.default_rng(24)
    for _ in range(50):
        q, qd, _ = _rand_state(rng)
        tau = tuple(rng.uniform(-5, 5, 3))
        h = 1e-6
        e = lambda q, qd: dyn.kinetic_energy(q, qd) + dyn.potential_energy(q)  # noqa: E731
        q1, qd1 = _rk4(q, qd, tau, h, 0.0)
        q0, qd0 = _rk4(q, qd, tau, -h, 0.0)
        assert (e(q1, qd1) - e(q0, qd0)) / (2 * h) == pytest.approx(np.dot(qd, tau), rel=1e-5, abs=1e-6)


# -- centre of mass and mount wrench ----------------------------------------------------------------
def _bodies(q4, payload, model=MODEL):
    """(mass, position in frame A, transverse inertia, link index) of every body, built from scratch."""
    t1, a1 = q4[0], q4[1]
    a2, a3 = a1 + q4[2], a1 + q4[2] + q4[3]
    x1 = np.array([math.cos(t1), math.sin(t1), 0.0])
    y1 = np.array([0.0, 0.0, 1.0])
    out = [(model.m_base_kg, np.zeros(3), 0.0, -1)]
    joint = np.zeros(3)
    for i, (a, m, length) in enumerate(
        ((a1, model.m1_kg, model.l1_m), (a2, model.m2_kg, model.l2_m), (a3, model.m3_kg, model.l3_m))
    ):
        u = math.cos(a) * x1 + math.sin(a) * y1
        out.append((m, joint + 0.5 * length * u, m * length**2 / 12.0, i))
        joint = joint + length * u
    mt = model.m_tip_kg + payload
    out.append((mt, joint, model.i_tip_kgm2 + payload * model.pkg_side_m**2 / 6.0, 2))
    return out


def test_com_and_mass_from_the_bodies():
    rng = np.random.default_rng(31)
    for _ in range(50):
        q4 = tuple(rng.uniform(-math.pi, math.pi, 4))
        bodies = _bodies(q4, 0.4)
        mass = sum(b[0] for b in bodies)
        com = sum(b[0] * b[1] for b in bodies) / mass
        got_com, got_mass = dyn.com_and_mass(q4, 0.4)
        assert got_mass == pytest.approx(mass)
        assert got_com == pytest.approx(tuple(com), abs=1e-14)


def test_mount_wrench_equals_newton_euler_by_finite_differences():
    """F = Σ m (g − a), Mo = Σ r × m (g − a) − I α z1, with a and α from finite differences of a motion."""
    rng = np.random.default_rng(32)
    h = 1e-4
    for _ in range(30):
        q4 = tuple(rng.uniform(-math.pi, math.pi, 4))
        qd = rng.uniform(-3, 3, 3)
        qdd = rng.uniform(-10, 10, 3)
        g_arm = np.array(rng.normal(size=3))
        payload = rng.uniform(0.0, 0.78)

        def pose(t, q4=q4, qd=qd, qdd=qdd):
            qp = np.array(q4[1:]) + qd * t + 0.5 * qdd * t * t
            return (q4[0], *qp)

        b_minus, b0, b_plus = _bodies(pose(-h), payload), _bodies(pose(0.0), payload), _bodies(pose(h), payload)
        z1 = np.array([math.sin(q4[0]), -math.cos(q4[0]), 0.0])
        alpha = [qdd[0], qdd[0] + qdd[1], qdd[0] + qdd[1] + qdd[2]]
        force = np.zeros(3)
        moment = np.zeros(3)
        for (m, r_m, _, _), (_, r0, inertia, link), (_, r_p, _, _) in zip(b_minus, b0, b_plus, strict=True):
            acc = (r_p - 2.0 * r0 + r_m) / (h * h)
            f = m * (g_arm - acc)
            force += f
            moment += np.cross(r0, f)
            if link >= 0:
                moment -= inertia * alpha[link] * z1
        got_f, got_m = dyn.mount_wrench(q4, tuple(qd), tuple(qdd), payload, MODEL, tuple(g_arm))
        assert np.allclose(got_f, force, atol=2e-5)
        assert np.allclose(got_m, moment, atol=2e-5)


def test_static_mount_wrench_is_weight_and_shoulder_reaction():
    q4 = (0.4, 0.3, 0.8, -0.5)
    payload = dyn.PAPER_PACKAGE_KG
    force, moment = dyn.mount_wrench(q4, (0.0,) * 3, (0.0,) * 3, payload)
    mass = MODEL.arm_mass_kg + payload
    assert force == pytest.approx((0.0, 0.0, mass * G))
    z1 = (math.sin(q4[0]), -math.cos(q4[0]), 0.0)
    tau_shoulder = dyn.gravity_vector(q4[1:], MODEL, payload)[0]
    assert np.dot(moment, z1) == pytest.approx(-tau_shoulder)


def test_wrench_to_body_moves_the_moment_to_the_body_origin():
    geom = ArmGeometry(mount_frd_m=(0.1, 0.0, 0.1))
    f, m = dyn.wrench_to_body((1.0, 0.0, 20.0), (0.0, 0.5, 0.0), geom)
    assert f == (1.0, 0.0, 20.0)
    assert m == pytest.approx((0.0, 0.5 + 0.1 * 1.0 - 0.1 * 20.0, 0.0))
