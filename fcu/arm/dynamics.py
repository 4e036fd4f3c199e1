"""Rigid-body dynamics of the arm's planar chain (paper, "Lagrangian Dynamics").

Model
-----
The shoulder, elbow and wrist joints θ2, θ3, θ4 turn about parallel axes (the normal
``z1`` of the arm plane, see :mod:`fcu.arm.kinematics`), so with the base yaw θ1 held
fixed the chain is the paper's three-link planar arm with generalised coordinates
``q = (θ2, θ3, θ4)`` (rad). θ1 is treated as fixed (its own inertia is given separately
by :func:`yaw_inertia`); the base-yaw servo is stiff and moves slowly compared with
the planar joints.

Bodies, as in the paper: each link ``i`` is a thin rod of mass ``m_i`` and length
``l_i`` with its centre of mass at mid-length and inertia ``m_i l_i²/12`` about the
transverse axes (zero about its own axis). At the tip of link 3 sit the gripper (palm
and jaws, mass ``m_tip`` with isotropic inertia ``i_tip``) and the package as a point
mass with the inertia of a uniform cube of side ``pkg_side`` (``m s²/6`` about any
axis through its centre; the paper's 8 cm, 1000 kg/m³ box).

Closed form (derived by hand; ``tests/unit/test_arm_dynamics.py`` checks it against a
sympy Lagrangian derivation and against PyBullet). With absolute link angles
``a1 = q1, a2 = q1 + q2, a3 = q1 + q2 + q3`` (``a = S q``, S lower-triangular ones)::

    T = ½ ȧᵀ K(a) ȧ,   K_ii = k_ii,   K_ij = k_ij cos(a_i − a_j)
    k11 = m1 l1²/3 + μ1 l1²          μ1 = m2 + m3 + mt
    k22 = m2 l2²/3 + μ2 l2²          μ2 = m3 + mt
    k33 = m3 l3²/3 + mt l3² + It     (mt, It: gripper + package)
    k12 = l1 h2,  k13 = l1 h3,  k23 = l2 h3
    h1 = m1 l1/2 + μ1 l1,  h2 = m2 l2/2 + μ2 l2,  h3 = m3 l3/2 + mt l3

(``Σ m r = h1 u1 + h2 u2 + h3 u3`` with ``u_i = (cos a_i, sin a_i)``.) Lagrange's
equation in ``a`` gives ``K ä + c = Q`` with ``c_i = Σ_j k_ij sin(a_i − a_j) ȧ_j²``, and
mapped to joint coordinates::

    M(q) = Sᵀ K S,   C(q, q̇) = Sᵀ C_a S,  (C_a)_ij = k_ij sin(a_i − a_j) ȧ_j,
    G(q) = Sᵀ G_a,   (G_a)_i = h_i (g_x sin a_i − g_y cos a_i)
    τ = M q̈ + C q̇ + G

where ``(g_x, g_y)`` is gravity (m/s²) in the arm plane's axes ``(x1, y1)``: ``x1`` is
the horizontal reach direction and ``y1 = z_A`` points down, so a level vehicle has
``g_plane = (0, +9.80665)``. Pass the apparent gravity ``g − a_vehicle`` to include
vehicle tilt and acceleration (:func:`gravity_in_arm_plane`). This C is the Christoffel
one: ``Ṁ − 2C`` is skew-symmetric.

Per-tick functions use plain floats (3-tuples); matrices are tuples of rows.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

from fcu.arm.kinematics import ArmGeometry, JointAngles
from fcu.messages import Vec3

Planar = tuple[float, float, float]
"""(θ2, θ3, θ4) angles (rad), rates (rad/s), accelerations (rad/s²) or torques (N·m)."""
Mat3 = tuple[Planar, Planar, Planar]

STANDARD_GRAVITY_M_S2 = 9.80665
LEVEL_GRAVITY_PLANE: tuple[float, float] = (0.0, STANDARD_GRAVITY_M_S2)
"""Gravity in the arm plane (x1, y1 = down) of a level vehicle, m/s²."""
LEVEL_GRAVITY_ARM: Vec3 = (0.0, 0.0, STANDARD_GRAVITY_M_S2)
"""Gravity in arm frame A (FRD-aligned) of a level vehicle, m/s²."""

CUBE_INERTIA_FACTOR = 1.0 / 6.0
"""Uniform cube of side s: I = m s² / 6 about any axis through its centre."""

# Default physical arm: must equal the SITL truth in sitl/arm_model.py (a test checks).
DEFAULT_L1_M = 0.45
DEFAULT_L2_M = 0.40
DEFAULT_L3_M = 0.15
DEFAULT_M_BASE_KG = 0.40
DEFAULT_M1_KG = 0.50
DEFAULT_M2_KG = 0.45
DEFAULT_M3_KG = 0.35
DEFAULT_M_TIP_KG = 0.22
DEFAULT_I_TIP_KGM2 = 1.0533333333333334e-4
DEFAULT_I_BASE_KGM2 = 5.0e-4
DEFAULT_PKG_SIDE_M = 0.08
PAPER_PACKAGE_KG = 0.512
"""The paper's example box: 8 cm cube at 1000 kg/m³ (weight 5.02 N)."""


