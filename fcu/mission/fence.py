"""The stored geofence (MAVLink mission type FENCE): its items and the checks before one is stored.

A fence is uploaded, downloaded and cleared with the mission protocol (``mission_type`` = 1,
:mod:`fcu.mavlink.mission_protocol`) and kept in a :class:`~fcu.mission.store.MissionStore` of its
own (:func:`fence_store`: blob ``fence.dat``, written atomically through the HAL's storage, the
mission's record format). Unlike a mission it has no home item: item 0 is a fence item. The items
(MAVLink common.xml, ArduPilot's AC_PolyFence_loader):

=====================================  =====  =============================================
command                                value  parameters
=====================================  =====  =============================================
NAV_FENCE_RETURN_POINT                 5000   x, y: the point (stored and sent back; unused)
NAV_FENCE_POLYGON_VERTEX_INCLUSION     5001   param1: vertex count; x, y: the vertex
NAV_FENCE_POLYGON_VERTEX_EXCLUSION     5002   param1: vertex count; x, y: the vertex
NAV_FENCE_CIRCLE_INCLUSION             5003   param1: radius, m; x, y: the centre
NAV_FENCE_CIRCLE_EXCLUSION             5004   param1: radius, m; x, y: the centre
=====================================  =====  =============================================

A polygon is param1 consecutive vertex items of the same command, each carrying the same param1.
x and y are latitude and longitude in degrees × 1e7 (MISSION_ITEM_INT's convention); z and
param2..4 are not used (the fence is horizontal; ground stations fill them with 0 or NaN) and are
stored as they came. ArduCopter does nothing with the return point either (ArduPlane flies to it).

The checks (:func:`check_fence_item` as each item arrives, :func:`check_fence` on the whole fence
before anything is stored), with the ``MAV_MISSION_RESULT`` each failure is answered with:

* command not one of the five: ``UNSUPPORTED``; frame not global (0, 3, 5, 6; the terrain
  frames are refused as for missions, although ArduPilot takes them, the altitude being unused):
  ``UNSUPPORTED_FRAME``;
* vertex count not a whole number in 3..255 (ArduPilot keeps it in a byte), a vertex count that
  differs from the polygon's first, or a polygon with fewer vertices than its count (cut short by
  another item or by the end of the list): ``INVALID_PARAM1``; a circle radius not in
  (0, :data:`MAX_CIRCLE_RADIUS_M`] m, or not finite: ``INVALID_PARAM1``;
* latitude not within ±90°, longitude not within ±180°, or a vertex more than
  :data:`MAX_ZONE_SPAN_DEG` of latitude (x) or longitude (y) from its polygon's first vertex:
  ``INVALID_PARAM5_X`` / ``INVALID_PARAM6_Y``;
* a polygon that is not simple (a vertex repeating the one before it, two edges that cross or
  touch, an edge doubling back along the one before it; this covers polygons of no area), or a
  second return point: ``INVALID``.

The polygon test is exact: it runs on the integer coordinates (degrees × 1e7, longitude unwrapped
about the first vertex). The vehicle flies the fence in its flat local frame (:mod:`fcu.geo`), an
affine image of latitude and longitude, so a polygon simple here is simple there too.

Every check is pure and total: any :class:`~fcu.mission.items.MissionItem` gets an answer, never an
exception. A reason is at most :data:`~fcu.mission.validate.REASON_MAX_CHARS` characters.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fcu.mission.items import DEG_E7, GLOBAL_FRAMES, MAV, MissionItem
from fcu.mission.store import MissionStore, Storage
from fcu.mission.validate import (
    ACCEPTED,
    INVALID,
    INVALID_PARAM,
    MAX_LAT_E7,
    MAX_LON_E7,
    REASON_MAX_CHARS,
    UNSUPPORTED,
    UNSUPPORTED_FRAME,
    check_each,
    check_fields,
)

FENCE_RETURN_POINT = MAV.MAV_CMD_NAV_FENCE_RETURN_POINT  # 5000
FENCE_POLYGON_INCLUSION = MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION  # 5001
FENCE_POLYGON_EXCLUSION = MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION  # 5002
FENCE_CIRCLE_INCLUSION = MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION  # 5003
FENCE_CIRCLE_EXCLUSION = MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION  # 5004
POLYGON_COMMANDS = frozenset({FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION})
CIRCLE_COMMANDS = frozenset({FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION})
INCLUSION_COMMANDS = frozenset({FENCE_POLYGON_INCLUSION, FENCE_CIRCLE_INCLUSION})
FENCE_COMMANDS = POLYGON_COMMANDS | CIRCLE_COMMANDS | {FENCE_RETURN_POINT}
FENCE_FRAMES = GLOBAL_FRAMES  # 0, 3, 5, 6: the altitude is not used

FENCE_CAPACITY = 100  # items in a fence (MISSION_COUNT's count); more: MAV_MISSION_NO_SPACE
FENCE_STORAGE_NAME = "fence.dat"
MIN_VERTICES = 3
MAX_VERTICES = 255  # ArduPilot keeps a polygon's vertex count in one byte
MAX_CIRCLE_RADIUS_M = 10_000.0  # a circle zone's radius, m (FENCE_RADIUS's range)
MAX_ZONE_SPAN_DEG = 1.0  # a vertex lies within this of its polygon's first vertex, in latitude and longitude, deg
_SPAN_E7 = round(MAX_ZONE_SPAN_DEG * DEG_E7)
_LON_TURN_E7 = 360 * DEG_E7


def fence_store(storage: Storage) -> MissionStore:
    """The fence's store: blob :data:`FENCE_STORAGE_NAME` in ``storage``, :data:`FENCE_CAPACITY` items,
    checked by :func:`check_fence` when it is loaded."""
    return MissionStore(storage, name=FENCE_STORAGE_NAME, capacity=FENCE_CAPACITY, check=check_fence)


def _deg(e7: int) -> str:
    return f"{e7 / DEG_E7:.7f}".rstrip("0").rstrip(".")


def check_fence_item(item: MissionItem) -> tuple[int, str]:
    """Check one fence item on its own; returns (``MAV_MISSION_RESULT``, reason; "" when accepted)."""
    result = check_fields(item)
    if result[0] != ACCEPTED:
        return result
    if item.command not in FENCE_COMMANDS:
        return UNSUPPORTED, f"command {item.command} not a fence item"
    if item.frame not in FENCE_FRAMES:
        frames = "/".join(str(f) for f in sorted(FENCE_FRAMES))
        return UNSUPPORTED_FRAME, f"frame {item.frame} unsupported; use {frames}"
    try:
        p1 = float(item.param1)
    except OverflowError:  # an int beyond any float (only a hand-built item has one)
        p1 = math.inf
    if item.command in POLYGON_COMMANDS:
        if not (math.isfinite(p1) and p1 == math.floor(p1) and MIN_VERTICES <= p1 <= MAX_VERTICES):
            return INVALID_PARAM["param1"], f"vertex count {p1:g} not {MIN_VERTICES}..{MAX_VERTICES}"
    elif item.command in CIRCLE_COMMANDS and not (math.isfinite(p1) and 0.0 < p1 <= MAX_CIRCLE_RADIUS_M):
        return INVALID_PARAM["param1"], f"radius {p1:g} m not >0..{MAX_CIRCLE_RADIUS_M:g} m"
    if not -MAX_LAT_E7 <= item.x <= MAX_LAT_E7:
        return INVALID_PARAM["x"], f"latitude {_deg(item.x)} beyond ±90 deg"
    if not -MAX_LON_E7 <= item.y <= MAX_LON_E7:
        return INVALID_PARAM["y"], f"longitude {_deg(item.y)} beyond ±180 deg"
    return ACCEPTED, ""


def unwrap_lon_e7(lon_e7: int, ref_e7: int) -> int:
    """Longitude (deg × 1e7) minus ``ref_e7``, wrapped into [-180°, 180°)."""
    return (lon_e7 - ref_e7 + _LON_TURN_E7 // 2) % _LON_TURN_E7 - _LON_TURN_E7 // 2


def polygons(items: Sequence[MissionItem]) -> list[tuple[int, int]]:
    """(first index, vertex count) of each polygon of a fence that passed :func:`check_fence`."""
    out = []
    k = 0
    while k < len(items):
        if items[k].command in POLYGON_COMMANDS:
            n = int(items[k].param1)
            out.append((k, n))
            k += n
        else:
            k += 1
    return out


def check_fence(items: Sequence[MissionItem]) -> tuple[int, str, int]:
    """Check a whole fence; returns (``MAV_MISSION_RESULT``, reason, seq of the item at fault; -1 when accepted).

    Every item as :func:`check_fence_item` checks it, then the polygons (their vertex counts, their
    extent, that each is simple) and the single return point.
    """
    refused = check_each(items, check_fence_item)
    if refused is not None:
        return refused
    return_point = -1
    k = 0
    while k < len(items):
        item = items[k]
        if item.command == FENCE_RETURN_POINT:
            if return_point >= 0:
                return INVALID, f"second return point (first: item {return_point})", k
            return_point = k
        if item.command not in POLYGON_COMMANDS:
            k += 1
            continue
        count = int(item.param1)
        got = 0
        while got < count and k + got < len(items) and items[k + got].command == item.command:
            other = items[k + got]
            if other.param1 != item.param1:
                return INVALID_PARAM["param1"], f"vertex count {other.param1:g} != {count} of item {k}", k + got
            got += 1
        if got < count:
            return INVALID_PARAM["param1"], f"polygon has {got} of {count} vertices", k
        result, why, seq = _check_polygon(items[k:k + count])
        if result != ACCEPTED:
            return result, why[:REASON_MAX_CHARS], seq
        k += count
    return ACCEPTED, "", -1


def _check_polygon(vertices: Sequence[MissionItem]) -> tuple[int, str, int]:
    """A polygon's extent, and that it is simple (exact, on the integer coordinates)."""
    first = vertices[0]
    north = []
    east = []
    for v in vertices:
        dn, de = v.x - first.x, unwrap_lon_e7(v.y, first.y)
        if abs(dn) > _SPAN_E7:
            return INVALID_PARAM["x"], f"latitude over {MAX_ZONE_SPAN_DEG:g} deg from item {first.seq}", v.seq
        if abs(de) > _SPAN_E7:
            return INVALID_PARAM["y"], f"longitude over {MAX_ZONE_SPAN_DEG:g} deg from item {first.seq}", v.seq
        north.append(dn)
        east.append(de)
    seqs = [v.seq for v in vertices]
    bad = simple_polygon_fault(north, east)
    if bad is None:
        return ACCEPTED, "", -1
    kind, i, j = bad
    n = len(seqs)
    if kind == "repeat":
        return INVALID, f"vertex repeats item {seqs[i]}", seqs[(i + 1) % n]
    if kind == "fold":
        return INVALID, f"edge doubles back at item {seqs[j]}", seqs[j]
    return (INVALID, f"edge {seqs[i]}-{seqs[(i + 1) % n]} meets edge {seqs[j]}-{seqs[(j + 1) % n]}",
            seqs[j])


