"""The mode table: next_mode over every (current, requested, condition) combination, against rules written here."""

import itertools

import pytest

from fcu.modes.base import (
    ALT_HOLD,
    AUTO,
    BRAKE,
    GUIDED,
    LOITER,
    MODE_TABLE,
    RTL,
    STABILIZE,
    ModeChange,
    ModeConditions,
    next_mode,
)

POSITION_MODES = {AUTO, GUIDED, LOITER, RTL, BRAKE}  # LAND lands without a position too (ArduCopter)
PILOT_MODES = {STABILIZE, ALT_HOLD}
ARMABLE = {STABILIZE, ALT_HOLD, GUIDED, LOITER, BRAKE}  # BRAKE: MAVSDK arms from it
NUMBERS = [*sorted(MODE_TABLE), 1, 7, 99]  # 1 (ACRO) and 7 (SPORT) are not built; 99 is no mode
CONDITIONS = [ModeConditions(*c[:5], c[5]) for c in itertools.product((False, True), (False, True), (False, True),
                                                                       (False, True), (False, True), (0, 3))]


def expected(current: int, requested: int, c: ModeConditions) -> tuple[int, ModeChange]:
    if requested not in MODE_TABLE:
        return current, ModeChange.UNKNOWN_MODE
    if requested == current:
        return current, ModeChange.UNCHANGED
    if requested in POSITION_MODES and not c.position_ok:
        return current, ModeChange.NEEDS_POSITION
    if requested in PILOT_MODES and c.flying and not c.rc_ok:
        return current, ModeChange.NEEDS_RC
    if requested == RTL and not c.home_set:
        return current, ModeChange.NEEDS_HOME
    if requested == AUTO and c.mission_items == 0:
        return current, ModeChange.NEEDS_MISSION
    if c.armed and not c.flying and requested == RTL:
        return current, ModeChange.NOT_WHILE_ARMED_ON_GROUND
    return requested, ModeChange.CHANGED


@pytest.mark.parametrize("current", sorted(MODE_TABLE))
def test_next_mode_everywhere(current):
    for requested, cond in itertools.product(NUMBERS, CONDITIONS):
        assert next_mode(current, requested, cond) == expected(current, requested, cond), (requested, cond)


def test_armable_modes():
    assert {n for n, r in MODE_TABLE.items() if r.allows_arming} == ARMABLE


def test_numbers_are_arducopters():
    assert {r.name: n for n, r in MODE_TABLE.items()} == {
        "STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17}
