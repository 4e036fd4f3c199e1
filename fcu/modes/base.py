"""The flight-mode protocol, the mode table and the pure mode-transition function.

A mode (modelled on ArduCopter's ``Mode`` class and PX4's ``FlightTask``) turns the
vehicle state, the pilot's sticks and its own targets into a setpoint, once per
position-loop tick (100 Hz):

- a :class:`~fcu.messages.TrajectorySetpoint` for the position-controlled modes (GUIDED,
  AUTO, LOITER, RTL, LAND, BRAKE): the full cascade flies it;
- a :class:`ManualSetpoint` for the pilot modes (STABILIZE, ALT_HOLD): lean angles and
  yaw rate from the sticks, with either a throttle (STABILIZE) or a climb rate (ALT_HOLD).

Modes read the world only through a :class:`ModeContext` built by the vehicle each tick;
they never import the vehicle. Which mode may follow which is decided by the pure
:func:`next_mode`, from a :class:`ModeRequirements` row per mode and the
:class:`ModeConditions` of the moment, so that the table can be tested exhaustively.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple, Protocol

from fcu.messages import TrajectorySetpoint, Vec3, VehicleState

# ArduCopter mode numbers (ArduCopter/mode.h, enum class Number)
STABILIZE = 0
ALT_HOLD = 2
AUTO = 3
GUIDED = 4
LOITER = 5
RTL = 6
LAND = 9
BRAKE = 17


class ManualSetpoint(NamedTuple):
    """A pilot-mode demand.

    roll_rad / pitch_rad: lean angles (FRD, rad); yaw_rate_rad_s: heading rate;
    throttle_frac: collective 0..1 (STABILIZE; None otherwise); climb_rate_m_s: up-positive
    vertical speed demand (ALT_HOLD; None otherwise); yaw_rad: the heading to hold when the
    yaw stick is centred.
    """

    t_us: int
    roll_rad: float
    pitch_rad: float
    yaw_rate_rad_s: float
    yaw_rad: float
    throttle_frac: float | None = None
    climb_rate_m_s: float | None = None


ModeOutput = TrajectorySetpoint | ManualSetpoint


class RcInput(NamedTuple):
    """Pilot sticks, normalised: roll, pitch, yaw in [-1, 1] (positive roll = right side
    down, positive pitch = nose up, positive yaw = clockwise seen from above), throttle in
    [0, 1]. t_us: time of the last update (0 = never); valid: heard within RC_TIMEOUT."""

    t_us: int = 0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    throttle: float = 0.0
    valid: bool = False


@dataclass(slots=True)
class ModeContext:
    """What a mode may read in one update: time, state, sticks, home, and flight phase.

    est: the estimate flown on; yaw_rad: its heading; rc: the pilot's sticks;
    home_ned_m: home in the local frame (None until set); flying: airborne;
    payload_busy: a gripper or manipulator action is in progress (AUTO and GUIDED hold
    their next leg until it ends); manip_stowed: the arm is folded (or not fitted);
    armed: the motors are armed; position_ok: the estimate has a horizontal position.
    """

    now_us: int
    est: VehicleState
    yaw_rad: float
    rc: RcInput
    home_ned_m: Vec3 | None
    flying: bool
    payload_busy: bool = False
    manip_stowed: bool = True
    armed: bool = False
    position_ok: bool = True  # the estimate has a horizontal position (LAND descends level without one)
    velocity_ok: bool = True  # its horizontal velocity is measured or dead-reckoned, not a constant-position guess


class Mode(Protocol):
    """Contract of every flight mode."""

    number: int
    name: str
    requires_position: bool  # needs a valid position estimate to start and to continue
    allows_arming: bool  # the vehicle may be armed in this mode
    manual_throttle: bool  # the pilot's throttle drives the collective (STABILIZE)

    def enter(self, ctx: ModeContext) -> None:
        """Take over from the previous mode; set targets from the current state."""
        ...

    def update(self, ctx: ModeContext) -> ModeOutput:
        """The setpoint for this position-loop tick."""
        ...

    def exit(self, ctx: ModeContext) -> None:
        """Hand over to the next mode (release what the mode holds)."""
        ...


@dataclass(frozen=True, slots=True)
class ModeRequirements:
    """One row of the mode table: what a mode needs to be entered."""

    number: int
    name: str
    requires_position: bool
    allows_arming: bool
    requires_rc: bool = False  # pilot modes need live sticks while flying
    requires_home: bool = False  # RTL
    requires_mission: bool = False  # AUTO
    requires_flying: bool = False  # (no mode here needs it; kept for the table's completeness)


MODE_TABLE: dict[int, ModeRequirements] = {
    STABILIZE: ModeRequirements(STABILIZE, "STABILIZE", False, True, requires_rc=True),
    ALT_HOLD: ModeRequirements(ALT_HOLD, "ALT_HOLD", False, True, requires_rc=True),
    AUTO: ModeRequirements(AUTO, "AUTO", True, False, requires_mission=True),
    GUIDED: ModeRequirements(GUIDED, "GUIDED", True, True),
    LOITER: ModeRequirements(LOITER, "LOITER", True, True),
    RTL: ModeRequirements(RTL, "RTL", True, False, requires_home=True),
    LAND: ModeRequirements(LAND, "LAND", False, False),  # as ArduCopter's: it lands without a position too
    # BRAKE: unlike ArduCopter, armable on the ground, because MAVSDK's Action.arm() switches to
    # BRAKE (its "hold") before arming.
    BRAKE: ModeRequirements(BRAKE, "BRAKE", True, True),
}
MODE_NAMES = {n: r.name for n, r in MODE_TABLE.items()}
MODE_NUMBERS = {r.name: n for n, r in MODE_TABLE.items()}


class ModeConditions(NamedTuple):
    """The vehicle's condition when a mode change is asked for."""

    position_ok: bool
    armed: bool
    flying: bool
    rc_ok: bool
    home_set: bool
    mission_items: int  # navigation-bearing items after home (0: no mission)


