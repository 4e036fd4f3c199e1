"""Arm-servo manager: state table, closed-loop convergence, trajectories, open-loop profile, interlocks."""

import dataclasses
import itertools
import math

import numpy as np
import pybullet as p
import pytest

from fcu.arm import dynamics as dyn
from fcu.arm.gripper import GripperParams
from fcu.arm.kinematics import arm_to_body, inverse_kinematics
from fcu.arm.servo_manager import (
    ARM_TRANSITIONS,
    ArmCommand,
    ArmCommandKind,
    ArmEvent,
    ArmFault,
    ArmInputs,
    ArmMode,
    ArmParams,
    ArmResult,
    ArmServoManager,
    ArmStatus,
    arm_transition,
    open_loop_torque,
    plan_trajectory,
    prearm_check,
    pwm_to_torque,
    sample_trajectory,
    torque_to_pwm,
)
from fcu.params import ParamRegistry
from sitl import arm_model

M, Ev = ArmMode, ArmEvent
DEG = math.pi / 180.0
TICK_US = 2500  # 400 Hz arm task
PACKAGE_KG = dyn.PAPER_PACKAGE_KG  # the paper's 5.02 N box
# The paper's example reach in this frame: θ1 = 0 and the gripper pointing straight down, holding
# the package 0.35 m ahead of and 0.70 m below the mount (0.45 m below the landing gear).
EXAMPLE_TARGET_M = (0.35, 0.0, 0.70)
EXAMPLE_PSI = math.pi / 2
FINAL_ERR_DEG = 0.2

EXPECTED = {
    M.IDLE: {Ev.REACH: M.MOVING, Ev.STOW: M.IDLE, Ev.AT_TARGET: M.IDLE, Ev.AT_STOW: M.IDLE, Ev.FAULT: M.FAULT,
             Ev.RESET: M.IDLE},
    M.MOVING: {Ev.REACH: M.MOVING, Ev.STOW: M.MOVING, Ev.AT_TARGET: M.HOLDING, Ev.AT_STOW: M.IDLE,
               Ev.FAULT: M.FAULT, Ev.RESET: M.MOVING},
    M.HOLDING: {Ev.REACH: M.MOVING, Ev.STOW: M.MOVING, Ev.AT_TARGET: M.HOLDING, Ev.AT_STOW: M.HOLDING,
                Ev.FAULT: M.FAULT, Ev.RESET: M.HOLDING},
    M.FAULT: {Ev.REACH: M.FAULT, Ev.STOW: M.FAULT, Ev.AT_TARGET: M.FAULT, Ev.AT_STOW: M.FAULT, Ev.FAULT: M.FAULT,
              Ev.RESET: M.MOVING},
}  # fmt: skip
PAIRS = list(itertools.product(ArmMode, ArmEvent))

REACH = ArmCommand(ArmCommandKind.REACH_POINT, target_arm_m=EXAMPLE_TARGET_M, psi_rad=EXAMPLE_PSI, elbow=1)
STOW = ArmCommand(ArmCommandKind.STOW)
RESET = ArmCommand(ArmCommandKind.RESET)


def hover_inputs(t_us, q, qd, **kw):
    return ArmInputs(t_us, tuple(q), tuple(qd), payload_kg=kw.pop("payload_kg", PACKAGE_KG), hovering=True, **kw)


class PerfectServos:
    """Toy plant for the state machine: the joints follow the manager's reference exactly."""

    def __init__(self, params, q0=None):
        self.mgr = ArmServoManager(params, 0, q0 if q0 is not None else params.stow_rad())
        self.t_us = 0
        self.log = []

    def tick(self, command=None, jam=None, **kw):
        q, qd, _ = sample_trajectory(self.mgr.state.traj, self.t_us)
        if jam is not None:
            q, qd = jam, (0.0,) * 4
        inputs = dataclasses.replace(hover_inputs(self.t_us, q, qd), **kw)
        out = self.mgr.update(inputs, command)
        self.log.append(out)
        self.t_us += TICK_US
        return out

    def run(self, seconds, **kw):
        out = None
        for _ in range(round(seconds * 1e6 / TICK_US)):
            out = self.tick(**kw)
        return out

    def completed(self):
        return [c for out in self.log for c in out.completed]


