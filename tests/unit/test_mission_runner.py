"""Mission runner: the order of starts against a fake vehicle, jumps, control calls, the state table.

The fake vehicle's verify returns True on the N-th verify after a start (N per seq), and it
records every start call with the update ("tick") it happened in, so the expected logs
below are written out by hand from AP_Mission's rules, not computed by the runner's code.
"""

import itertools

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fcu.mission.items import (
    CONDITION_DELAY,
    CONDITION_YAW,
    DO_CHANGE_SPEED,
    DO_GRIPPER,
    DO_JUMP,
    DO_SET_SERVO,
    FRAME_GLOBAL,
    FRAME_GLOBAL_RELATIVE_ALT,
    FRAME_MISSION,
    MANIP_REACH,
    MANIP_STOW,
    NAV_DELAY,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    MissionItem,
)
from fcu.mission.runner import (
    MISSION_TRANSITIONS,
    TOTAL_NO_MISSION,
    MissionEvent,
    MissionRunner,
    MissionState,
    mission_transition,
)

S, E = MissionState, MissionEvent
NAV_TICKS = 3  # default verify calls until a nav command completes
DO_TICKS = 1  # default for do / condition commands

HOME = MissionItem(0, FRAME_GLOBAL, NAV_WAYPOINT, x=473977240, y=85455675, z=488.0)


def nav(cmd: int = NAV_WAYPOINT) -> tuple[int, int, float, float]:
    return (FRAME_GLOBAL_RELATIVE_ALT, cmd, 0.0, 0.0)


def do(cmd: int = DO_SET_SERVO, p1: float = 0.0, p2: float = 0.0) -> tuple[int, int, float, float]:
    return (FRAME_MISSION, cmd, p1, p2)


def jump(target: float, repeat: float) -> tuple[int, int, float, float]:
    return do(DO_JUMP, target, repeat)


def build(*specs: tuple[int, int, float, float]) -> list[MissionItem]:
    """Home, then one item per spec with seq = its index."""
    items = [HOME]
    for seq, (frame, cmd, p1, p2) in enumerate(specs, start=1):
        items.append(MissionItem(seq, frame, cmd, p1, p2, x=473977240 + seq, y=85455675, z=5.0))
    return items


class FakeVehicle:
    """Start / verify callbacks with per-seq durations; checks that the runner verifies only live commands."""

    def __init__(self, items, ticks=None, refuse=(), **runner_kw):
        self.items = list(items)
        self.ticks = dict(ticks or {})
        self.refuse = set(refuse)
        self.tick = 0
        self.log: list[tuple[int, int]] = []  # (tick, seq) of every start call, accepted or refused
        self.accepted: list[int] = []
        self.verify_calls = 0
        self.remaining: dict[int, int] = {}
        self.live_nav: int | None = None
        self.live_do: set[int] = set()
        self.completed = 0
        self.events: list[str] = []
        self.reached: list[int] = []
        self.runner = MissionRunner(
            lambda: self.items, self.start_cmd, self.verify_cmd, self.on_complete, self.events.append, **runner_kw
        )

    def start_cmd(self, item: MissionItem) -> bool:
        assert item.command != DO_JUMP, "DO_JUMP reached the vehicle"
        assert 1 <= item.seq < len(self.items), "home or a seq outside the mission was started"
        self.log.append((self.tick, item.seq))
        if item.seq in self.refuse:
            return False
        self.accepted.append(item.seq)
        self.remaining[item.seq] = self.ticks.get(item.seq, NAV_TICKS if item.is_nav else DO_TICKS)
        if item.is_nav:
            self.live_nav = item.seq
        else:
            self.live_do = {item.seq}  # one do command at a time: a new one replaces the old
        return True

    def verify_cmd(self, item: MissionItem) -> bool:
        self.verify_calls += 1
        if item.is_nav:
            assert item.seq == self.live_nav, f"verify of nav {item.seq}, live nav is {self.live_nav}"
        else:
            assert item.seq in self.live_do, f"verify of do {item.seq} that is not running"
        self.remaining[item.seq] -= 1
        done = self.remaining[item.seq] <= 0
        if done and item.is_nav:
            self.live_nav = None
            self.live_do = set()  # reaching the nav ends its leg: its do commands must not be verified again
        elif done:
            self.live_do.discard(item.seq)
        return done

    def on_complete(self) -> None:
        self.completed += 1

    def run(self, n: int) -> None:
        for _ in range(n):
            self.tick += 1
            self.runner.update()
            self.reached.extend(self.runner.take_reached())

    def run_until_complete(self, limit: int = 10_000) -> None:
        for _ in range(limit):
            if self.runner.mission_state is S.COMPLETE:
                return
            self.run(1)
        raise AssertionError("mission did not complete")

    @property
    def starts(self) -> list[int]:
        return [seq for _, seq in self.log]


