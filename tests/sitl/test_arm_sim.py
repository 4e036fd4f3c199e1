"""SITL: the simulated arm servos, encoders, gripper and package (sitl/arm_sim.py).

Arm-only tests: the vehicle is pinned to the world by a fixed constraint (rotors idle),
the servos are driven through ``SimHal.write_servos`` with PWM computed here from the
encoder feedback (a small joint PID, :class:`JointPid`), as the FCU would.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import pybullet as pb
import pytest

from fcu.hal import SERVO_ARM_J1, SERVO_GRIPPER
from fcu.messages import JointSample
from sitl import arm_model as am
from sitl.airframe import M300
from sitl.arm_sim import (
    ANGLE_LSB_RAD,
    PACKAGE_MASS_KG,
    PACKAGE_SIDE_M,
    RATE_LSB_RAD_S,
    ArmSim,
    PackageConfig,
)
from sitl.hal_sim import SimHal
from sitl.physics import PhysicsConfig, QuadPhysics
from sitl.vehicle_urdf import ARM_MOUNT_FLU_M

pytestmark = pytest.mark.sitl

SEED = 7
HANGING_Q_RAD = (0.0, 0.5 * math.pi, 0.0, 0.0)
"""Arm straight down: link 1 along the shoulder's +π/2, the rest in line."""
HORIZONTAL_Q_RAD = (0.0, 0.0, 0.0, 0.0)
GRASP_CENTRE_BELOW_BODY_M = -ARM_MOUNT_FLU_M[2] + am.L1_M + am.L2_M + am.L3_M
"""Depth of the grasp centre under the body origin with the arm hanging straight down, m (1.10)."""
REST_HEIGHT_M = -M300.gear_foot_z_m + M300.gear_foot_radius_m
"""Body-origin height of the vehicle standing on its gear, m (PhysicsConfig's start z is above this)."""
PKG_HALF_M = 0.5 * PACKAGE_SIDE_M
BODY_Z_AT_GRASP_M = PKG_HALF_M + GRASP_CENTRE_BELOW_BODY_M
"""Body height that puts the hanging grasp centre at the centre of a package on the ground, m."""
BODY_Z_CLEAR_M = BODY_Z_AT_GRASP_M + 0.30
"""Body height with 0.30 m of air under a held package, m."""
PIN_MAX_FORCE_N = 1.0e6
STEP_S = 1e-3
CONTACT_TOL_M = 1e-3
PKG_OPEN_GAP_M = 0.10
"""Jaw gap above which the jaws count as open (the FCU's GRIP_OPEN_GAP_M), m."""

# Test-side joint controller: PID on θ2..θ4 with all three closed-loop poles at −ω,
# decoupled through the arm's mass matrix at the target pose (the joints are strongly
# coupled: hanging straight, M23 is twice M33). θ1 (yaw of a hanging arm, ~1e-3 kg·m²) is
# below the PWM resolution of its 5 N·m servo and is left limp.
PID_OMEGA_RAD_S = 10.0


def pwm_from_torque(tau_nm: float, joint: int) -> int:
    """What a torque servo needs for ``tau_nm`` (N·m): 1500 + 400 τ/τmax, clamped to 1100..1900 µs."""
    frac = max(-1.0, min(1.0, tau_nm / am.JOINT_TAU_MAX_NM[joint]))
    return am.PWM_CENTER_US + round(am.PWM_HALF_RANGE_US * frac)


class JointPid:
    """PID on encoder samples for θ2..θ4 toward ``target_rad``; θ1 neutral. Returns the servo map.

    ``mass_matrix``: the 3x3 joint-space inertia of θ2..θ4 (kg·m²) used to scale the gains.
    """

    def __init__(self, target_rad: tuple[float, float, float, float], mass_matrix: list[list[float]]) -> None:
        self.target = target_rad
        self.m = mass_matrix
        self.integral = [0.0, 0.0, 0.0]
        self.last_us: int | None = None

    def __call__(self, s: JointSample) -> dict[int, int]:
        dt = 0.0 if self.last_us is None else (s.t_us - self.last_us) * 1e-6
        self.last_us = s.t_us
        w = PID_OMEGA_RAD_S
        acc = []
        for k in range(3):
            e = self.target[k + 1] - s.q_rad[k + 1]
            self.integral[k] += e * dt
            acc.append(3.0 * w * w * e - 3.0 * w * s.qd_rad_s[k + 1] + w**3 * self.integral[k])
        out = {SERVO_ARM_J1: am.PWM_CENTER_US}
        for k in range(3):
            tau = sum(self.m[k][i] * acc[i] for i in range(3))
            out[SERVO_ARM_J1 + 1 + k] = pwm_from_torque(tau, k + 1)
        return out


