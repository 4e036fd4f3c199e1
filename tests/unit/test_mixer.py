"""Quad-X mixer: allocation round trip, saturation priority, linearisation, spool states."""

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcu.control.mixer import (
    GROUND_IDLE,
    SHUT_DOWN,
    SPOOLING_DOWN,
    SPOOLING_UP,
    THROTTLE_UNLIMITED,
    MotorParams,
    mix,
    spool_step,
    throttle_to_pwm,
    throttle_to_thrust,
    thrust_to_throttle,
    wrench_of,
)

P = MotorParams()
HOVER = 8.732 * 9.80665


@settings(max_examples=300, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-0.5, 0.5), st.floats(0.6, 1.4))
def test_round_trip_exact_unless_saturation_is_reported(tx, ty, tz, k):
    res = mix(P, HOVER * k, (tx, ty, tz))
    f_min = P.thst_max * throttle_to_thrust(P.spin_min, P.thst_expo)
    f_max = P.thst_max * throttle_to_thrust(P.spin_max, P.thst_expo)
    assert all(f_min - 1e-9 <= f <= f_max + 1e-9 for f in res.thrust_n)
    total, rx, ry, rz = wrench_of(P, res.thrust_n)
    if res.saturation == type(res.saturation)():
        assert total == pytest.approx(HOVER * k, abs=1e-9)
        assert (rx, ry, rz) == pytest.approx((tx, ty, tz), abs=1e-9)
    else:  # roll and pitch are still exact whenever only yaw or thrust gave way
        s = res.saturation
        if not (s.roll_pos or s.roll_neg or s.pitch_pos or s.pitch_neg):
            assert (rx, ry) == pytest.approx((tx, ty), abs=1e-9)


def test_round_trip_near_hover():
    for tx, ty, tz in [(1.0, -2.0, 0.3), (-3.0, 3.0, -0.5), (0.0, 0.0, 0.0)]:
        res = mix(P, HOVER, (tx, ty, tz))
        assert res.saturation == type(res.saturation)()
        assert wrench_of(P, res.thrust_n) == pytest.approx((HOVER, tx, ty, tz), abs=1e-9)


def test_motor_signs_match_arducopter_quad_x():
    # Positive roll (right side down) needs the left motors (3 FL, 2 RL) to push harder.
    th = mix(P, HOVER, (2.0, 0.0, 0.0)).thrust_n
    assert th[2] > th[0] and th[1] > th[3]
    # Positive pitch (nose up) needs the front motors (1, 3).
    th = mix(P, HOVER, (0.0, 2.0, 0.0)).thrust_n
    assert th[0] > th[1] and th[2] > th[3]
    # Positive yaw (nose right) needs the CCW motors (1, 2).
    th = mix(P, HOVER, (0.0, 0.0, 0.3)).thrust_n
    assert th[0] > th[2] and th[1] > th[3]


def test_yaw_yields_first_under_saturation():
    res = mix(P, HOVER * 1.6, (0.0, 0.0, 3.0))
    assert res.saturation.yaw_pos and not res.saturation.roll_pos
    _total, _, _, rz = wrench_of(P, res.thrust_n)
    assert 0.0 <= rz < 3.0
    f_max = P.thst_max * throttle_to_thrust(P.spin_max, P.thst_expo)
    assert max(res.thrust_n) <= f_max + 1e-9


def test_roll_pitch_keep_priority_over_thrust():
    res = mix(P, 4 * P.thst_max, (5.0, 0.0, 0.0))  # more thrust than the motors have
    _, rx, _, _ = wrench_of(P, res.thrust_n)
    assert rx == pytest.approx(5.0, rel=1e-9)
    assert res.saturation.thrust_pos and not res.saturation.roll_pos


def test_roll_scaled_when_it_alone_exceeds_the_span():
    res = mix(P, HOVER, (100.0, 0.0, 0.0))
    assert res.saturation.roll_pos and not res.saturation.roll_neg
    _, rx, _, _ = wrench_of(P, res.thrust_n)
    assert 0.0 < rx < 100.0
    f_min = P.thst_max * throttle_to_thrust(P.spin_min, P.thst_expo)
    assert min(res.thrust_n) >= f_min - 1e-9


def test_low_thrust_flags_thrust_negative():
    res = mix(P, 0.0, (0.0, 0.0, 0.0))
    assert res.saturation.thrust_neg


@pytest.mark.parametrize("expo", [0.0, 0.3, 0.65, 1.0])
def test_linearisation_inverts_the_thrust_curve(expo):
    for f in (0.0, 0.01, 0.2, 0.5, 0.9, 1.0):
        assert throttle_to_thrust(thrust_to_throttle(f, expo), expo) == pytest.approx(f, abs=1e-12)


def test_pwm_range():
    assert throttle_to_pwm(P, 0.0) == 1000 and throttle_to_pwm(P, 1.0) == 2000
    assert throttle_to_pwm(P, 2.0) == 2000 and throttle_to_pwm(P, -1.0) == 1000


def test_nonfinite_demand_gives_safe_output():
    res = mix(P, float("nan"), (0.0, float("inf"), 0.0))
    assert all(0.0 <= u <= 1.0 for u in res.throttle)


STATES = [SHUT_DOWN, GROUND_IDLE, SPOOLING_UP, THROTTLE_UNLIMITED, SPOOLING_DOWN]
DESIRED = [SHUT_DOWN, GROUND_IDLE, THROTTLE_UNLIMITED]


@pytest.mark.parametrize(("state", "desired"), list(itertools.product(STATES, DESIRED)))
def test_spool_reaches_desired_state(state, desired):
    ramp = {SPOOLING_UP: 0.5, SPOOLING_DOWN: 0.5, THROTTLE_UNLIMITED: 1.0}.get(state, 0.0)
    for _ in range(1000):
        state, ramp = spool_step(state, desired, ramp, 0.0025, 0.5)
    expect = {SHUT_DOWN: SHUT_DOWN, GROUND_IDLE: GROUND_IDLE, THROTTLE_UNLIMITED: THROTTLE_UNLIMITED}[desired]
    assert state == expect
    assert 0.0 <= ramp <= 1.0


def test_spool_up_takes_spool_time():
    state, ramp, n = GROUND_IDLE, 0.0, 0
    while state != THROTTLE_UNLIMITED:
        state, ramp = spool_step(state, THROTTLE_UNLIMITED, ramp, 0.0025, 0.5)
        n += 1
    assert n * 0.0025 == pytest.approx(0.5, abs=0.01)


def test_lift_max_follows_the_pack_voltage_as_ardupilots_compensation():
    from fcu.control.mixer import MotorParams, lift_max

    p = MotorParams(bat_volt_max=52.5, bat_volt_min=39.6, thst_expo=1.0)
    assert lift_max(p, None) == 1.0 and lift_max(p, float("nan")) == 1.0
    assert lift_max(p, 52.5) == 1.0 and lift_max(p, 54.0) == 1.0  # clamped at MOT_BAT_VOLT_MAX
    assert lift_max(p, 0.9 * 52.5) == pytest.approx(0.81)  # (V / Vmax)² for a quadratic curve
    assert lift_max(p, 30.0) == pytest.approx((39.6 / 52.5) ** 2)  # clamped at MOT_BAT_VOLT_MIN
    half = MotorParams(bat_volt_max=50.0, thst_expo=0.5)
    assert lift_max(half, 45.0) == pytest.approx(0.5 * 0.9 + 0.5 * 0.81)
    assert lift_max(MotorParams(), 40.0) == 1.0  # MOT_BAT_VOLT_MAX 0: no compensation