class ModeChange(Enum):
    """Outcome of :func:`next_mode`."""

    CHANGED = "changed"
    UNCHANGED = "unchanged"  # asked for the mode it is in
    UNKNOWN_MODE = "unknown mode"
    NEEDS_POSITION = "needs a position estimate"
    NEEDS_RC = "needs RC input while flying"
    NEEDS_HOME = "needs a home position"
    NEEDS_MISSION = "needs a mission"
    NOT_WHILE_ARMED_ON_GROUND = "cannot be armed in this mode"


def next_mode(current: int, requested: int, cond: ModeConditions) -> tuple[int, ModeChange]:
    """The mode the vehicle will be in after asking for ``requested`` (pure, total).

    Returns (mode number, outcome). A refused change leaves ``current``. The rules, in
    order: unknown modes are refused; asking for the current mode changes nothing;
    position-controlled modes need a position; pilot modes need live RC while flying;
    RTL needs home; AUTO needs a mission; while armed on the ground, only modes that
    allow arming may be entered (the vehicle would otherwise sit armed in a mode that
    cannot take off).
    """
    req = MODE_TABLE.get(requested)
    if req is None:
        return current, ModeChange.UNKNOWN_MODE
    if requested == current:
        return current, ModeChange.UNCHANGED
    if req.requires_position and not cond.position_ok:
        return current, ModeChange.NEEDS_POSITION
    if req.requires_rc and cond.flying and not cond.rc_ok:
        return current, ModeChange.NEEDS_RC
    if req.requires_home and not cond.home_set:
        return current, ModeChange.NEEDS_HOME
    if req.requires_mission and cond.mission_items == 0:
        return current, ModeChange.NEEDS_MISSION
    if cond.armed and not cond.flying and not req.allows_arming and requested not in (AUTO, LAND):
        return current, ModeChange.NOT_WHILE_ARMED_ON_GROUND
    return requested, ModeChange.CHANGED