@dataclass
class Rig:
    """A pinned vehicle with its arm: physics, HAL, ArmSim, and the pin constraint."""

    ph: QuadPhysics
    hal: SimHal
    arm: ArmSim
    pin: int
    body_z_m: float

    @property
    def c(self) -> int:
        return self.ph.client

    def run(self, seconds: float, ctrl: Callable[[JointSample], dict[int, int]] | None = None,
            each: Callable[[Rig], None] | None = None) -> list[JointSample]:
        """Step for ``seconds``: FCU-like read → controller → write, then physics; returns the samples."""
        samples = []
        for _ in range(round(seconds / STEP_S)):
            s = self.hal.read_joints()
            if s is not None:
                samples.append(s)
                if ctrl is not None:
                    self.hal.write_servos(ctrl(s))
            self.ph.step()
            if each is not None:
                each(self)
        return samples

    def pid(self, target_rad: tuple[float, float, float, float] = HANGING_Q_RAD) -> JointPid:
        """A joint PID toward ``target_rad`` with this arm's mass matrix there (jaws open)."""
        q = [*target_rad, am.JAW_HALF_GAP_MAX_M, am.JAW_HALF_GAP_MAX_M]
        m = pb.calculateMassMatrix(self.ph.body, q, physicsClientId=self.c)
        base = len(m) - len(q)  # a floating base adds its 6 coordinates first
        rows = [[m[base + 1 + i][base + 1 + j] for j in range(3)] for i in range(3)]
        return JointPid(target_rad, rows)

    def grip(self, pwm_us: int) -> None:
        self.hal.write_servos({SERVO_GRIPPER: pwm_us})

    def move_body_to(self, z_m: float) -> None:
        """Move the pin (the vehicle) to height ``z_m`` above the origin."""
        self.body_z_m = z_m
        pb.changeConstraint(self.pin, jointChildPivot=(0.0, 0.0, z_m), maxForce=PIN_MAX_FORCE_N,
                            physicsClientId=self.c)

    def gripper_pos(self) -> tuple[float, float, float]:
        return pb.getLinkState(self.ph.body, self.arm.gripper_link, physicsClientId=self.c)[0]

    def jaw_contacts(self) -> set[int]:
        """Jaw links touching the package after the last step (any face)."""
        pts = pb.getContactPoints(self.ph.body, self.arm.package_body, physicsClientId=self.c)
        jaws = self.arm.actuators.jaw_joints
        return {p[3] for p in pts if p[3] in jaws and p[8] < CONTACT_TOL_M}

    def true_joints(self) -> tuple[list[float], list[float]]:
        states = pb.getJointStates(self.ph.body, self.arm.actuators.arm_joints, physicsClientId=self.c)
        return [s[0] for s in states], [s[1] for s in states]


def pinned_physics(body_z_m: float, start_q: tuple[float, float, float, float]) -> tuple[QuadPhysics, int]:
    """Arm vehicle with its body origin at ``body_z_m`` (m, ENU), fixed to the world, arm at ``start_q`` (rad)."""
    cfg = PhysicsConfig(arm=True, start_enu_m=(0.0, 0.0, body_z_m - REST_HEIGHT_M),
                        arm_start_deg=tuple(math.degrees(q) for q in start_q))
    ph = QuadPhysics(cfg)
    pos, orn = pb.getBasePositionAndOrientation(ph.body, physicsClientId=ph.client)
    assert pos[2] == pytest.approx(body_z_m)
    pin = pb.createConstraint(ph.body, -1, -1, -1, pb.JOINT_FIXED, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), pos,
                              childFrameOrientation=orn, physicsClientId=ph.client)
    pb.changeConstraint(pin, maxForce=PIN_MAX_FORCE_N, physicsClientId=ph.client)
    return ph, pin


