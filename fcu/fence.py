"""The stored fence's zones in the vehicle's frame, and how far the vehicle is outside them.

The fence (inclusion and exclusion polygons and circles, :mod:`fcu.mission.fence`) is stored in
latitude and longitude. To be flown it is projected once into the frame the estimator flies in,
NED metres about the GNSS origin (:func:`fcu.geo.geo_to_ned`, the projection that turns the
vehicle's own position into GLOBAL_POSITION_INT, so the fence sits where a ground station drew
it), and projected again only when the fence or the origin changes. Edges are straight lines in
that frame, as ArduPilot's are in its scaled latitude/longitude.

Each zone gives a signed distance, m: positive outside an inclusion zone or inside an exclusion
zone (breached, by that much), negative when the vehicle is clear of it by that much. For a
polygon it is the distance to the nearest edge, its sign from a crossing-number test; a point the
test puts on the wrong side lies on an edge, where the distance is zero either way, so the signed
distance is continuous. The fence as a whole (:func:`zones_distance`) is breached when the vehicle
is outside an inclusion zone (ArduCopter's default, FENCE_OPTIONS bit 1 clear: the allowed area is
the intersection of the inclusion zones) or outside all of them (FENCE_OPTIONS bit 1: their
union), or inside any exclusion zone. "Inside by FENCE_MARGIN" is then a distance of at most
−FENCE_MARGIN, exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from fcu.geo import GeoPoint, geo_to_ned
from fcu.mission.fence import (
    CIRCLE_COMMANDS,
    INCLUSION_COMMANDS,
    POLYGON_COMMANDS,
    fence_store,
    polygons,
)
from fcu.mission.items import DEG_E7, MissionItem
from fcu.mission.store import MissionStore, Storage

NE = tuple[float, float]


class Zone(NamedTuple):
    """One zone in the local frame: ``label`` for messages ("polygon 1", "no-fly circle 2"), inclusion
    or exclusion, and either ``vertices`` (NE m about the origin, a polygon) or ``centre`` (NE m) and
    ``radius_m`` (a circle)."""

    label: str
    inclusion: bool
    vertices: tuple[NE, ...] = ()
    centre: NE = (0.0, 0.0)
    radius_m: float = 0.0


class ZoneDistance(NamedTuple):
    """How far outside the fence the vehicle is, m (> 0: breached by that much; ≤ 0: inside by −outside_m),
    and the zone that decides it."""

    outside_m: float
    label: str
    inclusion: bool

    def words(self, margin_m: float = 0.0) -> str | None:
        """The breach in words for a STATUSTEXT (≤ 36 characters), or None when inside by ``margin_m``."""
        d = self.outside_m
        if d <= -margin_m:
            return None
        if d > 0.0:
            return f"{self.label}: {d:.1f} m {'outside' if self.inclusion else 'inside'}"
        return f"{self.label}: {-d:.1f} m from edge"


def _local(origin: GeoPoint, item: MissionItem) -> NE:
    n, e, _ = geo_to_ned(origin, item.x / DEG_E7, item.y / DEG_E7, origin.alt_amsl_m)
    return (n, e)


def compile_zones(items: Sequence[MissionItem], origin: GeoPoint) -> tuple[Zone, ...]:
    """The zones of a checked fence (:func:`fcu.mission.fence.check_fence`) in NE metres about ``origin``,
    numbered 1, 2, … in upload order (the return point is not a zone)."""
    starts = dict(polygons(items))
    zones: list[Zone] = []
    for k, item in enumerate(items):
        inclusion = item.command in INCLUSION_COMMANDS
        prefix = "" if inclusion else "no-fly "
        if k in starts and item.command in POLYGON_COMMANDS:
            verts = tuple(_local(origin, v) for v in items[k:k + starts[k]])
            zones.append(Zone(f"{prefix}polygon {len(zones) + 1}", inclusion, vertices=verts))
        elif item.command in CIRCLE_COMMANDS:
            zones.append(Zone(f"{prefix}circle {len(zones) + 1}", inclusion, centre=_local(origin, item),
                              radius_m=float(item.param1)))
    return tuple(zones)


def polygon_signed_distance(n: float, e: float, vertices: Sequence[NE]) -> float:
    """Distance (m) from (n, e) to the polygon's boundary, negative inside, positive outside."""
    best_sq = math.inf
    inside = False
    an, ae = vertices[-1]
    for bn, be in vertices:
        # nearest point of the edge a-b
        dn, de = bn - an, be - ae
        length_sq = dn * dn + de * de
        t = ((n - an) * dn + (e - ae) * de) / length_sq if length_sq > 0.0 else 0.0
        t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
        rn, re = n - (an + t * dn), e - (ae + t * de)
        dist_sq = rn * rn + re * re
        if dist_sq < best_sq:
            best_sq = dist_sq
        # crossing number: a ray from the point towards +east, each edge counted half-open in north
        if (an > n) != (bn > n) and e < ae + (n - an) * de / dn:
            inside = not inside
        an, ae = bn, be
    d = math.sqrt(best_sq)
    return -d if inside else d