def started(items, **kw) -> FakeVehicle:
    v = FakeVehicle(items, **kw)
    assert v.runner.start()
    return v


# --- state table --------------------------------------------------------------------------------------------

EXPECTED = {  # written out independently of the implementation
    S.NO_MISSION: {E.LOADED: S.NOT_STARTED, E.CLEARED: S.NO_MISSION, E.START: S.NO_MISSION,
                   E.RESUME: S.NO_MISSION, E.STOP: S.NO_MISSION, E.SET_CURRENT: S.NO_MISSION,
                   E.FINISH: S.NO_MISSION},
    S.NOT_STARTED: {E.LOADED: S.NOT_STARTED, E.CLEARED: S.NO_MISSION, E.START: S.ACTIVE, E.RESUME: S.ACTIVE,
                    E.STOP: S.NOT_STARTED, E.SET_CURRENT: S.NOT_STARTED, E.FINISH: S.NOT_STARTED},
    S.ACTIVE: {E.LOADED: S.NOT_STARTED, E.CLEARED: S.NO_MISSION, E.START: S.ACTIVE, E.RESUME: S.ACTIVE,
               E.STOP: S.PAUSED, E.SET_CURRENT: S.ACTIVE, E.FINISH: S.COMPLETE},
    S.PAUSED: {E.LOADED: S.NOT_STARTED, E.CLEARED: S.NO_MISSION, E.START: S.ACTIVE, E.RESUME: S.ACTIVE,
               E.STOP: S.PAUSED, E.SET_CURRENT: S.PAUSED, E.FINISH: S.PAUSED},
    S.COMPLETE: {E.LOADED: S.NOT_STARTED, E.CLEARED: S.NO_MISSION, E.START: S.ACTIVE, E.RESUME: S.ACTIVE,
                 E.STOP: S.COMPLETE, E.SET_CURRENT: S.PAUSED, E.FINISH: S.COMPLETE},
}


@pytest.mark.parametrize(("state", "event"), list(itertools.product(MissionState, MissionEvent)))
def test_transition_table_matches_the_expected_table(state, event):
    assert mission_transition(state, event) is EXPECTED[state][event]


def test_transition_table_is_complete_and_uses_mavlink_values():
    assert set(MISSION_TRANSITIONS) == set(itertools.product(MissionState, MissionEvent))
    # MAVLink MISSION_STATE: 1 NO_MISSION, 2 NOT_STARTED, 3 ACTIVE, 4 PAUSED, 5 COMPLETE
    assert [int(s) for s in (S.NO_MISSION, S.NOT_STARTED, S.ACTIVE, S.PAUSED, S.COMPLETE)] == [1, 2, 3, 4, 5]


# --- nav track ----------------------------------------------------------------------------------------------

