"""The air the vehicle flies in: steady wind with a height profile, Dryden turbulence and 1-cos gusts.

Parameters (ArduPilot SITL names and meanings, ``libraries/SITL/SITL.cpp``), all read on every
update, so a set over MAVLink takes effect at once:

- ``SIM_WIND_SPD`` (m/s) and ``SIM_WIND_DIR`` (deg, the direction the wind blows *from*, clockwise
  from true north), ``SIM_WIND_DIR_Z`` (deg, the wind's elevation: 90 is a pure updraft);
- ``SIM_WIND_T`` the height profile: 0 a square-root law below ``SIM_WIND_T_ALT``, 1 none (the
  same speed at every height), 2 linear, the speed changing by ``SIM_WIND_T_COEF`` × (height −
  ``SIM_WIND_T_ALT``) and never below zero. ArduPilot's default is 0; ours is 1, so that
  ``SIM_WIND_SPD`` is the wind a delivery vehicle meets at its 2–10 m working heights, which is
  what every wind figure of the campaigns and benchmarks means. Height is above the ground.
- ``SIM_WIND_TURB`` (m/s): the standard deviation of the turbulence's horizontal components.
  ArduPilot filters white noise through a fixed first-order filter; here it is the Dryden model
  of MIL-F-8785C for low altitude (below 1,000 ft), frozen turbulence carried past the vehicle
  at its speed through the air:

  - scale lengths L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2 (h in ft, at least 10 ft);
  - intensities σ_u = σ_v = ``SIM_WIND_TURB``, σ_w = σ_u · (0.177 + 0.000823 h)^0.4;
  - spectra H_u(s) ∝ 1/(1 + τ_u s), H_v,w(s) ∝ (1 + √3 τ s)/(1 + τ s)², τ = L / V, with V the
    vehicle's speed through the mean wind (at least ``MIN_ADVECTION_M_S``).

  Each filter is discretised exactly for its continuous white input (Van Loan's method) and scaled so
  that its stationary output has the stated σ; when the time constant changes (speed, height) the
  state is mapped to the same point of the new stationary distribution, so σ holds while the
  vehicle speeds up or slows down; the u, v components lie along and across
  the mean wind (north and east when there is none), w is vertical. Turbulence acts only while
  the vehicle is above the ground (ArduPilot's too), is updated at ``TURB_RATE_HZ`` and held in
  between: its bandwidth V/L is well below 1 Hz at these heights.
- Gusts: discrete 1-cos gusts (``add_gust``: peak speed, duration, direction from), added to the
  rest, as the gust cases of the adaptive-control benchmark use.

Deterministic: the turbulence's noise comes from the generator handed in (the simulation's seed).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from fcu.messages import Vec3
from fcu.params import param

FT_PER_M = 1.0 / 0.3048
TURB_RATE_HZ = 100  # turbulence filter updates per second
MIN_ADVECTION_M_S = 1.0  # slowest air speed that carries the turbulence past the vehicle, m/s
MIN_TURB_HEIGHT_M = 10.0 / FT_PER_M  # MIL-F-8785C's low-altitude model holds from 10 ft up
AIRBORNE_HEIGHT_M = 0.05  # the vehicle's origin this far above its rest height counts as airborne, m

PROFILE_VALUES = ((0, "square-root law below SIM_WIND_T_ALT"), (1, "none: the same at every height"),
                  (2, "linear: SIM_WIND_T_COEF per m from SIM_WIND_T_ALT"))


@dataclass
class WindParams:
    """The wind of the simulated world (SIM_WIND_*): ArduPilot SITL's names and meanings."""

    speed: float = param("SIM_WIND_SPD", 0, "m/s", 0, 50, "Steady wind speed (at SIM_WIND_T_ALT for "
                         "the square-root and linear profiles).")
    direction: float = param("SIM_WIND_DIR", 180, "deg", -360, 360, "Direction the wind blows from, "
                             "clockwise from true north.")
    dir_z: float = param("SIM_WIND_DIR_Z", 0, "deg", -90, 90, "Elevation of the wind: 0 horizontal, "
                         "90 a pure updraft.")
    turbulence: float = param("SIM_WIND_TURB", 0, "m/s", 0, 20, "Standard deviation of the horizontal "
                              "turbulence (Dryden, MIL-F-8785C low altitude); the vertical follows from it.")
    profile: int = param("SIM_WIND_T", 1, "", 0, 2, "Height profile of the steady wind (ArduPilot's "
                         "default is 0).", integer=True, values=PROFILE_VALUES)
    profile_alt: float = param("SIM_WIND_T_ALT", 60, "m", 1, 1000, "Reference height of the wind profile.")
    profile_coef: float = param("SIM_WIND_T_COEF", 0.01, "1/m", -1, 1, "Slope of the linear profile: the "
                                "fraction of SIM_WIND_SPD gained per metre above SIM_WIND_T_ALT.")


