"""Supervisor: the flight-phase table written out independently, the detectors, the arming checks."""

import itertools

import pytest

from fcu.supervisor import (
    PHASE_TRANSITIONS,
    ArmingInputs,
    Event,
    Phase,
    SupervisorInputs,
    SupervisorParams,
    SupervisorState,
    arming_checks,
    supervise,
    transition,
)

P, E = Phase, Event
# What each event does, from the supervisor's contract, written without looking at the table:
# DISARM always ends at DISARMED; ARM only from DISARMED; TAKEOFF only from GROUND; LANDED
# brings an airborne vehicle to GROUND; the estimate events move FLYING <-> BLIND; the blind
# time-out disarms from BLIND; the idle time-out disarms from GROUND. Everything else stays.
EXPECTED = {
    (P.DISARMED, E.ARM): P.GROUND,
    (P.GROUND, E.TAKEOFF): P.FLYING,
    (P.FLYING, E.LANDED): P.GROUND,
    (P.BLIND, E.LANDED): P.GROUND,
    (P.FLYING, E.ESTIMATE_LOST): P.BLIND,
    (P.BLIND, E.ESTIMATE_OK): P.FLYING,
    (P.BLIND, E.BLIND_TIMEOUT): P.DISARMED,
    (P.GROUND, E.IDLE_TIMEOUT): P.DISARMED,
    **{(p, E.DISARM): P.DISARMED for p in Phase},
}


@pytest.mark.parametrize(("phase", "event"), list(itertools.product(Phase, Event)))
def test_every_pair_of_the_phase_table(phase, event):
    assert transition(phase, event) == EXPECTED.get((phase, event), phase)


def test_the_table_is_complete():
    assert len(PHASE_TRANSITIONS) == len(Phase) * len(Event)


PARAMS = SupervisorParams()


def inputs(t_us, usable=True, low=False, still=False, descending=False, idle=False):
    return SupervisorInputs(t_us, usable, low, still, descending, idle)


def test_land_detector_needs_the_conditions_for_land_det_time():
    st = SupervisorState(Phase.FLYING)
    t = 0
    events = ()
    while t < 0.99e6:
        st, events = supervise(st, inputs(t, low=True, still=True, descending=True), PARAMS)
        assert events == ()
        t += 10_000
    assert st.land_maybe
    st, events = supervise(st, inputs(1_000_000, low=True, still=True, descending=True), PARAMS)
    assert events == (Event.LANDED,) and st.phase == Phase.GROUND


def test_land_detector_restarts_when_the_vehicle_moves():
    st = SupervisorState(Phase.FLYING)
    st, _ = supervise(st, inputs(0, low=True, still=True, descending=True), PARAMS)
    st, _ = supervise(st, inputs(500_000, low=True, still=False, descending=True), PARAMS)
    st, ev = supervise(st, inputs(1_200_000, low=True, still=True, descending=True), PARAMS)
    assert ev == () and st.landed_since_us == 1_200_000


def test_hover_is_not_a_landing():
    st = SupervisorState(Phase.FLYING)
    for t in range(0, 5_000_000, 10_000):
        st, ev = supervise(st, inputs(t, low=False, still=True, descending=False), PARAMS)
        assert ev == ()
    assert not st.land_maybe


def test_estimate_lost_then_recovered_then_lost_until_the_blind_time_out():
    st = SupervisorState(Phase.FLYING)
    st, ev = supervise(st, inputs(0, usable=False), PARAMS)
    assert ev == (Event.ESTIMATE_LOST,) and st.phase == Phase.BLIND and st.blind_since_us == 0
    st, ev = supervise(st, inputs(1_000_000, usable=True), PARAMS)
    assert ev == (Event.ESTIMATE_OK,) and st.phase == Phase.FLYING
    st, ev = supervise(st, inputs(2_000_000, usable=False), PARAMS)
    assert st.blind_since_us == 2_000_000
    end = 2_000_000 + round(PARAMS.fs_ekf_time * 1e6)
    st, ev = supervise(st, inputs(end, usable=False), PARAMS)
    assert ev == ()
    st, ev = supervise(st, inputs(end + 10_000, usable=False), PARAMS)
    assert ev == (Event.BLIND_TIMEOUT,) and st.phase == Phase.DISARMED


def test_position_lost_and_back_are_raised_once_each_in_flight_only():
    st = SupervisorState(Phase.FLYING)
    st, ev = supervise(st, inputs(0)._replace(position_ok=False), PARAMS)
    assert ev == (Event.POSITION_LOST,) and st.phase == Phase.FLYING and st.position_lost
    st, ev = supervise(st, inputs(10_000)._replace(position_ok=False), PARAMS)
    assert ev == ()  # once, not every tick
    st, ev = supervise(st, inputs(20_000), PARAMS)
    assert ev == (Event.POSITION_OK,) and not st.position_lost
    # Without an attitude estimate the estimate failsafe answers, not this one.
    _, ev = supervise(SupervisorState(Phase.FLYING), inputs(0, usable=False)._replace(position_ok=False), PARAMS)
    assert ev == (Event.ESTIMATE_LOST,)
    # On the ground nothing is raised; disarming forgets a loss.
    st3, ev = supervise(SupervisorState(Phase.GROUND), inputs(0)._replace(position_ok=False), PARAMS)
    assert ev == () and not st3.position_lost
    st4, _ = supervise(SupervisorState(Phase.DISARMED, position_lost=True), inputs(0), PARAMS)
    assert not st4.position_lost


def test_auto_disarm_only_when_idle_and_only_after_disarm_delay():
    st = SupervisorState(Phase.GROUND, armed_us=0)
    delay = round(PARAMS.disarm_delay * 1e6)
    st2, ev = supervise(st, inputs(delay + 1, idle=False), PARAMS)
    assert ev == ()
    st2, ev = supervise(st, inputs(delay, idle=True), PARAMS)
    assert ev == ()
    st2, ev = supervise(st, inputs(delay + 1, idle=True), PARAMS)
    assert ev == (Event.IDLE_TIMEOUT,) and st2.phase == Phase.DISARMED
    never = SupervisorParams(disarm_delay=0)
    _, ev = supervise(st, inputs(10**9, idle=True), never)
    assert ev == ()


def test_disarmed_vehicle_raises_no_events():
    st = SupervisorState(Phase.DISARMED)
    for usable, low, still, desc, idle in itertools.product((False, True), repeat=5):
        _, ev = supervise(st, inputs(10**8, usable, low, still, desc, idle), PARAMS)
        assert ev == ()


GOOD = ArmingInputs(True, "", True, 1000, 2000, True, "GUIDED", True, "")


@pytest.mark.parametrize(("change", "words"), [
    ({"estimator_ready": False, "estimator_reason": "aligning"}, "estimator not ready: aligning"),
    ({"estimate_valid": False}, "no valid state estimate"),
    ({"pwm_min": 2000}, "MOT_PWM_MIN must be below MOT_PWM_MAX"),
    ({"manip_ok": False, "manip_reason": "arm not stowed"}, "arm not stowed"),
    ({"mode_allows_arming": False, "mode_name": "RTL"}, "mode RTL not armable"),
])
def test_each_arming_check_says_what_to_fix(change, words):
    ok, reason = arming_checks(GOOD._replace(**change))
    assert not ok and words in reason


def test_all_checks_pass():
    assert arming_checks(GOOD) == (True, "")
