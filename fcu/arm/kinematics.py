"""Forward and inverse kinematics of the three-link arm (paper, "Denavit Hartenberg Table").

Frames
------
*Arm base frame* ``A``: origin at the arm mount (the point where the base-yaw axis θ1
meets the shoulder axis θ2; the paper's DH table has ``d = 0`` for both), axes
**parallel to the vehicle body FRD frame**: x forward, y right, z down. The arm hangs
below the body, so the reachable workspace is ``z > 0`` in ``A``. A point converts to
body FRD by adding the mount offset (:func:`arm_to_body`).

Because ``z_A`` points down, the DH chain's planar coordinate ``S`` (the paper's fourth
column of ``K``) is *depth below the mount*, and the planar chain angles are measured
from the horizontal reach direction ``x1 = (cos θ1, sin θ1, 0)`` **towards down**:

* θ1: base yaw about ``z_A`` (down), positive turns the arm from forward to right,
  like vehicle yaw;
* θ2: shoulder, ``0`` = link 1 horizontal along ``x1``, ``+π/2`` = straight down;
* θ3, θ4: elbow and wrist, relative to the previous link, same sense;
* ψ = θ2 + θ3 + θ4: approach angle of link 3 in the arm plane (``+π/2`` = gripper
  pointing straight down).

Joint frames follow the paper exactly::

    R = Dz(θ1,0) Dx(π/2,0) Dz(θ2,0) Dx(0,l1) Dz(θ3,0) Dx(0,l2) Dz(θ4,0) Dx(π/2,l3)
    E = Dz(φ1,0) Dx(π/2,0) Dz(φ2,0) Dx(−π/2,0) Dz(φ3,0) Dx(0,0)
    K = R E

so the tip (end of link 3) is ``(L cos θ1, L sin θ1, S)`` with
``L = l1 c2 + l2 c23 + l3 c234`` and ``S = l1 s2 + l2 s23 + l3 s234``.

Inverse kinematics sign convention
----------------------------------
With this FK the wrist point (joint 4) is ``p3 = (r − l3 cos ψ, z − l3 sin ψ)`` in the
arm plane. The paper prints ``p3z = z + l3 sin ψ``, which is the same relation with ψ
measured the other way round; here ψ has the sense of θ2..θ4 so that
``θ4 = ψ − (θ2 + θ3)`` (paper) holds without a sign flip. The paper's
``θ2 = η − atan((l1 + l2 cos θ3)/(l2 sin θ3))`` is the complement of the correct
angle; we use ``θ2 = η − atan2(l2 sin θ3, l1 + l2 cos θ3)``. The paper's worked example
(0.9, −0.38, 0) → θ = (0°, 300°, 60°, 180°) does not satisfy its own FK, so the tests
judge this module by FK∘IK and IK∘FK round trips instead.

The 4x4 DH matrices use numpy (set-up and planning paths); :func:`tip_position` and
:func:`inverse_kinematics` are plain floats for per-tick use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcu.messages import Vec3

JointAngles = tuple[float, float, float, float]
"""(θ1, θ2, θ3, θ4), rad: base yaw, shoulder, elbow, wrist."""

WristAngles = tuple[float, float, float]
"""(φ1, φ2, φ3), rad: end-effector angles of the paper's matrix ``E``."""

TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi
REACH_TOL_M = 1e-12
"""Slack on the reach test so targets exactly on the workspace boundary are accepted, m."""
PLANE_TOL_M = 1e-9
"""Largest distance of a target from the arm plane of the chosen θ1, m."""
WRIST_GIMBAL_TOL = 1e-12
"""|sin φ2| below which φ1 and φ3 are not separable (φ3 is set to 0)."""
E_TRANSLATION_TOL_M = 1e-6
"""Largest translation allowed in E = R⁻¹T (E is a pure rotation), m."""