@pytest.fixture
def make_rig():
    made: list[QuadPhysics] = []

    def make(package: PackageConfig | None = None, start_q: tuple[float, float, float, float] = HANGING_Q_RAD,
             body_z_m: float = BODY_Z_AT_GRASP_M, seed: int = SEED, **kw) -> Rig:
        ph, pin = pinned_physics(body_z_m, start_q)
        made.append(ph)
        hal = SimHal(ph)
        arm = ArmSim(ph, hal, seed=seed, package=package, **kw)
        return Rig(ph, hal, arm, pin, body_z_m)

    yield make
    for ph in made:
        ph.close()


def pkg_at_grasp_centre() -> PackageConfig:
    return PackageConfig.on_ground(0.0, 0.0)


# -- plumbing -------------------------------------------------------------------------------
def test_registers_itself_and_has_feedback_from_the_start(make_rig):
    r = make_rig()
    assert r.hal.joints is r.arm
    assert r.arm.on_servos in r.hal.servo_sinks
    assert r.arm.pre_step in r.ph.pre_step_hooks and r.arm.post_step in r.ph.post_step_hooks
    s = r.hal.read_joints()
    assert s is not None and s.t_us == 0
    assert s.q_rad[1] == pytest.approx(0.5 * math.pi, abs=4 * ANGLE_LSB_RAD)
    assert r.hal.read_joints() is None  # consumed
    assert r.arm.joint_pwm_us == (1500,) * 4 and r.arm.gripper_pwm_us == am.PWM_GRIP_OPEN_US
    assert s.jaw_gap_m == pytest.approx(2 * am.JAW_HALF_GAP_MAX_M, abs=5e-4)  # starts open
    with pytest.raises(ValueError, match="whole number"):
        ArmSim(r.ph, SimHal(r.ph), seed=1, package=None, feedback_rate_hz=300.0)


def test_samples_come_at_the_feedback_rate_and_none_between(make_rig):
    r = make_rig(feedback_rate_hz=200.0)
    r.hal.read_joints()
    got: list[tuple[int, bool]] = []
    for _ in range(50):
        r.ph.step()
        got.append((r.ph.t_us, r.hal.read_joints() is not None))
    assert [t for t, new in got if new] == list(range(5000, 50001, 5000))


def test_only_finite_pulses_on_the_arm_channels_are_latched(make_rig):
    r = make_rig()
    r.hal.write_servos({SERVO_ARM_J1 + 1: float("nan"), SERVO_ARM_J1 + 2: 1600, 1: 1900, SERVO_GRIPPER: 1700})
    assert r.arm.joint_pwm_us == (1500, 1500, 1600, 1500) and r.arm.gripper_pwm_us == 1700
    assert r.arm.rejected_pwm_count == 1
    r.hal.write_servos({SERVO_ARM_J1: 1450})  # the HAL passes the full map: others keep their pulse
    assert r.arm.joint_pwm_us == (1450, 1500, 1600, 1500) and r.arm.gripper_pwm_us == 1700


# -- servos ---------------------------------------------------------------------------------
def _reference(start_q, body_z_m: float) -> tuple[QuadPhysics, am.ArmActuators]:
    """The same pinned arm driven directly by ArmActuators, jaws open, no ArmSim."""
    ph, _ = pinned_physics(body_z_m, start_q)
    act = am.ArmActuators(ph.client, ph.body)
    for j in act.jaw_joints:
        pb.resetJointState(ph.body, j, am.JAW_HALF_GAP_MAX_M, 0.0, physicsClientId=ph.client)
    return ph, act


def test_neutral_pwm_gives_zero_torque_and_the_arm_falls(make_rig):
    r = make_rig(start_q=HORIZONTAL_Q_RAD, body_z_m=BODY_Z_CLEAR_M)
    ref, act = _reference(HORIZONTAL_Q_RAD, BODY_Z_CLEAR_M)
    try:
        act.apply_pwm((1500,) * 4, am.PWM_GRIP_OPEN_US)  # jaw targets; no torque (torques do not persist)
        for k in range(500):
            if k == 250:
                r.hal.write_servos({SERVO_ARM_J1 + i: 1500 for i in range(4)} | {SERVO_GRIPPER: 1100})
            r.ph.step()
            pb.stepSimulation(physicsClientId=ref.client)
        q_ref = [s[0] for s in pb.getJointStates(ref.body, act.arm_joints, physicsClientId=ref.client)]
        q, _ = r.true_joints()
        assert q == pytest.approx(q_ref, abs=1e-9)  # exactly the unactuated arm
        assert q[1] > 1.0  # the shoulder swung down from horizontal under gravity
    finally:
        ref.close()


