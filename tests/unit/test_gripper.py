"""Gripper: the transition table (every state × every event), the servo back end, deferred results."""

import dataclasses
import itertools

import pytest

from fcu.arm.gripper import (
    GRIP_TRANSITIONS,
    GripCommand,
    GripEvent,
    GripFeedback,
    Gripper,
    GripperParams,
    GripperState,
    GripResult,
    GripState,
    command_from_mav_action,
    grip_transition,
    gripper_step,
    servo_pwm,
)
from fcu.params import ParamRegistry

S, E = GripState, GripEvent
US = 1_000_000

# The expected table, written out independently of the implementation.
EXPECTED = {
    S.IDLE: {E.GRAB: S.GRABBING, E.RELEASE: S.RELEASING, E.CONFIRM: S.IDLE, E.TIMEOUT: S.IDLE},
    S.GRABBING: {E.GRAB: S.GRABBING, E.RELEASE: S.RELEASING, E.CONFIRM: S.GRABBED, E.TIMEOUT: S.IDLE},
    S.GRABBED: {E.GRAB: S.GRABBED, E.RELEASE: S.RELEASING, E.CONFIRM: S.GRABBED, E.TIMEOUT: S.GRABBED},
    S.RELEASING: {E.GRAB: S.GRABBING, E.RELEASE: S.RELEASING, E.CONFIRM: S.RELEASED, E.TIMEOUT: S.IDLE},
    S.RELEASED: {E.GRAB: S.GRABBING, E.RELEASE: S.RELEASED, E.CONFIRM: S.RELEASED, E.TIMEOUT: S.RELEASED},
}
PAIRS = list(itertools.product(GripState, GripEvent))


def timer_params(**kw) -> GripperParams:
    return dataclasses.replace(GripperParams(), fb_type=0, **kw)


def switch_params(**kw) -> GripperParams:
    return dataclasses.replace(GripperParams(), fb_type=1, **kw)


def test_table_is_total():
    assert set(GRIP_TRANSITIONS) == set(PAIRS)


@pytest.mark.parametrize(("state", "event"), PAIRS, ids=lambda x: x.name if hasattr(x, "name") else str(x))
def test_table_entry(state, event):
    assert grip_transition(state, event) is EXPECTED[state][event]


@pytest.mark.parametrize(("state", "event"), PAIRS, ids=lambda x: x.name if hasattr(x, "name") else str(x))
def test_step_realises_every_table_entry(state, event):
    """Drive each (state, event) through gripper_step itself, with the event raised the way it is in use."""
    t0 = 10 * US
    if event is E.TIMEOUT:
        params = switch_params()
        t = t0 + round(params.timeout_s * US)
        fb = GripFeedback(holding=False, open=False)  # nothing confirms
        cmd = None
    elif event is E.CONFIRM:
        params = switch_params()
        t = t0 + 1
        fb = GripFeedback(holding=True, open=True)  # whichever move is under way is confirmed
        cmd = None
    else:
        params = timer_params()
        t = t0 + 1
        fb = None
        cmd = GripCommand.GRAB if event is E.GRAB else GripCommand.RELEASE
    pending = {S.GRABBING: GripCommand.GRAB, S.RELEASING: GripCommand.RELEASE}.get(state)
    st, out = gripper_step(GripperState(state, t0, pending), t, params, cmd, fb)
    assert st.state is EXPECTED[state][event]
    assert out.state is st.state
    assert out.pwm_us == servo_pwm(st.state, params)
    if cmd is not None:
        goal = S.GRABBED if cmd is GripCommand.GRAB else S.RELEASED
        assert out.result is (GripResult.ACCEPTED if st.state is goal else GripResult.IN_PROGRESS)
    if event in (E.CONFIRM, E.TIMEOUT) and pending is not None:
        expect = GripResult.ACCEPTED if event is E.CONFIRM else GripResult.FAILED
        assert out.completed == ((pending, expect),)


def test_pwm_per_state():
    p = GripperParams()
    assert [servo_pwm(s, p) for s in GripState] == [1500, 1900, 1900, 1100, 1100]
    off = dataclasses.replace(p, enable=0)
    assert {servo_pwm(s, off) for s in GripState} == {1500}


def test_grab_is_acknowledged_only_when_confirmed_by_the_timer():
    g = Gripper(timer_params(act_time_s=1.0), t_us=0)
    assert g.pwm_us() == 1500  # neutral at boot, as AP_Gripper_Servo
    assert g.grab(1_000_000) is GripResult.IN_PROGRESS
    assert g.pwm_us() == 1900
    assert g.update(1_999_999).state is S.GRABBING
    assert g.take_completed() == []
    status = g.update(2_000_000)
    assert status.state is S.GRABBED and status.holding
    assert g.take_completed() == [(GripCommand.GRAB, GripResult.ACCEPTED)]
    g.update(3_000_000)
    assert g.take_completed() == []  # once only
    assert g.grab(3_000_001) is GripResult.ACCEPTED  # already grabbed


