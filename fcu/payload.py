"""The payload: the manipulator (three-link arm) and its gripper, and what they do to the flight.

This module integrates the arm-servo manager (:mod:`fcu.arm.servo_manager`) and the
gripper (:mod:`fcu.arm.gripper`) into the vehicle. "Arm" in this code base means arming
the motors; the robotic arm is the *manipulator* (``manip_*``). The parameters keep their
ARM_* names (a name once used is never reused for something else).

Per tick it reads the joint encoders, runs the manager with the flight phase, and gives
the flight controller the manipulator's wrench as feed-forward (its moment about the body
origin to the rate loop, its reaction force beyond its weight to the thrust vector) and
the package mass from the moment the gripper holds it. Commands (reach, stow, grab,
release) are queued and answered with results that become final only when the hardware
confirms.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import NamedTuple

from fcu.arm.gripper import MOVING_STATES, GripFeedback, Gripper, GripperParams, GripResult, GripState
from fcu.arm.servo_manager import (
    ArmCommand,
    ArmCommandKind,
    ArmInputs,
    ArmMode,
    ArmOutput,
    ArmParams,
    ArmResult,
    ArmServoManager,
    prearm_check,
)
from fcu.control.position import GRAVITY_M_S2
from fcu.geometry import quat_rotate, quat_rotate_inv
from fcu.hal import SERVO_ARM_J1, SERVO_GRIPPER
from fcu.messages import JointSample, Vec3, VehicleState
from fcu.status import SEV_INFO

MANIP_FEEDBACK_TIMEOUT_US = 1_000_000  # servo feedback older than this: the arm is unknown
GRIP_OPEN_GAP_M = 0.10  # jaw opening above which the jaws count as open (jaw-switch feedback)
ZERO3 = (0.0, 0.0, 0.0)


class FlightPhase(NamedTuple):
    """What the manipulator's interlocks need to know of the flight."""

    hovering: bool
    taking_off: bool
    landing: bool


class PayloadOutput(NamedTuple):
    """Feed-forward for the flight controller: torque (N·m, FRD) and force (N, NED)."""

    torque_ff_frd_nm: Vec3
    force_ned_n: Vec3


NO_FEEDFORWARD = PayloadOutput(ZERO3, ZERO3)