def test_nav_only_mission_runs_in_order_and_reports_every_nav_reached():
    v = started(build(nav(NAV_TAKEOFF), nav(), nav(), nav(NAV_LAND)))
    assert v.runner.mission_state is S.ACTIVE
    v.run_until_complete()
    # Each nav starts in the update in which the previous one verified (3 verifies each).
    assert v.log == [(1, 1), (4, 2), (7, 3), (10, 4)]
    assert v.reached == [1, 2, 3, 4]  # the final nav item included
    assert v.tick == 13 and v.completed == 1
    v.run(50)
    assert v.completed == 1 and v.reached == [1, 2, 3, 4] and len(v.log) == 4
    assert v.runner.current_seq == 4 and v.runner.total == 4 and v.runner.item_count == 5


def test_current_seq_follows_the_active_nav():
    v = started(build(nav(NAV_TAKEOFF), do(), nav(), nav(NAV_LAND)))
    assert v.runner.current_seq == 1  # before the first update: the first item
    seen = []
    while v.runner.mission_state is S.ACTIVE:
        v.run(1)
        seen.append(v.runner.current_seq)
    # The do item (2) is never "current" (ArduPilot reports navs); COMPLETE keeps the last nav.
    assert seen == [1, 1, 1, 3, 3, 3, 4, 4, 4, 4]


def test_take_reached_empties_the_queue():
    v = started(build(nav(), nav()), ticks={1: 1, 2: 1})
    v.run(2)
    assert v.runner.take_reached() == []  # FakeVehicle.run already took them
    assert v.reached == [1]
    v.run(1)
    assert v.reached == [1, 2]


# --- do track -----------------------------------------------------------------------------------------------

def test_do_commands_start_with_the_next_nav_first_one_before_it():
    v = started(build(nav(NAV_TAKEOFF), do(DO_CHANGE_SPEED), do(DO_SET_SERVO), nav(), nav(NAV_LAND)),
                ticks={1: 10, 4: 10, 5: 10})
    v.run_until_complete()
    # The do commands after the take-off belong to the leg to item 4: none runs during the take-off; the first
    # starts as the take-off completes, just before nav 4; the second on the next update.
    assert v.log == [(1, 1), (11, 2), (11, 4), (12, 3), (21, 5)]
    assert v.reached == [1, 4, 5]


def test_condition_delay_blocks_later_do_commands_but_not_the_nav():
    v = started(build(nav(NAV_TAKEOFF), do(CONDITION_DELAY, 5.0), do(DO_SET_SERVO), nav(), nav(NAV_LAND)),
                ticks={1: 2, 2: 5, 4: 20, 5: 2})
    v.run_until_complete()
    # nav 4 starts with the condition (tick 3); the servo waits for the condition's 5th verify (tick 7).
    assert v.log == [(1, 1), (3, 2), (3, 4), (8, 3), (23, 5)]


def test_do_commands_not_done_when_the_nav_is_reached_are_dropped():
    v = started(build(nav(NAV_TAKEOFF), do(CONDITION_YAW), do(DO_SET_SERVO), nav(), nav(NAV_LAND)),
                ticks={1: 2, 2: 30, 4: 10, 5: 2})
    v.run_until_complete()
    assert v.starts == [1, 2, 4, 5]  # the servo never runs: the condition outlasted the leg (ArduPilot)
    assert "Mission: 2 CONDITION_YAW not finished: nav 4 was reached" in v.events
    assert "Mission: 3 DO_SET_SERVO not run: nav 4 was reached" in v.events


def test_a_long_do_command_keeps_the_do_track_busy():
    v = started(build(nav(NAV_TAKEOFF), do(DO_GRIPPER, 1.0), do(MANIP_STOW), do(DO_SET_SERVO), nav(),
                      nav(NAV_LAND)), ticks={1: 2, 2: 8, 5: 40, 6: 2})
    v.run_until_complete()
    # gripper verified on its 8th call (tick 10); the stow starts next update, the servo two after.
    assert v.log == [(1, 1), (3, 2), (3, 5), (11, 3), (13, 4), (43, 6)]