@dataclass(frozen=True, slots=True)
class Gust:
    """A discrete 1-cos gust: speed peak/2 · (1 − cos(2π (t − t0)/T)) for t0 ≤ t ≤ t0 + T, blowing from ``from_deg``."""

    t0_s: float
    duration_s: float
    peak_m_s: float
    from_deg: float

    def speed_at(self, t_s: float) -> float:
        x = (t_s - self.t0_s) / self.duration_s
        if not 0.0 <= x <= 1.0:
            return 0.0
        return 0.5 * self.peak_m_s * (1.0 - math.cos(2.0 * math.pi * x))


def wind_from_to_ned(speed_m_s: float, from_deg: float, elevation_deg: float = 0.0) -> Vec3:
    """Velocity (NED, m/s) of air moving at ``speed_m_s`` from ``from_deg`` (clockwise from north),
    ``elevation_deg`` above the horizontal (90: straight up)."""
    a = math.radians(from_deg)
    el = math.radians(elevation_deg)
    h = speed_m_s * math.cos(el)
    return (-h * math.cos(a), -h * math.sin(a), -speed_m_s * math.sin(el))


def profile_factor(params: WindParams, height_m: float) -> float:
    """The steady wind's speed at ``height_m`` (m above the ground) as a fraction of SIM_WIND_SPD."""
    h = max(height_m, 0.0)
    if params.profile == 0:
        return math.sqrt(h / params.profile_alt) if h < params.profile_alt else 1.0
    if params.profile == 2:
        return max(0.0, 1.0 + params.profile_coef * (h - params.profile_alt))
    return 1.0


def dryden_scales(height_m: float) -> tuple[float, float, float]:
    """(L_u = L_v, L_w, σ_w/σ_u) of MIL-F-8785C's low-altitude Dryden model at ``height_m`` (m); lengths in m."""
    h_ft = max(height_m, MIN_TURB_HEIGHT_M) * FT_PER_M
    k = 0.177 + 0.000823 * h_ft
    return h_ft / k**1.2 / FT_PER_M, h_ft / FT_PER_M, k**0.4