# -- state table ----------------------------------------------------------------------------------------
def test_table_is_total():
    assert set(ARM_TRANSITIONS) == set(PAIRS)


@pytest.mark.parametrize(("mode", "event"), PAIRS, ids=lambda x: x.name)
def test_table_entry(mode, event):
    assert arm_transition(mode, event) is EXPECTED[mode][event]


def test_fault_is_entered_from_anywhere_and_left_only_by_reset():
    for mode in ArmMode:
        assert arm_transition(mode, Ev.FAULT) is M.FAULT
    assert {arm_transition(M.FAULT, e) for e in ArmEvent if e is not Ev.RESET} == {M.FAULT}


# -- closed loop on the dynamics model itself --------------------------------------------------------
def _simulate_on_model(params, seconds, command, payload=PACKAGE_KG, substeps=5):
    """Integrate M q̈ = τ − C q̇ − G (RK4, 2 kHz) with τ decoded from the manager's PWM at 400 Hz."""
    model = params.inertia()
    q = np.array(params.stow_rad())
    qd = np.zeros(4)
    mgr = ArmServoManager(params, 0, tuple(q))
    h = TICK_US / 1e6 / substeps
    tau_max = params.tau_max()

    def f(x, tau):
        qq, vv = x[:4], x[4:]
        qdd = dyn.forward_dynamics(tuple(qq[1:]), tuple(vv[1:]), tuple(tau[1:]), payload, model)
        return np.array([*vv, tau[0] / dyn.yaw_inertia(tuple(qq), model, payload), *qdd])

    outs = []
    for k in range(round(seconds * 1e6 / TICK_US)):
        out = mgr.update(hover_inputs(k * TICK_US, q, qd, payload_kg=payload), command if k == 0 else None)
        outs.append(out)
        tau = [pwm_to_torque(out.servo.pwm_us[i], tau_max[i]) for i in range(4)]
        x = np.array([*q, *qd])
        for _ in range(substeps):
            k1 = f(x, tau)
            k2 = f(x + 0.5 * h * k1, tau)
            k3 = f(x + 0.5 * h * k2, tau)
            k4 = f(x + h * k3, tau)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        q, qd = x[:4], x[4:]
    return mgr, outs, q


@pytest.mark.parametrize("ctrl", [0, 1], ids=["pd_gravity", "computed_torque"])
def test_closed_loop_reaches_the_example_target_on_the_model(ctrl):
    params = dataclasses.replace(ArmParams(), ctrl=ctrl)
    goal = inverse_kinematics(EXAMPLE_TARGET_M, EXAMPLE_PSI, params.geometry(), params.limits(), elbow=1)
    mgr, outs, q = _simulate_on_model(params, 6.0, REACH)
    assert outs[0].reply.result is ArmResult.IN_PROGRESS
    duration = mgr.state.traj.duration_s
    assert 1.0 < duration < 5.0
    final_err_deg = max(abs(a - b) for a, b in zip(q, goal, strict=True)) / DEG
    assert final_err_deg < FINAL_ERR_DEG
    assert mgr.state.mode is M.HOLDING
    done = [c for out in outs for c in out.completed]
    assert done == [(REACH, ArmResult.ACCEPTED)]
    assert not any(any(out.servo.saturated) for out in outs)
    worst_track_deg = max(max(abs(a - b) for a, b in zip(o.status.q_ref_rad, o.status.q_rad, strict=True))
                          for o in outs) / DEG  # fmt: skip
    assert worst_track_deg < (1.0 if ctrl == 1 else 3.0)