def test_do_commands_after_the_last_nav_first_started_rest_dropped():
    v = started(build(nav(NAV_TAKEOFF), nav(NAV_LAND), do(DO_GRIPPER), do(DO_SET_SERVO)))
    v.run_until_complete()
    assert v.starts == [1, 2, 3]  # as ArduPilot: the walk past the last nav starts the first do, then ends
    assert v.reached == [1, 2] and v.completed == 1
    assert "Mission: 4 DO_SET_SERVO not run: the mission ended" in v.events


def test_mission_of_do_commands_only_completes_at_once():
    v = started(build(do(DO_SET_SERVO)))
    v.run(1)
    assert v.starts == [1] and v.runner.mission_state is S.COMPLETE and v.completed == 1 and v.reached == []


# --- DO_JUMP ------------------------------------------------------------------------------------------------

def test_jump_repeat_two_exact_starts_and_counters_reset_by_start():
    v = started(build(nav(NAV_TAKEOFF), nav(), nav(), jump(2, 2), nav(NAV_LAND)), ticks=dict.fromkeys(range(6), 1))
    v.run_until_complete()
    expected = [1, 2, 3, 2, 3, 2, 3, 5]
    assert v.starts == expected and v.reached == expected
    assert v.runner.jumps_taken(4) == 2
    assert "Mission: 4 Jump 1/2" in v.events and "Mission: 4 Jump 2/2" in v.events
    v.log.clear()
    assert v.runner.start()
    assert v.runner.jumps_taken(4) == 0
    v.run_until_complete()
    assert v.starts == expected and v.completed == 2


def test_jump_loop_with_a_do_command_inside():
    v = started(build(nav(NAV_TAKEOFF), nav(), do(DO_SET_SERVO), nav(), jump(2, 1), nav(NAV_LAND)))
    v.run_until_complete()
    assert v.starts == [1, 2, 3, 4, 2, 3, 4, 6]


def test_jump_repeat_zero_never_jumps():
    v = started(build(nav(), jump(1, 0), nav(NAV_LAND)))
    v.run_until_complete()
    assert v.starts == [1, 3]


def test_jump_forever_keeps_looping():
    v = started(build(nav(), nav(), jump(1, -1)), ticks={1: 1, 2: 1})
    v.run(100)
    assert v.starts == [1, 2] * 50
    assert v.runner.mission_state is S.ACTIVE and v.completed == 0
    assert len(v.reached) == 99


@pytest.mark.parametrize("target", [0, 6, -3, 1.5, float("nan")])
def test_jump_to_a_bad_target_is_skipped_with_an_event(target):
    # 6 items: valid targets are 1..5
    v = started(build(nav(), jump(target, 1), nav(), nav(), nav(NAV_LAND)))
    v.run_until_complete()
    assert v.starts == [1, 3, 4, 5]
    assert f"Mission: 2 DO_JUMP to bad target {target:g}, skipped" in v.events


def test_jump_to_the_last_item_is_valid():
    v = started(build(nav(), jump(4, 1), nav(), nav(NAV_LAND)))
    v.run_until_complete()
    assert v.starts == [1, 4]


def test_loop_of_jumps_without_nav_ends_the_mission():
    v = started(build(nav(), jump(3, -1), jump(2, -1), nav(NAV_LAND)))
    v.run(10)
    assert v.starts == [1] and v.reached == [1]
    assert v.runner.mission_state is S.COMPLETE and v.completed == 1
    assert any("jump loop" in e for e in v.events)


def test_endless_loop_of_do_commands_ends_the_mission():
    v = started(build(nav(), do(DO_SET_SERVO), jump(2, -1), nav(NAV_LAND)))
    v.run(10)
    assert v.starts == [1, 2]
    assert v.runner.mission_state is S.COMPLETE and v.completed == 1
    assert any("more do commands not run" in e for e in v.events)


def test_endless_loop_of_refused_navs_ends_the_mission():
    v = started(build(nav(), jump(1, -1)), refuse={1})
    v.run(3)
    assert v.runner.mission_state is S.COMPLETE and v.completed == 1
    assert 1 < len(v.log) < 400  # bounded search


