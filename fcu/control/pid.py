"""PID block in the paper's form, discretised exactly, as a pure function.

Continuous form (paper eq. 1, "PID Based Controller"):

    U(s) = K_P + K_I / s + K_D · N / (1 + N / s)        (= K_P + K_I/s + K_D · N s / (s + N))

The derivative term is a first-order filtered derivative with corner N (rad/s). It is
discretised with the ramp-invariant (exact for piecewise-linear input) map

    d_k = a · d_{k-1} + K_D (1 − a) / dt · (x_k − x_{k-1}),   a = exp(−N dt),

which is stable for every N·dt; the forward-Euler form the paper's N = 10000 would
need is unstable at dt = 2.5 ms (N·dt = 25 > 2). The integrator is forward Euler with
conditional integration (anti-windup): it does not grow in a direction the mixer
reports as saturated, and it is clamped to ±I_max. The derivative may act on the
measurement (no derivative kick on setpoint steps).

Non-finite target or measurement: the output holds the integrator, the derivative
state is cleared, and the state is otherwise kept. (The FCU checks every estimate and
every rate-loop output for finiteness and counts rejects in ``Copter.nonfinite_inputs``,
so this guard is the last line, not the first.)
"""

from __future__ import annotations

import math
from typing import NamedTuple


class PidGains(NamedTuple):
    """Gains of one PID axis.

    kp: output units per input unit; ki: per input unit per second; kd: output units
    per (input unit / s); n_rad_s: derivative filter coefficient N (rad/s, 0 disables
    the derivative); imax: integrator magnitude limit (output units);
    d_on_measurement: differentiate −measurement instead of the error.
    """

    kp: float
    ki: float
    kd: float
    n_rad_s: float
    imax: float
    d_on_measurement: bool = False


class PidState(NamedTuple):
    """Integrator (output units), filtered derivative (output units), previous derivative input."""

    integ: float = 0.0
    deriv: float = 0.0
    prev: float = 0.0
    primed: bool = False


PID_RESET = PidState()


def pid_step(
    g: PidGains,
    s: PidState,
    target: float,
    measured: float,
    dt: float,
    sat_pos: bool = False,
    sat_neg: bool = False,
) -> tuple[float, PidState]:
    """One PID update; returns (output, new state).

    dt: step (s), must be > 0 (the caller clamps it). sat_pos / sat_neg: the actuator
    cannot deliver more positive / negative output, so the integrator must not move
    that way.
    """
    err = target - measured
    if not (math.isfinite(err) and math.isfinite(dt) and dt > 0.0):
        return s.integ, PidState(s.integ, 0.0, s.prev, False)

    # Integrator with conditional integration and clamp.
    integ = s.integ
    di = g.ki * err * dt
    if not ((di > 0.0 and sat_pos) or (di < 0.0 and sat_neg)):
        integ += di
        if integ > g.imax:
            integ = g.imax
        elif integ < -g.imax:
            integ = -g.imax

    # Filtered derivative, exact ramp-invariant discretisation.
    x = -measured if g.d_on_measurement else err
    if g.kd != 0.0 and g.n_rad_s > 0.0 and s.primed:
        a = math.exp(-g.n_rad_s * dt)
        deriv = a * s.deriv + g.kd * (1.0 - a) / dt * (x - s.prev)
    else:
        deriv = 0.0

    return g.kp * err + integ + deriv, PidState(integ, deriv, x, True)


def pid_reset_to(output: float) -> PidState:
    """A state whose next output starts near ``output`` (bumpless hand-over): integrator preloaded."""
    return PidState(output, 0.0, 0.0, False)