@dataclass(frozen=True, slots=True)
class ArmInertia:
    """Mass properties of the arm (see the module docstring for the model).

    l*_m: link lengths, m. m_base_kg: rotating base (centre of mass on the yaw axis
    at the mount point). m1..m3_kg: links as thin rods. m_tip_kg / i_tip_kgm2:
    gripper at the tip of link 3, isotropic inertia about its centre, kg·m².
    i_base_kgm2: base inertia about the yaw axis, kg·m². pkg_side_m: package cube side
    for its inertia, m.
    """

    l1_m: float = DEFAULT_L1_M
    l2_m: float = DEFAULT_L2_M
    l3_m: float = DEFAULT_L3_M
    m_base_kg: float = DEFAULT_M_BASE_KG
    m1_kg: float = DEFAULT_M1_KG
    m2_kg: float = DEFAULT_M2_KG
    m3_kg: float = DEFAULT_M3_KG
    m_tip_kg: float = DEFAULT_M_TIP_KG
    i_tip_kgm2: float = DEFAULT_I_TIP_KGM2
    i_base_kgm2: float = DEFAULT_I_BASE_KGM2
    pkg_side_m: float = DEFAULT_PKG_SIDE_M

    @property
    def arm_mass_kg(self) -> float:
        """Arm mass without package, kg (the paper's 1.92 kg)."""
        return self.m_base_kg + self.m1_kg + self.m2_kg + self.m3_kg + self.m_tip_kg

    def geometry(self, mount_frd_m: Vec3 = (0.0, 0.0, 0.10)) -> ArmGeometry:
        """The kinematic geometry of this arm mounted at ``mount_frd_m`` (body FRD, m)."""
        return ArmGeometry(self.l1_m, self.l2_m, self.l3_m, mount_frd_m)


DEFAULT_ARM = ArmInertia()


@dataclass(frozen=True, slots=True)
class PlanarCoefficients:
    """The constants k_ij (kg·m²) and h_i (kg·m) of the closed form for one payload."""

    k11: float
    k22: float
    k33: float
    k12: float
    k13: float
    k23: float
    h1: float
    h2: float
    h3: float


@functools.lru_cache(maxsize=32)
def coefficients(model: ArmInertia = DEFAULT_ARM, payload_kg: float = 0.0) -> PlanarCoefficients:
    """Closed-form constants for ``model`` carrying ``payload_kg`` at the gripper.

    Memoised: the model and payload change only with a parameter or a grasp, and the
    arm task asks for them several times a tick.
    """
    l1, l2, l3 = model.l1_m, model.l2_m, model.l3_m
    m1, m2, m3 = model.m1_kg, model.m2_kg, model.m3_kg
    mt = model.m_tip_kg + payload_kg
    it = model.i_tip_kgm2 + payload_kg * model.pkg_side_m**2 * CUBE_INERTIA_FACTOR
    mu2 = m3 + mt
    mu1 = m2 + mu2
    h1 = 0.5 * m1 * l1 + mu1 * l1
    h2 = 0.5 * m2 * l2 + mu2 * l2
    h3 = 0.5 * m3 * l3 + mt * l3
    return PlanarCoefficients(
        k11=m1 * l1 * l1 / 3.0 + mu1 * l1 * l1,
        k22=m2 * l2 * l2 / 3.0 + mu2 * l2 * l2,
        k33=m3 * l3 * l3 / 3.0 + mt * l3 * l3 + it,
        k12=l1 * h2,
        k13=l1 * h3,
        k23=l2 * h3,
        h1=h1,
        h2=h2,
        h3=h3,
    )