def test_finite_loop_of_do_commands_runs_each_pass():
    # ArduPilot would run item 2 once here (its walk skips do commands once one is loaded); this runner
    # queues every pass the jump asks for.
    v = started(build(nav(), do(DO_SET_SERVO), jump(2, 3), nav(), nav(NAV_LAND)), ticks={1: 1, 4: 20, 5: 1})
    v.run_until_complete()
    assert v.log == [(1, 1), (2, 2), (2, 4), (3, 2), (5, 2), (7, 2), (22, 5)]


# --- refusals -----------------------------------------------------------------------------------------------

def test_refused_nav_is_skipped():
    v = started(build(nav(NAV_TAKEOFF), nav(), nav(), nav(NAV_LAND)), refuse={2})
    v.run_until_complete()
    assert v.starts == [1, 2, 3, 4] and v.reached == [1, 3, 4]
    assert "Mission: 2 NAV_WAYPOINT refused, skipped" in v.events


def test_refused_do_is_skipped_during_the_walk_and_on_the_do_track():
    items = build(nav(NAV_TAKEOFF), do(DO_SET_SERVO), do(DO_CHANGE_SPEED), do(DO_GRIPPER), do(MANIP_REACH),
                  nav(), nav(NAV_LAND))
    v = started(items, refuse={2, 4}, ticks={1: 2, 6: 20})
    v.run_until_complete()
    # 2 refused during the walk, so 3 takes the slot at once; 4 refused on the do track, 5 on the next update.
    assert v.log[:6] == [(1, 1), (3, 2), (3, 3), (3, 6), (4, 4), (5, 5)]
    assert "Mission: 4 DO_GRIPPER refused, skipped" in v.events


def test_do_commands_of_a_refused_navs_leg_still_run():
    v = started(build(nav(NAV_TAKEOFF), do(DO_SET_SERVO), nav(), do(DO_CHANGE_SPEED), nav(), nav(NAV_LAND)),
                refuse={3}, ticks={1: 2, 5: 20})
    v.run_until_complete()
    assert v.log[:5] == [(1, 1), (3, 2), (3, 3), (3, 5), (4, 4)]


def test_all_navs_refused_completes_without_reaching_anything():
    v = started(build(nav(), nav(NAV_LAND)), refuse={1, 2})
    v.run(5)
    assert v.starts == [1, 2] and v.reached == [] and v.completed == 1


# --- control ------------------------------------------------------------------------------------------------

def test_stop_pauses_and_resume_restarts_the_current_nav():
    v = started(build(nav(NAV_TAKEOFF), nav(), nav(NAV_LAND)), ticks={1: 5, 2: 5, 3: 5})
    v.run(2)
    v.runner.stop()
    assert v.runner.mission_state is S.PAUSED and v.runner.current_seq == 1
    calls = v.verify_calls
    v.run(20)
    assert v.starts == [1] and v.verify_calls == calls  # nothing runs while paused
    assert v.runner.resume()
    assert v.runner.mission_state is S.ACTIVE
    v.run(1)
    assert v.log == [(1, 1), (23, 1)]  # the take-off is started again (the vehicle re-sets its target)
    v.run_until_complete()
    assert v.starts == [1, 1, 2, 3] and v.reached == [1, 2, 3]


def test_resume_restarts_the_running_do_command_before_the_nav():
    v = started(build(nav(NAV_TAKEOFF), do(DO_GRIPPER), do(DO_SET_SERVO), nav(), nav(NAV_LAND)),
                ticks={1: 2, 2: 50, 4: 100})
    v.run(4)
    v.runner.stop()
    v.runner.resume()
    v.run(1)
    assert v.log == [(1, 1), (3, 2), (3, 4), (5, 2), (5, 4)]