def test_release_confirmed_by_the_jaw_switch_before_any_timeout():
    g = Gripper(switch_params(timeout_s=3.0))
    g.grab(0)
    g.update(100_000, GripFeedback(holding=True, open=False))
    assert g.state is S.GRABBED
    g.take_completed()
    assert g.release(200_000) is GripResult.IN_PROGRESS
    assert g.update(300_000, GripFeedback(holding=False, open=False)).state is S.RELEASING
    status = g.update(400_000, GripFeedback(holding=False, open=True))
    assert status.state is S.RELEASED and not status.holding and status.pwm_us == 1100
    assert g.take_completed() == [(GripCommand.RELEASE, GripResult.ACCEPTED)]


def test_grab_that_never_closes_on_an_object_fails_after_the_timeout():
    g = Gripper(switch_params(timeout_s=2.0))
    g.grab(0)
    empty = GripFeedback(holding=False, open=False)
    assert g.update(1_999_999, empty).state is S.GRABBING
    status = g.update(2_000_000, empty)
    assert status.state is S.IDLE and status.pwm_us == 1500
    assert g.take_completed() == [(GripCommand.GRAB, GripResult.FAILED)]


def test_a_new_command_cancels_the_pending_one():
    g = Gripper(timer_params())
    g.grab(0)
    assert g.release(100_000) is GripResult.IN_PROGRESS
    assert g.take_completed() == [(GripCommand.GRAB, GripResult.CANCELLED)]
    assert g.grab(200_000) is GripResult.IN_PROGRESS  # back to grabbing from releasing
    assert g.take_completed() == [(GripCommand.RELEASE, GripResult.CANCELLED)]


def test_repeated_grab_while_grabbing_does_not_restart_the_timer():
    g = Gripper(timer_params(act_time_s=1.0))
    g.grab(0)
    assert g.grab(900_000) is GripResult.IN_PROGRESS
    assert g.update(1_000_000).state is S.GRABBED
    assert g.take_completed() == [(GripCommand.GRAB, GripResult.ACCEPTED)]


def test_autoclose_grabs_again_after_a_release():
    g = Gripper(timer_params(act_time_s=0.5, autoclose_s=5.0))
    g.release(0)
    g.update(500_000)
    assert g.state is S.RELEASED
    assert g.update(5_499_999).state is S.RELEASED
    assert g.update(5_500_000).state is S.GRABBING
    assert g.update(6_000_000).state is S.GRABBED
    assert g.take_completed() == [(GripCommand.RELEASE, GripResult.ACCEPTED)]  # autoclose is no command


def test_disabled_gripper_denies_and_stays_neutral():
    g = Gripper(dataclasses.replace(GripperParams(), enable=0))
    assert g.grab(0) is GripResult.DENIED
    assert g.state is S.IDLE and g.pwm_us() == 1500
    assert g.update(10 * US).state is S.IDLE


def test_holding_follows_the_switch_when_fitted():
    g = Gripper(switch_params())
    g.grab(0)
    assert g.update(1, GripFeedback(holding=True, open=False)).holding
    assert not g.update(2, GripFeedback(holding=False, open=False)).holding  # slipped out


def test_time_going_backwards_does_not_confirm():
    st, _ = gripper_step(GripperState(), 5 * US, timer_params(), GripCommand.GRAB)
    st, out = gripper_step(st, 1 * US, timer_params())
    assert out.state is S.GRABBING


def test_mavlink_gripper_actions():
    assert command_from_mav_action(0) is GripCommand.RELEASE
    assert command_from_mav_action(1) is GripCommand.GRAB
    with pytest.raises(ValueError):
        command_from_mav_action(2)
    assert [r.value for r in (GripResult.ACCEPTED, GripResult.DENIED, GripResult.FAILED)] == [0, 2, 4]
    assert [r.value for r in (GripResult.IN_PROGRESS, GripResult.CANCELLED)] == [5, 6]


def test_parameters_register_with_names_and_ranges():
    reg = ParamRegistry()
    reg.add_group(GripperParams(), "Gripper")
    names = reg.names()
    assert {"GRIP_ENABLE", "GRIP_GRAB", "GRIP_RELEASE", "GRIP_NEUTRAL", "GRIP_AUTOCLOSE"} <= set(names)
    assert {"GRIP_ACT_TIME", "GRIP_FB_TYPE", "GRIP_TIMEOUT"} <= set(names)
    assert all(len(n) <= 16 for n in names)
    assert reg.get("GRIP_GRAB") == 1900 and reg.get("GRIP_RELEASE") == 1100 and reg.get("GRIP_NEUTRAL") == 1500