class Payload:
    """Manipulator + gripper. ``write_servos`` is the HAL's servo output (channel → µs)."""

    def __init__(self, manip_params: ArmParams, grip_params: GripperParams,
                 write_servos: Callable[[Mapping[int, int]], None], statustext: Callable[..., None]) -> None:
        self.manip_params = manip_params
        self.grip_params = grip_params
        self._write_servos = write_servos
        self._statustext = statustext
        self.manip: ArmServoManager | None = None  # starts when the first servo feedback arrives
        self.manip_out: ArmOutput | None = None
        self.joints: JointSample | None = None
        self._manip_cmd: ArmCommand | None = None
        self.manip_replies: list[tuple[ArmCommand, ArmResult]] = []
        self.last_manip_result: ArmResult | None = None  # the latest answer or completion of a manipulator command
        self.gripper = Gripper(grip_params, 0)
        self._boot_checked = False  # the first jaw feedback has been looked at
        self.mass_kg = 0.0
        self.feedforward_enabled = True  # the benchmark compares with and without the coupling feed-forward
        self.nonfinite_inputs = 0

    # ---------------------------------------------------------------- state
    @property
    def manip_stowed(self) -> bool:
        """Folded, or not fitted (ARM_ENABLE 0)."""
        return not self.manip_params.enable or (self.manip_out is not None and self.manip_out.status.stowed)

    @property
    def manip_clear(self) -> bool:
        """Nothing of the manipulator holds the vehicle back: stowed, not fitted, or beyond help (FAULT,
        or no feedback): a faulted arm hangs limp, and a vehicle that waited for it to fold would
        never come home."""
        if self.manip_stowed:
            return True
        out = self.manip_out
        return out is None or out.status.mode == ArmMode.FAULT

    @property
    def manip_moving(self) -> bool:
        if not self.manip_params.enable:
            return False  # nothing fitted: a queued command will never run
        return (self._manip_cmd is not None or
                (self.manip_out is not None and self.manip_out.status.mode == ArmMode.MOVING))

    @property
    def busy(self) -> bool:
        """A gripper or manipulator action is under way (a mission waits before moving off)."""
        return self.gripper.state in MOVING_STATES or self.manip_moving

    def interlock(self, what: str) -> tuple[bool, str]:
        """Arming, take-off and landing need the manipulator present, healthy and stowed."""
        if not self.manip_params.enable:
            return True, ""
        if self.manip_out is None:
            return False, f"{what}: arm enabled but no servo feedback (ARM_ENABLE = 0 if not fitted)"
        ok, reason = prearm_check(self.manip_out.status)
        return (True, "") if ok else (False, f"{what}: {reason}")

    # ---------------------------------------------------------------- commands
    def manip_reach(self, target_arm_m: Vec3, psi_rad: float = math.pi / 2, elbow: int = 1) -> None:
        """Move the gripper to a point of the arm frame A (FRD-aligned at the mount, m); only while hovering."""
        self._manip_cmd = ArmCommand(ArmCommandKind.REACH_POINT, target_arm_m, psi_rad, elbow)
        self.last_manip_result = None

    def manip_joints(self, q_rad: tuple[float, float, float, float]) -> None:
        """Move the manipulator to joint angles θ1..θ4 (rad)."""
        self._manip_cmd = ArmCommand(ArmCommandKind.REACH_JOINTS, q_target_rad=q_rad)
        self.last_manip_result = None

    def manip_stow(self) -> None:
        self._manip_cmd = ArmCommand(ArmCommandKind.STOW)
        self.last_manip_result = None

    def grip(self, now_us: int, grab: bool) -> GripResult:
        """DO_GRIPPER: grab (True) or release; the result is final only once the gripper confirms."""
        return self.gripper.grab(now_us) if grab else self.gripper.release(now_us)

    def take_manip_replies(self) -> list[tuple[ArmCommand, ArmResult]]:
        out, self.manip_replies = self.manip_replies, []
        return out

    # ---------------------------------------------------------------- tasks
    def update_manip(self, now: int, joints: JointSample | None, est: VehicleState, phase: FlightPhase
                     ) -> PayloadOutput:
        """Arm-servo manager task (100 Hz): joint control, interlocks, coupling feed-forward."""
        if joints is not None:
            if all(math.isfinite(v) for v in (*joints.q_rad, *joints.qd_rad_s)):
                self.joints = joints
            else:
                self.nonfinite_inputs += 1
        if not self.manip_params.enable:
            self.manip_out = None
            return NO_FEEDFORWARD
        j = self.joints
        if j is None or now - j.t_us > MANIP_FEEDBACK_TIMEOUT_US:
            if self.manip_out is not None:
                self._statustext("Arm: servo feedback lost")
            self.manip_out = None  # nothing is known of the arm: arming and take-off are refused
            return NO_FEEDFORWARD
        if self.manip is None:
            self.manip = ArmServoManager(self.manip_params, now, j.q_rad)
        cmd, self._manip_cmd = self._manip_cmd, None
        # Apparent gravity in the arm frame A (FRD-aligned): g − a of the vehicle, rotated into the body.
        a = est.accel_ned_m_s2
        g_body = quat_rotate_inv(est.att_q, (-a[0], -a[1], GRAVITY_M_S2 - a[2]))
        speed = math.hypot(est.vel_ned_m_s[0], est.vel_ned_m_s[1])
        inputs = ArmInputs(now, j.q_rad, j.qd_rad_s, self.mass_kg, g_body, phase.hovering, phase.taking_off,
                           phase.landing, speed)
        out = self.manip.update(inputs, cmd)
        self.manip_out = out
        if out.reply is not None and cmd is not None:
            self.manip_replies.append((cmd, out.reply.result))
            self.last_manip_result = out.reply.result
            if out.reply.reason:
                self._statustext(f"Arm: {out.reply.reason}")
        self.manip_replies.extend(out.completed)
        if out.completed:
            self.last_manip_result = out.completed[-1][1]
        pwm = out.servo.pwm_us
        self._write_servos({SERVO_ARM_J1: pwm[0], SERVO_ARM_J1 + 1: pwm[1], SERVO_ARM_J1 + 2: pwm[2],
                            SERVO_ARM_J1 + 3: pwm[3]})
        if not self.feedforward_enabled:
            return NO_FEEDFORWARD
        st = out.status
        m = st.moment_frd_nm
        # Reaction force beyond the arm's and package's weight (already in the mass the
        # thrust loop uses), rotated into NED, for the thrust vector.
        f, g, ma = st.force_frd_n, g_body, st.mass_kg
        dyn_frd = (f[0] - ma * g[0], f[1] - ma * g[1], f[2] - ma * g[2])
        return PayloadOutput((-m[0], -m[1], -m[2]), quat_rotate(est.att_q, dyn_frd))

    def update_gripper(self, now: int) -> float | None:
        """Gripper task (50 Hz); returns the new payload mass (kg) when it changed, else None."""
        if not self.grip_params.enable and self.mass_kg == 0.0 and self.gripper.state == GripState.IDLE:
            return None  # no gripper fitted: nothing to drive (its output stays at the boot value)
        j = self.joints
        fb = None
        if j is not None and self.grip_params.fb_type == 1:
            fb = GripFeedback(holding=j.jaw_holding, open=j.jaw_gap_m > GRIP_OPEN_GAP_M)
        if fb is not None and fb.holding and not self._boot_checked and self.gripper.state == GripState.IDLE:
            # A package already between the jaws at power-on (the jaw switch says so): take it as
            # held, through the normal grab (GRABBING, then GRABBED once the switch confirms).
            self._statustext("Gripper: package held at boot", SEV_INFO)
            self.gripper.grab(now)
        if fb is not None:
            self._boot_checked = True
        before = self.gripper.state
        st = self.gripper.update(now, fb)
        if st.state != before:
            # As ArduPilot's AP_Gripper tells every ground station, whoever commanded it.
            if st.state == GripState.GRABBED:
                self._statustext("Gripper Grabbed", SEV_INFO)
            elif st.state == GripState.RELEASED:
                self._statustext("Gripper Released", SEV_INFO)
            elif before in MOVING_STATES and st.state == GripState.IDLE:
                self._statustext("Gripper: no confirmation, gave up")
        self._write_servos({SERVO_GRIPPER: st.pwm_us})
        held = self.manip_params.pkg_mass if st.holding else 0.0
        if held != self.mass_kg:
            self.mass_kg = held
            return held
        return None