def test_resume_while_active_restarts_the_current_commands():
    v = started(build(nav(), nav(NAV_LAND)), ticks={1: 5})
    v.run(2)
    assert v.runner.resume()
    v.run(1)
    assert v.starts == [1, 1]


@pytest.mark.parametrize("use_ctor", [True, False])
def test_restart_flag_makes_resume_start_from_the_beginning(use_ctor):
    items = build(nav(NAV_TAKEOFF), nav(), nav(), jump(2, 1), nav(NAV_LAND))
    v = FakeVehicle(items, ticks=dict.fromkeys(range(6), 1), restart_on_resume=use_ctor)
    v.runner.start()
    v.run(5)  # 1, 2, 3, jump, 2, 3
    assert v.runner.jumps_taken(4) == 1
    v.runner.stop()
    v.log.clear()
    assert v.runner.resume() if use_ctor else v.runner.resume(restart=True)
    assert v.runner.jumps_taken(4) == 0
    v.run_until_complete()
    assert v.starts == [1, 2, 3, 2, 3, 5]


def test_resume_of_a_complete_mission_starts_it_again():
    v = started(build(nav(), nav(NAV_LAND)))
    v.run_until_complete()
    v.log.clear()
    assert v.runner.resume()
    v.run_until_complete()
    assert v.starts == [1, 2] and v.completed == 2


def test_resume_of_a_not_started_mission_starts_at_item_one():
    v = FakeVehicle(build(nav(), nav(NAV_LAND)))
    assert v.runner.mission_state is S.NOT_STARTED and v.runner.current_seq == 1
    v.run(5)
    assert v.starts == []  # not started: update does nothing
    assert v.runner.resume()
    v.run_until_complete()
    assert v.starts == [1, 2]


def test_start_while_running_restarts_from_item_one():
    v = started(build(nav(), nav(), nav(NAV_LAND)))
    v.run(5)
    assert v.runner.current_seq == 2
    assert v.runner.start()
    assert v.runner.current_seq == 1
    v.run(1)
    assert v.log[-1] == (6, 1)


def test_set_current_to_a_nav_while_running():
    v = started(build(nav(NAV_TAKEOFF), nav(), nav(), nav(NAV_LAND)))
    v.run(2)
    assert v.runner.set_current(3)
    assert v.runner.current_seq == 3  # reported at once, for the MISSION_CURRENT that answers the request
    v.run(1)
    assert v.log == [(1, 1), (3, 3)]
    v.run_until_complete()
    assert v.reached == [3, 4]  # the take-off was left, not reached
    assert "Mission: 1 NAV_TAKEOFF left: current item set to 3" in v.events


def test_set_current_to_a_do_item_runs_it_then_the_nav_after_it():
    v = started(build(nav(NAV_TAKEOFF), nav(), do(DO_SET_SERVO), nav(), nav(NAV_LAND)))
    v.run(2)
    assert v.runner.set_current(3)
    v.run(1)
    assert v.log == [(1, 1), (3, 3), (3, 4)]
    assert v.runner.current_seq == 4


def test_set_current_range():
    v = started(build(nav(), nav(), nav(), nav(NAV_LAND)))  # 5 items: seq 0..4
    assert not v.runner.set_current(5)
    assert not v.runner.set_current(-1)
    assert not v.runner.set_current(-2, reset_jumps=True)
    assert v.runner.set_current(4)
    v.run(1)
    assert v.starts == [4]


def test_set_current_zero_restarts_with_counters_cleared():
    v = started(build(nav(), nav(), jump(1, 3), nav(NAV_LAND)), ticks=dict.fromkeys(range(5), 1))
    v.run(4)
    assert v.runner.jumps_taken(3) == 1
    assert v.runner.set_current(0)
    assert v.runner.jumps_taken(3) == 0 and v.runner.current_seq == 1


