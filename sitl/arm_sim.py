"""The simulated arm servos and the package: servo PWM in, encoder samples out, grasp by constraint.

:class:`ArmSim` plugs the articulated arm of :mod:`sitl.arm_model` into a
:class:`~sitl.physics.QuadPhysics` world and a :class:`~sitl.hal_sim.SimHal`. Like the
rest of the simulator it sees only what the FCU writes (servo pulse widths, µs) and
gives back only what the arm's servos would report (:class:`~fcu.messages.JointSample`).

Servo outputs (``SimHal.write_servos``; channels are :data:`fcu.hal.SERVO_ARM_J1` … +3 and
:data:`fcu.hal.SERVO_GRIPPER`)
    The last pulse of each channel is latched. Joints θ1..θ4 are torque servos
    (``τ = τmax · (pwm − 1500)/400``, :func:`sitl.arm_model.pwm_to_joint_torque`); until
    the FCU writes they get 1500 µs, zero torque, so the arm hangs limp. The gripper is
    a position servo (1900 µs closed, 1100 µs fully open); it starts at 1100 µs (open),
    or at 1900 µs when the package starts held. Non-finite pulses are ignored and
    counted.

Joint encoders (``read_joints``)
    A new sample every ``1/feedback_rate_hz`` (default 100 Hz, the FCU's arm-task rate
    and a usual poll rate of a Dynamixel-class smart-servo bus), taken right after the
    physics step that reaches its due time; ``None`` between samples. Angles are the
    joint angles plus white noise (σ = 1 count), quantised to a 12-bit absolute encoder,
    4096 counts per turn (2π/4096 = 1.53 mrad = 0.088°), by rounding to the nearest
    count (the noise dithers the quantiser, so the reading is unbiased). Angles are not
    wrapped (extended-position mode: θ2 reaches 190°). Rates are PyBullet's joint rates
    plus white noise (σ = one unit), quantised to the Dynamixel velocity unit
    0.229 rev/min = 0.0240 rad/s. ``jaw_gap_m`` is the sum of the two jaw travels from
    the centre line (0 closed .. 0.12 m open, the 120 mm "gap" of :mod:`sitl.arm_model`;
    the jaw plates' inner faces are one plate thickness, 10 mm, closer), with 0.1 mm noise
    and resolution; holding the 8 cm package it reads 90 mm. ``jaw_holding`` is True
    while the grasp constraint exists (see below).

The package
    An 8 cm, 0.512 kg cube (1000 kg/m³), its own PyBullet body, linear and angular
    damping zero as for the vehicle. :class:`PackageConfig` puts it on the ground (or at
    any ENU position), or in the gripper (``attached=True``: jaws closed on it, grasp
    constraint made). The URDF lumps the palm at the grasp centre, the very place where a
    held package sits, so the package does not collide with the palm (``arm_gripper``)
    or with the end of link 3 (``arm_link3``); it collides with the jaws, every other
    link, the vehicle and the ground.

Grasp and release, decided from the gripper pulse alone
    The gripper servo is a position servo with a force limit, so what matters is where
    its target lies relative to the package: the jaws touch the package's faces at the
    *contact half-gap* (half the package side plus half a jaw plate, 45 mm, i.e.
    1300 µs). A target more than :data:`GRIP_SQUEEZE_MARGIN_M` inside it (PWM towards
    1900 µs) squeezes the package with the servo's full force: *closing*. A target more
    than :data:`GRIP_RELEASE_MARGIN_M` outside it (PWM towards 1100 µs) lets go:
    *opening*. In between, the jaws only rest against the faces and nothing changes.
    While closing and not holding, the contacts between the jaws and the package are
    queried after each step; when both jaws touch the package's side faces (contact
    normal along the jaw travel, so jaws resting on top of it do not count), a fixed
    constraint is made between the gripper link and the package at their current
    relative pose (no teleport). Its force limit is the friction the jaws can give,
    2 μ F_jaw. As soon as the pulse commands opening the constraint is removed and the
    package falls under gravity. Note that the FCU gripper's neutral pulse (1500 µs) is
    on the closing side: a held package stays held at boot.

The arm's start pose is the physics' (``PhysicsConfig.arm_start_deg``); the jaws start
at the opening their start pulse commands.

Cost: ``pre_step`` re-applies the latched torques with one PyBullet call (torques do
not persist across ``stepSimulation``) and calls :meth:`ArmActuators.apply_pwm` only
when a pulse changed; ``post_step`` compares two integers, queries contacts only while
the gripper is closing without holding, and reads all six joints with one
``getJointStates`` call per encoder sample.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final

import numpy as np
import pybullet as pb

from fcu.hal import SERVO_ARM_J1, SERVO_GRIPPER
from fcu.messages import JointSample, Vec3
from sitl import arm_model as am
from sitl.hal_sim import SimHal
from sitl.physics import QuadPhysics

US_PER_S: Final = 1_000_000
N_JOINTS: Final = 4

# -- servo channels and pulses ---------------------------------------------------------
JOINT_CHANNELS: Final = tuple(SERVO_ARM_J1 + i for i in range(N_JOINTS))
"""Servo output channels of θ1..θ4 (1-based, ArduPilot SERVOn numbering)."""
GRIPPER_CHANNEL: Final = SERVO_GRIPPER
JOINT_NEUTRAL_PWM_US: Final = am.PWM_CENTER_US
"""Joint pulse before the FCU writes, µs: zero torque (limp)."""
GRIPPER_START_PWM_US: Final = am.PWM_GRIP_OPEN_US
"""Gripper pulse before the FCU writes, µs, when the package does not start held: jaws open."""

# -- encoders --------------------------------------------------------------------------
FEEDBACK_RATE_HZ: Final = 100
"""Default servo-feedback sample rate, Hz (the FCU's arm-task rate)."""
ENCODER_COUNTS_PER_REV: Final = 4096
"""12-bit absolute magnetic encoder, as on Dynamixel X-series servos."""
ANGLE_LSB_RAD: Final = 2.0 * math.pi / ENCODER_COUNTS_PER_REV
"""One encoder count, rad (1.534 mrad, 0.088°)."""
ANGLE_NOISE_RAD: Final = ANGLE_LSB_RAD
"""Angle white noise before quantisation, 1σ, rad (one count)."""
RATE_LSB_RAD_S: Final = 0.229 * 2.0 * math.pi / 60.0
"""One velocity unit of a Dynamixel X servo, 0.229 rev/min, in rad/s (0.0240)."""
RATE_NOISE_RAD_S: Final = RATE_LSB_RAD_S
"""Rate white noise before quantisation, 1σ, rad/s (one unit)."""
JAW_GAP_LSB_M: Final = 1.0e-4
"""Resolution of the reported jaw gap, m."""
JAW_GAP_NOISE_M: Final = 1.0e-4
"""Jaw-gap white noise before quantisation, 1σ, m."""

_NORMALS_PER_SAMPLE: Final = 2 * N_JOINTS + 1  # angles, rates, jaw gap
_SAMPLES_PER_BLOCK: Final = 1024
"""Encoder samples' worth of standard normals drawn by one numpy call (10 s at 100 Hz)."""
_RNG_SPAWN_KEY: Final = (0x41524D,)  # "ARM": a stream of its own, apart from SensorSuite's children 0..4

# -- package and grasp -----------------------------------------------------------------
PACKAGE_SIDE_M: Final = am.PACKAGE_SIDE_M
"""Package cube side, m (8 cm, the paper's)."""
PACKAGE_DENSITY_KG_M3: Final = 1000.0
PACKAGE_MASS_KG: Final = PACKAGE_DENSITY_KG_M3 * PACKAGE_SIDE_M**3
"""0.512 kg."""
PACKAGE_FRICTION: Final = 0.8
"""Lateral friction coefficient of the package (Bullet multiplies the two bodies' values)."""
GRIP_SQUEEZE_MARGIN_M: Final = 0.002
"""A jaw target this far inside the package's faces (half-gap, m) counts as closing on it."""
GRIP_RELEASE_MARGIN_M: Final = 0.002
"""A jaw target this far outside the package's faces (half-gap, m) counts as opening."""
JAW_CONTACT_TOL_M: Final = 0.001
"""A jaw–package contact point counts when its signed distance is below this, m."""
JAW_NORMAL_MIN_COS: Final = math.cos(math.radians(30.0))
"""A jaw touches a side face when the contact normal is within 30° of the jaw travel."""


@dataclass(frozen=True, slots=True)
class PackageConfig:
    """Where the package starts and what it is.

    pos_enu_m: centre of the cube in the world ENU frame, m (default: resting on the
        ground 1.5 m east of the origin); ignored when ``attached``.
    yaw_enu_rad: heading of the cube about the world z axis, rad; ignored when ``attached``.
    attached: start held in the gripper, centred at the grasp centre and aligned with
        the gripper frame, jaws closed on it and the grasp constraint made.
    side_m, mass_kg: cube side (m) and mass (kg); friction: lateral friction coefficient.
    """

    pos_enu_m: Vec3 = (1.5, 0.0, 0.5 * PACKAGE_SIDE_M)
    yaw_enu_rad: float = 0.0
    attached: bool = False
    side_m: float = PACKAGE_SIDE_M
    mass_kg: float = PACKAGE_MASS_KG
    friction: float = PACKAGE_FRICTION

    def __post_init__(self) -> None:
        if not (self.side_m > 0.0 and self.mass_kg > 0.0 and self.friction >= 0.0):
            raise ValueError(f"package needs side > 0, mass > 0, friction >= 0: {self}")
        if not all(math.isfinite(v) for v in (*self.pos_enu_m, self.yaw_enu_rad)):
            raise ValueError(f"package pose must be finite: {self}")

    @classmethod
    def on_ground(cls, east_m: float, north_m: float, yaw_enu_rad: float = 0.0) -> PackageConfig:
        """A package resting on the ground at (east, north), m."""
        return cls((east_m, north_m, 0.5 * PACKAGE_SIDE_M), yaw_enu_rad)


HELD_PACKAGE: Final = PackageConfig(attached=True)
"""The package held in the gripper from the start (for flights that carry it)."""


class ArmSim:
    """The arm's servos, encoders and gripper, and the package, in one PyBullet world.

    physics: a :class:`QuadPhysics` built with ``PhysicsConfig(arm=True)``.
    hal: the :class:`SimHal` the FCU uses; ``hal.joints`` becomes this object and
        :meth:`on_servos` is added to ``hal.servo_sinks``.
    seed: seeds the encoder noise (its own numpy stream; same seed, same samples).
    package: the package to simulate, or None (the default) for none.
    feedback_rate_hz: encoder sample rate, Hz; its period must be a whole number of
        physics steps.
    """

    def __init__(
        self,
        physics: QuadPhysics,
        hal: SimHal,
        seed: int,
        package: PackageConfig | None = None,
        feedback_rate_hz: float = FEEDBACK_RATE_HZ,
    ) -> None:
        if not physics.cfg.arm:
            raise ValueError("ArmSim needs a QuadPhysics built with PhysicsConfig(arm=True)")
        step_us = physics.cfg.step_us
        if not feedback_rate_hz > 0.0:
            raise ValueError(f"feedback_rate_hz must be positive, got {feedback_rate_hz}")
        period_us = round(US_PER_S / feedback_rate_hz)
        if period_us < step_us or period_us % step_us:
            raise ValueError(
                f"feedback period {US_PER_S / feedback_rate_hz:g} µs is not a whole number of "
                f"{step_us} µs physics steps"
            )
        self.physics = physics
        self._client = c = physics.client
        self._body = body = physics.body
        self.actuators = act = am.ArmActuators(c, body)
        self.feedback_period_us = period_us
        self._arm_joints = act.arm_joints
        links = self._links_by_name()
        self._gripper_link = links["arm_gripper"]
        self._jaw_left, self._jaw_right = act.jaw_joints  # PyBullet: link index == index of its parent joint
        physics.always_colliding_links.update((self._jaw_left, self._jaw_right))
        jaw_dims = pb.getCollisionShapeData(body, self._jaw_left, physicsClientId=c)[0][3]
        self._jaw_half_thickness_m = 0.5 * jaw_dims[1]  # plates are thin along the jaw travel (gripper y)

        self._noise: list[float] = []
        self._noise_i = 0
        self._rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=_RNG_SPAWN_KEY))

        self.package_config = package
        self.package_body: int | None = None
        self._constraint: int | None = None
        self._closing = False
        self._opening = False
        self._contact_half_gap_m = math.inf
        self._grasp_max_force_n = 0.0
        self.grasp_count = 0
        self.release_count = 0
        self.rejected_pwm_count = 0

        self._joint_pwm = [JOINT_NEUTRAL_PWM_US] * N_JOINTS
        self._grip_pwm = am.PWM_GRIP_CLOSED_US if package is not None and package.attached else GRIPPER_START_PWM_US
        self._taus: tuple[float, ...] = (0.0,) * N_JOINTS
        self._dirty = True

        if package is not None:
            self._make_package(package)
        else:
            self._set_jaws(am.jaw_half_gap_from_pwm(self._grip_pwm))
        self._update_grip_intent()

        hal.joints = self
        hal.servo_sinks.append(self.on_servos)
        physics.pre_step_hooks.append(self.pre_step)
        physics.post_step_hooks.append(self.post_step)

        self._pending: JointSample | None = None
        self._next_sample_us = physics.t_us
        self._sample(physics.t_us)  # feedback is there for the FCU's very first tick

    # -- set-up ------------------------------------------------------------------------
    def _links_by_name(self) -> dict[str, int]:
        c, body = self._client, self._body
        out = {}
        for j in range(pb.getNumJoints(body, physicsClientId=c)):
            info = pb.getJointInfo(body, j, physicsClientId=c)
            out[info[12].decode()] = j
        missing = [n for n in am.ARM_LINK_NAMES if n not in out]
        if missing:
            raise ValueError(f"vehicle body has no arm links {missing}")
        return out

    def _set_jaws(self, half_gap_m: float) -> None:
        for j in self.actuators.jaw_joints:
            pb.resetJointState(self._body, j, half_gap_m, 0.0, physicsClientId=self._client)

    def _make_package(self, cfg: PackageConfig) -> None:
        c, body = self._client, self._body
        half = 0.5 * cfg.side_m
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=(half, half, half), physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=(half, half, half), rgbaColor=(0.7, 0.5, 0.3, 1.0),
                                   physicsClientId=c)
        self._contact_half_gap_m = half + self._jaw_half_thickness_m
        if cfg.attached:
            self._set_jaws(self._contact_half_gap_m)
            pos, orn = self._gripper_pose()
        else:
            pos, orn = cfg.pos_enu_m, pb.getQuaternionFromEuler((0.0, 0.0, cfg.yaw_enu_rad))
            self._set_jaws(am.jaw_half_gap_from_pwm(self._grip_pwm))
        # Box inertia from the shape: m s²/6 about every axis, the cube's.
        pkg = pb.createMultiBody(cfg.mass_kg, col, vis, pos, orn, physicsClientId=c)
        pb.changeDynamics(pkg, -1, lateralFriction=cfg.friction, linearDamping=0.0, angularDamping=0.0,
                          physicsClientId=c)
        for link in (self._gripper_link, self._arm_joints[3]):  # palm and link 3 (lumped at the grasp centre)
            pb.setCollisionFilterPair(body, pkg, link, -1, 0, physicsClientId=c)
        jaw_friction = pb.getDynamicsInfo(body, self._jaw_left, physicsClientId=c)[1]
        self._grasp_max_force_n = 2.0 * jaw_friction * cfg.friction * am.JAW_FORCE_N
        self.package_body = pkg
        if cfg.attached:
            self._attach()

    def _gripper_pose(self) -> tuple[Vec3, tuple[float, float, float, float]]:
        """World pose of the gripper link's centre-of-mass frame (here its link frame): ENU m, xyzw."""
        s = pb.getLinkState(self._body, self._gripper_link, computeForwardKinematics=True,
                            physicsClientId=self._client)
        return s[0], s[1]

    # -- grasp -------------------------------------------------------------------------
    def _update_grip_intent(self) -> None:
        target = am.jaw_half_gap_from_pwm(self._grip_pwm)
        self._closing = target < self._contact_half_gap_m - GRIP_SQUEEZE_MARGIN_M
        self._opening = target > self._contact_half_gap_m + GRIP_RELEASE_MARGIN_M

    def _attach(self) -> None:
        """Fix the package to the gripper at their present relative pose."""
        c = self._client
        pkg = self.package_body
        assert pkg is not None and self._constraint is None
        g_pos, g_orn = self._gripper_pose()
        p_pos, p_orn = pb.getBasePositionAndOrientation(pkg, physicsClientId=c)
        inv_pos, inv_orn = pb.invertTransform(g_pos, g_orn)
        rel_pos, rel_orn = pb.multiplyTransforms(inv_pos, inv_orn, p_pos, p_orn)
        cid = pb.createConstraint(self._body, self._gripper_link, pkg, -1, pb.JOINT_FIXED, (0.0, 0.0, 0.0),
                                  rel_pos, (0.0, 0.0, 0.0), rel_orn, (0.0, 0.0, 0.0, 1.0), physicsClientId=c)
        pb.changeConstraint(cid, maxForce=self._grasp_max_force_n, physicsClientId=c)
        self._constraint = cid
        self.grasp_count += 1

    def _release(self) -> None:
        assert self._constraint is not None
        pb.removeConstraint(self._constraint, physicsClientId=self._client)
        self._constraint = None
        self.release_count += 1

    def _jaws_close_on_package(self) -> bool:
        """Both jaws touch the package on faces across the jaw travel (after the last step)."""
        c, body = self._client, self._body
        pts = pb.getContactPoints(body, self.package_body, physicsClientId=c)
        if not pts:
            return False
        left, right = self._jaw_left, self._jaw_right
        touching = [p for p in pts if p[3] in (left, right) and p[8] < JAW_CONTACT_TOL_M]
        if not ({p[3] for p in touching} >= {left, right}):
            return False
        # Normals on the package point towards the jaw: +y of the gripper for the left jaw, −y for the right.
        _, g_orn = self._gripper_pose()
        m = pb.getMatrixFromQuaternion(g_orn)
        y_axis = (m[1], m[4], m[7])
        ok_left = ok_right = False
        for p in touching:
            n = p[7]
            d = n[0] * y_axis[0] + n[1] * y_axis[1] + n[2] * y_axis[2]
            if p[3] == left and d > JAW_NORMAL_MIN_COS:
                ok_left = True
            elif p[3] == right and d < -JAW_NORMAL_MIN_COS:
                ok_right = True
        return ok_left and ok_right

    # -- hooks -------------------------------------------------------------------------
    def on_servos(self, pwm_us: Mapping[int, int]) -> None:
        """Servo sink: latch channels 5..9 from the FCU's full servo map {channel: pulse µs}."""
        jp = self._joint_pwm
        changed = False
        for i, ch in enumerate(JOINT_CHANNELS):
            p = pwm_us.get(ch)
            if p is not None and p != jp[i]:
                if math.isfinite(p):
                    jp[i] = p
                    changed = True
                else:
                    self.rejected_pwm_count += 1
        g = pwm_us.get(GRIPPER_CHANNEL)
        if g is not None and g != self._grip_pwm:
            if math.isfinite(g):
                self._grip_pwm = g
                changed = True
            else:
                self.rejected_pwm_count += 1
        if changed:
            self._dirty = True

    def pre_step(self, physics: QuadPhysics) -> None:
        """Before the physics step: joint torques (every step) and, on a new pulse, jaw targets and release."""
        if self._dirty:
            self._dirty = False
            self._taus = self.actuators.apply_pwm(self._joint_pwm, self._grip_pwm)
            self._update_grip_intent()
            if self._opening and self._constraint is not None:
                self._release()
        else:
            pb.setJointMotorControlArray(self._body, self._arm_joints, pb.TORQUE_CONTROL, forces=self._taus,
                                         physicsClientId=self._client)

    def post_step(self, physics: QuadPhysics) -> None:
        """After the physics step: grasp detection while closing, and the encoder sample when due."""
        if self._closing and self._constraint is None and self.package_body is not None \
                and self._jaws_close_on_package():
            self._attach()
        t = physics.t_us
        if t >= self._next_sample_us:
            self._sample(t)

    # -- encoders ----------------------------------------------------------------------
    def _normals(self) -> list[float]:
        i = self._noise_i
        j = i + _NORMALS_PER_SAMPLE
        if j > len(self._noise):
            self._noise = self._rng.standard_normal(_NORMALS_PER_SAMPLE * _SAMPLES_PER_BLOCK).tolist()
            i, j = 0, _NORMALS_PER_SAMPLE
        self._noise_i = j
        return self._noise[i:j]

    def _sample(self, t_us: int) -> None:
        q, qd, half_gap = self.actuators.read()
        n = self._normals()
        qa, ra = ANGLE_LSB_RAD, RATE_LSB_RAD_S
        sq, sr = ANGLE_NOISE_RAD / qa, RATE_NOISE_RAD_S / ra
        iq, ir = 1.0 / qa, 1.0 / ra
        q_m = (round(q[0] * iq + sq * n[0]) * qa, round(q[1] * iq + sq * n[1]) * qa,
               round(q[2] * iq + sq * n[2]) * qa, round(q[3] * iq + sq * n[3]) * qa)
        qd_m = (round(qd[0] * ir + sr * n[4]) * ra, round(qd[1] * ir + sr * n[5]) * ra,
                round(qd[2] * ir + sr * n[6]) * ra, round(qd[3] * ir + sr * n[7]) * ra)
        gap = max(0.0, round((2.0 * half_gap + JAW_GAP_NOISE_M * n[8]) / JAW_GAP_LSB_M) * JAW_GAP_LSB_M)
        self._pending = JointSample(t_us, q_m, qd_m, gap, self._constraint is not None)
        nxt = self._next_sample_us + self.feedback_period_us
        self._next_sample_us = nxt if nxt > t_us else t_us + self.feedback_period_us

    def read_joints(self, t_us: int) -> JointSample | None:
        """The newest encoder sample taken at or before ``t_us`` (µs) since the previous call, else None."""
        s = self._pending
        if s is None or s.t_us > t_us:
            return None
        self._pending = None
        return s

    # -- observation (tests, benchmarks, scenarios) -------------------------------------
    @property
    def holding(self) -> bool:
        """True while the grasp constraint holds the package to the gripper."""
        return self._constraint is not None

    @property
    def gripper_link(self) -> int:
        """PyBullet link index of ``arm_gripper`` (its frame is the grasp centre, the paper's K)."""
        return self._gripper_link

    @property
    def contact_half_gap_m(self) -> float:
        """Jaw half-gap at which the jaws touch the package's faces, m (inf without a package)."""
        return self._contact_half_gap_m

    @property
    def gripper_pwm_us(self) -> int:
        """Latched gripper pulse, µs."""
        return self._grip_pwm

    @property
    def joint_pwm_us(self) -> tuple[int, ...]:
        """Latched joint pulses θ1..θ4, µs."""
        return tuple(self._joint_pwm)

    def package_pos_enu(self) -> Vec3 | None:
        """True centre of the package in the world ENU frame, m (None without a package)."""
        if self.package_body is None:
            return None
        return pb.getBasePositionAndOrientation(self.package_body, physicsClientId=self._client)[0]
