"""Motors: spool state, mixing, PWM output, and the final motors-allowed gate.

As Crazyflie's stabilizer loop ends, the last thing a tick does is ask whether the
motors may turn at all (:meth:`Motors.output`'s ``allowed``: armed and not in an
emergency stop); if not, the outputs are the minimum pulse whatever the controllers
asked for. Between that gate and the controllers sit ArduCopter's spool states (shut
down, ground idle, spooling up, throttle unlimited, spooling down), the quad-X mixer
with its saturation report, and the throttle → PWM map (:func:`~fcu.control.mixer.throttle_to_pwm`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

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
)
from fcu.messages import NO_SATURATION, ActuatorSetpoint, MixerSaturation

ZERO4 = (0.0, 0.0, 0.0, 0.0)


class MotorOutput(NamedTuple):
    """What one output step did: saturation for the loops, and what the loops must do.

    reset_loops: the motors are not under the controllers' authority (ground idle, or
    spooling before take-off): integrators must not wind up. relax_attitude: touching
    down, thrust has priority and the attitude integrators leak.
    """

    saturation: MixerSaturation
    reset_loops: bool
    relax_attitude: bool


class Motors:
    """Spool state machine, mixer and PWM writer of a quad-X.

    ``write`` is the HAL's ``write_motors`` (PWM µs per motor, ArduPilot order).
    """

    def __init__(self, params: MotorParams, write: Callable[[Sequence[int]], None]) -> None:
        self.p = params
        self._write = write
        self.state = SHUT_DOWN
        self.desired = SHUT_DOWN
        self.ramp = 0.0
        self.saturation: MixerSaturation = NO_SATURATION
        self.throttle: tuple[float, ...] = ZERO4
        self.pwm: tuple[int, ...] = (params.pwm_min,) * 4

    @property
    def ready(self) -> bool:
        """Full control authority (the take-off may begin)."""
        return self.state == THROTTLE_UNLIMITED

    @property
    def spinning(self) -> bool:
        return self.state != SHUT_DOWN

    def shut_down(self) -> None:
        """Stop at once (disarm): no ramp down, as ArduCopter's disarm."""
        self.state = self.desired = SHUT_DOWN
        self.ramp = 0.0

    def output(self, sp: ActuatorSetpoint, dt: float, allowed: bool, flying: bool, land_maybe: bool,
               lift: float = 1.0) -> MotorOutput:
        """Advance the spool state by ``dt`` (s), mix ``sp`` and write the PWM outputs.

        allowed: the final gate (armed); False forces SHUT_DOWN this very tick.
        flying: airborne (while spooling before take-off the loops are held reset).
        land_maybe: touching down; thrust keeps priority over attitude in the mixer.
        lift: the thrust available over MOT_THST_MAX's (:func:`fcu.control.mixer.lift_max`, the pack's
        voltage): the demand is divided by it, so the throttle delivers the thrust asked for.
        """
        p = self.p
        if not allowed and self.state != SHUT_DOWN:
            self.shut_down()
        state = self.state
        if state != self.desired or state in (SPOOLING_UP, SPOOLING_DOWN):
            state, self.ramp = spool_step(state, self.desired, self.ramp, dt, p.spool_time)
            self.state = state
        reset = relax = False
        if state == SHUT_DOWN:
            throttles: tuple[float, ...] = ZERO4
            sat = NO_SATURATION
        elif state == GROUND_IDLE:
            throttles = (p.spin_arm,) * 4
            sat = NO_SATURATION
            reset = True
        else:
            if lift != 1.0:
                k = 1.0 / lift
                t = sp.torque_frd_nm
                res = mix(p, sp.thrust_n * k, (t[0] * k, t[1] * k, t[2] * k), not land_maybe)
            else:
                res = mix(p, sp.thrust_n, sp.torque_frd_nm, not land_maybe)
            relax = land_maybe
            sat = res.saturation
            if state == THROTTLE_UNLIMITED:
                throttles = res.throttle
            else:  # spooling: blend from ground idle to the controller's demand
                r, lo = self.ramp, p.spin_arm
                throttles = tuple(lo + r * (max(u, p.spin_min) - lo) for u in res.throttle)
                reset = not flying
        self.saturation = sat
        self.throttle = throttles
        pwm = (throttle_to_pwm(p, throttles[0]), throttle_to_pwm(p, throttles[1]),
               throttle_to_pwm(p, throttles[2]), throttle_to_pwm(p, throttles[3]))
        self.pwm = pwm
        self._write(pwm)
        return MotorOutput(sat, reset, relax)


__all__ = ["GROUND_IDLE", "SHUT_DOWN", "SPOOLING_DOWN", "SPOOLING_UP", "THROTTLE_UNLIMITED", "MotorOutput", "Motors"]