def test_set_current_minus_one_with_reset_clears_counters_only():
    v = started(build(nav(), nav(), jump(1, 3), nav(NAV_LAND)), ticks=dict.fromkeys(range(5), 1))
    v.run(4)
    before = v.runner.current_seq
    assert v.runner.set_current(-1, reset_jumps=True)
    assert v.runner.jumps_taken(3) == 0 and v.runner.current_seq == before
    v.run(1)
    assert v.runner.nav_item is not None  # nothing was dropped


def test_set_current_on_a_complete_mission_makes_it_resumable():
    v = started(build(nav(NAV_TAKEOFF), nav(), nav(), jump(2, 2), nav(NAV_LAND)), ticks=dict.fromkeys(range(6), 1))
    v.run_until_complete()
    assert v.runner.set_current(2)
    assert v.runner.mission_state is S.PAUSED and v.runner.jumps_taken(4) == 0
    v.log.clear()
    v.run(5)
    assert v.starts == []  # paused until resumed
    assert v.runner.resume()
    v.run_until_complete()
    assert v.starts == [2, 3, 2, 3, 2, 3, 5]  # counters were cleared
    assert v.completed == 2


def test_set_current_before_start_is_where_resume_begins():
    v = FakeVehicle(build(nav(), nav(), nav(NAV_LAND)))
    assert v.runner.set_current(2)
    assert v.runner.mission_state is S.NOT_STARTED and v.runner.current_seq == 2
    v.runner.resume()
    v.run_until_complete()
    assert v.starts == [2, 3]


def test_set_current_while_paused_then_resume():
    v = started(build(nav(), nav(), nav(NAV_LAND)))
    v.run(2)
    v.runner.stop()
    assert v.runner.set_current(3)
    assert v.runner.mission_state is S.PAUSED
    v.runner.resume()
    v.run(1)
    assert v.starts == [1, 3]


def test_mission_changed_while_running_stops_and_waits_for_start():
    v = started(build(nav(), nav(), nav(NAV_LAND)))
    v.run(4)
    v.items = build(nav(NAV_TAKEOFF), nav(NAV_LOITER_TIME), nav(NAV_DELAY), nav(NAV_LAND))
    v.runner.mission_changed()
    assert v.runner.mission_state is S.NOT_STARTED and v.runner.current_seq == 1 and v.runner.total == 4
    assert any("changed while running" in e for e in v.events)
    n = len(v.log)
    calls = v.verify_calls
    v.run(10)
    assert len(v.log) == n and v.verify_calls == calls
    v.runner.resume()
    v.run_until_complete()
    assert v.starts[n:] == [1, 2, 3, 4]


def test_mission_changed_resets_jump_counters():
    v = started(build(nav(), jump(1, 5), nav(NAV_LAND)), ticks=dict.fromkeys(range(4), 1))
    v.run(2)  # 1 reached, jump taken, 1 again
    assert v.runner.jumps_taken(2) == 1
    v.runner.mission_changed()
    assert v.runner.jumps_taken(2) == 0


def test_mission_cleared_gives_no_mission():
    v = started(build(nav(), nav(NAV_LAND)))
    v.run(2)
    v.items = [HOME]
    v.runner.mission_changed()
    assert v.runner.mission_state is S.NO_MISSION
    assert v.runner.current_seq == 0 and v.runner.total == TOTAL_NO_MISSION


@pytest.mark.parametrize("items", [[HOME], []])
def test_empty_mission_is_no_mission(items):
    v = FakeVehicle(items)
    r = v.runner
    assert r.mission_state is S.NO_MISSION
    assert r.total == TOTAL_NO_MISSION and r.current_seq == 0 and r.item_count == len(items)
    assert not r.start() and not r.resume() and not r.set_current(0) and not r.set_current(1)
    r.stop()
    v.run(5)
    assert r.mission_state is S.NO_MISSION and v.log == [] and v.completed == 0


