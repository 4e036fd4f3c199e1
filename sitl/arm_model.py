"""The physical arm for the PyBullet simulator: constants, URDF, servo decoding.

This is the simulator's *truth*. The FCU never imports it; the FCU's parameter
defaults (``fcu/arm``) are set to the same numbers, as a real vehicle's parameters
describe its real hardware, and ``tests/unit/test_arm_dynamics.py`` checks that they
agree and that PyBullet's inverse dynamics of this URDF equals the FCU's closed form.

The arm (paper, "Design with SolidWorks"): Delrin (ρ ≈ 1410 kg/m³) rotating base, two
twin-plate main linkages and a wrist/gripper link, 1.92 kg in total, carrying up to
0.78 kg. Lengths: the mount is 0.10 m below the body origin and the landing-gear feet
touch the ground 0.35 m below it (``sitl/airframe.py``), so the grasp centre reaches
1.10 m below the body origin at full stretch (0.75 m below the gear) and 0.3–0.5 m
below the gear in useful bent-elbow poses; stowed (FCU ``ARM_STOW_Jn``) it folds to
0.25 m below the body origin, 0.10 m above the ground.

Frames and names (see :mod:`fcu.arm.kinematics`): joint ``arm_j1`` (base yaw θ1) sits
at ``mount_xyz`` in the parent link and rotates the FLU parent by π about x so that the
arm base frame A is FRD-aligned (x forward, y right, z down). Then, as the paper's DH
chain ``Dz(θ1) Dx(π/2) Dz(θ2) Dx(0,l1) Dz(θ3) Dx(0,l2) Dz(θ4) Dx(π/2,l3)``:

=======================  =========  ===============  ========================================
joint                    type       parent → child   meaning
=======================  =========  ===============  ========================================
``arm_j1``               revolute   parent → base    base yaw θ1 about z_A (down)
``arm_j2``               revolute   base → link1     shoulder θ2 (origin rpy π/2 about x)
``arm_j3``               revolute   link1 → link2    elbow θ3 (origin l1 along x)
``arm_j4``               revolute   link2 → link3    wrist θ4 (origin l2 along x)
``arm_tip``              fixed      link3 → gripper  Dx(π/2, l3): the paper's frame K (φ = 0)
``arm_jaw_left_joint``   prismatic  gripper → jaw    half-gap, m, along +y of the gripper
``arm_jaw_right_joint``  prismatic  gripper → jaw    half-gap, m, along −y of the gripper
=======================  =========  ===============  ========================================

Links: ``arm_base``, ``arm_link1``, ``arm_link2``, ``arm_link3``, ``arm_gripper``,
``arm_jaw_left``, ``arm_jaw_right`` and, when ``payload_kg > 0``, ``arm_package``
(fixed to the gripper by ``arm_package_joint``).

Inertials match the FCU's thin-rod model exactly: link ``i`` has its centre of mass at
``(l_i/2, 0, 0)`` and inertia ``diag(0, m l²/12, m l²/12)``; the palm, jaws and package
are lumped at the grasp centre (the end of link 3: l3 is measured from the wrist axis
to the centre between the fingers) with isotropic inertias. The jaws slide along the
arm-plane normal, so their opening does not change the planar dynamics.
**Load with ``flags=p.URDF_USE_INERTIA_FROM_FILE``**, otherwise PyBullet recomputes the
inertia from the collision boxes and the models disagree.

Servo interface (the simulator decides only from the PWM it receives): arm joint ``j``
is a torque servo, ``τ = τmax_j · (pwm − 1500) / 400`` clamped to ±τmax_j
(1100 µs → −τmax, 1900 µs → +τmax, positive about the joint axis). The gripper is a
position servo: jaw half-gap ``= JAW_HALF_GAP_MAX_M · (1900 − pwm) / 800`` clamped to
[0, max] (1900 µs closes, 1100 µs opens fully), moved at ``JAW_SPEED_M_S`` with at most
``JAW_FORCE_N``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import pybullet as pb

# -- physical constants -------------------------------------------------------------
DELRIN_DENSITY_KG_M3 = 1410.0
"""For reference; the masses below are from the paper's 1.92 kg SolidWorks total."""

L1_M = 0.45
L2_M = 0.40
L3_M = 0.15
"""Link lengths, m: shoulder→elbow, elbow→wrist, wrist→grasp centre."""

M_BASE_KG = 0.40
M1_KG = 0.50
M2_KG = 0.45
M3_KG = 0.35
M_PALM_KG = 0.14
M_JAW_KG = 0.04
"""Masses, kg: base + links + palm + 2 jaws = 1.92 kg (paper)."""

