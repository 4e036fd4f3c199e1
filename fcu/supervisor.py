"""The supervisor: arming checks, flight phase, land detector, auto-disarm and the estimator failsafe.

Safety logic as tables with pure functions (Crazyflie's supervisor_state_machine.c):

- :func:`arming_checks` decides whether the vehicle may arm, and says why not;
- :data:`PHASE_TRANSITIONS` is the flight-phase table, (phase, event) → phase, applied by
  the pure :func:`transition`; every pair is defined, so the table can be tested exhaustively;
- :func:`supervise` is one step of the detectors (land detector, auto-disarm, estimator
  loss and recovery, end of the blind descent): it turns the inputs of one tick into
  events and applies them, returning the new state and what happened.

The vehicle (``fcu/copter.py``) acts on the events: it disarms, reports STATUSTEXT,
switches to LAND. Nothing here reads a clock; time is in the inputs, integer µs.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import NamedTuple

from fcu.params import param

US_PER_S = 1_000_000
STILL_SPEED_M_S = 0.3  # every velocity component below this counts as "not moving" for the land detector
LOW_THRUST_FRAC = 0.25  # collective below this fraction of hover thrust counts as "thrust at its lower limit"


class Phase(IntEnum):
    """Flight phase. DISARMED: motors off. GROUND: armed, not flying. FLYING: airborne under
    control. BLIND: airborne without a usable estimate, descending on a fixed thrust."""

    DISARMED = 0
    GROUND = 1
    FLYING = 2
    BLIND = 3


class Event(Enum):
    ARM = "arm"  # commanded, after arming_checks passed
    DISARM = "disarm"  # commanded (in flight only when forced), or a failsafe's end
    TAKEOFF = "takeoff"  # motors at full authority and the mode wants to fly
    LANDED = "landed"  # the land detector's verdict
    ESTIMATE_LOST = "estimate lost"
    ESTIMATE_OK = "estimate ok"
    BLIND_TIMEOUT = "blind descent ended"  # FS_EKF_TIME passed in BLIND
    IDLE_TIMEOUT = "auto-disarm"  # DISARM_DELAY passed armed on the ground
    POSITION_LOST = "position lost"  # in flight, the estimate has no horizontal position any more (GNSS lost)
    POSITION_OK = "position ok"  # ... and has it back


P, E = Phase, Event
PHASE_TRANSITIONS: dict[tuple[Phase, Event], Phase] = {
    # The position failsafe changes the mode, not the phase.
    **{(ph, ev): ph for ph in Phase for ev in (E.POSITION_LOST, E.POSITION_OK)},
    (P.DISARMED, E.ARM): P.GROUND,
    (P.DISARMED, E.DISARM): P.DISARMED,
    (P.DISARMED, E.TAKEOFF): P.DISARMED,
    (P.DISARMED, E.LANDED): P.DISARMED,
    (P.DISARMED, E.ESTIMATE_LOST): P.DISARMED,
    (P.DISARMED, E.ESTIMATE_OK): P.DISARMED,
    (P.DISARMED, E.BLIND_TIMEOUT): P.DISARMED,
    (P.DISARMED, E.IDLE_TIMEOUT): P.DISARMED,
    (P.GROUND, E.ARM): P.GROUND,
    (P.GROUND, E.DISARM): P.DISARMED,
    (P.GROUND, E.TAKEOFF): P.FLYING,
    (P.GROUND, E.LANDED): P.GROUND,
    (P.GROUND, E.ESTIMATE_LOST): P.GROUND,  # on the ground nothing flies on it; take-off is refused
    (P.GROUND, E.ESTIMATE_OK): P.GROUND,
    (P.GROUND, E.BLIND_TIMEOUT): P.GROUND,
    (P.GROUND, E.IDLE_TIMEOUT): P.DISARMED,
    (P.FLYING, E.ARM): P.FLYING,
    (P.FLYING, E.DISARM): P.DISARMED,
    (P.FLYING, E.TAKEOFF): P.FLYING,
    (P.FLYING, E.LANDED): P.GROUND,
    (P.FLYING, E.ESTIMATE_LOST): P.BLIND,
    (P.FLYING, E.ESTIMATE_OK): P.FLYING,
    (P.FLYING, E.BLIND_TIMEOUT): P.FLYING,
    (P.FLYING, E.IDLE_TIMEOUT): P.FLYING,
    (P.BLIND, E.ARM): P.BLIND,
    (P.BLIND, E.DISARM): P.DISARMED,
    (P.BLIND, E.TAKEOFF): P.BLIND,
    (P.BLIND, E.LANDED): P.GROUND,
    (P.BLIND, E.ESTIMATE_LOST): P.BLIND,
    (P.BLIND, E.ESTIMATE_OK): P.FLYING,
    (P.BLIND, E.BLIND_TIMEOUT): P.DISARMED,
    (P.BLIND, E.IDLE_TIMEOUT): P.BLIND,
}
del P, E


def transition(phase: Phase, event: Event) -> Phase:
    """Next phase; every (phase, event) pair is in the table."""
    return PHASE_TRANSITIONS[(phase, event)]


@dataclass
class SupervisorParams:
    """Top-level safety parameters."""

    arming_check: int = param("ARMING_CHECK", 1, "", 0, 1,
                              "Pre-arm checks: 1 all (estimator, outputs, manipulator, mode), 0 none (an attitude "
                              "estimate is still needed to arm). ArduPilot's is a bitmask; this vehicle has the "
                              "all-or-nothing values.", integer=True, values=((0, "none"), (1, "all")))
    disarm_delay: float = param("DISARM_DELAY", 10, "s", 0, 127,
                                "Disarm after this long armed on the ground without taking off (0 = never).")
    land_trigger_s: float = param("LAND_DET_TIME", 1.0, "s", 0.2, 5.0,
                                  "How long the landed conditions must hold before landing is declared.")
    fs_ekf_thrust: float = param("FS_EKF_THRUST", 0.9, "", 0.5, 1.0,
                                 "Collective thrust, as a fraction of hover thrust, while the estimate is lost in "
                                 "flight (blind descent).")
    fs_ekf_time: float = param("FS_EKF_TIME", 20.0, "s", 5.0, 120.0,
                               "Longest blind descent; the motors stop after it (the vehicle is down or lost).")
    fs_ekf_action: int = param("FS_EKF_ACTION", 1, "", 0, 3,
                               "What the vehicle does when its estimate loses the horizontal position in flight "
                               "(GNSS lost or rejected for EK3's 1 s): ArduCopter's values. LAND then descends "
                               "level, holding its heading, drifting with the wind, without a fly-away.",
                               integer=True, values=((0, "report only"), (1, "LAND if the mode needs a position"),
                                                     (2, "ALT_HOLD if the mode needs a position"),
                                                     (3, "LAND from any mode")))


class ArmingInputs(NamedTuple):
    """What the arming checks look at."""

    estimator_ready: bool
    estimator_reason: str
    estimate_valid: bool
    pwm_min: int
    pwm_max: int
    mode_allows_arming: bool
    mode_name: str
    manip_ok: bool
    manip_reason: str


def arming_checks(a: ArmingInputs) -> tuple[bool, str]:
    """(ok, reason): the pre-arm checks, in the order a user should fix them."""
    if not a.estimator_ready:
        return False, f"PreArm: estimator not ready: {a.estimator_reason or 'unhealthy'}"
    if not a.estimate_valid:
        return False, "PreArm: no valid state estimate"
    if a.pwm_min >= a.pwm_max:
        return False, "PreArm: MOT_PWM_MIN must be below MOT_PWM_MAX"
    if not a.manip_ok:
        return False, f"PreArm: {a.manip_reason}"
    if not a.mode_allows_arming:
        return False, f"Arm: mode {a.mode_name} not armable"
    return True, ""


class SupervisorInputs(NamedTuple):
    """One tick's view for the detectors.

    estimate_usable: valid and fresh. low_thrust: collective at its lower limit (mixer
    saturation) or below :data:`LOW_THRUST_FRAC` of hover. still: not moving.
    descending: the mode is landing (LAND, RTL's or AUTO's landing, a payload place), or
    the pilot's throttle is down. idle_on_ground: the motors are at ground idle with no
    take-off asked for (auto-disarm counts only then).
    """

    now_us: int
    estimate_usable: bool
    low_thrust: bool
    still: bool
    descending: bool
    idle_on_ground: bool
    position_ok: bool = True  # the estimate has a horizontal position (EKF_POS_HORIZ_ABS)


class SupervisorState(NamedTuple):
    phase: Phase = Phase.DISARMED
    armed_us: int = 0
    landed_since_us: int | None = None
    blind_since_us: int = 0
    land_maybe: bool = False
    position_lost: bool = False  # POSITION_LOST raised and not yet answered by POSITION_OK


def supervise(s: SupervisorState, inp: SupervisorInputs, p: SupervisorParams
              ) -> tuple[SupervisorState, tuple[Event, ...]]:
    """One step of the detectors (50–400 Hz); returns the new state and the events raised."""
    now = inp.now_us
    phase = s.phase
    events: list[Event] = []
    landed_since = s.landed_since_us
    land_maybe = False
    if phase == Phase.GROUND:
        landed_since = None
        if p.disarm_delay > 0 and inp.idle_on_ground and now - s.armed_us > p.disarm_delay * US_PER_S:
            events.append(Event.IDLE_TIMEOUT)
    elif phase == Phase.FLYING:
        if not inp.estimate_usable:
            events.append(Event.ESTIMATE_LOST)
            landed_since = None
        else:
            # "Maybe landed" (ArduCopter's land_complete_maybe): low thrust while descending;
            # the mixer then keeps thrust over attitude and the loops stop integrating.
            land_maybe = inp.low_thrust and inp.descending
            if inp.low_thrust and inp.still and inp.descending:
                if landed_since is None:
                    landed_since = now
                elif now - landed_since >= p.land_trigger_s * US_PER_S:
                    events.append(Event.LANDED)
                    landed_since = None
            else:
                landed_since = None
    elif phase == Phase.BLIND:
        if inp.estimate_usable:
            events.append(Event.ESTIMATE_OK)
        elif now - s.blind_since_us > p.fs_ekf_time * US_PER_S:
            events.append(Event.BLIND_TIMEOUT)
    position_lost = s.position_lost
    if phase == Phase.FLYING and inp.estimate_usable and inp.position_ok == position_lost:
        events.append(Event.POSITION_OK if position_lost else Event.POSITION_LOST)
        position_lost = not position_lost
    elif phase == Phase.DISARMED:
        position_lost = False
    blind_since = s.blind_since_us
    for ev in events:
        nxt = transition(phase, ev)
        if nxt == Phase.BLIND and phase != Phase.BLIND:
            blind_since = now
        phase = nxt
    return SupervisorState(phase, s.armed_us, landed_since, blind_since, land_maybe, position_lost), tuple(events)