def planar(q: JointAngles) -> Planar:
    """(θ2, θ3, θ4) of a full joint vector (θ1..θ4)."""
    return (q[1], q[2], q[3])


def mass_matrix_k(k: PlanarCoefficients, q: Planar) -> Mat3:
    """M(q), kg·m², from precomputed coefficients (per-tick path)."""
    # M = Sᵀ K S: M_ij = Σ_{m≥i} Σ_{n≥j} K_mn, with K_ij = k_ij cos(a_i − a_j).
    b12 = k.k12 * math.cos(q[1])
    b13 = k.k13 * math.cos(q[1] + q[2])
    b23 = k.k23 * math.cos(q[2])
    m33 = k.k33
    m23 = b23 + k.k33
    m13 = b13 + m23
    m22 = k.k22 + 2.0 * b23 + k.k33
    m12 = b12 + b13 + m22
    m11 = k.k11 + k.k22 + k.k33 + 2.0 * (b12 + b13 + b23)
    return ((m11, m12, m13), (m12, m22, m23), (m13, m23, m33))


def _coriolis_abs(k: PlanarCoefficients, q: Planar, qd: Planar) -> tuple[Mat3, Planar]:
    """C_a (absolute coordinates) and the absolute rates ȧ."""
    w1 = qd[0]
    w2 = w1 + qd[1]
    w3 = w2 + qd[2]
    # sin(a_i − a_j): a1 − a2 = −q2, a1 − a3 = −(q2 + q3), a2 − a3 = −q3.
    s12 = -math.sin(q[1])
    s13 = -math.sin(q[1] + q[2])
    s23 = -math.sin(q[2])
    ca = (
        (0.0, k.k12 * s12 * w2, k.k13 * s13 * w3),
        (-k.k12 * s12 * w1, 0.0, k.k23 * s23 * w3),
        (-k.k13 * s13 * w1, -k.k23 * s23 * w2, 0.0),
    )
    return ca, (w1, w2, w3)


def mass_matrix(q: Planar, model: ArmInertia = DEFAULT_ARM, payload_kg: float = 0.0) -> Mat3:
    """Joint-space inertia M(q), kg·m² (3x3, symmetric positive definite)."""
    return mass_matrix_k(coefficients(model, payload_kg), q)


def coriolis_matrix(q: Planar, qd: Planar, model: ArmInertia = DEFAULT_ARM, payload_kg: float = 0.0) -> Mat3:
    """Coriolis/centrifugal matrix C(q, q̇), kg·m²/s, with Ṁ − 2C skew-symmetric."""
    ca, _ = _coriolis_abs(coefficients(model, payload_kg), q, qd)
    # C = Sᵀ C_a S: C_ij = Σ_{m≥i} Σ_{n≥j} (C_a)_mn.
    row = [[sum(ca[m][n] for m in range(i, 3) for n in range(j, 3)) for j in range(3)] for i in range(3)]
    return (
        (row[0][0], row[0][1], row[0][2]),
        (row[1][0], row[1][1], row[1][2]),
        (row[2][0], row[2][1], row[2][2]),
    )


def coriolis_vector_k(k: PlanarCoefficients, q: Planar, qd: Planar) -> Planar:
    """C(q, q̇) q̇, N·m, from precomputed coefficients (per-tick path)."""
    w1 = qd[0]
    w2 = w1 + qd[1]
    w3 = w2 + qd[2]
    s2 = math.sin(q[1])
    s3 = math.sin(q[2])
    s23 = math.sin(q[1] + q[2])
    # c_i = Σ_j k_ij sin(a_i − a_j) ȧ_j², then Sᵀ c.
    c1 = -k.k12 * s2 * w2 * w2 - k.k13 * s23 * w3 * w3
    c2 = k.k12 * s2 * w1 * w1 - k.k23 * s3 * w3 * w3
    c3 = k.k13 * s23 * w1 * w1 + k.k23 * s3 * w2 * w2
    return (c1 + c2 + c3, c2 + c3, c3)