class UnreachableError(ValueError):
    """A target the arm cannot reach.

    ``reason`` is a sentence a user can act on; ``joint`` is the joint number (1..4)
    whose limit is violated, or ``None`` when the target is out of reach;
    ``distance_m`` / ``reach_m`` give the wrist distance from the shoulder and the
    reachable interval when the target is out of reach.
    """

    def __init__(
        self,
        reason: str,
        *,
        joint: int | None = None,
        distance_m: float | None = None,
        reach_m: tuple[float, float] | None = None,
    ) -> None:
        super().__init__(reason)
        self.reason = reason
        self.joint = joint
        self.distance_m = distance_m
        self.reach_m = reach_m


@dataclass(frozen=True, slots=True)
class ArmGeometry:
    """Link lengths (m) and the mount position of frame A in body FRD (m)."""

    l1_m: float = 0.45
    l2_m: float = 0.40
    l3_m: float = 0.15
    mount_frd_m: Vec3 = (0.0, 0.0, 0.10)


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Inclusive joint ranges, rad, for (θ1, θ2, θ3, θ4)."""

    lo_rad: JointAngles
    hi_rad: JointAngles

    def __post_init__(self) -> None:
        for i in range(4):
            if not self.lo_rad[i] <= self.hi_rad[i]:
                raise ValueError(f"joint {i + 1}: lower limit above upper limit")

    def contains(self, q: JointAngles, tol_rad: float = 1e-12) -> bool:
        """True when every angle lies in its range (no wrapping)."""
        return all(self.lo_rad[i] - tol_rad <= q[i] <= self.hi_rad[i] + tol_rad for i in range(4))

    def fold(self, q: JointAngles, tol_rad: float = 1e-12) -> JointAngles:
        """``q`` with each angle shifted by a multiple of 2π into its range.

        Raises :class:`UnreachableError` naming the first joint that has no such
        representative. Where several exist (a range wider than 2π) the one nearest
        the middle of the range is taken.
        """
        out = []
        for i in range(4):
            lo, hi = self.lo_rad[i], self.hi_rad[i]
            mid = 0.5 * (lo + hi)
            a = q[i] + TWO_PI * round((mid - q[i]) / TWO_PI)
            if a > hi + tol_rad:
                a -= TWO_PI
            elif a < lo - tol_rad:
                a += TWO_PI
            if not lo - tol_rad <= a <= hi + tol_rad:
                raise UnreachableError(
                    f"joint {i + 1} would need {math.degrees(wrap_pi(q[i])):.1f}°, outside its limits "
                    f"[{math.degrees(lo):.1f}°, {math.degrees(hi):.1f}°]",
                    joint=i + 1,
                )
            out.append(min(max(a, lo), hi))
        return (out[0], out[1], out[2], out[3])


def wrap_pi(a: float) -> float:
    """Angle wrapped to [−π, π), rad."""
    return (a + math.pi) % TWO_PI - math.pi


# -- the paper's displacement matrices ------------------------------------------------
def dx(alpha: float, a: float) -> np.ndarray:
    """Paper's ``D_x(α, a)``: rotation α (rad) about x and displacement a (m) along x; 4x4."""
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[1.0, 0.0, 0.0, a], [0.0, c, -s, 0.0], [0.0, s, c, 0.0], [0.0, 0.0, 0.0, 1.0]])


def dz(gamma: float, c: float) -> np.ndarray:
    """Paper's ``D_z(γ, c)``: rotation γ (rad) about z and displacement c (m) along z; 4x4."""
    co, s = math.cos(gamma), math.sin(gamma)
    return np.array([[co, -s, 0.0, 0.0], [s, co, 0.0, 0.0], [0.0, 0.0, 1.0, c], [0.0, 0.0, 0.0, 1.0]])


def reach_matrix(q: JointAngles, geom: ArmGeometry = ArmGeometry()) -> np.ndarray:
    """Paper's reach matrix R (4x4): frame A → frame at the end of link 3."""
    t1, t2, t3, t4 = q
    return (
        dz(t1, 0.0)
        @ dx(HALF_PI, 0.0)
        @ dz(t2, 0.0)
        @ dx(0.0, geom.l1_m)
        @ dz(t3, 0.0)
        @ dx(0.0, geom.l2_m)
        @ dz(t4, 0.0)
        @ dx(HALF_PI, geom.l3_m)
    )


