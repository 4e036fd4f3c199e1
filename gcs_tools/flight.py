"""``quadarm fly``: upload a mission, take off, fly it in AUTO and follow it to the end.

The sequence is what a ground-station script does with any ArduCopter: upload; GUIDED;
wait for the pre-arm checks (at most :data:`PREARM_WAIT_S`; then it arms anyway, to hear
the reason); arm; when the first navigation item is NAV_TAKEOFF, a GUIDED
take-off to its altitude and a wait until 90 % of it is reached; then AUTO and
MISSION_START (which starts the mission from its first item; a NAV_TAKEOFF reached
already completes at once). Without a NAV_TAKEOFF first the mission is started on the
ground, and what happens then is the vehicle's affair (this one flies nothing but a
take-off from the ground: it says so, and ``fly`` times out).

:class:`MissionFollower` then judges the flight from the vehicle's messages alone, with
no I/O and no clock of its own, so its rules are unit-tested on made-up messages:
MISSION_CURRENT (the item flown, MISSION_STATE), MISSION_ITEM_REACHED, HEARTBEAT (mode,
armed), STATUSTEXT (the reasons). The mission is over when MISSION_STATE says COMPLETE
(after it said ACTIVE) — or, from a vehicle that does not report MISSION_STATE, when the
last navigation item is reached — and, when the mission lands (NAV_LAND or
NAV_RETURN_TO_LAUNCH), the vehicle has disarmed. Leaving AUTO before that (a failsafe's
LAND or RTL, a pilot) or disarming before it fails the flight, with the vehicle's last
warnings as the reason.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from fcu.mission import items as mi
from gcs_tools.mission import FlightPlan
from gcs_tools.vehicle import MAV, Message, Vehicle, VehicleError, VehicleTimeoutError, mode_name, mode_number

AUTO = mode_number("AUTO")
GUIDED = mode_number("GUIDED")
TAKEOFF_REACHED_FRACTION = 0.9  # the GUIDED take-off counts as done at this fraction of its altitude
DISARM_GRACE_S = 3.0  # disarmed before COMPLETE was heard: how long to wait for it, s
PREARM_WAIT_S = 30.0  # longest wait for the pre-arm checks (the estimator converging), s
REASONS_SHOWN = 3  # the last warnings quoted in a failure


class FlightError(VehicleError, RuntimeError):
    """The flight failed: the vehicle left AUTO, disarmed early, or a step was refused; the message says why."""


class FlightTimeoutError(VehicleTimeoutError):
    """The flight did not finish within its time-out; the message says where the vehicle was."""


def _state_name(state: int) -> str:
    entry = MAV.enums["MISSION_STATE"].get(state)
    return entry.name.removeprefix("MISSION_STATE_") if entry is not None else str(state)


@dataclass
class MissionFollower:
    """The verdict on a mission in flight, from the vehicle's messages (see the module docstring).

    Feed every message to :meth:`feed`, which returns progress lines. :attr:`done`: the
    mission is over as it should be; :attr:`failure`: why the flight failed, or None;
    :attr:`disarmed_early`: disarmed before the mission said COMPLETE (the caller gives it
    :data:`DISARM_GRACE_S` to say so before calling it a failure).
    """

    plan: FlightPlan
    seq: int | None = None
    total: int | None = None
    state: int = MAV.MISSION_STATE_UNKNOWN
    armed: bool = True
    mode: int | None = None
    auto_seen: bool = False  # the vehicle is known to be in AUTO (a HEARTBEAT said so, or the caller knows)
    active_seen: bool = False
    complete: bool = False
    reached: list[int] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    failure: str | None = None

    @property
    def last_nav_seq(self) -> int:
        nav = self.plan.nav_items
        return nav[-1].seq if nav else self.plan.last_seq

    @property
    def done(self) -> bool:
        return self.failure is None and self.complete and (not self.plan.lands or not self.armed)

    @property
    def disarmed_early(self) -> bool:
        return self.failure is None and self.auto_seen and not self.armed and not self.complete

    def _item_name(self, seq: int) -> str:
        items = self.plan.items
        return items[seq].name() if 0 <= seq < len(items) else f"item {seq}"

    def fail(self, what: str) -> None:
        """Record a failure (the first one counts), with the vehicle's last warnings."""
        if self.failure is None:
            why = "; ".join(self.warnings[-REASONS_SHOWN:])
            self.failure = f"{what}" + (f" (the vehicle said: {why})" if why else "")

    def feed(self, msg: Message) -> list[str]:
        """Take one message from the vehicle; returns the progress lines it makes."""
        lines: list[str] = []
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self.armed = bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode = int(msg.custom_mode)
            if self.mode == AUTO:
                self.auto_seen = True
            elif self.auto_seen and not self.complete:
                self.fail(f"the vehicle left AUTO for {mode_name(self.mode)} at item {self.seq}")
        elif mtype == "MISSION_CURRENT":
            seq, state = int(msg.seq), int(getattr(msg, "mission_state", MAV.MISSION_STATE_UNKNOWN))
            self.total = int(msg.total)
            if seq != self.seq:
                self.seq = seq
                lines.append(f"item {seq}/{self.total}: {self._item_name(seq)}")
            if state == MAV.MISSION_STATE_ACTIVE:
                self.active_seen = True
            if state != self.state and state in (MAV.MISSION_STATE_PAUSED, MAV.MISSION_STATE_COMPLETE):
                lines.append(f"mission {_state_name(state)}")
            self.state = state
            if state == MAV.MISSION_STATE_COMPLETE and (self.active_seen or self.reached):
                self.complete = True
        elif mtype == "MISSION_ITEM_REACHED":
            seq = int(msg.seq)
            self.reached.append(seq)
            lines.append(f"reached item {seq} ({self._item_name(seq)})")
            if self.state == MAV.MISSION_STATE_UNKNOWN and seq == self.last_nav_seq:
                self.complete = True  # a vehicle that does not report MISSION_STATE: the last nav item is the end
        elif mtype == "STATUSTEXT":
            text = str(msg.text).rstrip("\x00")
            if msg.severity <= MAV.MAV_SEVERITY_WARNING:
                self.warnings.append(text)
            lines.append(f"vehicle: {text}")
        return lines