def test_latched_pwm_torque_equals_apply_pwm_every_step(make_rig):
    pwm = (1540, 1780, 1420, 1515)
    r = make_rig(start_q=HANGING_Q_RAD, body_z_m=BODY_Z_CLEAR_M)
    ref, act = _reference(HANGING_Q_RAD, BODY_Z_CLEAR_M)
    try:
        r.hal.write_servos({SERVO_ARM_J1 + i: p for i, p in enumerate(pwm)})
        for _ in range(300):
            act.apply_pwm(pwm, am.PWM_GRIP_OPEN_US)
            pb.stepSimulation(physicsClientId=ref.client)
            r.ph.step()
        q_ref = [s[0] for s in pb.getJointStates(ref.body, act.arm_joints, physicsClientId=ref.client)]
        q, _ = r.true_joints()
        assert q == pytest.approx(q_ref, abs=1e-9)
        assert abs(q[0]) > 0.05 and abs(q[1] - HANGING_Q_RAD[1]) > 0.05  # the torques did move the arm
    finally:
        ref.close()


def test_pid_through_pwm_moves_a_joint_to_its_target(make_rig):
    r = make_rig(body_z_m=BODY_Z_CLEAR_M)
    target = (0.0, 0.5 * math.pi - 0.6, 0.3, -0.2)
    samples = r.run(4.0, r.pid(target))
    q, qd = r.true_joints()
    assert q[1:] == pytest.approx(target[1:], abs=0.01)
    assert max(abs(v) for v in qd[1:]) < 0.05
    assert samples[-1].q_rad[1] == pytest.approx(target[1], abs=0.01)


# -- encoders -------------------------------------------------------------------------------
def test_encoders_are_quantised_noisy_and_unbiased(make_rig):
    start = (0.3, 0.5 * math.pi, 0.0, 0.0)  # at rest, a stable equilibrium; θ1 off the count grid
    assert abs(start[0] / ANGLE_LSB_RAD - round(start[0] / ANGLE_LSB_RAD)) > 0.3
    r = make_rig(start_q=start, body_z_m=BODY_Z_CLEAR_M, feedback_rate_hz=1000.0)
    r.hal.read_joints()
    err_q: list[list[float]] = [[], [], [], []]
    err_qd: list[list[float]] = [[], [], [], []]
    gaps = []
    for _ in range(3000):
        r.ph.step()
        s = r.hal.read_joints()
        assert s is not None and s.t_us == r.ph.t_us
        q, qd = r.true_joints()
        for j in range(4):
            counts = s.q_rad[j] / ANGLE_LSB_RAD
            assert counts == pytest.approx(round(counts), abs=1e-6)
            units = s.qd_rad_s[j] / RATE_LSB_RAD_S
            assert units == pytest.approx(round(units), abs=1e-6)
            err_q[j].append((s.q_rad[j] - q[j]) / ANGLE_LSB_RAD)
            err_qd[j].append((s.qd_rad_s[j] - qd[j]) / RATE_LSB_RAD_S)
        gaps.append(s.jaw_gap_m)
    n = len(err_q[0])
    for errs in (*err_q, *err_qd):
        mean = sum(errs) / n
        std = math.sqrt(sum((e - mean) ** 2 for e in errs) / n)
        assert abs(mean) < 0.1  # counts; ~4 standard errors
        assert 0.8 < std < 1.3  # 1 count of noise plus the quantiser's 1/√12
    assert abs(sum(err_q[0]) / n) < 0.1 and len({round(e, 6) for e in err_q[0]}) > 3
    assert sum(gaps) / n == pytest.approx(2 * am.JAW_HALF_GAP_MAX_M, abs=2e-5)
    assert len(set(gaps)) > 1


def test_same_seed_same_encoder_stream(make_rig):
    def stream(seed: int) -> list[JointSample]:
        r = make_rig(start_q=HORIZONTAL_Q_RAD, body_z_m=BODY_Z_CLEAR_M, seed=seed)
        return r.run(1.0)

    a, b, c = stream(11), stream(11), stream(12)
    assert len(a) == 100  # t = 0 .. 990 ms
    assert a == b
    assert a != c
    assert [s.t_us for s in a] == [s.t_us for s in c]