def effector_matrix(phi: WristAngles) -> np.ndarray:
    """Paper's end-effector matrix E (4x4, a pure rotation: E = Rz(φ1) Ry(−φ2) Rz(φ3))."""
    p1, p2, p3 = phi
    return dz(p1, 0.0) @ dx(HALF_PI, 0.0) @ dz(p2, 0.0) @ dx(-HALF_PI, 0.0) @ dz(p3, 0.0) @ dx(0.0, 0.0)


def forward_kinematics(
    q: JointAngles, geom: ArmGeometry = ArmGeometry(), phi: WristAngles = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """Paper's K = R E (4x4): pose of the gripper frame in frame A (translation in m)."""
    return reach_matrix(q, geom) @ effector_matrix(phi)


def planar_reach(q: JointAngles, geom: ArmGeometry = ArmGeometry()) -> tuple[float, float]:
    """(L, S), m: the paper's in-plane reach along x1 and depth along z_A of the tip."""
    _, t2, t3, t4 = q
    a2 = t2 + t3
    a3 = a2 + t4
    L = geom.l1_m * math.cos(t2) + geom.l2_m * math.cos(a2) + geom.l3_m * math.cos(a3)
    S = geom.l1_m * math.sin(t2) + geom.l2_m * math.sin(a2) + geom.l3_m * math.sin(a3)
    return L, S


def tip_position(q: JointAngles, geom: ArmGeometry = ArmGeometry()) -> Vec3:
    """Tip of link 3 in frame A, m: the fourth column of K, ``(L cos θ1, L sin θ1, S)``."""
    L, S = planar_reach(q, geom)
    return (L * math.cos(q[0]), L * math.sin(q[0]), S)


def approach_angle(q: JointAngles) -> float:
    """ψ = θ2 + θ3 + θ4, rad: direction of link 3 in the arm plane (+π/2 = down)."""
    return q[1] + q[2] + q[3]


def workspace(geom: ArmGeometry = ArmGeometry()) -> tuple[float, float]:
    """(min, max) distance of the wrist point (joint 4) from the shoulder, m."""
    return abs(geom.l1_m - geom.l2_m), geom.l1_m + geom.l2_m


# -- inverse kinematics ----------------------------------------------------------------
def inverse_kinematics(
    target_arm_m: Vec3,
    psi_rad: float,
    geom: ArmGeometry = ArmGeometry(),
    limits: JointLimits | None = None,
    *,
    elbow: int = 1,
    reach: int = 1,
    theta1_hint_rad: float = 0.0,
) -> JointAngles:
    """Joint angles that put the tip of link 3 at ``target_arm_m`` (frame A, m) with approach ψ (rad).

    elbow: +1 for the θ3 ≥ 0 solution, −1 for θ3 ≤ 0 (the paper's ±arccos).
    reach: +1 reaches towards the target (θ1 = atan2(y, x), r = +√(x²+y²)); −1 turns the
        base round by π and reaches back over the shoulder (r = −√(x²+y²)).
    theta1_hint_rad: θ1 used when the target lies on the base axis (x = y = 0).
    limits: when given, angles are folded by 2π into the ranges and a joint that
        cannot be brought into range raises :class:`UnreachableError`; without limits the
        angles are wrapped to [−π, π).

    Raises :class:`UnreachableError` when the wrist point is out of reach.
    """
    if elbow not in (1, -1) or reach not in (1, -1):
        raise ValueError("elbow and reach must be +1 or -1")
    x, y, z = target_arm_m
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and math.isfinite(psi_rad)):
        raise UnreachableError(f"target {target_arm_m} / ψ {psi_rad} is not finite")
    rho = math.hypot(x, y)
    t1 = math.atan2(y, x) if rho > PLANE_TOL_M else theta1_hint_rad
    if reach < 0:
        t1 += math.pi
    c1, s1 = math.cos(t1), math.sin(t1)
    r = x * c1 + y * s1  # signed in-plane reach along x1 (paper's r = ±√(x²+y²))
    l1, l2, l3 = geom.l1_m, geom.l2_m, geom.l3_m
    p3x = r - l3 * math.cos(psi_rad)
    p3z = z - l3 * math.sin(psi_rad)
    d2 = p3x * p3x + p3z * p3z
    d = math.sqrt(d2)
    lo, hi = workspace(geom)
    if d > hi + REACH_TOL_M or d < lo - REACH_TOL_M:
        raise UnreachableError(
            f"target ({x:.3f}, {y:.3f}, {z:.3f}) m with approach {math.degrees(psi_rad):.1f}° puts the wrist "
            f"{d:.3f} m from the shoulder; the arm reaches {lo:.3f}..{hi:.3f} m",
            distance_m=d,
            reach_m=(lo, hi),
        )
    cos3 = (d2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    t3 = elbow * math.acos(min(1.0, max(-1.0, cos3)))
    eta = math.atan2(p3z, p3x)
    t2 = eta - math.atan2(l2 * math.sin(t3), l1 + l2 * math.cos(t3))
    t4 = psi_rad - (t2 + t3)
    q = (t1, t2, t3, t4)
    if limits is None:
        return (wrap_pi(t1), wrap_pi(t2), wrap_pi(t3), wrap_pi(t4))
    return limits.fold(q)


def wrist_angles(q: JointAngles, task: np.ndarray, geom: ArmGeometry = ArmGeometry()) -> WristAngles:
    """End-effector angles φ (rad) from the paper's ``E = R⁻¹ T`` for a 4x4 task matrix T.

    T must place the gripper at the tip reached by ``q`` (E has no translation);
    otherwise :class:`UnreachableError` is raised. φ2 is returned in [0, π]; at
    φ2 = 0 or π only φ1 ± φ3 is defined and φ3 is set to 0.
    """
    R = reach_matrix(q, geom)
    Rinv = np.eye(4)
    Rinv[:3, :3] = R[:3, :3].T
    Rinv[:3, 3] = -R[:3, :3].T @ R[:3, 3]
    E = Rinv @ np.asarray(task, dtype=float)
    offset = float(np.linalg.norm(E[:3, 3]))
    if offset > E_TRANSLATION_TOL_M:
        raise UnreachableError(f"task position is {offset:.4f} m from the tip of link 3; solve the position first")
    # E = Rz(φ1) Ry(−φ2) Rz(φ3): e33 = cos φ2, (e13, e23) = −sin φ2 (cos φ1, sin φ1),
    # (e31, e32) = sin φ2 (cos φ3, −sin φ3).
    s2 = math.hypot(E[0, 2], E[1, 2])
    p2 = math.atan2(s2, E[2, 2])
    if s2 < WRIST_GIMBAL_TOL:
        # φ2 = 0: E = Rz(φ1 + φ3). φ2 = π: E = Rz(φ1 − φ3) diag(−1, 1, −1), whose
        # second column is (−sin, cos, 0) of the angle. Either way φ3 := 0.
        p1 = math.atan2(E[1, 0], E[0, 0]) if E[2, 2] > 0.0 else math.atan2(-E[0, 1], E[1, 1])
        return (p1, p2, 0.0)
    p1 = math.atan2(-E[1, 2], -E[0, 2])
    p3 = math.atan2(-E[2, 1], E[2, 0])
    return (p1, p2, p3)


# -- frames ---------------------------------------------------------------------------
def arm_to_body(point_arm_m: Vec3, geom: ArmGeometry = ArmGeometry()) -> Vec3:
    """Point in arm frame A → vehicle body FRD, m (A is FRD-aligned at the mount)."""
    m = geom.mount_frd_m
    return (point_arm_m[0] + m[0], point_arm_m[1] + m[1], point_arm_m[2] + m[2])


def body_to_arm(point_frd_m: Vec3, geom: ArmGeometry = ArmGeometry()) -> Vec3:
    """Point in vehicle body FRD → arm frame A, m."""
    m = geom.mount_frd_m
    return (point_frd_m[0] - m[0], point_frd_m[1] - m[1], point_frd_m[2] - m[2])