def simple_polygon_fault(north: Sequence[int], east: Sequence[int]) -> tuple[str, int, int] | None:
    """Why the closed polygon through the integer points (north[k], east[k]) is not simple, or None when it is.

    Returns ("repeat", i, i + 1) for a vertex equal to the one after it, ("fold", i, j) for edge j
    doubling back along edge i at their shared vertex j (collinear, pointing back), ("cross", i, j)
    for edges i and j (not neighbours) that cross or touch. Edge k runs from point k to point k + 1
    (the last back to the first). Exact for |coordinates| < 2**30 (int64 products).
    """
    n = len(north)
    p = np.column_stack((np.asarray(north, dtype=np.int64), np.asarray(east, dtype=np.int64)))
    q = np.roll(p, -1, axis=0)  # each edge's end
    same = np.all(p == q, axis=1)
    if same.any():
        i = int(np.argmax(same))
        return "repeat", i, (i + 1) % n
    d = q - p  # edge vectors

    def orient(a: np.ndarray, r: np.ndarray) -> np.ndarray:
        # sign of (edge i) × (r_j - a_i), for every i (rows) and j (columns)
        rel = r[None, :, :] - a[:, None, :]
        return np.sign(d[:, None, 0] * rel[..., 1] - d[:, None, 1] * rel[..., 0])

    # at each vertex j (the end of edge j - 1, the start of edge j): does edge j double back?
    prev = np.roll(d, 1, axis=0)
    cross_at = prev[:, 0] * d[:, 1] - prev[:, 1] * d[:, 0]
    back = (cross_at == 0) & (prev[:, 0] * d[:, 0] + prev[:, 1] * d[:, 1] < 0)
    if back.any():
        j = int(np.argmax(back))
        return "fold", (j - 1) % n, j
    o1 = orient(p, p)  # o1[i, j]: start of edge j against edge i
    o2 = orient(p, q)  # o2[i, j]: end of edge j against edge i
    lo, hi = np.minimum(p, q), np.maximum(p, q)

    def within(r: np.ndarray) -> np.ndarray:
        # r_j inside edge i's bounding box, for every i, j
        return np.all((lo[:, None, :] <= r[None, :, :]) & (r[None, :, :] <= hi[:, None, :]), axis=2)

    on_p, on_q = within(p), within(q)
    proper = (o1 * o2 < 0) & (o1.T * o2.T < 0)
    touch = ((o1 == 0) & on_p) | ((o2 == 0) & on_q) | ((o1.T == 0) & on_p.T) | ((o2.T == 0) & on_q.T)
    idx = np.arange(n)
    gap = (idx[None, :] - idx[:, None]) % n  # j - i, mod n
    candidates = (idx[None, :] > idx[:, None]) & (gap != 1) & (gap != n - 1)  # j > i, not neighbours
    hit = (proper | touch) & candidates
    if not hit.any():
        return None
    i, j = np.argwhere(hit)[0]
    return "cross", int(i), int(j)
