"""Mission files for the ground-station side: what ``quadarm upload`` / ``fly`` / ``download`` read and write.

Reading, checking and writing live in :mod:`quadarm_common.missionfile` (the simulator's
scripted flights read the same files, and ``sitl/`` must not import this package); they
are re-exported here under their old names, so ``gcs_tools.mission.load_mission`` and
friends keep working. What only a ground station needs is here: :class:`FlightPlan`, a
checked mission with what ``quadarm fly`` has to know about it (the take-off, whether it
ends on the ground).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fcu.mission import items as mi
from fcu.mission.items import MissionItem
from quadarm_common.missionfile import (
    FileItem,
    GripperAction,
    LocalMission,
    LocalWaypoint,
    MissionError,
    MissionFile,
    load_for_upload,
    load_mission,
    mission_text,
    plan_text,
    read_items,
    read_mission_file,
    result_name,
    to_local,
    vehicle_items,
    wpl_text,
    write_mission_file,
)

# Navigation commands after which the vehicle is on the ground (and disarms) when the mission ends.
LANDING_COMMANDS = frozenset({mi.NAV_LAND, mi.NAV_RETURN_TO_LAUNCH})


@dataclass(frozen=True, slots=True)
class FlightPlan:
    """A checked mission, home first, as the vehicle stores it; ``source`` names the file."""

    items: tuple[MissionItem, ...]
    source: str

    @property
    def nav_items(self) -> tuple[MissionItem, ...]:
        """The navigation items after home, in order."""
        return tuple(it for it in self.items[1:] if it.is_nav)

    @property
    def takeoff(self) -> MissionItem | None:
        """The first navigation item when it is a NAV_TAKEOFF, else None."""
        nav = self.nav_items
        return nav[0] if nav and nav[0].command == mi.NAV_TAKEOFF else None

    @property
    def lands(self) -> bool:
        """The mission ends on the ground: it has a NAV_LAND or NAV_RETURN_TO_LAUNCH."""
        return any(it.command in LANDING_COMMANDS for it in self.items[1:])

    @property
    def last_seq(self) -> int:
        """The seq of the last item (0 when the mission is only home)."""
        return len(self.items) - 1


def load_plan(path: str | Path) -> FlightPlan:
    """Read and check a mission file for upload; raises :class:`MissionError` naming the line or item and field."""
    items = load_for_upload(path)
    if len(items) < 2:
        raise MissionError(f"{Path(path).name}: the mission holds only home; add at least one item after it")
    return FlightPlan(items, Path(path).name)


__all__ = [
    "LANDING_COMMANDS", "FileItem", "FlightPlan", "GripperAction", "LocalMission", "LocalWaypoint", "MissionError",
    "MissionFile", "load_for_upload", "load_mission", "load_plan", "mission_text", "plan_text", "read_items",
    "read_mission_file", "result_name", "to_local", "vehicle_items", "wpl_text", "write_mission_file",
]
