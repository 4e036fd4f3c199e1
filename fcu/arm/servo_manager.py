"""Arm-servo manager: joint trajectories, torque control, state table, interlocks.

One pure step per tick, :func:`arm_step` (state, inputs, parameters, optional command →
new state, output), and a thin stateful wrapper :class:`ArmServoManager`.

Trajectories
    Every move is a quintic polynomial per joint from the current reference
    (position, rate and acceleration) to the goal at rest, all joints sharing one
    duration: the shortest for which each joint stays within ``ARM_VEL_MAX`` and
    ``ARM_ACC_MAX`` (rest to rest a quintic peaks at 1.875 h/T and 5.774 h/T²).
    Position, rate and acceleration are continuous, so the computed-torque feed-forward
    has no steps. Time is the injected clock in µs; there is no integration, so no dt.

Control (``ARM_CTRL``), joints θ2..θ4 with the planar model of :mod:`fcu.arm.dynamics`,
``e = q_ref − q``, ``ė = q̇_ref − q̇``, gains ``ARM_KP`` (1/s²), ``ARM_KD`` (1/s):

* 0, PD + gravity compensation: ``τ_i = M_ii(q) (Kp e_i + Kd ė_i) + G_i(q)`` (each
  joint's gains scaled by its own inertia, so one gain pair suits all joints).
* 1, computed torque: ``τ = M(q) (q̈_ref + Kp e + Kd ė) + C(q, q̇) q̇ + G(q)``.
* 2, the paper's open-loop profile ("Control of the Arm"):
  ``τ = τ_final (1 − e^(−t/ARM_OL_TC))`` for ``ARM_OL_TIME`` seconds, then the same
  series reversed, with ``τ_final = G(q_goal)``, the static torque at the goal; then a
  closed-loop return to stow. A bench mode that reproduces the paper, not for flight.

The base yaw θ1 uses the same law with the yaw inertia and the (tilt-only) yaw gravity
torque. Torques are clamped to ``ARM_Jn_TAU_MAX`` (saturation is reported).

Servo PWM mapping (what the simulator, or a real torque servo, reads)
    ``pwm = 1500 + 400 · τ / τmax_j`` rounded to µs and clamped to 1100..1900, i.e.
    1100 µs = −τmax, 1500 µs = 0, 1900 µs = +τmax (positive about the joint axis of
    :mod:`fcu.arm.kinematics`). In FAULT and when disabled: 1500 µs (limp).

States (:data:`ARM_TRANSITIONS`, pure :func:`arm_transition`)
    IDLE (stowed, holding the stow pose), MOVING (following a trajectory), HOLDING
    (settled at a commanded pose), FAULT (limp; tracking error above ``ARM_FLT_ERR`` for
    ``ARM_FLT_TIME``, or non-finite input). RESET from FAULT returns to stow. At start
    the arm moves from wherever it is to stow.

Interlocks (inputs from the flight controller)
    Reaching is accepted only while hovering, not taking off or landing, and slower
    than ``ARM_SPD_MAX`` horizontally; if those stop holding while the arm is out, it
    stows itself (the pending command is CANCELLED). Arming, take-off and landing
    need ``ArmStatus.stowed`` (see :func:`prearm_check`).

Command results are MAV_RESULT codes (:class:`ArmResult`); a move is answered
IN_PROGRESS and completed (ACCEPTED / CANCELLED / FAILED) when it settles, is
superseded, or faults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum, IntEnum

from fcu.arm import dynamics as dyn
from fcu.arm.kinematics import (
    ArmGeometry,
    JointAngles,
    JointLimits,
    UnreachableError,
    arm_to_body,
    inverse_kinematics,
)
from fcu.messages import Vec3
from fcu.params import param

US_PER_S = 1_000_000
DEG = math.pi / 180.0

INTEG_DT_MAX_S = 0.05  # longest step the joint integrators take (a late tick must not kick them)
PWM_CENTER_US = 1500
PWM_HALF_RANGE_US = 400
PWM_MIN_US = PWM_CENTER_US - PWM_HALF_RANGE_US
PWM_MAX_US = PWM_CENTER_US + PWM_HALF_RANGE_US

QUINTIC_PEAK_VEL = 1.875
"""Peak rate of a rest-to-rest quintic over unit time and unit distance."""
QUINTIC_PEAK_ACC = 10.0 / math.sqrt(3.0)
"""Peak acceleration of a rest-to-rest quintic over unit time and unit distance (5.774)."""
TRAJ_MIN_DURATION_S = 0.05
TRAJ_STRETCH = 1.1
"""Factor by which a trajectory that starts moving is lengthened until it meets the limits."""
TRAJ_MAX_STRETCHES = 60
TRAJ_CHECK_SAMPLES = 64
SETTLE_RATE_RAD_S = 0.05
"""Joint rate below which a finished move counts as settled, rad/s."""

DEFAULT_LOWER_DEG = (-180.0, -10.0, -175.0, -170.0)
DEFAULT_UPPER_DEG = (180.0, 190.0, 175.0, 170.0)
DEFAULT_TAU_MAX_NM = (5.0, 25.0, 12.0, 3.0)
DEFAULT_STOW_DEG = (0.0, 5.0, 170.0, -25.0)
"""Stow pose: link 1 forward, link 2 folded back under it, gripper pointing back and down
(ψ = 150°). The deepest point, the grasp centre, is then 0.149 m below the mount, 0.249 m
below the body origin: 0.10 m above the ground for landing gear 0.35 m tall
(``sitl/airframe.py``), 0.06 m with an 8 cm package held."""


# -- parameters -------------------------------------------------------------------------
@dataclass(slots=True)
class ArmParams:
    """Arm parameters: geometry, mass properties, limits, trajectory, gains, interlocks."""

    enable: int = param(
        "ARM_ENABLE", 1, "", 0, 1, "Arm fitted and driven.", integer=True, values=((0, "Disabled"), (1, "Enabled"))
    )
    l1: float = param("ARM_L1", dyn.DEFAULT_L1_M, "m", 0.05, 1.5, "Length of link 1 (shoulder to elbow).")
    l2: float = param("ARM_L2", dyn.DEFAULT_L2_M, "m", 0.05, 1.5, "Length of link 2 (elbow to wrist).")
    l3: float = param("ARM_L3", dyn.DEFAULT_L3_M, "m", 0.02, 1.0, "Wrist axis to grasp centre.")
    m0: float = param("ARM_M0", dyn.DEFAULT_M_BASE_KG, "kg", 0.0, 5.0, "Rotating base mass (on the yaw axis).")
    m1: float = param("ARM_M1", dyn.DEFAULT_M1_KG, "kg", 0.0, 5.0, "Link 1 mass (thin rod).")
    m2: float = param("ARM_M2", dyn.DEFAULT_M2_KG, "kg", 0.0, 5.0, "Link 2 mass (thin rod).")
    m3: float = param("ARM_M3", dyn.DEFAULT_M3_KG, "kg", 0.0, 5.0, "Link 3 (wrist) mass (thin rod).")
    m_tip: float = param("ARM_M_TIP", dyn.DEFAULT_M_TIP_KG, "kg", 0.0, 5.0, "Gripper palm and jaws at the tip.")
    i_tip: float = param(
        "ARM_I_TIP", dyn.DEFAULT_I_TIP_KGM2, "kg.m^2", 0.0, 0.1, "Gripper inertia about the grasp centre (isotropic)."
    )
    i_base: float = param(
        "ARM_I_BASE", dyn.DEFAULT_I_BASE_KGM2, "kg.m^2", 0.0, 0.1, "Rotating base inertia about the yaw axis."
    )
    pkg_mass: float = param(
        "ARM_PKG_MASS", dyn.PAPER_PACKAGE_KG, "kg", 0.0, 1.0, "Package mass assumed while the gripper holds one."
    )
    pkg_side: float = param(
        "ARM_PKG_SIDE", dyn.DEFAULT_PKG_SIDE_M, "m", 0.0, 0.5, "Package cube side (for its inertia)."
    )
    mnt_x: float = param("ARM_MNT_X", 0.0, "m", -1.0, 1.0, "Arm mount, body FRD x.")
    mnt_y: float = param("ARM_MNT_Y", 0.0, "m", -1.0, 1.0, "Arm mount, body FRD y.")
    mnt_z: float = param("ARM_MNT_Z", 0.10, "m", -1.0, 1.0, "Arm mount, body FRD z (positive below).")
    j1_min: float = param("ARM_J1_MIN", DEFAULT_LOWER_DEG[0], "deg", -360.0, 360.0, "Base yaw lower limit.")
    j1_max: float = param("ARM_J1_MAX", DEFAULT_UPPER_DEG[0], "deg", -360.0, 360.0, "Base yaw upper limit.")
    j2_min: float = param("ARM_J2_MIN", DEFAULT_LOWER_DEG[1], "deg", -360.0, 360.0, "Shoulder lower limit.")
    j2_max: float = param("ARM_J2_MAX", DEFAULT_UPPER_DEG[1], "deg", -360.0, 360.0, "Shoulder upper limit.")
    j3_min: float = param("ARM_J3_MIN", DEFAULT_LOWER_DEG[2], "deg", -360.0, 360.0, "Elbow lower limit.")
    j3_max: float = param("ARM_J3_MAX", DEFAULT_UPPER_DEG[2], "deg", -360.0, 360.0, "Elbow upper limit.")
    j4_min: float = param("ARM_J4_MIN", DEFAULT_LOWER_DEG[3], "deg", -360.0, 360.0, "Wrist lower limit.")
    j4_max: float = param("ARM_J4_MAX", DEFAULT_UPPER_DEG[3], "deg", -360.0, 360.0, "Wrist upper limit.")
    stow_j1: float = param("ARM_STOW_J1", DEFAULT_STOW_DEG[0], "deg", -360.0, 360.0, "Stow pose, base yaw.")
    stow_j2: float = param("ARM_STOW_J2", DEFAULT_STOW_DEG[1], "deg", -360.0, 360.0, "Stow pose, shoulder.")
    stow_j3: float = param("ARM_STOW_J3", DEFAULT_STOW_DEG[2], "deg", -360.0, 360.0, "Stow pose, elbow.")
    stow_j4: float = param("ARM_STOW_J4", DEFAULT_STOW_DEG[3], "deg", -360.0, 360.0, "Stow pose, wrist.")
    stow_tol: float = param("ARM_STOW_TOL", 3.0, "deg", 0.1, 30.0, "Largest joint error that still counts as stowed.")
    vel_max: float = param("ARM_VEL_MAX", 60.0, "deg/s", 1.0, 360.0, "Joint rate limit of trajectories.")
    acc_max: float = param("ARM_ACC_MAX", 120.0, "deg/s/s", 1.0, 2000.0, "Joint acceleration limit of trajectories.")
    ctrl: int = param(
        "ARM_CTRL",
        1,
        "",
        0,
        2,
        "Joint control law.",
        integer=True,
        values=((0, "PD + gravity"), (1, "Computed torque"), (2, "Open loop (paper)")),
    )
    kp: float = param(
        "ARM_KP",
        100.0,
        "1/s/s",
        0.0,
        10000.0,
        "Position gain, corrective acceleration per rad of error (scaled by inertia).",
    )
    kd: float = param(
        "ARM_KD", 20.0, "1/s", 0.0, 500.0, "Rate gain, corrective acceleration per rad/s of error (scaled by inertia)."
    )
    ki: float = param(
        "ARM_KI", 300.0, "1/s³", 0.0, 1500.0,
        "Integral gain, corrective acceleration per rad·s of error (scaled by inertia): holds the pose against "
        "model errors such as a package grasped off-centre. Stable below ARM_KP·ARM_KD.",
    )
    imax: float = param(
        "ARM_IMAX", 200.0, "rad/s²", 0.0, 1000.0, "Largest corrective acceleration the integrator may add."
    )
    j1_tau_max: float = param(
        "ARM_J1_TAU_MAX", DEFAULT_TAU_MAX_NM[0], "N.m", 0.1, 200.0, "Base yaw servo torque at full PWM."
    )
    j2_tau_max: float = param(
        "ARM_J2_TAU_MAX", DEFAULT_TAU_MAX_NM[1], "N.m", 0.1, 200.0, "Shoulder servo torque at full PWM."
    )
    j3_tau_max: float = param(
        "ARM_J3_TAU_MAX", DEFAULT_TAU_MAX_NM[2], "N.m", 0.1, 200.0, "Elbow servo torque at full PWM."
    )
    j4_tau_max: float = param(
        "ARM_J4_TAU_MAX", DEFAULT_TAU_MAX_NM[3], "N.m", 0.1, 200.0, "Wrist servo torque at full PWM."
    )
    ol_tc: float = param("ARM_OL_TC", 5.0, "s", 0.1, 60.0, "Open-loop profile time constant (paper: 5 s).")
    ol_time: float = param(
        "ARM_OL_TIME", 20.0, "s", 0.5, 120.0, "Open-loop rise duration; the reversed series lasts as long."
    )
    spd_max: float = param("ARM_SPD_MAX", 1.0, "m/s", 0.0, 20.0, "Above this horizontal speed the arm must be stowed.")
    settle_tol: float = param(
        "ARM_SETTLE_TOL", 0.5, "deg", 0.01, 10.0, "Joint error within which a finished move has arrived."
    )
    flt_err: float = param("ARM_FLT_ERR", 15.0, "deg", 1.0, 180.0, "Tracking error that counts towards FAULT.")
    flt_time: float = param("ARM_FLT_TIME", 1.0, "s", 0.05, 30.0, "How long the tracking error must persist to FAULT.")

    # -- derived views (cheap; rebuilt on use so parameter sets take effect at once) --
    def inertia(self) -> dyn.ArmInertia:
        return dyn.ArmInertia(
            self.l1,
            self.l2,
            self.l3,
            self.m0,
            self.m1,
            self.m2,
            self.m3,
            self.m_tip,
            self.i_tip,
            self.i_base,
            self.pkg_side,
        )

    def geometry(self) -> ArmGeometry:
        return ArmGeometry(self.l1, self.l2, self.l3, (self.mnt_x, self.mnt_y, self.mnt_z))

    def limits(self) -> JointLimits:
        return JointLimits(
            (self.j1_min * DEG, self.j2_min * DEG, self.j3_min * DEG, self.j4_min * DEG),
            (self.j1_max * DEG, self.j2_max * DEG, self.j3_max * DEG, self.j4_max * DEG),
        )

    def stow_rad(self) -> JointAngles:
        return (self.stow_j1 * DEG, self.stow_j2 * DEG, self.stow_j3 * DEG, self.stow_j4 * DEG)

    def tau_max(self) -> tuple[float, float, float, float]:
        return (self.j1_tau_max, self.j2_tau_max, self.j3_tau_max, self.j4_tau_max)


# -- trajectories -------------------------------------------------------------------------
Quintic = tuple[float, float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class JointTrajectory:
    """Synchronised quintic move: start time (µs), duration (s), goal (rad), coefficients per joint."""

    t0_us: int
    duration_s: float
    goal_rad: JointAngles
    coeffs: tuple[Quintic, Quintic, Quintic, Quintic]


def _quintic(q0: float, v0: float, a0: float, qf: float, T: float) -> Quintic:
    h = qf - q0
    return (
        q0,
        v0,
        0.5 * a0,
        (20.0 * h - 12.0 * v0 * T - 3.0 * a0 * T * T) / (2.0 * T**3),
        (-30.0 * h + 16.0 * v0 * T + 3.0 * a0 * T * T) / (2.0 * T**4),
        (12.0 * h - 6.0 * v0 * T - a0 * T * T) / (2.0 * T**5),
    )


def _eval(c: Quintic, t: float) -> tuple[float, float, float]:
    q = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
    v = c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5])))
    a = 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]))
    return q, v, a


def plan_trajectory(
    t0_us: int,
    q0: JointAngles,
    v0: JointAngles,
    a0: JointAngles,
    goal: JointAngles,
    vel_max_rad_s: float,
    acc_max_rad_s2: float,
) -> JointTrajectory:
    """Quintic move from (q0, v0, a0) to ``goal`` at rest within the rate/acceleration limits."""
    T = TRAJ_MIN_DURATION_S
    for i in range(4):
        h = abs(goal[i] - q0[i])
        T = max(T, QUINTIC_PEAK_VEL * h / vel_max_rad_s, math.sqrt(QUINTIC_PEAK_ACC * h / acc_max_rad_s2))
    for _ in range(TRAJ_MAX_STRETCHES):
        coeffs = tuple(_quintic(q0[i], v0[i], a0[i], goal[i], T) for i in range(4))
        ok = True
        for k in range(TRAJ_CHECK_SAMPLES + 1):
            t = T * k / TRAJ_CHECK_SAMPLES
            for c in coeffs:
                _, v, a = _eval(c, t)
                if abs(v) > vel_max_rad_s * (1.0 + 1e-9) or abs(a) > acc_max_rad_s2 * (1.0 + 1e-9):
                    ok = False
                    break
            if not ok:
                break
        if ok:
            break
        T *= TRAJ_STRETCH
    return JointTrajectory(t0_us, T, goal, coeffs)  # type: ignore[arg-type]


def hold_trajectory(t_us: int, q: JointAngles) -> JointTrajectory:
    """A trajectory that stays at ``q``."""
    return JointTrajectory(t_us, 0.0, q, tuple((a, 0.0, 0.0, 0.0, 0.0, 0.0) for a in q))  # type: ignore[arg-type]


def sample_trajectory(traj: JointTrajectory, t_us: int) -> tuple[JointAngles, JointAngles, JointAngles]:
    """Reference (q rad, q̇ rad/s, q̈ rad/s²) at ``t_us``; the goal at rest after the end."""
    t = (t_us - traj.t0_us) / US_PER_S
    if t >= traj.duration_s:
        return traj.goal_rad, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)
    t = max(0.0, t)
    s = [_eval(c, t) for c in traj.coeffs]
    return (
        (s[0][0], s[1][0], s[2][0], s[3][0]),
        (s[0][1], s[1][1], s[2][1], s[3][1]),
        (s[0][2], s[1][2], s[2][2], s[3][2]),
    )


def open_loop_torque(t_s: float, tau_final: float, tc_s: float, rise_s: float) -> float:
    """The paper's profile: ``τ_final (1 − e^(−t/tc))`` on [0, rise], then reversed, then 0 (N·m)."""
    if t_s < 0.0 or t_s >= 2.0 * rise_s:
        return 0.0
    t = t_s if t_s <= rise_s else 2.0 * rise_s - t_s
    return tau_final * (1.0 - math.exp(-t / tc_s))