# -- package and grasp ----------------------------------------------------------------------
def test_package_body_is_the_papers_cube_without_damping(make_rig):
    r = make_rig(package=PackageConfig((3.0, 0.0, 2.0)))
    c, pkg = r.c, r.arm.package_body
    info = pb.getDynamicsInfo(pkg, -1, physicsClientId=c)
    assert info[0] == pytest.approx(0.512)  # 8 cm cube at 1000 kg/m³
    assert info[1] == pytest.approx(0.8)
    assert info[2] == pytest.approx((PACKAGE_MASS_KG * PACKAGE_SIDE_M**2 / 6.0,) * 3)
    # Free flight: no drag on the fall, no decay of the spin.
    pb.resetBaseVelocity(pkg, (0.0, 0.0, 0.0), (0.0, 0.0, 5.0), physicsClientId=c)
    r.run(0.5)
    pos = r.arm.package_pos_enu()
    _, w = pb.getBaseVelocity(pkg, physicsClientId=c)
    assert pos[2] == pytest.approx(2.0 - 0.5 * 9.80665 * 0.5**2, abs=5e-3)
    assert w[2] == pytest.approx(5.0, abs=1e-6)


def test_grasp_attaches_when_the_jaws_close_on_the_package(make_rig):
    off_east_m = 0.015  # off the grasp centre along the jaw plates' width, and turned a little
    yaw = 0.1
    r = make_rig(package=PackageConfig.on_ground(off_east_m, 0.0, yaw_enu_rad=yaw))
    ctrl = r.pid()
    r.run(0.3, ctrl)
    assert not r.arm.holding
    track: list[tuple[bool, tuple[float, float, float]]] = []
    r.grip(am.PWM_GRIP_CLOSED_US)
    r.run(1.0, ctrl, each=lambda rig: track.append((rig.arm.holding, rig.arm.package_pos_enu())))
    assert r.arm.holding and r.arm.grasp_count == 1 and r.arm.release_count == 0
    k = next(i for i, (held, _) in enumerate(track) if held)
    assert k > 50  # the jaws needed time to travel to the faces
    assert math.dist(track[k][1], track[k - 1][1]) < 2e-4  # made where it was: no teleport
    assert all(held for held, _ in track[k:])
    s = r.run(0.02, ctrl)[-1]
    assert s.jaw_holding
    plates_m = 0.01  # two 5 mm half-plates between the jaw axes and the faces
    widest_m = PACKAGE_SIDE_M * (math.cos(yaw) + math.sin(yaw))  # across a cube turned by yaw
    assert PACKAGE_SIDE_M + plates_m - 1e-3 < s.jaw_gap_m < widest_m + plates_m + 1e-3
    # Lift: the package comes along, where the jaws took it.
    r.run(0.5, ctrl, each=lambda rig: rig.move_body_to(min(BODY_Z_CLEAR_M, rig.body_z_m + 0.001)))
    pkg, grip = r.arm.package_pos_enu(), r.gripper_pos()
    assert pkg[2] > PKG_HALF_M + 0.25
    assert pkg[0] - grip[0] == pytest.approx(off_east_m, abs=2e-3)


def test_closing_far_from_the_package_does_not_attach(make_rig):
    r = make_rig(package=PackageConfig.on_ground(0.5, 0.0))
    r.grip(am.PWM_GRIP_CLOSED_US)
    samples = r.run(1.5, r.pid())
    assert not r.arm.holding and r.arm.grasp_count == 0
    assert not any(s.jaw_holding for s in samples)
    assert samples[-1].jaw_gap_m < 2e-3  # closed on nothing
    assert r.arm.package_pos_enu() == pytest.approx((0.5, 0.0, PKG_HALF_M), abs=1e-3)


