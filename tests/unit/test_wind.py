"""The wind model (sitl/wind.py): direction convention, height profiles, Dryden turbulence, 1-cos gusts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.wind import (
    TURB_RATE_HZ,
    WindModel,
    WindParams,
    _filter,
    dryden_scales,
    profile_factor,
    wind_from_to_ned,
)


def test_wind_from_the_north_blows_south_and_from_the_east_blows_west() -> None:
    n, e, d = wind_from_to_ned(4.0, 0.0)
    assert (n, round(e, 9), d) == (-4.0, 0.0, -0.0)
    n, e, _ = wind_from_to_ned(2.0, 90.0)
    assert (round(n, 9), e) == (0.0, -2.0)
    _, _, d = wind_from_to_ned(3.0, 0.0, 90.0)  # an updraft: air moving up is negative down
    assert d == pytest.approx(-3.0)


def test_height_profiles_follow_ardupilots_definitions() -> None:
    p = WindParams(speed=10.0)
    assert profile_factor(p, 3.0) == 1.0  # our default: none
    p.profile = 0
    assert profile_factor(p, 15.0) == pytest.approx(math.sqrt(15.0 / 60.0))
    assert profile_factor(p, 100.0) == 1.0
    p.profile = 2
    assert profile_factor(p, 70.0) == pytest.approx(1.1)
    assert profile_factor(p, -5.0) == pytest.approx(0.4)  # below the ground counts as on it
    p.profile_coef = 0.05
    assert profile_factor(p, 0.0) == 0.0  # never negative
    m = WindModel(p, np.random.default_rng(1))
    assert m.steady_ned(60.0)[0] == pytest.approx(10.0)  # SIM_WIND_DIR default 180: from the south, to the north


@pytest.mark.parametrize(("order", "tau"), [(1, 3.0), (2, 3.0), (2, 40.0), (1, 200.0)])
def test_each_dryden_filter_has_unit_stationary_variance(order: int, tau: float) -> None:
    from scipy.linalg import solve_discrete_lyapunov

    dt = 1.0 / TURB_RATE_HZ
    phi, chol, c, lp = _filter(order, tau, dt)
    p = solve_discrete_lyapunov(phi, chol @ chol.T)
    assert float(c @ p @ c) == pytest.approx(1.0, rel=1e-9)
    assert np.allclose(lp @ lp.T, p, rtol=1e-9)
    # The output's autocorrelation is Dryden's: e^{-t/τ} (first order), e^{-t/τ}(1 - t/2τ) (second order).
    for lag in (5, 50, 300):
        t = lag * dt
        rho = float(c @ np.linalg.matrix_power(phi, lag) @ p @ c)
        want = math.exp(-t / tau) * (1.0 if order == 1 else 1.0 - t / (2.0 * tau))
        assert rho == pytest.approx(want, abs=1e-6)


def test_turbulence_has_the_set_sigma_the_vertical_ratio_and_its_correlation_time() -> None:
    p = WindParams(speed=5.0, direction=0.0, turbulence=1.5)
    m = WindModel(p, np.random.default_rng(7))
    h = 10.0
    n_samples = 200_000  # 2,000 s at 100 Hz: many correlation times (L_u / V ≈ 9 s here)
    out = np.empty((n_samples, 3))
    step_us = 1_000_000 // TURB_RATE_HZ
    for i in range(n_samples):
        out[i] = m.at(i * step_us, h, (0.0, 0.0, 0.0), airborne=True)
    turb = out - np.array(m.steady_ned(h))
    l_uv, _, ratio = dryden_scales(h)
    assert turb[:, 0].std() == pytest.approx(1.5, rel=0.15)  # u: along the wind (north here)
    assert turb[:, 1].std() == pytest.approx(1.5, rel=0.15)
    assert turb[:, 2].std() == pytest.approx(1.5 * ratio, rel=0.15)
    assert 0.3 < ratio < 0.8
    # u is first-order Gauss-Markov: its autocorrelation at lag τ = L/V is e^-1.
    lag = round(l_uv / 5.0 * TURB_RATE_HZ)
    u = turb[:, 0] - turb[:, 0].mean()
    rho = float(np.dot(u[:-lag], u[lag:]) / np.dot(u, u))
    assert rho == pytest.approx(math.exp(-1.0), abs=0.12)


def test_turbulence_keeps_its_sigma_while_the_vehicle_speeds_up() -> None:
    """Hover 20 s, speed up to 12 m/s in 5 s, hold: σ of every component stays the set one (the filter's
    state carried over to each new time constant, not rescaled)."""
    h, sigma = 10.0, 1.0
    step_us = 1_000_000 // TURB_RATE_HZ
    samples = []
    for seed in range(30):
        m = WindModel(WindParams(turbulence=sigma), np.random.default_rng(seed))
        for i in range(3000):
            t = i * step_us * 1e-6
            v = 0.0 if t < 20.0 else min(12.0, (t - 20.0) / 5.0 * 12.0)
            w = m.at(i * step_us, h, (v, 0.0, 0.0), airborne=True)
            if t >= 22.5:
                samples.append(w)
    a = np.array(samples)
    ratio = dryden_scales(h)[2]
    assert a[:, 0].std() == pytest.approx(sigma, rel=0.25)
    assert a[:, 1].std() == pytest.approx(sigma, rel=0.25)
    assert a[:, 2].std() == pytest.approx(sigma * ratio, rel=0.25)


def test_turbulence_is_zero_on_the_ground_and_deterministic_for_a_seed() -> None:
    def series(seed: int) -> list:
        m = WindModel(WindParams(turbulence=2.0), np.random.default_rng(seed))
        return [m.at(i * 10_000, 5.0, (0.0, 0.0, 0.0), airborne=i > 50) for i in range(200)]

    a = series(3)
    assert all(v == (0.0, 0.0, 0.0) for v in a[:51])
    assert a == series(3) and a != series(4)


def test_a_one_minus_cosine_gust_peaks_midway_and_is_gone_after() -> None:
    m = WindModel(WindParams(), np.random.default_rng(1))
    m.add_gust(10.0, 4.0, 6.0, 90.0)  # from the east: toward the west
    at = lambda t: m.at(round(t * 1e6), 5.0, (0.0, 0.0, 0.0), True)  # noqa: E731
    assert at(9.9) == (0.0, 0.0, 0.0) and at(14.1) == (0.0, 0.0, 0.0)
    assert at(12.0)[1] == pytest.approx(-6.0) and at(11.0)[1] == pytest.approx(-3.0)
    with pytest.raises(ValueError, match="positive duration"):
        m.add_gust(1.0, 0.0, 5.0, 0.0)