def torque_to_pwm(tau_nm: float, tau_max_nm: float) -> tuple[int, bool]:
    """Servo pulse (µs) for a torque, and whether it saturated: 1500 + 400 τ/τmax in 1100..1900."""
    frac = tau_nm / tau_max_nm
    sat = abs(frac) > 1.0
    frac = min(1.0, max(-1.0, frac))
    return PWM_CENTER_US + round(PWM_HALF_RANGE_US * frac), sat


def pwm_to_torque(pwm_us: float, tau_max_nm: float) -> float:
    """Inverse of :func:`torque_to_pwm` (what the servo applies), N·m."""
    return tau_max_nm * min(1.0, max(-1.0, (pwm_us - PWM_CENTER_US) / PWM_HALF_RANGE_US))


# -- state table ----------------------------------------------------------------------------
class ArmMode(IntEnum):
    IDLE = 0
    MOVING = 1
    HOLDING = 2
    FAULT = 3


class ArmEvent(Enum):
    REACH = "reach"  # an accepted move to a pose other than stow
    STOW = "stow"  # a stow request (command or interlock)
    AT_TARGET = "at_target"  # a move to a pose finished and settled
    AT_STOW = "at_stow"  # a move to stow finished and settled
    FAULT = "fault"
    RESET = "reset"