def coriolis_vector(q: Planar, qd: Planar, model: ArmInertia = DEFAULT_ARM, payload_kg: float = 0.0) -> Planar:
    """C(q, q̇) q̇, N·m."""
    return coriolis_vector_k(coefficients(model, payload_kg), q, qd)


def gravity_vector_k(k: PlanarCoefficients, q: Planar, g_plane: tuple[float, float]) -> Planar:
    """G(q), N·m, from precomputed coefficients (per-tick path)."""
    gx, gy = g_plane
    a1 = q[0]
    a2 = a1 + q[1]
    a3 = a2 + q[2]
    g1 = k.h1 * (gx * math.sin(a1) - gy * math.cos(a1))
    g2 = k.h2 * (gx * math.sin(a2) - gy * math.cos(a2))
    g3 = k.h3 * (gx * math.sin(a3) - gy * math.cos(a3))
    return (g1 + g2 + g3, g2 + g3, g3)


def gravity_vector(
    q: Planar,
    model: ArmInertia = DEFAULT_ARM,
    payload_kg: float = 0.0,
    g_plane: tuple[float, float] = LEVEL_GRAVITY_PLANE,
) -> Planar:
    """G(q) = ∂V/∂q, N·m: the joint torques that hold the arm still against gravity."""
    return gravity_vector_k(coefficients(model, payload_kg), q, g_plane)


def inverse_dynamics(
    q: Planar,
    qd: Planar,
    qdd: Planar,
    payload_kg: float = 0.0,
    model: ArmInertia = DEFAULT_ARM,
    g_plane: tuple[float, float] = LEVEL_GRAVITY_PLANE,
) -> Planar:
    """Joint torques τ = M(q) q̈ + C(q, q̇) q̇ + G(q), N·m, for (θ2, θ3, θ4)."""
    k = coefficients(model, payload_kg)
    m = mass_matrix_k(k, q)
    c = coriolis_vector_k(k, q, qd)
    g = gravity_vector_k(k, q, g_plane)
    return (
        m[0][0] * qdd[0] + m[0][1] * qdd[1] + m[0][2] * qdd[2] + c[0] + g[0],
        m[1][0] * qdd[0] + m[1][1] * qdd[1] + m[1][2] * qdd[2] + c[1] + g[1],
        m[2][0] * qdd[0] + m[2][1] * qdd[1] + m[2][2] * qdd[2] + c[2] + g[2],
    )


def solve_spd3(m: Mat3, b: Planar) -> Planar:
    """x with M x = b for a symmetric positive-definite 3x3 M (Cholesky, plain floats)."""
    l11 = math.sqrt(m[0][0])
    l21 = m[1][0] / l11
    l31 = m[2][0] / l11
    l22 = math.sqrt(m[1][1] - l21 * l21)
    l32 = (m[2][1] - l31 * l21) / l22
    l33 = math.sqrt(m[2][2] - l31 * l31 - l32 * l32)
    y1 = b[0] / l11
    y2 = (b[1] - l21 * y1) / l22
    y3 = (b[2] - l31 * y1 - l32 * y2) / l33
    x3 = y3 / l33
    x2 = (y2 - l32 * x3) / l22
    x1 = (y1 - l21 * x2 - l31 * x3) / l11
    return (x1, x2, x3)


def forward_dynamics(
    q: Planar,
    qd: Planar,
    tau: Planar,
    payload_kg: float = 0.0,
    model: ArmInertia = DEFAULT_ARM,
    g_plane: tuple[float, float] = LEVEL_GRAVITY_PLANE,
) -> Planar:
    """Joint accelerations q̈ = M⁻¹ (τ − C q̇ − G), rad/s²."""
    k = coefficients(model, payload_kg)
    c = coriolis_vector_k(k, q, qd)
    g = gravity_vector_k(k, q, g_plane)
    return solve_spd3(mass_matrix_k(k, q), (tau[0] - c[0] - g[0], tau[1] - c[1] - g[1], tau[2] - c[2] - g[2]))