BASE_RADIUS_M = 0.05
BASE_HEIGHT_M = 0.06
"""Rotating base as a solid cylinder about the yaw axis, m."""
PALM_SIDE_M = 0.06
JAW_SIDE_M = 0.04
"""Palm and jaws given the isotropic inertia of cubes of these sides, m."""
LINK_WIDTH_M = 0.03
"""Visual/collision cross-section of the links, m (inertia is the thin-rod one)."""
PACKAGE_SIDE_M = 0.08
"""The paper's package: 8 cm cube."""

JOINT_LOWER_DEG = (-180.0, -10.0, -175.0, -170.0)
JOINT_UPPER_DEG = (180.0, 190.0, 175.0, 170.0)
"""Hard stops of θ1..θ4, deg (the FCU's ARM_Jn_MIN/MAX defaults equal these)."""
JOINT_TAU_MAX_NM = (5.0, 25.0, 12.0, 3.0)
"""Stall torque of the θ1..θ4 servos, N·m (FCU ARM_Jn_TAU_MAX)."""
JOINT_VEL_MAX_RAD_S = 3.0
"""Servo no-load speed, rad/s (URDF velocity limit)."""

JAW_HALF_GAP_MAX_M = 0.06
"""Each jaw travels 0..60 mm from the centre line (120 mm max gap)."""
JAW_SPEED_M_S = 0.1
JAW_FORCE_N = 40.0

PWM_CENTER_US = 1500
PWM_HALF_RANGE_US = 400
PWM_GRIP_CLOSED_US = 1900
PWM_GRIP_OPEN_US = 1100

ARM_JOINT_NAMES = ("arm_j1", "arm_j2", "arm_j3", "arm_j4")
JAW_JOINT_NAMES = ("arm_jaw_left_joint", "arm_jaw_right_joint")
ARM_LINK_NAMES = ("arm_base", "arm_link1", "arm_link2", "arm_link3", "arm_gripper", "arm_jaw_left", "arm_jaw_right")
PACKAGE_LINK_NAME = "arm_package"

CUBE_INERTIA_FACTOR = 1.0 / 6.0


def link_masses_kg() -> tuple[float, ...]:
    """(base, link1, link2, link3, palm, jaw, jaw), kg."""
    return (M_BASE_KG, M1_KG, M2_KG, M3_KG, M_PALM_KG, M_JAW_KG, M_JAW_KG)


def arm_mass_kg() -> float:
    """Total arm mass without package, kg."""
    return sum(link_masses_kg())


def tip_mass_kg() -> float:
    """Palm plus jaws lumped at the grasp centre, kg."""
    return M_PALM_KG + 2.0 * M_JAW_KG


def tip_inertia_kgm2() -> float:
    """Isotropic inertia of palm plus (closed) jaws about the grasp centre, kg·m²."""
    return CUBE_INERTIA_FACTOR * (M_PALM_KG * PALM_SIDE_M**2 + 2.0 * M_JAW_KG * JAW_SIDE_M**2)


def base_inertia_zz_kgm2() -> float:
    """Rotating base about the yaw axis (solid cylinder), kg·m²."""
    return 0.5 * M_BASE_KG * BASE_RADIUS_M**2


# -- servo decoding -----------------------------------------------------------------
def pwm_to_joint_torque(pwm_us: float, joint: int) -> float:
    """Torque (N·m) the servo of joint ``joint`` (0 = θ1 .. 3 = θ4) applies for a pulse width (µs)."""
    tau_max = JOINT_TAU_MAX_NM[joint]
    frac = (pwm_us - PWM_CENTER_US) / PWM_HALF_RANGE_US
    return tau_max * min(1.0, max(-1.0, frac))


def jaw_half_gap_from_pwm(pwm_us: float) -> float:
    """Jaw position target (half-gap, m) of the gripper servo for a pulse width (µs)."""
    frac = (PWM_GRIP_CLOSED_US - pwm_us) / (PWM_GRIP_CLOSED_US - PWM_GRIP_OPEN_US)
    return JAW_HALF_GAP_MAX_M * min(1.0, max(0.0, frac))


# -- URDF ---------------------------------------------------------------------------
def _f(x: float) -> str:
    return format(x, ".17g")


def _xyz(v: Sequence[float]) -> str:
    return " ".join(_f(c) for c in v)


def _inertial(mass: float, com: Sequence[float], ixx: float, iyy: float, izz: float) -> str:
    return (
        f'    <inertial><origin xyz="{_xyz(com)}" rpy="0 0 0"/><mass value="{_f(mass)}"/>'
        f'<inertia ixx="{_f(ixx)}" iyy="{_f(iyy)}" izz="{_f(izz)}" ixy="0" ixz="0" iyz="0"/></inertial>\n'
    )