_M, _E = ArmMode, ArmEvent
ARM_TRANSITIONS: dict[tuple[ArmMode, ArmEvent], ArmMode] = {
    (_M.IDLE, _E.REACH): _M.MOVING,
    (_M.IDLE, _E.STOW): _M.IDLE,
    (_M.IDLE, _E.AT_TARGET): _M.IDLE,
    (_M.IDLE, _E.AT_STOW): _M.IDLE,
    (_M.IDLE, _E.FAULT): _M.FAULT,
    (_M.IDLE, _E.RESET): _M.IDLE,
    (_M.MOVING, _E.REACH): _M.MOVING,
    (_M.MOVING, _E.STOW): _M.MOVING,
    (_M.MOVING, _E.AT_TARGET): _M.HOLDING,
    (_M.MOVING, _E.AT_STOW): _M.IDLE,
    (_M.MOVING, _E.FAULT): _M.FAULT,
    (_M.MOVING, _E.RESET): _M.MOVING,
    (_M.HOLDING, _E.REACH): _M.MOVING,
    (_M.HOLDING, _E.STOW): _M.MOVING,
    (_M.HOLDING, _E.AT_TARGET): _M.HOLDING,
    (_M.HOLDING, _E.AT_STOW): _M.HOLDING,
    (_M.HOLDING, _E.FAULT): _M.FAULT,
    (_M.HOLDING, _E.RESET): _M.HOLDING,
    (_M.FAULT, _E.REACH): _M.FAULT,
    (_M.FAULT, _E.STOW): _M.FAULT,
    (_M.FAULT, _E.AT_TARGET): _M.FAULT,
    (_M.FAULT, _E.AT_STOW): _M.FAULT,
    (_M.FAULT, _E.FAULT): _M.FAULT,
    (_M.FAULT, _E.RESET): _M.MOVING,  # cleared: return to stow
}
del _M, _E