def kinetic_energy(q: Planar, qd: Planar, model: ArmInertia = DEFAULT_ARM, payload_kg: float = 0.0) -> float:
    """T = ½ q̇ᵀ M q̇, J."""
    m = mass_matrix(q, model, payload_kg)
    return 0.5 * sum(qd[i] * m[i][j] * qd[j] for i in range(3) for j in range(3))


def potential_energy(
    q: Planar,
    model: ArmInertia = DEFAULT_ARM,
    payload_kg: float = 0.0,
    g_plane: tuple[float, float] = LEVEL_GRAVITY_PLANE,
) -> float:
    """V = −g · Σ m r, J (zero with every body at the shoulder)."""
    k = coefficients(model, payload_kg)
    gx, gy = g_plane
    a1 = q[0]
    a2 = a1 + q[1]
    a3 = a2 + q[2]
    sx = k.h1 * math.cos(a1) + k.h2 * math.cos(a2) + k.h3 * math.cos(a3)
    sy = k.h1 * math.sin(a1) + k.h2 * math.sin(a2) + k.h3 * math.sin(a3)
    return -(gx * sx + gy * sy)


# -- 3-D quantities for the flight controller -----------------------------------------
def gravity_in_arm_plane(theta1_rad: float, g_arm_m_s2: Vec3) -> tuple[float, float]:
    """Gravity (or apparent gravity g − a, m/s²) given in frame A, projected on the arm plane (x1, y1).

    The out-of-plane part is carried by the base-yaw joint and its bearing.
    """
    c1, s1 = math.cos(theta1_rad), math.sin(theta1_rad)
    return (g_arm_m_s2[0] * c1 + g_arm_m_s2[1] * s1, g_arm_m_s2[2])


def _first_moment_plane(k: PlanarCoefficients, q: Planar) -> tuple[float, float]:
    a1 = q[0]
    a2 = a1 + q[1]
    a3 = a2 + q[2]
    return (
        k.h1 * math.cos(a1) + k.h2 * math.cos(a2) + k.h3 * math.cos(a3),
        k.h1 * math.sin(a1) + k.h2 * math.sin(a2) + k.h3 * math.sin(a3),
    )


def com_and_mass(q: JointAngles, payload_kg: float = 0.0, model: ArmInertia = DEFAULT_ARM) -> tuple[Vec3, float]:
    """Centre of mass of arm plus package in frame A (m) and their total mass (kg).

    The rotating base (on the yaw axis at the mount point) is included.
    """
    k = coefficients(model, payload_kg)
    sx, sy = _first_moment_plane(k, planar(q))
    mass = model.arm_mass_kg + payload_kg
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    return ((sx * c1 / mass, sx * s1 / mass, sy / mass), mass)


def yaw_inertia(q: JointAngles, model: ArmInertia = DEFAULT_ARM, payload_kg: float = 0.0) -> float:
    """Inertia of the whole arm about the base-yaw axis z_A, kg·m² (jaws closed).

    A thin rod at absolute angle a_i to the horizontal contributes
    ``m l²/12 cos² a_i`` about the vertical axis through its centre plus ``m X²``
    (X: horizontal distance of its centre from the axis).
    """
    l1, l2, l3 = model.l1_m, model.l2_m, model.l3_m
    a1 = q[1]
    a2 = a1 + q[2]
    a3 = a2 + q[3]
    c1, c2, c3 = math.cos(a1), math.cos(a2), math.cos(a3)
    x1 = 0.5 * l1 * c1
    x2 = l1 * c1 + 0.5 * l2 * c2
    x3 = l1 * c1 + l2 * c2 + 0.5 * l3 * c3
    xt = l1 * c1 + l2 * c2 + l3 * c3
    mt = model.m_tip_kg + payload_kg
    it = model.i_tip_kgm2 + payload_kg * model.pkg_side_m**2 * CUBE_INERTIA_FACTOR
    rods = (
        model.m1_kg * (l1 * l1 * c1 * c1 / 12.0 + x1 * x1)
        + model.m2_kg * (l2 * l2 * c2 * c2 / 12.0 + x2 * x2)
        + model.m3_kg * (l3 * l3 * c3 * c3 / 12.0 + x3 * x3)
    )
    return model.i_base_kgm2 + rods + mt * xt * xt + it