def test_closed_loop_on_the_pybullet_arm_through_pwm_only(tmp_path):
    """The SITL's URDF arm (3-D, with θ1 turning) driven only by the PWM it receives."""
    params = ArmParams()
    target = (0.35, 0.2, 0.70)
    goal = inverse_kinematics(target, EXAMPLE_PSI, params.geometry(), params.limits(), elbow=1)
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(arm_model.standalone_arm_urdf(PACKAGE_KG))
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(urdf), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        p.setGravity(0, 0, -dyn.STANDARD_GRAVITY_M_S2, physicsClientId=cid)
        phys_hz, ctrl_div = 2000, 5
        p.setTimeStep(1.0 / phys_hz, physicsClientId=cid)
        act = arm_model.ArmActuators(cid, body)
        for j, v in zip(act.arm_joints, params.stow_rad(), strict=True):
            p.resetJointState(body, j, v, physicsClientId=cid)
        mgr = ArmServoManager(params, 0, params.stow_rad())
        cmd = ArmCommand(ArmCommandKind.REACH_POINT, target_arm_m=target, psi_rad=EXAMPLE_PSI, elbow=1)
        out = None
        for k in range(phys_hz * 6):
            if k % ctrl_div == 0:
                q, qd, _ = act.read()
                out = mgr.update(hover_inputs(k * 1_000_000 // phys_hz, q, qd), cmd if k == 0 else None)
            act.apply_pwm(out.servo.pwm_us, 1900)
            p.stepSimulation(physicsClientId=cid)
        q, _, _ = act.read()
        tip_world = p.getLinkState(body, act.arm_joints[3] + 1, physicsClientId=cid)[4]
    finally:
        p.disconnect(cid)
    assert max(abs(a - b) for a, b in zip(q, goal, strict=True)) / DEG < FINAL_ERR_DEG
    assert mgr.state.mode is M.HOLDING
    # frame A is FRD at the mount; the standalone world is z-up: (x, y, z)_A = (x, −y, −z)_world
    assert (tip_world[0], -tip_world[1], -tip_world[2]) == pytest.approx(target, abs=3e-3)


# -- trajectories ---------------------------------------------------------------------------------------
def test_trajectory_respects_rate_and_acceleration_limits_and_ends_at_rest():
    vmax, amax = 60 * DEG, 120 * DEG
    q0, goal = (0.0, 0.1, 2.9, -0.4), (1.0, 0.35, 1.4, -0.2)
    traj = plan_trajectory(1_000_000, q0, (0.0,) * 4, (0.0,) * 4, goal, vmax, amax)
    ts = np.linspace(0, traj.duration_s, 400)
    samples = [sample_trajectory(traj, 1_000_000 + round(t * 1e6)) for t in ts]
    assert max(abs(v) for s in samples for v in s[1]) <= vmax * (1 + 1e-6)
    assert max(abs(a) for s in samples for a in s[2]) <= amax * (1 + 1e-6)
    # the limiting joint (θ3, 1.5 rad) uses its rate limit: the move is no longer than it must be
    assert max(abs(v) for s in samples for v in s[1]) > 0.95 * vmax
    assert sample_trajectory(traj, 0)[0] == pytest.approx(q0)  # before the start: hold the start
    end = sample_trajectory(traj, 1_000_000 + round(traj.duration_s * 1e6) + 1)
    assert end == (goal, (0.0,) * 4, (0.0,) * 4)


def test_retargeting_mid_move_keeps_position_rate_and_acceleration_continuous():
    vmax, amax = 60 * DEG, 120 * DEG
    first = plan_trajectory(0, (0.0,) * 4, (0.0,) * 4, (0.0,) * 4, (0.5, 1.0, -0.5, 0.2), vmax, amax)
    t_switch = 700_000
    ref = sample_trajectory(first, t_switch)
    second = plan_trajectory(t_switch, *ref, (-0.3, 0.2, 0.4, 0.0), vmax, amax)
    ref2 = sample_trajectory(second, t_switch)
    for a, b in zip(ref, ref2, strict=True):
        assert b == pytest.approx(a, abs=1e-12)
    ts = np.linspace(0, second.duration_s, 400)
    assert all(
        abs(v) <= vmax * (1 + 1e-6) and abs(a) <= amax * (1 + 1e-6)
        for t in ts
        for v, a in zip(*sample_trajectory(second, t_switch + round(t * 1e6))[1:], strict=True)
    )


# -- the paper's open-loop profile --------------------------------------------------------------------
def test_open_loop_torque_profile_shape():
    tau_f, tc, rise = -7.0, 5.0, 20.0
    ts = np.linspace(0.0, rise, 201)
    up = [open_loop_torque(t, tau_f, tc, rise) for t in ts]
    assert up[0] == 0.0
    assert open_loop_torque(tc, tau_f, tc, rise) == pytest.approx(tau_f * (1 - math.exp(-1)))
    assert all(abs(b) >= abs(a) for a, b in itertools.pairwise(up))  # rises monotonically towards τ_final
    assert abs(up[-1]) == pytest.approx(abs(tau_f) * (1 - math.exp(-rise / tc)))
    for s in (0.5, 3.0, 11.0, 19.5):  # then the same series reversed
        assert open_loop_torque(rise + s, tau_f, tc, rise) == pytest.approx(open_loop_torque(rise - s, tau_f, tc, rise))
    assert open_loop_torque(2 * rise, tau_f, tc, rise) == 0.0
    assert open_loop_torque(2 * rise + 1.0, tau_f, tc, rise) == 0.0
    assert open_loop_torque(-1.0, tau_f, tc, rise) == 0.0


def test_open_loop_mode_outputs_the_profile_of_the_goal_gravity_torque():
    params = dataclasses.replace(ArmParams(), ctrl=2, ol_time=2.0, ol_tc=0.5)
    plant = PerfectServos(params)
    plant.tick(command=REACH)
    goal = plant.mgr.state.traj.goal_rad
    tau_final = dyn.gravity_vector(goal[1:], params.inertia(), PACKAGE_KG)
    tmax = params.tau_max()
    for t_s in (0.25, 1.0, 1.9, 2.5, 3.5):
        while plant.t_us < round(t_s * 1e6):
            out = plant.tick()
        t_ol = out.status.t_us / 1e6
        for i in range(3):
            expect = open_loop_torque(t_ol, tau_final[i], params.ol_tc, params.ol_time)
            assert pwm_to_torque(out.servo.pwm_us[i + 1], tmax[i + 1]) == pytest.approx(expect, abs=tmax[i + 1] / 700)
    plant.run(4.0)  # series over: the command completes and the arm returns to stow closed-loop
    assert plant.completed()[0] == (REACH, ArmResult.ACCEPTED)
    assert plant.mgr.state.mode is M.IDLE


# -- interlocks and commands ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("flags", "why"),
    [
        ({"hovering": False}, "not hovering"),
        ({"taking_off": True}, "taking off"),
        ({"landing": True}, "landing"),
        ({"horiz_speed_m_s": 1.5}, "horizontal speed"),
    ],
)
def test_reaching_is_allowed_only_in_hover(flags, why):
    plant = PerfectServos(ArmParams())
    plant.run(0.1)
    out = plant.tick(command=REACH, **flags)
    assert out.reply.result is ArmResult.TEMPORARILY_REJECTED
    assert why in out.reply.reason
    assert plant.mgr.state.goal_is_stow


@pytest.mark.parametrize("flags", [{"horiz_speed_m_s": 2.0}, {"landing": True}, {"hovering": False}])
def test_leaving_hover_while_reaching_stows_the_arm(flags):
    plant = PerfectServos(ArmParams())
    plant.tick(command=REACH)
    plant.run(1.0)
    assert plant.mgr.state.mode is M.MOVING and not plant.mgr.state.goal_is_stow
    out = plant.tick(**flags)
    assert out.completed == ((REACH, ArmResult.CANCELLED),)
    assert plant.mgr.state.goal_is_stow and plant.mgr.state.mode is M.MOVING
    out = plant.run(5.0, **flags)
    assert out.status.mode is M.IDLE and out.status.stowed


def test_holding_arm_stows_when_speed_exceeds_the_limit():
    plant = PerfectServos(ArmParams())
    plant.tick(command=REACH)
    plant.run(5.0)
    assert plant.mgr.state.mode is M.HOLDING
    assert not prearm_check(plant.log[-1].status)[0]  # deployed: no arming, take-off or landing
    plant.tick(horiz_speed_m_s=3.0)
    assert plant.mgr.state.mode is M.MOVING and plant.mgr.state.goal_is_stow
    out = plant.run(5.0, horiz_speed_m_s=3.0)
    assert out.status.mode is M.IDLE
    assert prearm_check(out.status) == (True, "")


def test_arming_needs_the_arm_stowed():
    params = ArmParams()
    plant = PerfectServos(params, q0=(0.0, 1.2, 0.3, 0.0))  # powered up out of stow
    out = plant.tick()
    assert out.status.mode is M.MOVING and plant.mgr.state.goal_is_stow
    assert prearm_check(out.status) == (False, "arm not stowed")
    out = plant.run(5.0)
    assert out.status.mode is M.IDLE and prearm_check(out.status) == (True, "")


def test_stow_command_from_holding_completes_when_stowed():
    plant = PerfectServos(ArmParams())
    plant.tick(command=REACH)
    plant.run(5.0)
    out = plant.tick(command=STOW)
    assert out.reply.result is ArmResult.IN_PROGRESS
    plant.run(5.0)
    assert plant.completed() == [(REACH, ArmResult.ACCEPTED), (STOW, ArmResult.ACCEPTED)]
    assert plant.tick(command=STOW).reply.result is ArmResult.ACCEPTED  # already stowed


def test_a_new_target_cancels_the_move_in_progress():
    plant = PerfectServos(ArmParams())
    plant.tick(command=REACH)
    plant.run(0.5)
    other = ArmCommand(ArmCommandKind.REACH_JOINTS, q_target_rad=(0.3, 1.0, 0.5, 0.0))
    out = plant.tick(command=other)
    assert out.reply.result is ArmResult.IN_PROGRESS
    assert out.completed == ((REACH, ArmResult.CANCELLED),)
    plant.run(5.0)
    assert plant.completed()[-1] == (other, ArmResult.ACCEPTED)
    assert plant.log[-1].status.q_rad == pytest.approx((0.3, 1.0, 0.5, 0.0))


def test_unreachable_targets_fail_with_the_reason():
    plant = PerfectServos(ArmParams())
    out = plant.tick(command=ArmCommand(ArmCommandKind.REACH_POINT, target_arm_m=(1.5, 0.0, 0.5)))
    assert out.reply.result is ArmResult.FAILED and "reaches" in out.reply.reason
    out = plant.tick(command=ArmCommand(ArmCommandKind.REACH_JOINTS, q_target_rad=(0.0, -0.5, 0.0, 0.0)))
    assert out.reply.result is ArmResult.FAILED and "joint 2" in out.reply.reason
    assert plant.mgr.state.goal_is_stow


# -- faults ------------------------------------------------------------------------------------------------
def test_jammed_joint_faults_after_the_fault_time_and_goes_limp():
    params = ArmParams()
    plant = PerfectServos(params)
    stow = params.stow_rad()
    plant.tick(command=REACH, jam=stow)
    t_faulted = None
    for _ in range(round(3.0 * 1e6 / TICK_US)):
        out = plant.tick(jam=stow)
        if out.status.mode is M.FAULT:
            t_faulted = out.status.t_us
            break
    assert t_faulted is not None
    ref = plant.log[-2].status.q_ref_rad
    assert max(abs(a - b) for a, b in zip(ref, stow, strict=True)) > params.flt_err * DEG
    assert out.status.fault is ArmFault.TRACKING
    assert out.completed == ((REACH, ArmResult.FAILED),)
    assert out.servo.pwm_us == (1500,) * 4 and out.servo.tau_nm == (0.0,) * 4
    # the fault timer ran for ARM_FLT_TIME: the error first exceeded ARM_FLT_ERR at least that long before
    first_over = next(
        o.status.t_us
        for o in plant.log
        if max(abs(a - b) for a, b in zip(o.status.q_ref_rad, stow, strict=True)) > params.flt_err * DEG
    )
    assert t_faulted - first_over >= round(params.flt_time * 1e6)
    assert plant.tick(command=REACH, jam=stow).reply.result is ArmResult.DENIED
    assert prearm_check(plant.log[-1].status)[0] is False
    out = plant.tick(command=RESET)
    assert out.reply.result is ArmResult.ACCEPTED and out.status.mode is M.MOVING
    assert plant.run(5.0).status.mode is M.IDLE


def test_non_finite_input_faults_and_nothing_non_finite_crosses_the_seam():
    plant = PerfectServos(ArmParams())
    plant.run(0.1)
    out = plant.tick(jam=(0.0, math.nan, 0.0, 0.0))
    assert out.status.mode is M.FAULT and out.status.fault is ArmFault.NONFINITE_INPUT
    assert out.servo.pwm_us == (1500,) * 4
    for f in dataclasses.fields(ArmStatus):
        value = getattr(out.status, f.name)
        flat = value if isinstance(value, tuple) else (value,)
        assert all(math.isfinite(v) for v in flat if isinstance(v, float)), f.name
    assert plant.tick(command=RESET, jam=(math.inf,) * 4).reply.result is ArmResult.TEMPORARILY_REJECTED
    assert plant.tick(command=RESET).reply.result is ArmResult.ACCEPTED


def test_disabled_arm_denies_commands_is_limp_and_does_not_block_arming():
    params = dataclasses.replace(ArmParams(), enable=0)
    plant = PerfectServos(params, q0=(0.0, 1.0, 0.0, 0.0))
    out = plant.tick(command=REACH)
    assert out.reply.result is ArmResult.DENIED
    assert out.servo.pwm_us == (1500,) * 4
    assert prearm_check(out.status) == (True, "")


# -- outputs ---------------------------------------------------------------------------------------------
def test_status_message_carries_state_com_and_planned_acceleration():
    params = ArmParams()
    plant = PerfectServos(params)
    plant.tick(command=REACH)
    out = plant.run(0.5)
    s = out.status
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.mode = M.IDLE
    com_arm, _ = dyn.com_and_mass(s.q_rad, PACKAGE_KG, params.inertia())
    assert s.com_frd_m == pytest.approx(arm_to_body(com_arm, params.geometry()))
    assert s.mass_kg == pytest.approx(1.92 + PACKAGE_KG)
    assert max(abs(a) for a in s.qdd_ref_rad_s2) > 0.0
    plant.run(5.0)
    s = plant.log[-1].status
    assert s.mode is M.HOLDING
    assert s.force_frd_n == pytest.approx((0.0, 0.0, s.mass_kg * dyn.STANDARD_GRAVITY_M_S2))


def test_pwm_mapping_endpoints_and_saturation():
    assert torque_to_pwm(0.0, 10.0) == (1500, False)
    assert torque_to_pwm(10.0, 10.0) == (1900, False)
    assert torque_to_pwm(-10.0, 10.0) == (1100, False)
    assert torque_to_pwm(25.0, 10.0) == (1900, True)
    assert torque_to_pwm(-25.0, 10.0) == (1100, True)
    assert pwm_to_torque(1700, 10.0) == pytest.approx(5.0)
    assert pwm_to_torque(2100, 10.0) == pytest.approx(10.0)


def test_parameters_register_with_unique_short_names():
    reg = ParamRegistry()
    reg.add_group(ArmParams(), "Arm")
    reg.add_group(GripperParams(), "Gripper")
    names = reg.names()
    assert len(names) == len(set(names))
    assert all(len(n) <= 16 for n in names)
    for n in ("ARM_L1", "ARM_L2", "ARM_L3", "ARM_M1", "ARM_KP", "ARM_KD", "ARM_VEL_MAX", "ARM_ACC_MAX", "ARM_J2_MIN"):
        assert n in reg
    assert all(reg.meta(n).units or reg.meta(n).values or n == "ARM_ENABLE" for n in names if n.startswith("ARM_"))
