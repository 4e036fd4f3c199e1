"""Gripper: a front end (state table, timers, command results) over a servo back end.

The state machine is the one ArduPilot's ``AP_Gripper`` and PX4's
``payload_deliverer`` share — IDLE → GRABBING → GRABBED → RELEASING → RELEASED, and
from RELEASED back to GRABBING on a grab — written as a transition *table* with a pure
transition function (:data:`GRIP_TRANSITIONS`, :func:`grip_transition`).

Events: ``GRAB`` / ``RELEASE`` (commands, e.g. ``MAV_CMD_DO_GRIPPER``; GRIP_AUTOCLOSE
also raises GRAB), ``CONFIRM`` (the move finished) and ``TIMEOUT`` (it did not finish
in time). Confirmation comes from the back end, by one of:

* ``GRIP_FB_TYPE = 0`` (no sensor): the move counts as done ``GRIP_ACT_TIME`` after it
  began. ArduPilot's servo back end does the same with a fixed 0.5 s
  (``SERVO_ACTUATION_TIME``); here the time is a parameter because the arm's jaws
  travel 60 mm at 0.1 m/s. TIMEOUT never happens in this mode.
* ``GRIP_FB_TYPE = 1`` (jaw switches): :class:`GripFeedback` reports ``holding`` (jaws
  closed on an object) and ``open`` (jaws fully open); CONFIRM when the one matching
  the move is true, TIMEOUT after ``GRIP_TIMEOUT`` without it. A timed-out move drops
  to IDLE (servo neutral) and its command fails.

Command results follow PX4: a command that needs the gripper to move is answered
IN_PROGRESS at once and completed (ACCEPTED or FAILED, CANCELLED when a later command
supersedes it) only when the gripper confirms, so ``COMMAND_ACK`` for DO_GRIPPER can be
sent once, with the final result. :class:`GripResult` values are MAV_RESULT codes.

Time is the injected clock, integer µs. :func:`gripper_step` is pure; :class:`Gripper`
is a small stateful wrapper for the scheduler.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum, IntEnum

from fcu.params import param

US_PER_S = 1_000_000


class GripState(IntEnum):
    """Gripper state (values as PX4's GRIPPER_STATE order, IDLE for 'unknown / at boot')."""

    IDLE = 0
    GRABBING = 1
    GRABBED = 2
    RELEASING = 3
    RELEASED = 4


class GripEvent(Enum):
    GRAB = "grab"
    RELEASE = "release"
    CONFIRM = "confirm"
    TIMEOUT = "timeout"


class GripCommand(Enum):
    """What a DO_GRIPPER asks for (MAVLink GRIPPER_ACTIONS: 0 release, 1 grab)."""

    RELEASE = 0
    GRAB = 1


class GripResult(IntEnum):
    """Result of a gripper command; values are MAVLink MAV_RESULT codes."""

    ACCEPTED = 0
    DENIED = 2
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


S, E = GripState, GripEvent
GRIP_TRANSITIONS: dict[tuple[GripState, GripEvent], GripState] = {
    (S.IDLE, E.GRAB): S.GRABBING,
    (S.IDLE, E.RELEASE): S.RELEASING,
    (S.IDLE, E.CONFIRM): S.IDLE,
    (S.IDLE, E.TIMEOUT): S.IDLE,
    (S.GRABBING, E.GRAB): S.GRABBING,  # already moving: no restart (as AP_Gripper_Servo)
    (S.GRABBING, E.RELEASE): S.RELEASING,
    (S.GRABBING, E.CONFIRM): S.GRABBED,
    (S.GRABBING, E.TIMEOUT): S.IDLE,  # jaws never reported an object: grab failed
    (S.GRABBED, E.GRAB): S.GRABBED,
    (S.GRABBED, E.RELEASE): S.RELEASING,
    (S.GRABBED, E.CONFIRM): S.GRABBED,
    (S.GRABBED, E.TIMEOUT): S.GRABBED,
    (S.RELEASING, E.GRAB): S.GRABBING,
    (S.RELEASING, E.RELEASE): S.RELEASING,
    (S.RELEASING, E.CONFIRM): S.RELEASED,
    (S.RELEASING, E.TIMEOUT): S.IDLE,  # jaws never reported open: release failed
    (S.RELEASED, E.GRAB): S.GRABBING,
    (S.RELEASED, E.RELEASE): S.RELEASED,
    (S.RELEASED, E.CONFIRM): S.RELEASED,
    (S.RELEASED, E.TIMEOUT): S.RELEASED,
}
del S, E

MOVING_STATES = frozenset({GripState.GRABBING, GripState.RELEASING})
COMMAND_GOAL = {GripCommand.GRAB: GripState.GRABBED, GripCommand.RELEASE: GripState.RELEASED}
COMMAND_EVENT = {GripCommand.GRAB: GripEvent.GRAB, GripCommand.RELEASE: GripEvent.RELEASE}

FB_NONE = 0
FB_SWITCH = 1


def grip_transition(state: GripState, event: GripEvent) -> GripState:
    """Next state of the table; every (state, event) pair is defined."""
    return GRIP_TRANSITIONS[(state, event)]


@dataclass(slots=True)
class GripperParams:
    """Gripper parameters (ArduPilot GRIP_* names where ArduPilot has them)."""

    enable: int = param(
        "GRIP_ENABLE", 1, "", 0, 1, "Gripper enable.", integer=True, values=((0, "Disabled"), (1, "Enabled"))
    )
    grab_pwm: int = param("GRIP_GRAB", 1900, "PWM", 1000, 2000, "Servo pulse that closes the jaws.", integer=True)
    release_pwm: int = param("GRIP_RELEASE", 1100, "PWM", 1000, 2000, "Servo pulse that opens the jaws.", integer=True)
    neutral_pwm: int = param(
        "GRIP_NEUTRAL", 1500, "PWM", 1000, 2000, "Servo pulse at boot and after a failed move.", integer=True
    )
    autoclose_s: float = param(
        "GRIP_AUTOCLOSE", 0.0, "s", 0.0, 255.0, "Close the jaws again this long after a release; 0 disables."
    )
    act_time_s: float = param(
        "GRIP_ACT_TIME",
        1.0,
        "s",
        0.1,
        10.0,
        "Without feedback, a grab or release counts as done this long after it began.",
    )
    fb_type: int = param(
        "GRIP_FB_TYPE",
        0,
        "",
        0,
        1,
        "How a move is confirmed.",
        integer=True,
        values=((0, "Timer (GRIP_ACT_TIME)"), (1, "Jaw switches")),
    )
    timeout_s: float = param(
        "GRIP_TIMEOUT", 3.0, "s", 0.5, 30.0, "With feedback, a move not confirmed in this time fails."
    )
    ack_progress: int = param(
        "GRIP_ACK", 1, "", 0, 1,
        "How DO_GRIPPER is acknowledged: 1 COMMAND_ACK IN_PROGRESS at once, then the final result when the "
        "gripper confirms; 0 only the final result (for clients that cannot take IN_PROGRESS, e.g. MAVSDK "
        "4.1's Gripper plugin). ArduPilot answers ACCEPTED before anything has moved.", integer=True,
        values=((0, "final result only"), (1, "IN_PROGRESS, then the final result")),
    )


@dataclass(frozen=True, slots=True)
class GripFeedback:
    """Jaw sensors: ``holding`` = closed on an object, ``open`` = fully open."""

    holding: bool
    open: bool


@dataclass(frozen=True, slots=True)
class GripperState:
    """Front-end state: table state, when it was entered (µs), the command awaiting completion."""

    state: GripState = GripState.IDLE
    since_us: int = 0
    pending: GripCommand | None = None


@dataclass(frozen=True, slots=True)
class GripperStatus:
    """Output of one step.

    pwm_us: servo pulse to write, µs. holding: a package is held (GRABBED, and with
    switches the holding switch agrees), so the arm should add its mass. result: the
    immediate answer to the command given in this step (None without one).
    completed: final results of commands answered IN_PROGRESS earlier, in order.
    """

    t_us: int
    state: GripState
    pwm_us: int
    holding: bool
    result: GripResult | None = None
    completed: tuple[tuple[GripCommand, GripResult], ...] = field(default=())


def servo_pwm(state: GripState, params: GripperParams) -> int:
    """Servo back end: pulse width (µs) for a state."""
    if not params.enable or state is GripState.IDLE:
        return int(params.neutral_pwm)
    if state in (GripState.GRABBING, GripState.GRABBED):
        return int(params.grab_pwm)
    return int(params.release_pwm)


def servo_confirmation(
    state: GripState, elapsed_us: int, feedback: GripFeedback | None, params: GripperParams
) -> GripEvent | None:
    """Servo back end: CONFIRM / TIMEOUT for a moving state, or None while still moving."""
    if state not in MOVING_STATES:
        return None
    if params.fb_type == FB_NONE:
        return GripEvent.CONFIRM if elapsed_us >= round(params.act_time_s * US_PER_S) else None
    if feedback is not None and (feedback.holding if state is GripState.GRABBING else feedback.open):
        return GripEvent.CONFIRM
    return GripEvent.TIMEOUT if elapsed_us >= round(params.timeout_s * US_PER_S) else None


def _apply(st: GripperState, event: GripEvent, t_us: int) -> GripperState:
    nxt = grip_transition(st.state, event)
    return st if nxt is st.state else replace(st, state=nxt, since_us=t_us)


def gripper_step(
    st: GripperState,
    t_us: int,
    params: GripperParams,
    command: GripCommand | None = None,
    feedback: GripFeedback | None = None,
) -> tuple[GripperState, GripperStatus]:
    """Advance the gripper to time ``t_us`` (µs), handling an optional command; pure."""
    completed: list[tuple[GripCommand, GripResult]] = []
    result: GripResult | None = None
    if command is not None:
        if not params.enable:
            result = GripResult.DENIED
        else:
            st = _apply(st, COMMAND_EVENT[command], t_us)
            if st.state is COMMAND_GOAL[command]:
                result = GripResult.ACCEPTED  # already there (GRAB while GRABBED, ...)
            else:
                result = GripResult.IN_PROGRESS
            if st.pending is not None and st.pending is not command:
                completed.append((st.pending, GripResult.CANCELLED))
            st = replace(st, pending=command if result is GripResult.IN_PROGRESS else None)
    if (
        params.enable
        and st.state is GripState.RELEASED
        and params.autoclose_s > 0.0
        and t_us - st.since_us >= round(params.autoclose_s * US_PER_S)
    ):
        st = _apply(st, GripEvent.GRAB, t_us)
    event = servo_confirmation(st.state, max(0, t_us - st.since_us), feedback, params)
    if event is not None:
        st = _apply(st, event, t_us)
        if st.pending is not None and st.state not in MOVING_STATES:
            ok = st.state is COMMAND_GOAL[st.pending]
            completed.append((st.pending, GripResult.ACCEPTED if ok else GripResult.FAILED))
            st = replace(st, pending=None)
    holding = st.state is GripState.GRABBED and (params.fb_type == FB_NONE or feedback is None or feedback.holding)
    status = GripperStatus(t_us, st.state, servo_pwm(st.state, params), holding, result, tuple(completed))
    return st, status


class Gripper:
    """Stateful wrapper around :func:`gripper_step` for the scheduler and the command handler."""

    def __init__(self, params: GripperParams, t_us: int = 0) -> None:
        self.params = params
        self._st = GripperState(since_us=t_us)
        self._last = GripperStatus(t_us, GripState.IDLE, servo_pwm(GripState.IDLE, params), False)
        self._completed: list[tuple[GripCommand, GripResult]] = []

    @property
    def state(self) -> GripState:
        return self._st.state

    @property
    def status(self) -> GripperStatus:
        """Output of the latest step."""
        return self._last

    def _step(self, t_us: int, command: GripCommand | None, feedback: GripFeedback | None) -> GripperStatus:
        self._st, self._last = gripper_step(self._st, t_us, self.params, command, feedback)
        self._completed.extend(self._last.completed)
        return self._last

    def grab(self, t_us: int) -> GripResult:
        """Start closing; returns ACCEPTED (already grabbed), IN_PROGRESS or DENIED."""
        result = self._step(t_us, GripCommand.GRAB, None).result
        assert result is not None
        return result

    def release(self, t_us: int) -> GripResult:
        """Start opening; returns ACCEPTED (already released), IN_PROGRESS or DENIED."""
        result = self._step(t_us, GripCommand.RELEASE, None).result
        assert result is not None
        return result

    def update(self, t_us: int, feedback: GripFeedback | None = None) -> GripperStatus:
        """Periodic update (≥ 10 Hz): timers, confirmation, autoclose."""
        return self._step(t_us, None, feedback)

    def pwm_us(self) -> int:
        """Servo pulse width for the current state, µs."""
        return servo_pwm(self._st.state, self.params)

    def take_completed(self) -> list[tuple[GripCommand, GripResult]]:
        """Final command results since the last call (for the deferred COMMAND_ACK)."""
        out, self._completed = self._completed, []
        return out


def command_from_mav_action(action: int) -> GripCommand:
    """DO_GRIPPER param2 (GRIPPER_ACTIONS: 0 release, 1 grab) → command; ValueError otherwise."""
    return GripCommand(int(action))
