"""Mission files: QGC WPL 110 (through pymavlink's ``mavwp``) and QGroundControl ``.plan`` (JSON).

A file is parsed into MAVLink mission items, checked item by item, and turned into a
:class:`LocalMission`: the take-off altitude, waypoints in a local NED frame about the
home position, and the commands this build flies. Every problem names the item and
says what to fix; nothing is flown from a file that has one.

Supported commands: NAV_WAYPOINT (16), NAV_TAKEOFF (22), NAV_LAND (21),
DO_CHANGE_SPEED (178), DO_GRIPPER (211; param2 0 release, 1 grab). Anything else is
rejected by name (a documented limitation until the AUTO mission engine lands).
Frames: GLOBAL (0), GLOBAL_RELATIVE_ALT (3) and their _INT variants (5, 6); altitudes
are relative to home.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from pymavlink import mavutil, mavwp

EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius, for the local flat-earth projection
MAV = mavutil.mavlink
NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF, DO_CHANGE_SPEED, DO_GRIPPER = 16, 21, 22, 178, 211
SUPPORTED = {NAV_WAYPOINT: "NAV_WAYPOINT", NAV_TAKEOFF: "NAV_TAKEOFF", NAV_LAND: "NAV_LAND",
             DO_CHANGE_SPEED: "DO_CHANGE_SPEED", DO_GRIPPER: "DO_GRIPPER"}
ABSOLUTE_FRAMES = {0, 5}  # GLOBAL, GLOBAL_INT: altitude above mean sea level
RELATIVE_FRAMES = {3, 6}  # GLOBAL_RELATIVE_ALT(_INT): altitude above home


class MissionError(ValueError):
    """A mission file cannot be flown; the message names the item and the fix."""


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One item as in MAVLink MISSION_ITEM (x = latitude deg, y = longitude deg, z = altitude m)."""

    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    x: float
    y: float
    z: float


@dataclass(frozen=True, slots=True)
class LocalWaypoint:
    """A waypoint in local NED about home (m), the speed to fly to it (m/s, None = default)."""

    pos_ned_m: tuple[float, float, float]
    speed_m_s: float | None
    hold_s: float


@dataclass(frozen=True, slots=True)
class GripperAction:
    """DO_GRIPPER at this point of the mission: grab (True) or release (False)."""

    grab: bool


@dataclass(frozen=True, slots=True)
class LocalMission:
    """home: lat deg, lon deg, alt m AMSL. waypoints: the navigation items in order; actions:
    (index into waypoints after which the action runs, action)."""

    home: tuple[float, float, float]
    takeoff_alt_m: float
    waypoints: tuple[LocalWaypoint, ...]
    land: bool
    actions: tuple[tuple[int, GripperAction], ...] = ()


def _items_from_wpl(path: Path) -> tuple[tuple[float, float, float] | None, list[MissionItem]]:
    loader = mavwp.MAVWPLoader()
    try:
        loader.load(str(path))
    except (mavwp.MAVWPError, ValueError, OSError, UnicodeDecodeError) as err:
        raise MissionError(f"{path}: not a valid QGC WPL 110 file: {err}") from None
    items = [MissionItem(w.seq, w.frame, w.command, (w.param1, w.param2, w.param3, w.param4), w.x, w.y, w.z)
             for w in (loader.wp(i) for i in range(loader.count()))]
    if not items:
        raise MissionError(f"{path}: the file holds no items")
    home = items[0]
    return (home.x, home.y, home.z), items[1:]  # item 0 of a WPL file is home