def test_jaws_touching_without_a_close_command_do_not_attach(make_rig):
    r = make_rig(package=pkg_at_grasp_centre())
    ctrl = r.pid()
    half = r.arm.contact_half_gap_m
    touch_pwm = round(am.PWM_GRIP_CLOSED_US - (am.PWM_GRIP_CLOSED_US - am.PWM_GRIP_OPEN_US) * half
                      / am.JAW_HALF_GAP_MAX_M)
    assert am.jaw_half_gap_from_pwm(touch_pwm) == pytest.approx(half)  # 1300 µs: target on the faces
    for j in r.arm.actuators.jaw_joints:
        pb.resetJointState(r.ph.body, j, half - 2e-4, 0.0, physicsClientId=r.c)
    r.grip(touch_pwm)
    touching = []
    r.run(0.5, ctrl, each=lambda rig: touching.append(rig.jaw_contacts()))
    jaws = set(r.arm.actuators.jaw_joints)
    assert sum(t == jaws for t in touching) > 0.8 * len(touching)  # both jaws on the package, nearly always
    assert not r.arm.holding and r.arm.grasp_count == 0
    r.grip(am.PWM_GRIP_CLOSED_US)
    r.run(0.1, ctrl)
    assert r.arm.holding and r.arm.grasp_count == 1


def test_closed_jaws_resting_on_top_do_not_attach(make_rig):
    top_clear_m = 0.02
    z_above = BODY_Z_AT_GRASP_M + PKG_HALF_M + 0.5 * am.JAW_SIDE_M + top_clear_m
    r = make_rig(package=pkg_at_grasp_centre(), body_z_m=z_above)
    ctrl = r.pid()
    r.grip(am.PWM_GRIP_CLOSED_US)
    r.run(1.0, ctrl)  # jaws shut above the package
    touching = []

    def lower(rig: Rig) -> None:
        rig.move_body_to(max(z_above - top_clear_m - 0.01, rig.body_z_m - 1e-4))
        touching.append(rig.jaw_contacts())

    r.run(0.5, ctrl, each=lower)
    jaws = set(r.arm.actuators.jaw_joints)
    assert touching[-1] == jaws  # both jaw plates press on the top face
    assert not r.arm.holding and r.arm.grasp_count == 0


def test_release_detaches_and_the_package_falls_to_the_ground(make_rig):
    r = make_rig(package=PackageConfig(attached=True), body_z_m=BODY_Z_CLEAR_M)
    ctrl = r.pid()
    r.run(0.3, ctrl)
    assert r.arm.holding
    z_held = r.arm.package_pos_enu()[2]
    assert z_held == pytest.approx(BODY_Z_CLEAR_M - GRASP_CENTRE_BELOW_BODY_M, abs=5e-3)
    r.grip(am.PWM_GRIP_OPEN_US)
    r.ph.step()
    assert not r.arm.holding and r.arm.release_count == 1
    samples = r.run(1.5, ctrl)
    assert r.arm.package_pos_enu()[2] == pytest.approx(PKG_HALF_M, abs=2e-3)  # on the ground
    assert not samples[-1].jaw_holding and samples[-1].jaw_gap_m > PKG_OPEN_GAP_M
    assert r.arm.grasp_count == 1  # only the initial attachment


def test_attached_package_follows_the_gripper_when_the_arm_moves(make_rig):
    r = make_rig(package=PackageConfig(attached=True), body_z_m=BODY_Z_CLEAR_M)
    assert r.arm.holding and r.arm.gripper_pwm_us == am.PWM_GRIP_CLOSED_US
    s0 = r.hal.read_joints()
    assert s0.jaw_holding and s0.jaw_gap_m == pytest.approx(PACKAGE_SIDE_M + 0.01, abs=1e-3)
    start_pkg = r.arm.package_pos_enu()
    goal = (0.0, 0.5 * math.pi - 0.7, 0.4, 0.3)
    ctrl = r.pid(goal)
    ramp_s = 1.5
    offsets = []

    def follow(rig: Rig) -> None:
        x = min(1.0, rig.ph.t_us * 1e-6 / ramp_s)
        blend = x * x * (3.0 - 2.0 * x)  # smoothstep: a gentle move, within the jaws' friction
        ctrl.target = tuple(a + blend * (b - a) for a, b in zip(HANGING_Q_RAD, goal, strict=True))
        offsets.append(math.dist(rig.arm.package_pos_enu(), rig.gripper_pos()))

    r.run(3.0, ctrl, each=follow)
    assert max(offsets) < 1e-3
    assert math.dist(r.arm.package_pos_enu(), start_pkg) > 0.3
    assert r.true_joints()[0][1:] == pytest.approx(goal[1:], abs=0.02)
    r.hal.write_servos({SERVO_GRIPPER: am.PWM_CENTER_US})  # the FCU gripper's neutral still squeezes
    r.run(0.2, ctrl)
    assert r.arm.holding and r.arm.release_count == 0
