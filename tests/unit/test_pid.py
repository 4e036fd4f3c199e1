"""PID block: step response, derivative filter, anti-windup, guards."""

import math

import pytest

from fcu.control.pid import PID_RESET, PidGains, pid_step

DT = 0.0025


def simulate_first_order(g: PidGains, tau: float, steps: int, target: float = 1.0, u_max: float = math.inf):
    """Close the PID around y' = (u - y)/tau with optional actuator limit; returns outputs y."""
    y, s, ys = 0.0, PID_RESET, []
    for _ in range(steps):
        u, s = pid_step(g, s, target, y, DT, sat_pos=u_max < math.inf and s.integ + g.kp * (target - y) >= u_max)
        u = min(u, u_max)
        y += DT * (u - y) / tau
        ys.append(y)
    return ys, s


def test_proportional_only_matches_kp():
    u, _ = pid_step(PidGains(2.0, 0.0, 0.0, 0.0, 10.0), PID_RESET, 1.5, 0.5, DT)
    assert u == pytest.approx(2.0)


def test_step_response_reaches_target_without_steady_error():
    ys, _ = simulate_first_order(PidGains(2.0, 4.0, 0.05, 100.0, 10.0), tau=0.5, steps=4000)
    assert ys[-1] == pytest.approx(1.0, abs=1e-3)
    assert max(ys) < 1.3


def test_integrator_ramps_at_ki_times_error():
    g = PidGains(0.0, 3.0, 0.0, 0.0, 100.0)
    s = PID_RESET
    for _ in range(400):  # 1 s at error 2
        u, s = pid_step(g, s, 2.0, 0.0, DT)
    assert u == pytest.approx(6.0, rel=1e-9)


def test_derivative_filter_is_exact_first_order_for_a_ramp():
    """Error ramp of slope 1: D output -> K_D (1 - exp(-N t)), the continuous filter's answer."""
    kd, n = 0.5, 40.0
    g = PidGains(0.0, 0.0, kd, n, 0.0)
    s = PID_RESET
    u = 0.0
    _, s = pid_step(g, s, 0.0, 0.0, DT)  # prime
    for k in range(1, 201):
        u, s = pid_step(g, s, k * DT, 0.0, DT)
        t = k * DT
        assert u == pytest.approx(kd * (1.0 - math.exp(-n * t)), rel=1e-9, abs=1e-12)


def test_papers_n_is_stable_at_400hz():
    """N = 10000 rad/s with dt = 2.5 ms would diverge with forward Euler (N·dt = 25)."""
    g = PidGains(0.25, 0.05, 0.35, 10000.0, 10.0)
    s = PID_RESET
    outs = []
    for k in range(400):
        u, s = pid_step(g, s, 1.0 if k > 10 else 0.0, 0.0, DT)
        outs.append(u)
    assert all(math.isfinite(o) and abs(o) < 200 for o in outs)
    assert outs[-1] == pytest.approx(0.25 + s.integ)


def test_derivative_on_measurement_has_no_setpoint_kick():
    g = PidGains(0.0, 0.0, 1.0, 50.0, 0.0, d_on_measurement=True)
    _, s = pid_step(g, PID_RESET, 0.0, 0.0, DT)
    u, _ = pid_step(g, s, 10.0, 0.0, DT)
    assert u == 0.0
    g_err = g._replace(d_on_measurement=False)
    _, s = pid_step(g_err, PID_RESET, 0.0, 0.0, DT)
    u, _ = pid_step(g_err, s, 10.0, 0.0, DT)
    assert u > 100.0


def test_anti_windup_freezes_integrator_in_saturated_direction():
    g = PidGains(0.0, 10.0, 0.0, 0.0, 100.0)
    s = PID_RESET
    for _ in range(100):
        _, s = pid_step(g, s, 1.0, 0.0, DT, sat_pos=True)
    assert s.integ == 0.0
    _, s = pid_step(g, s, -1.0, 0.0, DT, sat_pos=True)  # unwinding is allowed
    assert s.integ < 0.0


def _integrator_plant(g: PidGains, flag_saturation: bool, u_max: float = 0.2) -> list[float]:
    """y' = clip(u): a slew-limited actuator, the classic windup case."""
    y, s, ys = 0.0, PID_RESET, []
    for _ in range(4000):
        u, s_next = pid_step(g, s, 1.0, y, DT, sat_pos=flag_saturation and s.integ + g.kp * (1.0 - y) > u_max)
        s = s_next
        y += DT * max(-u_max, min(u_max, u))
        ys.append(y)
    return ys


def test_anti_windup_reduces_overshoot():
    g = PidGains(2.0, 2.0, 0.0, 0.0, 100.0)
    limited = _integrator_plant(g, True)
    free = _integrator_plant(g, False)
    assert max(free) > 1.2  # windup: large overshoot
    assert max(limited) < 0.5 * (max(free) - 1.0) + 1.0
    assert limited[-1] == pytest.approx(1.0, abs=0.02)


def test_imax_clamps_integrator():
    g = PidGains(0.0, 100.0, 0.0, 0.0, 0.5)
    s = PID_RESET
    for _ in range(1000):
        _, s = pid_step(g, s, 1.0, 0.0, DT)
    assert s.integ == pytest.approx(0.5)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_holds_integrator(bad):
    g = PidGains(1.0, 1.0, 0.1, 50.0, 10.0)
    s = PID_RESET
    for _ in range(50):
        _, s = pid_step(g, s, 1.0, 0.0, DT)
    u, s2 = pid_step(g, s, bad, 0.0, DT)
    assert u == s.integ and math.isfinite(u)
    assert s2.integ == s.integ