def _box(size: Sequence[float], center: Sequence[float], rgba: str) -> str:
    geo = f'<geometry><box size="{_xyz(size)}"/></geometry>'
    org = f'<origin xyz="{_xyz(center)}" rpy="0 0 0"/>'
    return (
        f'    <visual>{org}{geo}<material name="arm_{rgba.replace(" ", "_")}"><color rgba="{rgba}"/>'
        f"</material></visual>\n"
        f"    <collision>{org}{geo}</collision>\n"
    )


def _rod_link(name: str, length: float, mass: float) -> str:
    i_t = mass * length * length / 12.0  # paper: I = m l²/12 about the transverse axes
    return (
        f'  <link name="{name}">\n'
        + _inertial(mass, (0.5 * length, 0.0, 0.0), 0.0, i_t, i_t)
        + _box((length, LINK_WIDTH_M, LINK_WIDTH_M), (0.5 * length, 0.0, 0.0), "0.9 0.9 0.85 1")
        + "  </link>\n"
    )


def _cube_link(name: str, mass: float, side: float, rgba: str, box: Sequence[float] | None = None) -> str:
    i = CUBE_INERTIA_FACTOR * mass * side * side
    return (
        f'  <link name="{name}">\n'
        + _inertial(mass, (0.0, 0.0, 0.0), i, i, i)
        + _box(box if box is not None else (side, side, side), (0.0, 0.0, 0.0), rgba)
        + "  </link>\n"
    )


def _revolute(name: str, parent: str, child: str, xyz: Sequence[float], rpy: Sequence[float], idx: int) -> str:
    lo = math.radians(JOINT_LOWER_DEG[idx])
    hi = math.radians(JOINT_UPPER_DEG[idx])
    return (
        f'  <joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{_xyz(xyz)}" rpy="{_xyz(rpy)}"/><axis xyz="0 0 1"/>'
        f'<limit lower="{_f(lo)}" upper="{_f(hi)}" effort="{_f(JOINT_TAU_MAX_NM[idx])}" '
        f'velocity="{_f(JOINT_VEL_MAX_RAD_S)}"/><dynamics damping="0" friction="0"/></joint>\n'
    )


def arm_urdf_fragment(parent: str, mount_xyz: tuple[float, float, float], payload_kg: float = 0.0) -> str:
    """URDF ``<link>``/``<joint>`` elements of the arm, to splice inside a ``<robot>`` under ``parent``.

    parent: name of the vehicle link the arm hangs from; its frame is taken as FLU
        (x forward, y left, z up), PyBullet's convention.
    mount_xyz: arm mount point in the parent frame, m (e.g. ``(0, 0, -0.10)`` for
        0.10 m below the body origin, i.e. FCU mount ``(0, 0, 0.10)`` FRD).
    payload_kg: when positive, a package link of that mass (8 cm cube inertia) is fixed
        at the grasp centre.
    """
    half_pi = 0.5 * math.pi
    i_base_xy = M_BASE_KG * (3.0 * BASE_RADIUS_M**2 + BASE_HEIGHT_M**2) / 12.0
    jaw_box = (JAW_SIDE_M, 0.01, JAW_SIDE_M)
    parts = [
        _revolute("arm_j1", parent, "arm_base", mount_xyz, (math.pi, 0.0, 0.0), 0),
        '  <link name="arm_base">\n'
        + _inertial(M_BASE_KG, (0.0, 0.0, 0.0), i_base_xy, i_base_xy, base_inertia_zz_kgm2())
        + f'    <visual><geometry><cylinder radius="{_f(BASE_RADIUS_M)}" length="{_f(BASE_HEIGHT_M)}"/>'
        '</geometry><material name="arm_base_grey"><color rgba="0.3 0.3 0.3 1"/></material></visual>\n'
        "  </link>\n",
        _revolute("arm_j2", "arm_base", "arm_link1", (0.0, 0.0, 0.0), (half_pi, 0.0, 0.0), 1),
        _rod_link("arm_link1", L1_M, M1_KG),
        _revolute("arm_j3", "arm_link1", "arm_link2", (L1_M, 0.0, 0.0), (0.0, 0.0, 0.0), 2),
        _rod_link("arm_link2", L2_M, M2_KG),
        _revolute("arm_j4", "arm_link2", "arm_link3", (L2_M, 0.0, 0.0), (0.0, 0.0, 0.0), 3),
        _rod_link("arm_link3", L3_M, M3_KG),
        '  <joint name="arm_tip" type="fixed"><parent link="arm_link3"/><child link="arm_gripper"/>'
        f'<origin xyz="{_f(L3_M)} 0 0" rpy="{_f(half_pi)} 0 0"/></joint>\n',
        _cube_link("arm_gripper", M_PALM_KG, PALM_SIDE_M, "0.2 0.2 0.25 1", (0.02, PALM_SIDE_M, PALM_SIDE_M)),
    ]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        parts.append(
            f'  <joint name="arm_jaw_{side}_joint" type="prismatic"><parent link="arm_gripper"/>'
            f'<child link="arm_jaw_{side}"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 {_f(sign)} 0"/>'
            f'<limit lower="0" upper="{_f(JAW_HALF_GAP_MAX_M)}" effort="{_f(JAW_FORCE_N)}" '
            f'velocity="{_f(JAW_SPEED_M_S)}"/><dynamics damping="0" friction="0"/></joint>\n'
        )
        parts.append(_cube_link(f"arm_jaw_{side}", M_JAW_KG, JAW_SIDE_M, "0.8 0.4 0.1 1", jaw_box))
    if payload_kg > 0.0:
        parts.append(
            '  <joint name="arm_package_joint" type="fixed"><parent link="arm_gripper"/>'
            f'<child link="{PACKAGE_LINK_NAME}"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>\n'
        )
        parts.append(_cube_link(PACKAGE_LINK_NAME, payload_kg, PACKAGE_SIDE_M, "0.7 0.5 0.3 1"))
    return "".join(parts)