def _items_from_plan(path: Path) -> tuple[tuple[float, float, float] | None, list[MissionItem]]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        mission = doc["mission"]
        home = tuple(float(v) for v in mission["plannedHomePosition"])
        raw = mission["items"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise MissionError(f"{path}: not a valid QGroundControl .plan file ({err})") from None
    items = []
    if not isinstance(raw, list):
        raise MissionError(f"{path}: mission.items must be a list")
    for k, it in enumerate(raw, start=1):
        if not isinstance(it, dict):
            raise MissionError(f"{path}: item {k}: must be a JSON object")
        if it.get("type") != "SimpleItem":
            raise MissionError(f"{path}: item {k}: complex item {it.get('complexItemType', it.get('type'))!r} "
                               "is not supported; flatten it to simple waypoints in QGroundControl")
        try:
            p = [0.0 if v is None else float(v) for v in it.get("params", [])]
            command, frame = int(it["command"]), int(it.get("frame", 3))
        except (KeyError, TypeError, ValueError) as err:
            raise MissionError(f"{path}: item {k}: needs a numeric command, frame and params ({err})") from None
        if len(p) != 7:
            raise MissionError(f"{path}: item {k}: needs 7 params, has {len(p)}")
        items.append(MissionItem(k, frame, command, (p[0], p[1], p[2], p[3]), p[4], p[5], p[6]))
    if len(home) != 3:
        raise MissionError(f"{path}: plannedHomePosition must be [lat, lon, alt]")
    return home, items  # type: ignore[return-value]


def read_items(path: str | Path) -> tuple[tuple[float, float, float], list[MissionItem]]:
    """Home (lat, lon, alt AMSL) and the items after it, from a .waypoints/.txt or .plan file."""
    path = Path(path)
    if not path.is_file():
        raise MissionError(f"{path}: no such file")
    home, items = _items_from_plan(path) if path.suffix == ".plan" else _items_from_wpl(path)
    assert home is not None
    lat, lon, _ = home
    if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
        raise MissionError(f"{path}: home position {home} is not a valid latitude/longitude")
    return home, items


def to_local(home: tuple[float, float, float], items: list[MissionItem], name: str = "mission") -> LocalMission:
    """Check every item and convert to local NED about home (flat earth, good to ~1e-6 over a few km)."""
    lat0, lon0, alt0 = home
    coslat = math.cos(math.radians(lat0))
    takeoff_alt = None
    speed: float | None = None
    wps: list[LocalWaypoint] = []
    actions: list[tuple[int, GripperAction]] = []
    land = False
    for it in items:
        where = f"{name}: item {it.seq}"
        if it.command not in SUPPORTED:
            raise MissionError(f"{where}: command {it.command} is not supported (supported: "
                               + ", ".join(f"{v} ({k})" for k, v in SUPPORTED.items()) + ")")
        if land:
            raise MissionError(f"{where}: items after NAV_LAND are never reached; remove them")
        if it.command == DO_CHANGE_SPEED:
            kind, s = it.params[0], it.params[1]
            if kind in (2.0, 3.0):
                raise MissionError(f"{where}: DO_CHANGE_SPEED of the climb or descent speed (type {kind:g}) is not "
                                   "supported; set WPNAV_SPEED_UP / WPNAV_SPEED_DN instead")
            if kind not in (0.0, 1.0):
                raise MissionError(f"{where}: DO_CHANGE_SPEED type {kind:g} must be 0 (airspeed) or 1 (ground speed)")
            if s == -1.0:  # MAVLink: -1 means "no change"
                continue
            if not (math.isfinite(s) and 0.1 <= s <= 20.0):
                raise MissionError(f"{where}: DO_CHANGE_SPEED speed {s} m/s must be within 0.1 … 20")
            speed = s
            continue
        if it.command == DO_GRIPPER:
            action = it.params[1]
            if action not in (0.0, 1.0):
                raise MissionError(f"{where}: DO_GRIPPER action {action} must be 0 (release) or 1 (grab)")
            if takeoff_alt is None:
                raise MissionError(f"{where}: DO_GRIPPER before NAV_TAKEOFF; the gripper is set before arming")
            actions.append((len(wps) - 1, GripperAction(action == 1.0)))
            continue
        if it.frame not in ABSOLUTE_FRAMES | RELATIVE_FRAMES:
            raise MissionError(f"{where}: frame {it.frame} is not supported (use 3, GLOBAL_RELATIVE_ALT)")
        # _INT frames carry degrees × 1e7 over MAVLink; files often keep degrees. Decide per axis.
        lat = it.x / 1e7 if it.frame in (5, 6) and abs(it.x) > 90.0 else it.x
        lon = it.y / 1e7 if it.frame in (5, 6) and abs(it.y) > 180.0 else it.y
        alt = it.z - alt0 if it.frame in ABSOLUTE_FRAMES else it.z
        if not all(math.isfinite(v) for v in (lat, lon, alt)) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise MissionError(f"{where}: position ({lat}, {lon}, {alt}) is not a valid location")
        if it.command == NAV_TAKEOFF:
            if wps or takeoff_alt is not None:
                raise MissionError(f"{where}: NAV_TAKEOFF must be the first navigation item")
            if not 0.1 <= alt <= 500.0:
                raise MissionError(f"{where}: take-off altitude {alt} m must be within 0.1 … 500 m above home")
            takeoff_alt = alt
            continue
        if takeoff_alt is None:
            raise MissionError(f"{where}: the mission must start with NAV_TAKEOFF")
        if lat == 0.0 and lon == 0.0:  # ArduPilot: 0, 0 means "here"
            north, east = (wps[-1].pos_ned_m[:2] if wps else (0.0, 0.0))
        else:
            north = math.radians(lat - lat0) * EARTH_RADIUS_M
            east = math.radians(lon - lon0) * EARTH_RADIUS_M * coslat
        hold = it.params[0] if it.command == NAV_WAYPOINT else 0.0
        if not (math.isfinite(hold) and 0.0 <= hold <= 3600.0):
            raise MissionError(f"{where}: hold time {hold} s must be within 0 … 3600")
        if it.command == NAV_LAND:
            land = True
            alt = 0.0
        wps.append(LocalWaypoint((north, east, -alt), speed, hold))
    if takeoff_alt is None:
        raise MissionError(f"{name}: no NAV_TAKEOFF item")
    return LocalMission(home, takeoff_alt, tuple(wps), land, tuple(actions))


def load_mission(path: str | Path) -> LocalMission:
    """Read, check and convert a mission file; raises :class:`MissionError` naming what to fix."""
    home, items = read_items(path)
    return to_local(home, items, Path(path).name)