def zone_distance(zone: Zone, n: float, e: float) -> float:
    """Signed distance of (n, e) to ``zone``, m: > 0 breaching it (outside an inclusion, inside an exclusion)."""
    if zone.vertices:
        d = polygon_signed_distance(n, e, zone.vertices)
    else:
        d = math.hypot(n - zone.centre[0], e - zone.centre[1]) - zone.radius_m
    return d if zone.inclusion else -d


def zones_distance(zones: Sequence[Zone], n: float, e: float, union: bool = False) -> ZoneDistance | None:
    """How far outside the fence of ``zones`` (n, e) is (see the module docstring); None without zones.

    union: the inclusion zones allow their union (FENCE_OPTIONS bit 1), else their intersection.
    """
    if not zones:
        return None
    worst: ZoneDistance | None = None  # the largest distance: what breaches most, or is nearest to
    nearest_inclusion: ZoneDistance | None = None  # union: the inclusion zone the vehicle is deepest in
    for zone in zones:
        d = zone_distance(zone, n, e)
        z = ZoneDistance(d, zone.label, zone.inclusion)
        if union and zone.inclusion:
            if nearest_inclusion is None or d < nearest_inclusion.outside_m:
                nearest_inclusion = z
        elif worst is None or d > worst.outside_m:
            worst = z
    if nearest_inclusion is not None and (worst is None or nearest_inclusion.outside_m > worst.outside_m):
        worst = nearest_inclusion
    return worst


class PolyFence:
    """The stored fence (its :class:`~fcu.mission.store.MissionStore`) and its zones in the vehicle's frame.

    The zones are projected again only when the stored fence (its ``version``) or the origin changes.
    """

    def __init__(self, storage: Storage) -> None:
        self.store: MissionStore = fence_store(storage)
        self._problem: str | None = None
        self._problem_version = -1
        self._key: tuple[int, GeoPoint] | None = None
        self._zones: tuple[Zone, ...] = ()
        self._zone_count_version = -1
        self._zone_count = 0

    def load(self) -> str | None:
        """Read the stored fence (at boot); the reason it was refused, or None (then it is empty)."""
        reason = self.store.load()
        self._problem = reason
        self._problem_version = self.store.version
        return reason

    @property
    def problem(self) -> str | None:
        """Why the stored fence could not be loaded, until a fence is uploaded or cleared; else None."""
        return self._problem if self.store.version == self._problem_version else None

    @property
    def zone_count(self) -> int:
        """Polygons and circles stored (the return point is not a zone)."""
        if self._zone_count_version != self.store.version:
            items = self.store.items
            self._zone_count = len(polygons(items)) + sum(1 for it in items if it.command in CIRCLE_COMMANDS)
            self._zone_count_version = self.store.version
        return self._zone_count

    def zones(self, origin: GeoPoint) -> tuple[Zone, ...]:
        """The zones in NE metres about ``origin``."""
        key = (self.store.version, origin)
        if key != self._key:
            self._zones = compile_zones(self.store.items, origin)
            self._key = key
        return self._zones

    def distance(self, origin: GeoPoint | None, pos_ne_m: NE, union: bool = False) -> ZoneDistance | None:
        """How far outside the fence the position (NE m about ``origin``) is; None without zones or origin."""
        if origin is None or not self.zone_count:
            return None
        return zones_distance(self.zones(origin), pos_ne_m[0], pos_ne_m[1], union)