def standalone_arm_urdf(payload_kg: float = 0.0) -> str:
    """A complete URDF: the arm under a massless fixed link ``arm_mount`` whose frame is the world.

    Load with ``useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE``; with gravity
    ``(0, 0, −g)`` in the (z-up) world the arm hangs down as under a level vehicle.
    """
    return (
        '<?xml version="1.0"?>\n<robot name="quadarm_arm">\n'
        '  <link name="arm_mount"><inertial><mass value="0"/>'
        '<inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial></link>\n'
        + arm_urdf_fragment("arm_mount", (0.0, 0.0, 0.0), payload_kg)
        + "</robot>\n"
    )


# -- PyBullet glue --------------------------------------------------------------------
class ArmActuators:
    """Drive the arm of a loaded PyBullet body from servo PWM and read its joints.

    Uses an explicit ``client`` id. Call :meth:`apply_pwm` before each
    ``stepSimulation``; it applies torques for the four arm joints and position targets
    for the two jaws. The default velocity motors of the arm joints are switched off
    here, as torque control requires.
    """

    def __init__(self, client: int, body: int) -> None:
        p = pb
        self._p = p
        self._client = client
        self._body = body
        names = {}
        for j in range(p.getNumJoints(body, physicsClientId=client)):
            names[p.getJointInfo(body, j, physicsClientId=client)[1].decode()] = j
        missing = [n for n in ARM_JOINT_NAMES + JAW_JOINT_NAMES if n not in names]
        if missing:
            raise ValueError(f"body {body} has no joints {missing}")
        self.arm_joints = tuple(names[n] for n in ARM_JOINT_NAMES)
        self.jaw_joints = tuple(names[n] for n in JAW_JOINT_NAMES)
        for j in self.arm_joints:
            p.setJointMotorControl2(body, j, p.VELOCITY_CONTROL, force=0.0, physicsClientId=client)

    def apply_pwm(self, joint_pwm_us: Sequence[int], gripper_pwm_us: int) -> tuple[float, ...]:
        """Apply the servo commands; returns the joint torques applied, N·m."""
        p = self._p
        taus = tuple(pwm_to_joint_torque(joint_pwm_us[i], i) for i in range(4))
        for j, tau in zip(self.arm_joints, taus, strict=True):
            p.setJointMotorControl2(self._body, j, p.TORQUE_CONTROL, force=tau, physicsClientId=self._client)
        gap = jaw_half_gap_from_pwm(gripper_pwm_us)
        for j in self.jaw_joints:
            p.setJointMotorControl2(
                self._body,
                j,
                p.POSITION_CONTROL,
                targetPosition=gap,
                maxVelocity=JAW_SPEED_M_S,
                force=JAW_FORCE_N,
                physicsClientId=self._client,
            )
        return taus

    def read(self) -> tuple[tuple[float, ...], tuple[float, ...], float]:
        """(θ1..θ4 rad, θ̇1..θ̇4 rad/s, mean jaw half-gap m) as the joint encoders report them."""
        states = self._p.getJointStates(self._body, self.arm_joints + self.jaw_joints, physicsClientId=self._client)
        q = tuple(s[0] for s in states[:4])
        qd = tuple(s[1] for s in states[:4])
        gap = 0.5 * (states[4][0] + states[5][0])
        return q, qd, gap
