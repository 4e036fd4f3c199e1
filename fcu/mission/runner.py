"""Mission runner: sequences the stored mission through injected callbacks (AP_Mission style).

The runner knows nothing of the vehicle. It is given the stored mission (item 0 is home
and never runs) and three callbacks: ``start_cmd`` begins a command (False = the vehicle
cannot), ``verify_cmd`` says whether a started command has finished, ``on_complete`` is
called once when the mission ends. ``on_event`` receives human-readable lines for
STATUSTEXT. There is no clock here: time-based commands (NAV_DELAY, CONDITION_DELAY,
NAV_LOITER_TIME) are verified by the vehicle, which has one.

Two tracks run side by side, as in ArduPilot's ``AP_Mission``:

* the **nav** track holds one navigation command (:data:`~fcu.mission.items.NAV_COMMANDS`)
  at a time. When it verifies it is *reached* (queued for MISSION_ITEM_REACHED, the
  final one included) and the runner walks forward to the next nav command.
* the **do** track runs the do and condition commands found on that walk, i.e. the ones
  stored between the nav command just reached and the next one, one at a time and in
  order. The first starts during the walk, before the next nav command (it precedes it in
  the list); each later one starts on the update after its predecessor verified. A
  condition (CONDITION_DELAY, CONDITION_YAW) or a slow do command (DO_GRIPPER until the
  jaws confirm, MANIP_REACH until the arm holds) therefore holds back the do commands
  after it, never the nav track. When the next nav command is reached first, the do
  commands of the leg that have not finished are dropped (ArduPilot: "if the condition
  is not met before the waypoint is reached, the do commands are skipped"); an event
  names each one.

DO_JUMP (param1 target seq, param2 repeat count, -1 = forever) is resolved during the
walk and never reaches ``start_cmd``. Its counter (per jump item) counts jumps taken and
is cleared by :meth:`MissionRunner.start`, a new mission, and set_current on a finished
mission. A jump whose target is not an item 1..total is skipped with an event. A walk
that visits more than one pass over the mission plus :data:`WALK_EXTRA_STEPS` items
without finding a nav command the vehicle accepts (a loop of jumps or of do commands)
ends the mission with an event, as ArduPilot gives up after a bounded search.

The mission state (MAVLink MISSION_STATE) follows :data:`MISSION_TRANSITIONS`, a table
with a pure transition function, :func:`mission_transition`.

Calls are deterministic: the same mission, callbacks and call sequence give the same
starts and events. Control calls (start, resume, set_current) take effect on the next
:meth:`MissionRunner.update`, so no vehicle callback runs from inside a command handler.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from enum import Enum, IntEnum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.mission.items import DO_JUMP, MissionItem

HOME_SEQ = 0  # item 0 is home: stored, never executed
FIRST_SEQ = 1  # execution starts here
JUMP_REPEAT_FOREVER = -1  # DO_JUMP param2 for an endless loop
# A walk from one nav command to the next visits each item once when there are no jumps; this many more
# visits (jump repetitions, refused nav commands) are allowed before the runner gives up on a loop. ArduPilot
# bounds the same search (64 jumps per look-up, 255 skipped do commands per advance).
WALK_EXTRA_STEPS = 255
# MISSION_ITEM_REACHED is sent from this queue every tick; if the vehicle stops draining it, the oldest go.
REACHED_QUEUE_LEN = 32
# MISSION_CURRENT.total "UINT16_MAX if no mission is present on the vehicle" (common.xml, pymavlink 2.4.50).
TOTAL_NO_MISSION = 0xFFFF
DROPPED_NAMED_MAX = 4  # dropped do commands named one by one in events; the rest are counted


class MissionState(IntEnum):
    """MAVLink MISSION_STATE (values from the dialect)."""

    NO_MISSION = mavlink.MISSION_STATE_NO_MISSION  # 1
    NOT_STARTED = mavlink.MISSION_STATE_NOT_STARTED  # 2
    ACTIVE = mavlink.MISSION_STATE_ACTIVE  # 3
    PAUSED = mavlink.MISSION_STATE_PAUSED  # 4
    COMPLETE = mavlink.MISSION_STATE_COMPLETE  # 5


class MissionEvent(Enum):
    """What moves the mission state."""

    LOADED = "loaded"  # the store holds a mission with at least one item after home
    CLEARED = "cleared"  # the store holds home only (or nothing)
    START = "start"  # run from item 1
    RESUME = "resume"  # run from where it stood
    STOP = "stop"  # pause
    SET_CURRENT = "set_current"  # MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT
    FINISH = "finish"  # the last nav command was reached, or no nav command could be found


S, E = MissionState, MissionEvent
MISSION_TRANSITIONS: dict[tuple[MissionState, MissionEvent], MissionState] = {
    (S.NO_MISSION, E.LOADED): S.NOT_STARTED,
    (S.NO_MISSION, E.CLEARED): S.NO_MISSION,
    (S.NO_MISSION, E.START): S.NO_MISSION,  # nothing to run
    (S.NO_MISSION, E.RESUME): S.NO_MISSION,
    (S.NO_MISSION, E.STOP): S.NO_MISSION,
    (S.NO_MISSION, E.SET_CURRENT): S.NO_MISSION,
    (S.NO_MISSION, E.FINISH): S.NO_MISSION,
    (S.NOT_STARTED, E.LOADED): S.NOT_STARTED,
    (S.NOT_STARTED, E.CLEARED): S.NO_MISSION,
    (S.NOT_STARTED, E.START): S.ACTIVE,
    (S.NOT_STARTED, E.RESUME): S.ACTIVE,
    (S.NOT_STARTED, E.STOP): S.NOT_STARTED,  # PAUSED means "was active"
    (S.NOT_STARTED, E.SET_CURRENT): S.NOT_STARTED,  # will begin there
    (S.NOT_STARTED, E.FINISH): S.NOT_STARTED,
    (S.ACTIVE, E.LOADED): S.NOT_STARTED,  # a new mission never runs without start / resume
    (S.ACTIVE, E.CLEARED): S.NO_MISSION,
    (S.ACTIVE, E.START): S.ACTIVE,
    (S.ACTIVE, E.RESUME): S.ACTIVE,  # re-entering AUTO: the current commands restart
    (S.ACTIVE, E.STOP): S.PAUSED,
    (S.ACTIVE, E.SET_CURRENT): S.ACTIVE,
    (S.ACTIVE, E.FINISH): S.COMPLETE,
    (S.PAUSED, E.LOADED): S.NOT_STARTED,
    (S.PAUSED, E.CLEARED): S.NO_MISSION,
    (S.PAUSED, E.START): S.ACTIVE,
    (S.PAUSED, E.RESUME): S.ACTIVE,
    (S.PAUSED, E.STOP): S.PAUSED,
    (S.PAUSED, E.SET_CURRENT): S.PAUSED,
    (S.PAUSED, E.FINISH): S.PAUSED,
    (S.COMPLETE, E.LOADED): S.NOT_STARTED,
    (S.COMPLETE, E.CLEARED): S.NO_MISSION,
    (S.COMPLETE, E.START): S.ACTIVE,
    (S.COMPLETE, E.RESUME): S.ACTIVE,  # ArduPilot: resuming a finished mission starts it again
    (S.COMPLETE, E.STOP): S.COMPLETE,
    # DO_SET_MISSION_CURRENT: "Resetting also explicitly changes a mission state of MISSION_STATE_COMPLETE to
    # MISSION_STATE_PAUSED", so that resume() flies from the new item.
    (S.COMPLETE, E.SET_CURRENT): S.PAUSED,
    (S.COMPLETE, E.FINISH): S.COMPLETE,
}
del S, E


def mission_transition(state: MissionState, event: MissionEvent) -> MissionState:
    """Next mission state; every (state, event) pair is defined."""
    return MISSION_TRANSITIONS[(state, event)]


class MissionRunner:
    """Runs the stored mission through the vehicle's start / verify callbacks.

    items: returns the stored mission, index = seq, item 0 = home (read on every update,
      so it always refers to the store's current content).
    start_cmd(item): begin a nav, do or condition command; False = the vehicle cannot,
      and the runner skips it (with an event).
    verify_cmd(item): True once a started command has finished; called once per update
      for the active nav command and for the active do command.
    on_complete(): the mission has ended; called once per run.
    on_event(text): human-readable events for STATUSTEXT (None: dropped).
    restart_on_resume: ArduPilot's MIS_RESTART = 1: :meth:`resume` starts from item 1.

    :meth:`update` is meant to run at 10 Hz or more (100 Hz here).
    """

    def __init__(
        self,
        items: Callable[[], Sequence[MissionItem]],
        start_cmd: Callable[[MissionItem], bool],
        verify_cmd: Callable[[MissionItem], bool],
        on_complete: Callable[[], None],
        on_event: Callable[[str], None] | None = None,
        *,
        restart_on_resume: bool = False,
    ) -> None:
        self._items = items
        self._start_cmd = start_cmd
        self._verify_cmd = verify_cmd
        self._on_complete = on_complete
        self._on_event = on_event
        self.restart_on_resume = restart_on_resume
        self._state = MissionState.NO_MISSION
        self._nav: MissionItem | None = None  # started and not yet verified
        self._current = HOME_SEQ  # seq of the latest nav command chosen (MISSION_CURRENT.seq)
        self._do: MissionItem | None = None  # the do / condition command running
        self._do_queue: deque[MissionItem] = deque()  # the rest of this leg's do commands, in order
        self._next_from: int | None = None  # next update walks from this seq (start, set_current)
        self._restart_leg = False  # next update starts the current commands again (resume)
        self._jumps_taken: dict[int, int] = {}  # DO_JUMP seq -> times its jump was taken
        self._reached: deque[int] = deque(maxlen=REACHED_QUEUE_LEN)
        self.mission_changed()

    # --- what the vehicle reports ------------------------------------------------------------------------

    @property
    def mission_state(self) -> MissionState:
        """MISSION_CURRENT.mission_state."""
        return self._state

    @property
    def current_seq(self) -> int:
        """MISSION_CURRENT.seq: the active nav command's seq (ArduPilot reports the nav index).

        A set_current not yet taken up by an update reports the requested seq, so that the
        MISSION_CURRENT sent in answer to it shows the new item. 0 when there is no mission.
        """
        if self._state is MissionState.NO_MISSION:
            return HOME_SEQ
        return self._next_from if self._next_from is not None else self._current

    @property
    def item_count(self) -> int:
        """Number of stored items, home included."""
        return len(self._items())

    @property
    def total(self) -> int:
        """MISSION_CURRENT.total: items after home, so the last item's seq equals it; UINT16_MAX when none."""
        n = self.item_count
        return n - 1 if n > 1 else TOTAL_NO_MISSION

    @property
    def nav_item(self) -> MissionItem | None:
        """The nav command running (started, not yet verified), if any."""
        return self._nav

    @property
    def do_item(self) -> MissionItem | None:
        """The do or condition command running, if any."""
        return self._do

    @property
    def do_pending(self) -> tuple[MissionItem, ...]:
        """The do / condition command running and those waiting after it on this leg, in order."""
        return tuple(([] if self._do is None else [self._do]) + list(self._do_queue))

    def jumps_taken(self, seq: int) -> int:
        """How many times the DO_JUMP at ``seq`` has jumped in this run."""
        return self._jumps_taken.get(seq, 0)

    def take_reached(self) -> list[int]:
        """Seqs of the nav commands reached since the last call, oldest first (for MISSION_ITEM_REACHED)."""
        out = list(self._reached)
        self._reached.clear()
        return out

    # --- control ------------------------------------------------------------------------------------------

    def start(self) -> bool:
        """Run from item 1 with the jump counters cleared; False if there is no mission."""
        if not self._has_mission():
            self._emit("Mission: no mission to start")
            return False
        self._drop_commands()
        self._jumps_taken.clear()
        self._next_from = FIRST_SEQ
        self._state = mission_transition(self._state, MissionEvent.START)
        return True

    def resume(self, restart: bool | None = None) -> bool:
        """Continue the mission (entering AUTO); False if there is no mission.

        restart: start from item 1 instead (None: the constructor's ``restart_on_resume``,
        MIS_RESTART). A finished mission starts again from item 1, as in ArduPilot (call
        :meth:`set_current` first to choose another item); a never-started one from item 1
        or the item set by :meth:`set_current`. A paused or running one starts its current
        commands again, the do command first and then the nav command, as ArduPilot does
        when AUTO is re-entered, so that the vehicle sets its target anew.
        """
        if not self._has_mission():
            return False
        restart_now = self.restart_on_resume if restart is None else restart
        if restart_now or self._state is MissionState.COMPLETE:
            return self.start()
        if self._next_from is None:
            if self._nav is not None:
                self._restart_leg = True
            elif self._state is MissionState.NOT_STARTED:
                self._next_from = FIRST_SEQ
            else:  # paused between commands (cannot happen after an update): fly the current item again
                self._next_from = max(self._current, FIRST_SEQ)
        self._state = mission_transition(self._state, MissionEvent.RESUME)
        return True

    def stop(self) -> None:
        """Pause: nothing is started or verified until start / resume (commands are kept)."""
        self._state = mission_transition(self._state, MissionEvent.STOP)

    def set_current(self, seq: int, reset_jumps: bool = False) -> bool:
        """Make ``seq`` the next item to run (MISSION_SET_CURRENT, DO_SET_MISSION_CURRENT).

        seq: a nav item (flown next) or a do item (run, then the nav command after it); 0
        means 1 with the jump counters cleared (ArduPilot: restart the mission); -1 with
        ``reset_jumps`` only clears the counters (DO_SET_MISSION_CURRENT param1 = -1).
        reset_jumps: clear the DO_JUMP counters (DO_SET_MISSION_CURRENT param2 = 1).
        A running mission leaves its current commands on the next update (not reached);
        a paused or not-started one will begin there on resume; a finished one becomes
        PAUSED, counters cleared, and resume flies from there. False (nothing changes) for
        a seq outside 0..total or when there is no mission.
        """
        if not self._has_mission():
            return False
        n = self.item_count
        if not (HOME_SEQ <= seq < n or (seq == -1 and reset_jumps)):
            return False
        if reset_jumps or seq == HOME_SEQ or self._state is MissionState.COMPLETE:
            self._jumps_taken.clear()
        if seq == -1:
            if self._state is MissionState.COMPLETE:
                self._next_from = max(self._current, FIRST_SEQ)  # the current item, flown again on resume
        else:
            self._next_from = max(seq, FIRST_SEQ)
            self._restart_leg = False
        self._state = mission_transition(self._state, MissionEvent.SET_CURRENT)
        return True

    def mission_changed(self) -> None:
        """The store holds a new mission (upload, clear, partial write).

        ArduPilot keeps running a replaced mission at the same index when it can; here the
        old commands are dropped and the new mission waits for start / resume (state
        NOT_STARTED, or NO_MISSION for home only), current seq 1: a vehicle in AUTO then
        holds its last target instead of flying to items it has not been asked to fly.
        """
        was_running = self._state in (MissionState.ACTIVE, MissionState.PAUSED) and self._nav is not None
        self._drop_commands()
        self._jumps_taken.clear()
        self._next_from = None
        has = self.item_count > 1
        self._state = mission_transition(self._state, MissionEvent.LOADED if has else MissionEvent.CLEARED)
        self._current = FIRST_SEQ if has else HOME_SEQ
        if was_running:
            self._emit("Mission: changed while running; stopped, start or resume to fly the new one")

    # --- the loop -----------------------------------------------------------------------------------------

    def update(self) -> None:
        """One step: verify or advance the nav track, then verify or advance the do track."""
        if self._state is not MissionState.ACTIVE:
            return
        items = self._items()
        if len(items) <= 1:  # the store was emptied without mission_changed()
            self.mission_changed()
            return
        if self._restart_leg:
            self._restart_leg = False
            if not self._restart_current(items):
                self._finish()
                return
        elif self._next_from is not None or self._nav is None:
            first = self._next_from if self._next_from is not None else self._current + 1
            self._next_from = None
            reason = f"current item set to {first}"
            if self._nav is not None:
                self._emit(f"Mission: {self._current} {self._nav.name()} left: {reason}")
                self._nav = None
            if not self._walk(items, first, leg_reason=reason):
                self._finish()
                return
        elif self._verify_cmd(self._nav):
            reached = self._nav
            self._nav = None
            self._reached.append(self._current)
            self._emit(f"Mission: reached {self._current} {reached.name()}")
            if not self._walk(items, self._current + 1, leg_reason=f"nav {self._current} was reached"):
                self._finish()
                return
        self._step_do_track()

    # --- internals ----------------------------------------------------------------------------------------

    def _has_mission(self) -> bool:
        """The store holds items after home; a store filled without mission_changed() is taken as loaded."""
        if self.item_count <= 1:
            return False
        if self._state is MissionState.NO_MISSION:
            self._state = mission_transition(self._state, MissionEvent.LOADED)
            self._current = FIRST_SEQ
        return True

    def _emit(self, text: str) -> None:
        if self._on_event is not None:
            self._on_event(text)

    def _drop_commands(self) -> None:
        self._nav = None
        self._do = None
        self._do_queue.clear()
        self._restart_leg = False

    def _abandon_do_track(self, reason: str) -> None:
        """Drop the do commands of the leg just left, saying which ones did not finish or run."""
        if self._do is not None:
            self._emit(f"Mission: {self._do.seq} {self._do.name()} not finished: {reason}")
        # A loop of do commands can queue hundreds; name a few and count the rest.
        for item in list(self._do_queue)[:DROPPED_NAMED_MAX]:
            self._emit(f"Mission: {item.seq} {item.name()} not run: {reason}")
        if len(self._do_queue) > DROPPED_NAMED_MAX:
            self._emit(f"Mission: {len(self._do_queue) - DROPPED_NAMED_MAX} more do commands not run: {reason}")
        self._do = None
        self._do_queue.clear()

    def _try_start(self, item: MissionItem) -> bool:
        self._emit(f"Mission: {item.seq} {item.name()}")
        if self._start_cmd(item):
            return True
        self._emit(f"Mission: {item.seq} {item.name()} refused, skipped")
        return False

    def _step_do_track(self) -> None:
        """Verify the running do command, or start the next one of the leg (one step per update)."""
        if self._do is not None:
            if self._verify_cmd(self._do):
                self._do = None
        elif self._do_queue:
            item = self._do_queue.popleft()
            if self._try_start(item):
                self._do = item

    def _restart_current(self, items: Sequence[MissionItem]) -> bool:
        """Start the current do and nav commands again (resume); False if the mission has ended."""
        if self._do is not None and not self._try_start(self._do):
            self._do = None
        assert self._nav is not None  # resume() sets the flag only with a nav command loaded
        if self._try_start(self._nav):
            return True
        self._nav = None
        # The refused nav command's leg goes on: its do commands still run while the next nav is flown.
        return self._walk(items, self._current + 1, leg_reason=None)

    def _walk(self, items: Sequence[MissionItem], first: int, leg_reason: str | None) -> bool:
        """Walk from ``first`` to the next nav command the vehicle accepts and start it.

        Jumps are followed (and counted); do and condition commands met on the way make up
        the new leg's do track, the first started at once. leg_reason: why the previous
        leg's do commands are dropped (None: the leg goes on). Returns False when the
        mission has ended (end of the list, or the search bound was hit).
        """
        if leg_reason is not None:
            self._abandon_do_track(leg_reason)
        seq = max(first, FIRST_SEQ)
        steps_left = len(items) + WALK_EXTRA_STEPS
        while seq < len(items):
            if steps_left == 0:
                self._emit(f"Mission: no nav command found after {WALK_EXTRA_STEPS} extra steps (jump loop?), ended")
                return False
            steps_left -= 1
            item = items[seq]
            if item.command == DO_JUMP:
                seq = self._follow_jump(seq, item, len(items))
            elif item.is_nav:
                self._current = seq
                if self._try_start(item):
                    self._nav = item
                    return True
                seq += 1
            else:
                if self._do is None and not self._do_queue:
                    if self._try_start(item):
                        self._do = item
                else:
                    self._do_queue.append(item)
                seq += 1
        return False

    def _follow_jump(self, seq: int, item: MissionItem, n_items: int) -> int:
        """Seq to continue the walk from after the DO_JUMP at ``seq``; counts the jump if taken."""
        target, repeat = item.param1, item.param2
        if not (math.isfinite(target) and target == int(target) and FIRST_SEQ <= target < n_items
                and math.isfinite(repeat)):
            self._emit(f"Mission: {seq} DO_JUMP to bad target {target:g}, skipped")
            return seq + 1
        times = int(repeat)  # MAVLink float → repeat count, truncated as ArduPilot stores it (int16)
        if times == JUMP_REPEAT_FOREVER:
            return int(target)
        taken = self._jumps_taken.get(seq, 0)
        if taken < times:
            self._jumps_taken[seq] = taken + 1
            self._emit(f"Mission: {seq} Jump {taken + 1}/{times}")
            return int(target)
        return seq + 1

    def _finish(self) -> None:
        """The mission has ended: COMPLETE, the rest of the do track dropped, on_complete once."""
        # A do command started by the last walk (ArduPilot starts the first do after the last nav) is left to
        # the vehicle; nothing verifies it any more. The ones queued after it never run.
        self._do = None
        self._abandon_do_track("the mission ended")
        self._nav = None
        self._state = mission_transition(self._state, MissionEvent.FINISH)
        self._emit("Mission: complete")
        self._on_complete()