@dataclass(frozen=True, slots=True)
class FlightReport:
    """How a flight ended: wall time (s), the items reached, and the last status line."""

    duration_s: float
    reached: tuple[int, ...]
    landed: bool
    status_line: str


def _left(deadline: float, where: Callable[[], str], timeout_s: float) -> float:
    left = deadline - time.monotonic()
    if left <= 0:
        raise FlightTimeoutError(f"the flight did not finish within {timeout_s:g} s: {where()}")
    return left


def _takeoff_alt_m(vehicle: Vehicle, item: mi.MissionItem, timeout_s: float) -> float:
    """NAV_TAKEOFF's altitude above the vehicle's home (m): its z, or z minus home's AMSL in an absolute frame."""
    if item.frame not in mi.ABSOLUTE_FRAMES:
        return item.z
    gp = vehicle.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT", "GLOBAL_POSITION_INT", timeout_s)
    home_amsl_m = (gp.alt - gp.relative_alt) / 1000.0
    return item.z - home_amsl_m


def fly(vehicle: Vehicle, plan: FlightPlan, progress: Callable[[str], None], timeout_s: float) -> FlightReport:
    """Fly ``plan`` on ``vehicle`` (see the module docstring) within ``timeout_s`` (s, wall clock) in all.

    ``progress`` gets one line per step and event. Raises :class:`FlightError`,
    :class:`FlightTimeoutError`, or the vehicle's own errors (a refused upload or command).
    """
    start = time.monotonic()
    deadline = start + timeout_s
    follower = MissionFollower(plan)

    def where() -> str:
        st = vehicle.status()
        return (f"at item {follower.seq if follower.seq is not None else '?'}/{plan.last_seq}, {st.mode}, "
                f"{'armed' if st.armed else 'disarmed'}, alt {st.alt_rel_m if st.alt_rel_m is not None else '?'} m")

    def say(text: str) -> None:
        alt = vehicle.alt_rel_m
        progress(f"[{time.monotonic() - start:6.1f} s] {text}" + (f"  (alt {alt:.2f} m)" if alt is not None else ""))

    vehicle.request_streams()
    say(f"uploading {len(plan.items)} items of {plan.source}")
    vehicle.mission_upload(plan.items, timeout_s=min(vehicle.timeout_s, _left(deadline, where, timeout_s)))
    say("MISSION_ACK: MAV_MISSION_ACCEPTED")
    vehicle.set_mode(GUIDED)  # first: the pre-arm checks include the mode (AUTO cannot be armed)
    say("mode GUIDED")
    if not vehicle.wait_armable(min(PREARM_WAIT_S, _left(deadline, where, timeout_s))):
        say("the pre-arm checks have not passed yet; arming anyway to hear why")
    vehicle.arm()
    say("armed")
    takeoff = plan.takeoff
    if takeoff is not None:
        alt = _takeoff_alt_m(vehicle, takeoff, min(vehicle.timeout_s, _left(deadline, where, timeout_s)))
        vehicle.takeoff(alt)
        say(f"taking off to {alt:.2f} m")

        def climbed(m: Message) -> bool:
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == vehicle.compid and not vehicle.armed:
                said = "; ".join(vehicle.texts_since(0)[-REASONS_SHOWN:])
                raise FlightError(f"the vehicle disarmed during the take-off (the vehicle said: {said})")
            return m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt / 1000.0 >= TAKEOFF_REACHED_FRACTION * alt

        try:
            vehicle.wait(climbed, f"altitude {TAKEOFF_REACHED_FRACTION * alt:.2f} m", _left(deadline, where, timeout_s))
        except VehicleTimeoutError:
            raise FlightTimeoutError(f"the flight did not finish within {timeout_s:g} s: the take-off did not reach "
                                     f"{TAKEOFF_REACHED_FRACTION * alt:.2f} m ({where()})") from None
    mark = len(vehicle.statustexts)
    vehicle.set_mode(AUTO)
    vehicle.mission_start()
    say("mode AUTO, mission started")
    # Every message from here on was sent after the vehicle acknowledged AUTO (a MAVLink link delivers
    # in order): a HEARTBEAT in another mode means it has left AUTO, even if none in AUTO came between.
    follower.auto_seen = True
    vehicle.listeners.append(lambda m: [say(line) for line in follower.feed(m)])
    follower.warnings.extend(vehicle.texts_since(mark))
    disarmed_at: float | None = None
    try:
        while not follower.done:
            if follower.failure is not None:
                raise FlightError(follower.failure)
            if follower.disarmed_early:
                disarmed_at = disarmed_at if disarmed_at is not None else time.monotonic()
                if time.monotonic() - disarmed_at > DISARM_GRACE_S:
                    follower.fail(f"the vehicle disarmed at item {follower.seq} before the mission completed")
                    raise FlightError(follower.failure)
            vehicle.recv(min(1.0, _left(deadline, where, timeout_s)))
    finally:
        vehicle.listeners.clear()
    landed = not follower.armed
    say("mission complete; " + ("landed and disarmed" if landed else
                                 "the vehicle is still flying (the mission has no NAV_LAND or RTL)"))
    return FlightReport(time.monotonic() - start, tuple(follower.reached), landed, vehicle.status().line())