def yaw_gravity_torque(
    q: JointAngles,
    payload_kg: float = 0.0,
    model: ArmInertia = DEFAULT_ARM,
    g_arm_m_s2: Vec3 = LEVEL_GRAVITY_ARM,
) -> float:
    """Base-yaw torque (N·m, about z_A) that holds the arm against (apparent) gravity.

    Zero when the vehicle is level; ``τ = −m (c × g)·z_A`` otherwise.
    """
    c, m = com_and_mass(q, payload_kg, model)
    return -m * (c[0] * g_arm_m_s2[1] - c[1] * g_arm_m_s2[0])


def mount_wrench(
    q: JointAngles,
    qd: Planar,
    qdd: Planar,
    payload_kg: float = 0.0,
    model: ArmInertia = DEFAULT_ARM,
    g_arm_m_s2: Vec3 = LEVEL_GRAVITY_ARM,
) -> tuple[Vec3, Vec3]:
    """Force (N) and moment about the mount point (N·m) that the arm exerts on its mount, frame A.

    q: all four joint angles (θ1 fixed); qd, qdd: planar rates/accelerations of
    (θ2, θ3, θ4). g_arm_m_s2: apparent gravity ``g − a_mount`` in frame A, so vehicle
    acceleration enters the same way as gravity (the mount's angular rate is ignored).

    ``F = m g − Σ m_b a_b`` (gravity plus the reaction to accelerating the links) and
    ``Mo = m c × g − (M q̈ + C q̇)₁ z1``: gravity moment about the mount plus the rate of
    change of the chain's angular momentum about the shoulder, which lies along the
    arm-plane normal ``z1 = (sin θ1, −cos θ1, 0)`` and equals row 1 of the equation of
    motion because T does not depend on q1. For a level, static arm ``Mo·z1 = −τ2``.
    """
    k = coefficients(model, payload_kg)
    qp = planar(q)
    a1 = qp[0]
    a2 = a1 + qp[1]
    a3 = a2 + qp[2]
    w1 = qd[0]
    w2 = w1 + qd[1]
    w3 = w2 + qd[2]
    e1 = qdd[0]
    e2 = e1 + qdd[1]
    e3 = e2 + qdd[2]
    # Σ m_b a_b in the plane: d²/dt² Σ h_i u_i = Σ h_i (ä_i u_i⊥ − ȧ_i² u_i).
    ax = 0.0
    ay = 0.0
    for h, a, w, e in ((k.h1, a1, w1, e1), (k.h2, a2, w2, e2), (k.h3, a3, w3, e3)):
        ca, sa = math.cos(a), math.sin(a)
        ax += h * (-e * sa - w * w * ca)
        ay += h * (e * ca - w * w * sa)
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    mass = model.arm_mass_kg + payload_kg
    gx, gy, gz = g_arm_m_s2
    force = (mass * gx - ax * c1, mass * gy - ax * s1, mass * gz - ay)
    sx, sy = _first_moment_plane(k, qp)
    r = (sx * c1, sx * s1, sy)  # m c, kg·m
    grav_moment = (r[1] * gz - r[2] * gy, r[2] * gx - r[0] * gz, r[0] * gy - r[1] * gx)
    m = mass_matrix_k(k, qp)
    cv = coriolis_vector_k(k, qp, qd)
    hdot = m[0][0] * qdd[0] + m[0][1] * qdd[1] + m[0][2] * qdd[2] + cv[0]
    moment = (grav_moment[0] - hdot * s1, grav_moment[1] + hdot * c1, grav_moment[2])
    return force, moment


def wrench_to_body(force_arm_n: Vec3, moment_arm_nm: Vec3, geom: ArmGeometry) -> tuple[Vec3, Vec3]:
    """Mount wrench (frame A, moment about the mount) → body FRD, moment about the body origin."""
    r = geom.mount_frd_m
    f = force_arm_n
    return f, (
        moment_arm_nm[0] + r[1] * f[2] - r[2] * f[1],
        moment_arm_nm[1] + r[2] * f[0] - r[0] * f[2],
        moment_arm_nm[2] + r[0] * f[1] - r[1] * f[0],
    )