def arm_transition(mode: ArmMode, event: ArmEvent) -> ArmMode:
    """Next mode of the table; every (mode, event) pair is defined."""
    return ARM_TRANSITIONS[(mode, event)]


class ArmFault(IntEnum):
    NONE = 0
    NONFINITE_INPUT = 1
    TRACKING = 2


class ArmResult(IntEnum):
    """Command results; values are MAVLink MAV_RESULT codes."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1  # interlock: not hovering, too fast, taking off / landing
    DENIED = 2  # arm disabled or in FAULT
    FAILED = 4  # unreachable target / outside joint limits, or the move faulted
    IN_PROGRESS = 5
    CANCELLED = 6


class ArmCommandKind(Enum):
    REACH_POINT = "reach_point"  # target_arm_m + psi_rad (+ elbow) through inverse kinematics
    REACH_JOINTS = "reach_joints"  # q_target_rad directly
    STOW = "stow"
    RESET = "reset"


@dataclass(frozen=True, slots=True)
class ArmCommand:
    """A command to the arm. target_arm_m: frame A, m. psi_rad: approach angle. elbow: ±1."""

    kind: ArmCommandKind
    target_arm_m: Vec3 = (0.0, 0.0, 0.0)
    psi_rad: float = 0.5 * math.pi
    elbow: int = 1
    q_target_rad: JointAngles = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class ArmInputs:
    """Per-tick inputs.

    q_rad / qd_rad_s: measured θ1..θ4 and rates. payload_kg: package held (0 if none).
    g_arm_m_s2: apparent gravity g − a_vehicle in arm frame A (level hover: (0, 0, 9.81)).
    hovering, taking_off, landing: flight phase from the flight controller.
    horiz_speed_m_s: ground speed, m/s.
    """

    t_us: int
    q_rad: JointAngles
    qd_rad_s: JointAngles
    payload_kg: float = 0.0
    g_arm_m_s2: Vec3 = dyn.LEVEL_GRAVITY_ARM
    hovering: bool = False
    taking_off: bool = False
    landing: bool = False
    horiz_speed_m_s: float = 0.0


@dataclass(frozen=True, slots=True)
class ArmStatus:
    """What the arm publishes to the flight controller and telemetry.

    q_rad, qd_rad_s: measured θ1..θ4; q_ref_rad, qdd_ref_rad_s2: planned reference and
    its acceleration. com_frd_m: arm + package centre of mass in body FRD; mass_kg: arm +
    package. force_frd_n, moment_frd_nm: wrench the arm exerts on the vehicle (moment
    about the body origin), from the measured state and planned accelerations, for
    feed-forward. stowed: within ARM_STOW_TOL of the stow pose (always True when the arm
    is disabled).
    """

    t_us: int
    mode: ArmMode
    fault: ArmFault
    q_rad: JointAngles
    qd_rad_s: JointAngles
    q_ref_rad: JointAngles
    qdd_ref_rad_s2: JointAngles
    com_frd_m: Vec3
    mass_kg: float
    force_frd_n: Vec3
    moment_frd_nm: Vec3
    stowed: bool


@dataclass(frozen=True, slots=True)
class ArmServoCommand:
    """Joint torque commands (N·m), their PWM (µs) and per-joint saturation, θ1..θ4."""

    t_us: int
    tau_nm: tuple[float, float, float, float]
    pwm_us: tuple[int, int, int, int]
    saturated: tuple[bool, bool, bool, bool]


@dataclass(frozen=True, slots=True)
class ArmReply:
    """Immediate answer to a command; ``reason`` explains a rejection."""

    result: ArmResult
    reason: str = ""


@dataclass(frozen=True, slots=True)
class ArmOutput:
    status: ArmStatus
    servo: ArmServoCommand
    reply: ArmReply | None = None
    completed: tuple[tuple[ArmCommand, ArmResult], ...] = field(default=())


@dataclass(frozen=True, slots=True)
class ArmState:
    """Manager state between ticks."""

    mode: ArmMode
    traj: JointTrajectory
    goal_is_stow: bool
    fault: ArmFault = ArmFault.NONE
    pending: ArmCommand | None = None
    err_since_us: int | None = None
    open_loop_t0_us: int | None = None
    open_loop_tau_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    integ: JointAngles = (0.0, 0.0, 0.0, 0.0)  # integral action, corrective acceleration rad/s²
    last_us: int | None = None


NEUTRAL_PWM = (PWM_CENTER_US,) * 4
CTRL_PD_GRAVITY = 0
CTRL_COMPUTED_TORQUE = 1
CTRL_OPEN_LOOP = 2
Reference = tuple[JointAngles, JointAngles, JointAngles]
"""(q rad, q̇ rad/s, q̈ rad/s²) of θ1..θ4."""


def initial_state(t_us: int, q_rad: JointAngles, params: ArmParams) -> ArmState:
    """Start-up: move from the measured pose to stow (or stay put and idle when disabled)."""
    if not params.enable or not _finite(q_rad):
        return ArmState(ArmMode.IDLE, hold_trajectory(t_us, params.stow_rad()), True)
    traj = _plan(t_us, q_rad, (0.0,) * 4, (0.0,) * 4, params.stow_rad(), params)
    return ArmState(ArmMode.MOVING, traj, True)


def reach_permitted(inp: ArmInputs, params: ArmParams) -> tuple[bool, str]:
    """Interlock: may the arm be out of stow now? (ok, reason if not)."""
    if inp.taking_off:
        return False, "taking off"
    if inp.landing:
        return False, "landing"
    if not inp.hovering:
        return False, "not hovering"
    if not inp.horiz_speed_m_s <= params.spd_max:
        return False, f"horizontal speed {inp.horiz_speed_m_s:.1f} m/s above ARM_SPD_MAX"
    return True, ""


def prearm_check(status: ArmStatus) -> tuple[bool, str]:
    """Arming / take-off / landing check: the arm must be stowed and healthy."""
    if status.mode is ArmMode.FAULT:
        return False, f"arm fault: {status.fault.name.lower()}"
    if not status.stowed:
        return False, "arm not stowed"
    return True, ""


def is_stowed(q: JointAngles, params: ArmParams) -> bool:
    stow = params.stow_rad()
    tol = params.stow_tol * DEG
    return all(abs(q[i] - stow[i]) <= tol for i in range(4))


def _finite(v: tuple[float, ...]) -> bool:
    return all(math.isfinite(x) for x in v)


def _plan(
    t_us: int, q0: JointAngles, v0: JointAngles, a0: JointAngles, goal: JointAngles, params: ArmParams
) -> JointTrajectory:
    return plan_trajectory(t_us, q0, v0, a0, goal, params.vel_max * DEG, params.acc_max * DEG)


def _resolve_goal(cmd: ArmCommand, q_now: JointAngles, params: ArmParams) -> JointAngles:
    """Joint goal of a reach command; raises UnreachableError."""
    limits = params.limits()
    if cmd.kind is ArmCommandKind.REACH_JOINTS:
        if not _finite(cmd.q_target_rad):
            raise UnreachableError("joint target is not finite")
        if not limits.contains(cmd.q_target_rad):
            for i in range(4):
                if not limits.lo_rad[i] <= cmd.q_target_rad[i] <= limits.hi_rad[i]:
                    raise UnreachableError(
                        f"joint {i + 1} target {math.degrees(cmd.q_target_rad[i]):.1f}° is outside its limits "
                        f"[{math.degrees(limits.lo_rad[i]):.1f}°, {math.degrees(limits.hi_rad[i]):.1f}°]",
                        joint=i + 1,
                    )
        return cmd.q_target_rad
    return inverse_kinematics(
        cmd.target_arm_m, cmd.psi_rad, params.geometry(), limits, elbow=cmd.elbow, theta1_hint_rad=q_now[0]
    )


def _control(
    q: JointAngles,
    qd: JointAngles,
    q_ref: JointAngles,
    qd_ref: JointAngles,
    qdd_ref: JointAngles,
    inp: ArmInputs,
    params: ArmParams,
    model: dyn.ArmInertia,
    integ: JointAngles = (0.0, 0.0, 0.0, 0.0),
) -> list[float]:
    """Closed-loop torques θ1..θ4 (N·m) for ARM_CTRL 0 or 1; ``integ`` is the integral action (rad/s²)."""
    k = dyn.coefficients(model, inp.payload_kg)
    qp = (q[1], q[2], q[3])
    qdp = (qd[1], qd[2], qd[3])
    g_plane = dyn.gravity_in_arm_plane(q[0], inp.g_arm_m_s2)
    m = dyn.mass_matrix_k(k, qp)
    g = dyn.gravity_vector_k(k, qp, g_plane)
    u = [params.kp * (q_ref[i] - q[i]) + params.kd * (qd_ref[i] - qd[i]) + integ[i] for i in range(4)]
    i_yaw = dyn.yaw_inertia(q, model, inp.payload_kg)
    g_yaw = dyn.yaw_gravity_torque(q, inp.payload_kg, model, inp.g_arm_m_s2)
    if params.ctrl == CTRL_PD_GRAVITY:
        return [
            i_yaw * u[0] + g_yaw,
            m[0][0] * u[1] + g[0],
            m[1][1] * u[2] + g[1],
            m[2][2] * u[3] + g[2],
        ]
    c = dyn.coriolis_vector_k(k, qp, qdp)
    a = (qdd_ref[1] + u[1], qdd_ref[2] + u[2], qdd_ref[3] + u[3])
    return [
        i_yaw * (qdd_ref[0] + u[0]) + g_yaw,
        m[0][0] * a[0] + m[0][1] * a[1] + m[0][2] * a[2] + c[0] + g[0],
        m[1][0] * a[0] + m[1][1] * a[1] + m[1][2] * a[2] + c[1] + g[1],
        m[2][0] * a[0] + m[2][1] * a[1] + m[2][2] * a[2] + c[2] + g[2],
    ]


def _complete(st: ArmState, result: ArmResult, done: list[tuple[ArmCommand, ArmResult]]) -> ArmState:
    """Finish the pending command (if any) with ``result``."""
    if st.pending is None:
        return st
    done.append((st.pending, result))
    return replace(st, pending=None)


def _start_move(
    st: ArmState,
    inp: ArmInputs,
    goal: JointAngles,
    to_stow: bool,
    params: ArmParams,
    model: dyn.ArmInertia,
    ref: Reference,
) -> ArmState:
    """Begin a move to ``goal``: from the current reference when following one (no jump in the
    feed-forward), else (open-loop profile, after a fault) from the measured state."""
    if st.open_loop_t0_us is None and st.mode is not ArmMode.FAULT:
        q0, v0, a0 = ref
    else:
        q0, v0, a0 = inp.q_rad, inp.qd_rad_s, (0.0, 0.0, 0.0, 0.0)
    traj = _plan(inp.t_us, q0, v0, a0, goal, params)
    ol_t0: int | None = None
    ol_tau = (0.0, 0.0, 0.0)
    if params.ctrl == CTRL_OPEN_LOOP and not to_stow:
        # paper: τ_final is the torque that holds the arm at the goal
        g_plane = dyn.gravity_in_arm_plane(goal[0], inp.g_arm_m_s2)
        ol_t0 = inp.t_us
        ol_tau = dyn.gravity_vector((goal[1], goal[2], goal[3]), model, inp.payload_kg, g_plane)
    mode = st.mode if st.mode is ArmMode.FAULT else ArmMode.MOVING
    return replace(
        st,
        mode=mode,
        traj=traj,
        goal_is_stow=to_stow,
        err_since_us=None,
        open_loop_t0_us=ol_t0,
        open_loop_tau_nm=ol_tau,
    )


def _handle_command(
    st: ArmState,
    cmd: ArmCommand,
    inp: ArmInputs,
    params: ArmParams,
    model: dyn.ArmInertia,
    ref: Reference,
    finite: bool,
    done: list[tuple[ArmCommand, ArmResult]],
) -> tuple[ArmState, ArmReply]:
    if cmd.kind is ArmCommandKind.RESET:
        if st.mode is not ArmMode.FAULT:
            return st, ArmReply(ArmResult.ACCEPTED)
        if not finite:
            return st, ArmReply(ArmResult.TEMPORARILY_REJECTED, "joint inputs still not finite")
        st = _start_move(st, inp, params.stow_rad(), True, params, model, ref)
        return replace(st, mode=arm_transition(st.mode, ArmEvent.RESET), fault=ArmFault.NONE), ArmReply(
            ArmResult.ACCEPTED
        )
    if st.mode is ArmMode.FAULT:
        return st, ArmReply(ArmResult.DENIED, f"arm in fault ({st.fault.name.lower()}); reset first")
    if cmd.kind is ArmCommandKind.STOW:
        if st.mode is ArmMode.IDLE:
            return st, ArmReply(ArmResult.ACCEPTED)
        st = _complete(st, ArmResult.CANCELLED, done)
        if not st.goal_is_stow:
            st = _start_move(st, inp, params.stow_rad(), True, params, model, ref)
            st = replace(st, mode=arm_transition(st.mode, ArmEvent.STOW))
        return replace(st, pending=cmd), ArmReply(ArmResult.IN_PROGRESS)
    permitted, why_not = reach_permitted(inp, params)
    if not permitted:
        return st, ArmReply(ArmResult.TEMPORARILY_REJECTED, f"arm may not reach: {why_not}")
    try:
        goal = _resolve_goal(cmd, inp.q_rad, params)
    except UnreachableError as err:
        return st, ArmReply(ArmResult.FAILED, err.reason)
    st = _complete(st, ArmResult.CANCELLED, done)
    st = _start_move(st, inp, goal, False, params, model, ref)
    return replace(st, pending=cmd), ArmReply(ArmResult.IN_PROGRESS)


def arm_step(
    st: ArmState, inp: ArmInputs, params: ArmParams, command: ArmCommand | None = None
) -> tuple[ArmState, ArmOutput]:
    """One tick of the arm manager; pure. Bad inputs never raise: they FAULT the arm."""
    t = inp.t_us
    done: list[tuple[ArmCommand, ArmResult]] = []
    reply: ArmReply | None = None
    model = params.inertia()
    finite = (
        _finite(inp.q_rad)
        and _finite(inp.qd_rad_s)
        and _finite(inp.g_arm_m_s2)
        and math.isfinite(inp.payload_kg)
        and math.isfinite(inp.horiz_speed_m_s)
    )
    ref = sample_trajectory(st.traj, t)

    if not params.enable:
        if command is not None:
            reply = ArmReply(ArmResult.DENIED, "arm disabled (ARM_ENABLE = 0)")
        servo = ArmServoCommand(t, (0.0,) * 4, NEUTRAL_PWM, (False,) * 4)  # type: ignore[arg-type]
        return st, _output(st, inp, params, model, ref, servo, reply, done, finite)

    if not finite and st.mode is not ArmMode.FAULT:
        st = _complete(st, ArmResult.FAILED, done)
        st = replace(st, mode=arm_transition(st.mode, ArmEvent.FAULT), fault=ArmFault.NONFINITE_INPUT)

    if command is not None:
        st, reply = _handle_command(st, command, inp, params, model, ref, finite, done)
        ref = sample_trajectory(st.traj, t)

    # interlock: out of stow while reaching is not permitted -> stow at once
    if st.mode in (ArmMode.MOVING, ArmMode.HOLDING) and not st.goal_is_stow and not reach_permitted(inp, params)[0]:
        st = _complete(st, ArmResult.CANCELLED, done)
        st = _start_move(st, inp, params.stow_rad(), True, params, model, ref)
        st = replace(st, mode=arm_transition(st.mode, ArmEvent.STOW))
        ref = sample_trajectory(st.traj, t)

    q_ref, qd_ref, qdd_ref = ref
    tau = [0.0, 0.0, 0.0, 0.0]
    if st.mode is not ArmMode.FAULT:
        # Integral action on the joint error (dt from the sample clock, clamped), frozen in FAULT.
        dt = 0.0 if st.last_us is None else min(max((t - st.last_us) / US_PER_S, 0.0), INTEG_DT_MAX_S)
        lim = params.imax
        integ = tuple(min(lim, max(-lim, st.integ[i] + params.ki * (q_ref[i] - inp.q_rad[i]) * dt))
                      for i in range(4))
        st = replace(st, integ=integ, last_us=t)  # type: ignore[arg-type]
        tau = _control(inp.q_rad, inp.qd_rad_s, q_ref, qd_ref, qdd_ref, inp, params, model, st.integ)
        if st.open_loop_t0_us is not None:
            # paper's open-loop series on θ2..θ4 (θ1 stays closed-loop); no tracking check
            t_ol = (t - st.open_loop_t0_us) / US_PER_S
            for i in range(3):
                tau[i + 1] = open_loop_torque(t_ol, st.open_loop_tau_nm[i], params.ol_tc, params.ol_time)
            if t_ol >= 2.0 * params.ol_time:
                st = _complete(st, ArmResult.ACCEPTED, done)
                st = _start_move(st, inp, params.stow_rad(), True, params, model, ref)
        else:
            st = _supervise(st, inp, params, q_ref, done)
            if st.mode is ArmMode.FAULT:
                tau = [0.0, 0.0, 0.0, 0.0]

    if st.mode is ArmMode.FAULT:
        servo = ArmServoCommand(t, (0.0,) * 4, NEUTRAL_PWM, (False,) * 4)  # type: ignore[arg-type]
    else:
        tmax = params.tau_max()
        enc = [torque_to_pwm(tau[i], tmax[i]) for i in range(4)]
        servo = ArmServoCommand(
            t,
            tuple(min(tmax[i], max(-tmax[i], tau[i])) for i in range(4)),  # type: ignore[arg-type]
            (enc[0][0], enc[1][0], enc[2][0], enc[3][0]),
            (enc[0][1], enc[1][1], enc[2][1], enc[3][1]),
        )
    return st, _output(st, inp, params, model, (q_ref, qd_ref, qdd_ref), servo, reply, done, finite)


def _supervise(
    st: ArmState, inp: ArmInputs, params: ArmParams, q_ref: JointAngles, done: list[tuple[ArmCommand, ArmResult]]
) -> ArmState:
    """Tracking-fault timer and arrival detection (closed-loop modes)."""
    t = inp.t_us
    err = max(abs(q_ref[i] - inp.q_rad[i]) for i in range(4))
    if err > params.flt_err * DEG:
        since = t if st.err_since_us is None else st.err_since_us
        st = replace(st, err_since_us=since)
        if t - since >= round(params.flt_time * US_PER_S):
            st = _complete(st, ArmResult.FAILED, done)
            return replace(st, mode=arm_transition(st.mode, ArmEvent.FAULT), fault=ArmFault.TRACKING)
    elif st.err_since_us is not None:
        st = replace(st, err_since_us=None)
    if st.mode is ArmMode.MOVING and t - st.traj.t0_us >= round(st.traj.duration_s * US_PER_S):
        goal = st.traj.goal_rad
        tol = params.settle_tol * DEG
        if all(abs(inp.q_rad[i] - goal[i]) <= tol and abs(inp.qd_rad_s[i]) <= SETTLE_RATE_RAD_S for i in range(4)):
            event = ArmEvent.AT_STOW if st.goal_is_stow else ArmEvent.AT_TARGET
            st = replace(st, mode=arm_transition(st.mode, event))
            st = _complete(st, ArmResult.ACCEPTED, done)
    return st


def _output(
    st: ArmState,
    inp: ArmInputs,
    params: ArmParams,
    model: dyn.ArmInertia,
    ref: Reference,
    servo: ArmServoCommand,
    reply: ArmReply | None,
    done: list[tuple[ArmCommand, ArmResult]],
    finite: bool,
) -> ArmOutput:
    geom = params.geometry()
    q_ref, _, qdd_ref = ref
    if finite:
        com_arm, mass = dyn.com_and_mass(inp.q_rad, inp.payload_kg, model)
        qd_p = (inp.qd_rad_s[1], inp.qd_rad_s[2], inp.qd_rad_s[3])
        qdd_p = (qdd_ref[1], qdd_ref[2], qdd_ref[3]) if st.mode is ArmMode.MOVING else (0.0, 0.0, 0.0)
        f_arm, m_arm = dyn.mount_wrench(inp.q_rad, qd_p, qdd_p, inp.payload_kg, model, inp.g_arm_m_s2)
        q_meas, qd_meas = inp.q_rad, inp.qd_rad_s
    else:
        # never let a non-finite value cross the seam: publish the reference pose, static, level
        com_arm, mass = dyn.com_and_mass(q_ref, 0.0, model)
        f_arm, m_arm = dyn.mount_wrench(q_ref, (0.0,) * 3, (0.0,) * 3, 0.0, model)
        q_meas, qd_meas = q_ref, (0.0, 0.0, 0.0, 0.0)
    force, moment = dyn.wrench_to_body(f_arm, m_arm, geom)
    status = ArmStatus(
        t_us=inp.t_us,
        mode=st.mode,
        fault=st.fault,
        q_rad=q_meas,
        qd_rad_s=qd_meas,
        q_ref_rad=q_ref,
        qdd_ref_rad_s2=qdd_ref,
        com_frd_m=arm_to_body(com_arm, geom),
        mass_kg=mass,
        force_frd_n=force,
        moment_frd_nm=moment,
        stowed=not params.enable or (finite and st.mode is not ArmMode.FAULT and is_stowed(inp.q_rad, params)),
    )
    return ArmOutput(status, servo, reply, tuple(done))


class ArmServoManager:
    """Stateful wrapper around :func:`arm_step` for the scheduler."""

    def __init__(self, params: ArmParams, t_us: int, q_rad: JointAngles) -> None:
        self.params = params
        self.state = initial_state(t_us, q_rad, params)
        self.last: ArmOutput | None = None

    def update(self, inputs: ArmInputs, command: ArmCommand | None = None) -> ArmOutput:
        """Run one tick; returns the status, servo command, reply and completed commands."""
        self.state, self.last = arm_step(self.state, inputs, self.params, command)
        return self.last