def test_store_filled_without_mission_changed_can_still_start():
    v = FakeVehicle([HOME])
    v.items = build(nav(), nav(NAV_LAND))
    assert v.runner.set_current(2)
    assert v.runner.mission_state is S.NOT_STARTED and v.runner.current_seq == 2
    assert v.runner.resume() and v.runner.mission_state is S.ACTIVE
    v.run_until_complete()
    assert v.starts == [2]


def test_stop_on_a_mission_not_started_or_complete_keeps_its_state():
    v = FakeVehicle(build(nav()))
    v.runner.stop()
    assert v.runner.mission_state is S.NOT_STARTED
    v.runner.start()
    v.run_until_complete()
    v.runner.stop()
    assert v.runner.mission_state is S.COMPLETE


# --- random missions ----------------------------------------------------------------------------------------

NAV_CHOICES = [NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND, NAV_LOITER_TIME, NAV_DELAY]
DO_CHOICES = [DO_SET_SERVO, DO_GRIPPER, DO_CHANGE_SPEED, MANIP_REACH, MANIP_STOW, CONDITION_DELAY, CONDITION_YAW]
MAX_ITEMS = 10
MAX_TICKS = 4


@st.composite
def missions(draw):
    n = draw(st.integers(0, MAX_ITEMS))
    specs = []
    for _ in range(n):
        kind = draw(st.sampled_from(["nav", "nav", "do", "jump"]))
        if kind == "nav":
            specs.append(nav(draw(st.sampled_from(NAV_CHOICES))))
        elif kind == "do":
            specs.append(do(draw(st.sampled_from(DO_CHOICES))))
        else:  # targets include bad ones (0, past the end); repeats include forever
            specs.append(jump(draw(st.integers(0, n + 1)), draw(st.sampled_from([-1, 0, 1, 2]))))
    items = build(*specs)
    ticks = {seq: draw(st.integers(1, MAX_TICKS)) for seq in range(1, len(items))}
    refuse = draw(st.sets(st.integers(1, max(1, n)), max_size=3)) if n else set()
    return items, ticks, refuse


@settings(derandomize=True, max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(missions())
def test_random_missions_keep_the_invariants(case):
    items, ticks, refuse = case
    v = FakeVehicle(items, ticks=ticks, refuse=refuse)
    r = v.runner
    n = len(items)
    if n <= 1:
        assert not r.start() and r.mission_state is S.NO_MISSION
        return
    assert r.start()
    jumps = [it for it in items[1:] if it.command == DO_JUMP]
    forever = any(int(it.param2) == -1 for it in jumps)
    # Jump counters never reset within a run, so at most sum(repeats) jumps are taken, and between two jumps
    # the walk passes each item at most once: a bound on the number of commands started, hence on updates.
    passes = 1 + sum(max(int(it.param2), 0) for it in jumps)
    limit = 300 if forever else n * passes * (MAX_TICKS + 2) + 5
    for _ in range(limit):
        v.run(1)
        assert 1 <= r.current_seq <= r.total == n - 1
        assert r.mission_state in (S.ACTIVE, S.COMPLETE)
        assert v.completed == (1 if r.mission_state is S.COMPLETE else 0)
        if r.mission_state is S.COMPLETE:
            break
    if not forever:
        assert r.mission_state is S.COMPLETE, "a mission without endless jumps must end"
    for it in jumps:
        assert r.jumps_taken(it.seq) <= max(int(it.param2), 0) or int(it.param2) == -1
    # Every nav command the vehicle accepted is reached before the next nav starts (no set_current here):
    # the reached list is the accepted nav starts in order, less the one still flying.
    nav_accepted = [seq for seq in v.accepted if items[seq].is_nav]
    if r.mission_state is S.COMPLETE:
        assert v.reached == nav_accepted
    else:
        assert v.reached == nav_accepted[:-1] and r.nav_item is not None
    assert all(items[seq].is_nav for seq in v.reached)
    # every refused item was reported
    for seq in {s for s in v.starts if s in refuse}:
        assert f"Mission: {seq} {items[seq].name()} refused, skipped" in v.events
