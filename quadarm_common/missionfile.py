"""Mission files: QGC WPL 110 and QGroundControl ``.plan``, read, checked and written.

**Reading** (:func:`read_mission_file`) gives every item of a file, home (item 0) first,
each with the place it came from (``line 7`` of a WPL file, ``mission.items[5]`` of a
plan), so that every error names the line or item and the field. A QGC WPL 110 file is
checked line by line here first (the header, 12 columns, whole numbers and numbers where
they belong, seq 0, 1, 2, … in order), then read by pymavlink's
:class:`~pymavlink.mavwp.MAVWPLoader`, which would report a bad value without its line or
column. ``_INT`` frames (5, 6) in a file may hold degrees or degrees × 1e7; a latitude
beyond ±90 (longitude beyond ±180) is taken as × 1e7, per axis.

**Checking** (:func:`vehicle_items`) runs the vehicle's own code on each item: the
conversion and :func:`~fcu.mission.validate.check_item` that a MISSION_ITEM gets when it
arrives (:func:`fcu.mavlink.mission_protocol.item_from_message`), then
:func:`~fcu.mission.validate.check_mission` on the list (DO_JUMP targets). The
MAV_MISSION_RESULT says which field is wrong (INVALID_PARAM1 → param1, …). A file that
passes is accepted by this vehicle unless it is longer than its store
(:data:`fcu.mission.store.MISSION_CAPACITY`); another ArduCopter build may accept more
commands: these are this vehicle's rules.

**Writing** (:func:`wpl_text`, :func:`plan_text`, :func:`write_mission_file`) formats
vehicle items (degrees × 1e7) exactly: latitude and longitude with seven decimals, every
other number as the shortest decimal of its float32 (what MAVLink carried), NaN as
``nan`` (WPL) or ``null`` (plan, as QGroundControl writes it), atomically. Not
:meth:`~pymavlink.mavwp.MAVWPLoader.save`: it prints coordinates with six decimals
(0.1 m) and writes in place.

**The local form** (:class:`LocalMission`, :func:`to_local`, :func:`load_mission`) is what
the scripted SITL flights fly (:mod:`sitl.scenarios`, ``quadarm delivery``): the take-off
altitude, waypoints in local NED about home, DO_CHANGE_SPEED and DO_GRIPPER; any other
command is refused by name. It keeps the file's degrees as floats (no 1e7 rounding).
Frames: GLOBAL (0), GLOBAL_RELATIVE_ALT (3) and their _INT variants (5, 6); altitudes are
relative to home.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pymavlink import mavwp
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.mavlink.mission_protocol import item_from_message, legacy_to_int_xy
from fcu.mavlink.param_protocol import float32_to_decimal
from fcu.mission import items as mi
from fcu.mission.items import MissionItem
from fcu.mission.validate import ACCEPTED, INVALID_PARAM, check_mission
from quadarm_common.files import atomic_write_text

MAV = mavlink
EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius, for the local flat-earth projection
WPL_HEADER = "QGC WPL 110"
WPL_COLUMNS = ("seq", "current", "frame", "command", "param1", "param2", "param3", "param4",
               "x (latitude)", "y (longitude)", "z (altitude)", "autocontinue")
WPL_INT_COLUMNS = frozenset({0, 1, 2, 3, 11})
INT_FRAMES = frozenset({mi.FRAME_GLOBAL_INT, mi.FRAME_GLOBAL_RELATIVE_ALT_INT})
QGC_FIRMWARE_ARDUPILOT = 3  # .plan "firmwareType": MAV_AUTOPILOT_ARDUPILOTMEGA
QGC_PLAN_VERSION = 2  # .plan "mission" section version QGroundControl writes

# Which field a MAV_MISSION_RESULT blames.
FIELD_OF_RESULT = {code: name for name, code in INVALID_PARAM.items()} | {
    MAV.MAV_MISSION_INVALID_PARAM5_X: "x/param5 (latitude)",
    MAV.MAV_MISSION_INVALID_PARAM6_Y: "y/param6 (longitude)",
    MAV.MAV_MISSION_INVALID_PARAM7: "z/param7 (altitude)",
    MAV.MAV_MISSION_UNSUPPORTED: "command",
    MAV.MAV_MISSION_UNSUPPORTED_FRAME: "frame",
    MAV.MAV_MISSION_INVALID_SEQUENCE: "seq",
    MAV.MAV_MISSION_INVALID: "autocontinue",
    MAV.MAV_MISSION_ERROR: "fields",
}

# Commands the local form flies (the scripted flights); the vehicle itself flies every one of
# fcu.mission.items.SUPPORTED_COMMANDS.
NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF, DO_CHANGE_SPEED, DO_GRIPPER = 16, 21, 22, 178, 211
SUPPORTED = {NAV_WAYPOINT: "NAV_WAYPOINT", NAV_TAKEOFF: "NAV_TAKEOFF", NAV_LAND: "NAV_LAND",
             DO_CHANGE_SPEED: "DO_CHANGE_SPEED", DO_GRIPPER: "DO_GRIPPER"}
ABSOLUTE_FRAMES = {0, 5}  # GLOBAL, GLOBAL_INT: altitude above mean sea level
RELATIVE_FRAMES = {3, 6}  # GLOBAL_RELATIVE_ALT(_INT): altitude above home


class MissionError(ValueError):
    """A mission file cannot be used; the message names the file, the line or item, the field and the fix."""


def result_name(result: int) -> str:
    """``MAV_MISSION_RESULT`` code → its name (``MAV_MISSION_INVALID_PARAM1``), or the number if unknown."""
    entry = MAV.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT {result}"


@dataclass(frozen=True, slots=True)
class FileItem:
    """One item as a file holds it (the fields of a legacy MISSION_ITEM, as floats).

    x, y: latitude and longitude (deg) in global frames, plain numbers otherwise
    (MANIP_REACH's elbow in x). z: altitude (m) in the item's frame. params: param1..4 as
    the command defines them (NaN where the file left them empty). where: the item's place
    in the file, for messages (``line 7``, ``mission.items[5]``, ``plannedHomePosition``).
    """

    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    x: float
    y: float
    z: float
    autocontinue: int = 1
    where: str = ""

    def name(self) -> str:
        """The command's name (``NAV_WAYPOINT``), or ``command N``."""
        return mi.COMMAND_NAMES.get(self.command, f"command {self.command}")


@dataclass(frozen=True, slots=True)
class MissionFile:
    """A mission file as read: every item, home (seq 0) first."""

    path: Path
    items: tuple[FileItem, ...]

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def home(self) -> tuple[float, float, float]:
        """Home: latitude, longitude (deg), altitude (m AMSL)."""
        h = self.items[0]
        return h.x, h.y, h.z


# ---------------------------------------------------------------------- reading
def _degrees(frame: int, x: float, y: float) -> tuple[float, float]:
    """x, y of an _INT frame given as degrees × 1e7 → degrees (decided per axis)."""
    if frame in INT_FRAMES:
        if abs(x) > 90.0:
            x /= 1e7
        if abs(y) > 180.0:
            y /= 1e7
    return x, y


def _lint_wpl(path: Path, lines: list[str]) -> list[int]:
    """Check every item line of a QGC WPL 110 file; returns the 1-based line number of each item.

    Walks the lines exactly as :meth:`mavwp.MAVWPLoader.load` does (``#`` comments, blank
    lines skipped), so that item k of the loader is line ``numbers[k]`` here.
    """
    first = lines[0].strip() if lines else ""
    if first != WPL_HEADER:
        raise MissionError(f"{path}: not a valid QGC WPL 110 file: line 1 is {first[:40]!r}, "
                           f"not {WPL_HEADER!r}")
    numbers: list[int] = []
    for lineno, raw in enumerate(lines[1:], start=2):
        if raw.startswith("#") or not raw.strip():
            continue
        cols = raw.split()
        where = f"{path.name} line {lineno}"
        if len(cols) != len(WPL_COLUMNS):
            raise MissionError(f"{where}: {len(cols)} columns, a QGC WPL 110 item has {len(WPL_COLUMNS)} "
                               f"({', '.join(WPL_COLUMNS)}), separated by tabs")
        for k, text in enumerate(cols):
            column = WPL_COLUMNS[k]
            if k in WPL_INT_COLUMNS:
                try:
                    int(text)
                except ValueError:
                    raise MissionError(f"{where}: {column} {text!r} is not a whole number") from None
            else:
                try:
                    float(text)
                except ValueError:
                    raise MissionError(f"{where}: {column} {text!r} is not a number") from None
        seq = int(cols[0])
        if seq != len(numbers):
            raise MissionError(f"{where}: seq {seq} where {len(numbers)} is expected; number the items "
                               "0 (home), 1, 2, ... in file order")
        numbers.append(lineno)
    if not numbers:
        raise MissionError(f"{path}: the file holds no items (not even home, item 0)")
    return numbers


def _read_wpl(path: Path) -> tuple[FileItem, ...]:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise MissionError(f"{path}: cannot be read as a QGC WPL 110 text file: {err}") from None
    numbers = _lint_wpl(path, lines)
    loader = mavwp.MAVWPLoader()
    try:
        loader.load(str(path))
    except (mavwp.MAVWPError, ValueError, OSError) as err:  # the lint above should have caught it
        raise MissionError(f"{path}: not a valid QGC WPL 110 file: {err}") from None
    if loader.count() != len(numbers):
        raise MissionError(f"{path}: read {loader.count()} items where {len(numbers)} lines hold items")
    items = []
    for k in range(loader.count()):
        w = loader.wp(k)
        x, y = _degrees(w.frame, w.x, w.y)
        where = f"line {numbers[k]}"
        items.append(FileItem(k, w.frame, w.command, (w.param1, w.param2, w.param3, w.param4), x, y, w.z,
                              w.autocontinue, where))
    return tuple(items)


def _plan_number(value: object, where: str, field: str) -> float:
    """A .plan number: null is NaN (QGroundControl writes NaN so); anything else must be a number."""
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MissionError(f"{where}: {field} {value!r} is not a number")
    return float(value)


PLAN_PARAM_FIELDS = ("param1", "param2", "param3", "param4", "x/param5 (latitude)", "y/param6 (longitude)",
                     "z/param7 (altitude)")


def _read_plan(path: Path) -> tuple[FileItem, ...]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        mission = doc["mission"]
        raw_home = mission["plannedHomePosition"]
        raw = mission["items"]
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as err:
        raise MissionError(f"{path}: not a valid QGroundControl .plan file ({type(err).__name__}: {err}); "
                           "it needs mission.plannedHomePosition and mission.items") from None
    if not isinstance(raw_home, list) or len(raw_home) != 3:
        raise MissionError(f"{path}: mission.plannedHomePosition must be [lat, lon, alt]")
    home = [_plan_number(v, f"{path.name} mission.plannedHomePosition", f) for v, f in
            zip(raw_home, ("latitude", "longitude", "altitude"), strict=True)]
    if not isinstance(raw, list):
        raise MissionError(f"{path}: mission.items must be a list")
    items = [FileItem(0, mi.FRAME_GLOBAL, mi.NAV_WAYPOINT, (0.0, 0.0, 0.0, 0.0), *home,
                      where="mission.plannedHomePosition")]
    for k, it in enumerate(raw, start=1):
        where = f"mission.items[{k - 1}]"
        named = f"{path.name} {where} (item {k})"
        if not isinstance(it, dict):
            raise MissionError(f"{named}: must be a JSON object")
        if it.get("type") != "SimpleItem":
            raise MissionError(f"{named}: complex item {it.get('complexItemType', it.get('type'))!r} "
                               "is not supported; flatten it to simple items in QGroundControl")
        for key in ("command", "params"):
            if key not in it:
                raise MissionError(f"{named}: has no {key!r}")
        command, frame = it["command"], it.get("frame", mi.FRAME_GLOBAL_RELATIVE_ALT)
        for field, value in (("command", command), ("frame", frame)):
            if isinstance(value, bool) or not isinstance(value, int):
                raise MissionError(f"{named}: {field} {value!r} is not a whole number")
        params = it["params"]
        if not isinstance(params, list) or len(params) != 7:
            raise MissionError(f"{named}: params must be a list of 7 numbers (param1-4, latitude, longitude, "
                               f"altitude), has {len(params) if isinstance(params, list) else params!r}")
        p = [_plan_number(v, named, f) for v, f in zip(params, PLAN_PARAM_FIELDS, strict=True)]
        x, y = _degrees(frame, p[4], p[5])
        auto = it.get("autoContinue", True)
        items.append(FileItem(k, frame, command, (p[0], p[1], p[2], p[3]), x, y, p[6], 1 if auto else 0, where))
    return tuple(items)


def read_mission_file(path: str | Path) -> MissionFile:
    """Read a ``.plan`` (by its extension) or QGC WPL 110 file (any other name); raises :class:`MissionError`."""
    path = Path(path)
    if not path.is_file():
        raise MissionError(f"{path}: no such file")
    items = _read_plan(path) if path.suffix == ".plan" else _read_wpl(path)
    lat, lon, _ = items[0].x, items[0].y, items[0].z
    if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
        raise MissionError(f"{path} {items[0].where}: home position ({lat}, {lon}) is not a valid latitude/longitude")
    return MissionFile(path, items)


# ---------------------------------------------------------------------- checking
def _message(it: FileItem) -> object:
    """The legacy MISSION_ITEM a ground station would send for ``it`` (floats; degrees in global frames)."""
    return MAV.MAVLink_mission_item_message(0, 0, it.seq, it.frame, it.command, 0, it.autocontinue, *it.params,
                                            it.x, it.y, it.z, MAV.MAV_MISSION_TYPE_MISSION)


def _refusal(mf: MissionFile, it: FileItem, result: int, why: str) -> MissionError:
    field = FIELD_OF_RESULT.get(result, "item")
    return MissionError(f"{mf.name} {it.where}: item {it.seq} ({it.name()}): {field}: {why} ({result_name(result)})")


def vehicle_items(mf: MissionFile) -> tuple[MissionItem, ...]:
    """The file's items as the vehicle stores them (MISSION_ITEM_INT form), after the vehicle's own checks.

    Raises :class:`MissionError` naming the line or item, the field, the reason and the
    MAV_MISSION_RESULT the vehicle would answer.
    """
    out: list[MissionItem] = []
    for it in mf.items:
        item, result, why = item_from_message(_message(it))
        if item is None:
            raise _refusal(mf, it, result, why)
        out.append(item)
    result, why, index = check_mission(out)
    if result != ACCEPTED:
        raise _refusal(mf, mf.items[index], result, why)
    return tuple(out)


def load_for_upload(path: str | Path) -> tuple[MissionItem, ...]:
    """Read and check a mission file; the items to upload, home first (raises :class:`MissionError`)."""
    return vehicle_items(read_mission_file(path))


# ---------------------------------------------------------------------- writing
def _number(value: float) -> float:
    """A float32 field as the shortest decimal that rounds to it (0.14, not 0.14000000059604645)."""
    return float32_to_decimal(value) if math.isfinite(value) else value


def _is_global(frame: int) -> bool:
    return frame in mi.GLOBAL_FRAMES or frame == mi.FRAME_GLOBAL_TERRAIN_ALT


def _xy(item: MissionItem, value: int) -> str:
    return f"{value / mi.DEG_E7:.7f}" if _is_global(item.frame) else str(value)


def wpl_text(items: Sequence[MissionItem]) -> str:
    """QGC WPL 110 text of vehicle items (home first); ``current`` is 1 on home, as QGroundControl writes."""
    rows = [WPL_HEADER]
    for it in items:
        cols = [str(it.seq), "1" if it.seq == 0 else "0", str(it.frame), str(it.command),
                *(repr(_number(p)) for p in (it.param1, it.param2, it.param3, it.param4)),
                _xy(it, it.x), _xy(it, it.y), repr(_number(it.z)), str(it.autocontinue)]
        rows.append("\t".join(cols))
    return "\n".join(rows) + "\n"


def _json_number(value: float) -> float | None:
    return None if math.isnan(value) else _number(value)


def plan_text(items: Sequence[MissionItem]) -> str:
    """QGroundControl ``.plan`` JSON of vehicle items: item 0 becomes plannedHomePosition."""
    if not items:
        raise ValueError("a .plan needs at least the home item")

    def coord(it: MissionItem, v: int) -> float:
        return round(v / mi.DEG_E7, 7) if _is_global(it.frame) else float(v)

    home = items[0]
    simple = [{"autoContinue": bool(it.autocontinue), "command": it.command, "doJumpId": it.seq,
               "frame": it.frame, "type": "SimpleItem",
               "params": [_json_number(p) for p in (it.param1, it.param2, it.param3, it.param4)]
               + [coord(it, it.x), coord(it, it.y), _json_number(it.z)]} for it in items[1:]]
    doc = {"fileType": "Plan", "groundStation": "quadarm", "version": 1,
           "geoFence": {"circles": [], "polygons": [], "version": 2},
           "rallyPoints": {"points": [], "version": 2},
           "mission": {"firmwareType": QGC_FIRMWARE_ARDUPILOT, "vehicleType": MAV.MAV_TYPE_QUADROTOR,
                       "version": QGC_PLAN_VERSION, "cruiseSpeed": 15, "hoverSpeed": 5,
                       "plannedHomePosition": [coord(home, home.x), coord(home, home.y), _json_number(home.z)],
                       "items": simple}}
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def mission_text(path: str | Path, items: Sequence[MissionItem]) -> str:
    """``.plan`` JSON when ``path`` ends in .plan, else QGC WPL 110."""
    return plan_text(items) if Path(path).suffix == ".plan" else wpl_text(items)


def write_mission_file(path: str | Path, items: Sequence[MissionItem]) -> Path:
    """Write vehicle items (home first) to ``path`` atomically, as ``.plan`` or QGC WPL 110 by the extension."""
    return atomic_write_text(path, mission_text(path, items))


# ---------------------------------------------------------------------- the local form
@dataclass(frozen=True, slots=True)
class LocalWaypoint:
    """A waypoint in local NED about home (m), the speed to fly to it (m/s, None = default), the hold (s)."""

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


def read_items(path: str | Path) -> tuple[tuple[float, float, float], list[FileItem]]:
    """Home (lat, lon, alt AMSL) and the items after it, from a .waypoints/.txt or .plan file."""
    mf = read_mission_file(path)
    return mf.home, list(mf.items[1:])


def to_local(home: tuple[float, float, float], items: Sequence[FileItem], name: str = "mission") -> LocalMission:
    """Check every item for the scripted flights and convert to local NED about home (flat earth,
    good to ~1e-6 over a few km); raises :class:`MissionError` naming the item."""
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
        lat, lon = it.x, it.y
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
    """Read, check and convert a mission file for the scripted flights; raises :class:`MissionError`."""
    home, items = read_items(path)
    return to_local(home, items, Path(path).name)


def unchecked_vehicle_items(mf: MissionFile) -> tuple[MissionItem, ...]:
    """The file's items in MISSION_ITEM_INT form without any check, to let a vehicle judge them itself.

    Latitude / longitude of global frames are scaled by 1e7 and rounded (as
    :func:`~fcu.mavlink.mission_protocol.legacy_to_int_xy`); a value with no int32 form
    becomes 0. For tests of a vehicle's refusals; :func:`vehicle_items` is the checked way.
    """
    out = []
    for it in mf.items:
        x, y = legacy_to_int_xy(it.x, it.frame), legacy_to_int_xy(it.y, it.frame)
        out.append(MissionItem(it.seq, it.frame, it.command, *it.params, 0 if x is None else x, 0 if y is None else y,
                               it.z, it.autocontinue))
    return tuple(out)