@functools.lru_cache(maxsize=256)
def _filter(order: int, tau_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Φ, chol(Qd), c, chol(P)) of a unit-variance Dryden filter of ``order`` 1 (u) or 2 (v, w), time
    constant ``tau_s``.

    x_{k+1} = Φ x_k + chol(Qd) n_k, n ~ N(0, I); output c·x has variance 1 in steady state; P is the
    state's stationary covariance (to carry a state over to another time constant).
    """
    from scipy.linalg import expm, solve_discrete_lyapunov

    if order == 1:
        a = np.array([[-1.0 / tau_s]])
        b = np.array([[1.0]])
        c = np.array([1.0])
    else:  # (1 + √3 τ s) / (1 + τ s)², controllable canonical form
        a = np.array([[0.0, 1.0], [-1.0 / tau_s**2, -2.0 / tau_s]])
        b = np.array([[0.0], [1.0]])
        c = np.array([1.0 / tau_s**2, math.sqrt(3.0) / tau_s])
    n = a.shape[0]
    # Van Loan: the exact discrete transition and process-noise covariance of white noise of unit intensity.
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a
    m[:n, n:] = b @ b.T
    m[n:, n:] = a.T
    e = expm(m * dt_s)
    phi = e[n:, n:].T
    qd = phi @ e[:n, n:]
    qd = 0.5 * (qd + qd.T)
    p = solve_discrete_lyapunov(phi, qd)
    p = 0.5 * (p + p.T)
    var = float(c @ p @ c)
    chol = np.linalg.cholesky(qd + 1e-300 * np.eye(n))
    return phi, chol, c / math.sqrt(var), np.linalg.cholesky(p)


def _tau_key(tau_s: float) -> float:
    """The time constant to two significant figures (within 5 %), so that the cached filters are reused."""
    return float(f"{tau_s:.2g}")


class WindModel:
    """The wind at the vehicle, NED m/s, from :class:`WindParams`, turbulence and gusts."""

    def __init__(self, params: WindParams, rng: np.random.Generator) -> None:
        self.params = params
        self.rng = rng
        self.gusts: list[Gust] = []
        self._x = [np.zeros(1), np.zeros(2), np.zeros(2)]  # u, v, w filter states
        self._tau = [0.0, 0.0, 0.0]  # the time constant each state was last stepped with
        self._period_us = 1_000_000 // TURB_RATE_HZ
        self._next_us = 0
        self._turb_ned: Vec3 = (0.0, 0.0, 0.0)

    def add_gust(self, t0_s: float, duration_s: float, peak_m_s: float, from_deg: float) -> None:
        """Schedule a 1-cos gust (s, s, m/s, deg); raises ValueError for a non-positive duration."""
        if not (duration_s > 0.0 and math.isfinite(duration_s)) or not math.isfinite(peak_m_s + t0_s + from_deg):
            raise ValueError(f"gust needs a finite start, peak, direction and a positive duration, got "
                             f"{t0_s}, {duration_s}, {peak_m_s}, {from_deg}")
        self.gusts.append(Gust(t0_s, duration_s, peak_m_s, from_deg))

    def steady_ned(self, height_m: float) -> Vec3:
        """The steady wind at ``height_m`` above the ground, NED m/s."""
        p = self.params
        if p.speed == 0.0:
            return (0.0, 0.0, 0.0)
        return wind_from_to_ned(p.speed * profile_factor(p, height_m), p.direction, p.dir_z)

    def at(self, t_us: int, height_m: float, vel_ned_m_s: Vec3, airborne: bool) -> Vec3:
        """The wind (NED, m/s) at time ``t_us`` (non-decreasing) for a vehicle ``height_m`` above the
        ground moving at ``vel_ned_m_s``."""
        n, e, d = self.steady_ned(height_m)
        p = self.params
        if p.turbulence > 0.0:
            if t_us >= self._next_us:
                self._next_us += self._period_us
                if self._next_us <= t_us:  # a late first call, or a jump in time
                    self._next_us = t_us + self._period_us
                self._turb_ned = self._step_turbulence(height_m, (n, e, d), vel_ned_m_s) if airborne else (
                    0.0, 0.0, 0.0)
            tn, te, td = self._turb_ned
            n, e, d = n + tn, e + te, d + td
        if self.gusts:
            t_s = t_us * 1e-6
            for g in self.gusts:
                s = g.speed_at(t_s)
                if s:
                    gn, ge, _ = wind_from_to_ned(s, g.from_deg)
                    n, e = n + gn, e + ge
        return (n, e, d)

    def _step_turbulence(self, height_m: float, mean: Vec3, vel: Vec3) -> Vec3:
        l_uv, l_w, ratio = dryden_scales(height_m)
        rel_n, rel_e = vel[0] - mean[0], vel[1] - mean[1]
        v_air = max(math.hypot(rel_n, rel_e), MIN_ADVECTION_M_S)
        dt = 1.0 / TURB_RATE_HZ
        out = []
        for k, (order, length) in enumerate(((1, l_uv), (2, l_uv), (2, l_w))):
            tau = _tau_key(length / v_air)
            phi, chol, c, lp = _filter(order, tau, dt)
            x = self._x[k]
            if tau != self._tau[k]:
                if self._tau[k]:  # the same point of the distribution under the new time constant
                    lp_old = _filter(order, self._tau[k], dt)[3]
                    x = lp @ np.linalg.solve(lp_old, x)
                else:  # the first step: start in the stationary distribution
                    x = lp @ self.rng.standard_normal(order)
                self._tau[k] = tau
            x = phi @ x + chol @ self.rng.standard_normal(order)
            self._x[k] = x
            out.append(float(c @ x))
        sigma = self.params.turbulence
        u, v, w = out[0] * sigma, out[1] * sigma, out[2] * sigma * ratio
        # u along the mean wind, v across it (north and east when there is none); w down.
        mh = math.hypot(mean[0], mean[1])
        cn, ce = (mean[0] / mh, mean[1] / mh) if mh > 1e-6 else (1.0, 0.0)
        return (u * cn - v * ce, u * ce + v * cn, w)
