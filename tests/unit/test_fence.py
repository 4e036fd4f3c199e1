"""The stored geofence: its checks (fcu/mission/fence.py), its geometry in the vehicle's frame (fcu/fence.py),
the mission protocol's FENCE type (fcu/mavlink/mission_protocol.py) and the failsafe's polygon fence
(fcu/failsafe.py, FENCE_TYPE bit 4)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcu.failsafe import Action, FailsafeInputs, FailsafeMonitor, FailsafeParams, fence_breach
from fcu.fence import (
    PolyFence,
    Zone,
    ZoneDistance,
    compile_zones,
    polygon_signed_distance,
    zone_distance,
    zones_distance,
)
from fcu.geo import GeoPoint, geo_to_ned, ned_to_geo
from fcu.hal import MemoryStorage
from fcu.mission.fence import (
    FENCE_CAPACITY,
    FENCE_CIRCLE_EXCLUSION,
    FENCE_CIRCLE_INCLUSION,
    FENCE_POLYGON_EXCLUSION,
    FENCE_POLYGON_INCLUSION,
    FENCE_RETURN_POINT,
    FENCE_STORAGE_NAME,
    check_fence,
    check_fence_item,
    fence_store,
    simple_polygon_fault,
)
from fcu.mission.items import MissionItem
from fcu.mission.store import STORAGE_NAME, MissionStore, encode_mission
from tests.unit.test_mission_protocol import LAT, LON, MAV, OLD, REQUESTS, VEHICLE, Gcs, Rig, f32, wire

ACCEPTED = MAV.MAV_MISSION_ACCEPTED
INVALID = MAV.MAV_MISSION_INVALID
PARAM1 = MAV.MAV_MISSION_INVALID_PARAM1
PARAM5 = MAV.MAV_MISSION_INVALID_PARAM5_X
PARAM6 = MAV.MAV_MISSION_INVALID_PARAM6_Y
FENCE = MAV.MAV_MISSION_TYPE_FENCE
ORIGIN = GeoPoint(LAT / 1e7, LON / 1e7, 488.0)
FRAME = MAV.MAV_FRAME_GLOBAL  # QGroundControl's frame for fence items
S = 1_000_000


def at(north_m: float, east_m: float) -> tuple[int, int]:
    """Latitude, longitude (deg × 1e7) of a point north_m, east_m from ORIGIN."""
    p = ned_to_geo(ORIGIN, (north_m, east_m, 0.0))
    return round(p.lat_deg * 1e7), round(p.lon_deg * 1e7)


def polygon(first_seq: int, points_ne: list[tuple[float, float]], command: int = FENCE_POLYGON_INCLUSION,
            count: float | None = None) -> list[MissionItem]:
    n = float(len(points_ne)) if count is None else count
    return [MissionItem(first_seq + k, FRAME, command, n, 0.0, 0.0, 0.0, *at(*p), 0.0)
            for k, p in enumerate(points_ne)]


def circle(seq: int, centre_ne: tuple[float, float], radius_m: float, command: int = FENCE_CIRCLE_INCLUSION):
    return MissionItem(seq, FRAME, command, radius_m, 0.0, 0.0, 0.0, *at(*centre_ne), 0.0)


def renumber(items: list[MissionItem]) -> list[MissionItem]:
    return [it.with_seq(k) for k, it in enumerate(items)]


SQUARE = [(-50.0, -50.0), (-50.0, 50.0), (50.0, 50.0), (50.0, -50.0)]  # 100 m about the origin, NE m
GOOD = renumber([*polygon(0, SQUARE), circle(0, (20.0, 20.0), 5.0, FENCE_CIRCLE_EXCLUSION),
                 MissionItem(0, 3, FENCE_RETURN_POINT, 0.0, 0.0, 0.0, 0.0, *at(0.0, 0.0), 10.0),
                 *polygon(0, [(10.0, -30.0), (10.0, -10.0), (30.0, -20.0)], FENCE_POLYGON_EXCLUSION)])


# ---------------------------------------------------------------------- the checks
def test_a_fence_of_every_item_kind_is_accepted():
    assert check_fence(GOOD) == (ACCEPTED, "", -1)
    assert check_fence([]) == (ACCEPTED, "", -1)
    for frame in (0, 3, 5, 6):
        assert check_fence_item(_with(GOOD[0], frame=frame)) == (ACCEPTED, "")


def _fields(it: MissionItem) -> tuple:
    return (it.seq, it.frame, it.command, it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
            it.autocontinue)


def _with(it: MissionItem, **kw) -> MissionItem:
    names = ("seq", "frame", "command", "param1", "param2", "param3", "param4", "x", "y", "z", "autocontinue")
    values = dict(zip(names, _fields(it), strict=True))
    values.update(kw)
    return MissionItem(**values)


BOWTIE = [(0.0, 0.0), (0.0, 10.0), (10.0, 0.0), (10.0, 10.0)]  # edges 0-1 and 2-3 cross


@pytest.mark.parametrize(("items", "result", "seq", "words"), [
    (polygon(0, SQUARE[:2], count=2), PARAM1, 0, "vertex count 2 not 3..255"),
    (polygon(0, SQUARE, count=3.5), PARAM1, 0, "vertex count 3.5"),
    (polygon(0, SQUARE * 64, count=256), PARAM1, 0, "not 3..255"),
    (polygon(0, SQUARE, count=math.nan), PARAM1, 0, "vertex count nan"),
    (polygon(0, SQUARE[:3], count=4), PARAM1, 0, "polygon has 3 of 4 vertices"),  # the list ends
    (renumber([*polygon(0, SQUARE[:3], count=4), circle(0, (0, 0), 9.0)]), PARAM1, 0, "polygon has 3 of 4"),
    (renumber([*polygon(0, SQUARE[:2], count=4), *polygon(0, SQUARE[2:], FENCE_POLYGON_EXCLUSION, 4)]),
     PARAM1, 0, "polygon has 2 of 4"),  # inclusion and exclusion vertices do not make one polygon
    (renumber([*polygon(0, SQUARE[:2], count=4), *polygon(0, SQUARE[2:3], count=5),
               *polygon(0, SQUARE[3:], count=4)]), PARAM1, 2, "vertex count 5 != 4 of item 0"),
    (polygon(0, BOWTIE), INVALID, 3, "edge 1-2 meets edge 3-0"),
    (polygon(0, [(0.0, 0.0), (0.0, 20.0), (20.0, 20.0), (0.0, 10.0), (20.0, 0.0)]), INVALID, 2,
     "edge 0-1 meets edge 2-3"),  # vertex 3 touches edge 0-1
    (polygon(0, [(0.0, 0.0), (0.0, 20.0), (20.0, 20.0), (0.0, 10.0)]), INVALID, 0, "doubles back at item 0"),
    (polygon(0, [(0.0, 0.0), (0.0, 20.0), (0.0, 20.0), (20.0, 0.0)]), INVALID, 2, "vertex repeats item 1"),
    (polygon(0, [(0.0, 0.0), (0.0, 20.0), (20.0, 20.0), (0.0, 0.0)]), INVALID, 0, "vertex repeats item 3"),
    (polygon(0, [(0.0, 0.0), (0.0, 20.0), (0.0, 10.0), (10.0, 10.0)]), INVALID, 1, "doubles back at item 1"),
    (polygon(0, [(0.0, 0.0), (0.0, 10.0), (0.0, 20.0)]), INVALID, 0, "doubles back"),  # no area
    ([circle(0, (0, 0), 0.0)], PARAM1, 0, "radius 0 m"),
    ([circle(0, (0, 0), -5.0, FENCE_CIRCLE_EXCLUSION)], PARAM1, 0, "radius -5 m"),
    ([circle(0, (0, 0), math.inf)], PARAM1, 0, "radius inf m"),
    ([circle(0, (0, 0), 10_001.0)], PARAM1, 0, "radius 10001 m not >0..10000 m"),
    ([_with(circle(0, (0, 0), 5.0), x=900_000_001)], PARAM5, 0, "latitude 90.0000001 beyond ±90 deg"),
    ([_with(circle(0, (0, 0), 5.0), y=-1_800_000_001)], PARAM6, 0, "longitude -180.0000001 beyond ±180 deg"),
    ([*polygon(0, SQUARE[:2], count=4), _with(polygon(2, SQUARE[2:3], count=4)[0], x=LAT + 11_000_000),
      *polygon(3, SQUARE[3:], count=4)], PARAM5, 2, "latitude over 1 deg from item 0"),
    ([_with(circle(0, (0, 0), 5.0), command=MAV.MAV_CMD_NAV_WAYPOINT)], MAV.MAV_MISSION_UNSUPPORTED, 0,
     "command 16 not a fence item"),
    ([_with(circle(0, (0, 0), 5.0), frame=MAV.MAV_FRAME_MISSION)], MAV.MAV_MISSION_UNSUPPORTED_FRAME, 0,
     "frame 2 unsupported; use 0/3/5/6"),
    ([_with(circle(0, (0, 0), 5.0), frame=MAV.MAV_FRAME_GLOBAL_TERRAIN_ALT)], MAV.MAV_MISSION_UNSUPPORTED_FRAME,
     0, "frame 10"),
    ([_with(circle(0, (0, 0), 5.0), param1=True)], PARAM1, 0, "param1 not a number"),
    ([_with(circle(0, (0, 0), 5.0), param1=10**400)], PARAM1, 0, "radius inf m"),
    ([_with(circle(0, (0, 0), 5.0), x=2**40)], PARAM5, 0, "x not an int32"),
    (renumber([GOOD[5], GOOD[5]]), INVALID, 1, "second return point (first: item 0)"),
    ([circle(1, (0, 0), 5.0)], MAV.MAV_MISSION_INVALID_SEQUENCE, 0, "seq 1 at index 0"),
])
def test_a_bad_fence_is_refused_with_the_right_result_at_the_right_item(items, result, seq, words):
    got, why, at_seq = check_fence(items)
    assert (got, at_seq) == (result, seq), (got, why, at_seq)
    assert words in why and len(why) <= 40, why


def test_unused_fields_are_not_looked_at_and_a_straight_through_vertex_is_fine():
    items = [_with(it, param2=math.nan, param3=math.inf, param4=-1e30, z=math.nan) for it in polygon(0, SQUARE)]
    assert check_fence(items)[0] == ACCEPTED
    concave = [(0.0, 0.0), (0.0, 30.0), (10.0, 30.0), (10.0, 10.0), (30.0, 10.0), (30.0, 0.0), (15.0, 0.0)]
    assert check_fence(polygon(0, concave))[0] == ACCEPTED  # an L, with a vertex on a straight side


def test_a_polygon_across_the_antimeridian_is_one_small_polygon():
    lon = [1_799_999_000, -1_799_999_000, -1_799_999_000, 1_799_999_000]  # ±179.9999°: 22 m across
    items = [MissionItem(k, FRAME, FENCE_POLYGON_INCLUSION, 4.0, 0.0, 0.0, 0.0, lat, y, 0.0)
             for k, (lat, y) in enumerate(zip([0, 0, 1000, 1000], lon, strict=True))]
    assert check_fence(items)[0] == ACCEPTED
    bowtie = [items[0], items[1], items[3].with_seq(2), items[2].with_seq(3)]
    assert check_fence(bowtie)[0] == INVALID


def _segments_meet(a, b, c, d) -> bool:
    """Reference: closed segments ab and cd share a point (exact integer arithmetic, plain Python)."""
    def orient(p, q, r):
        v = (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
        return (v > 0) - (v < 0)

    def on(p, q, r):  # r on segment pq, given collinear
        return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(p[1], q[1])

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    if o1 * o2 < 0 and o3 * o4 < 0:
        return True
    return ((o1 == 0 and on(a, b, c)) or (o2 == 0 and on(a, b, d)) or (o3 == 0 and on(c, d, a))
            or (o4 == 0 and on(c, d, b)))


def _simple_reference(pts) -> bool:
    n = len(pts)
    edges = [(pts[k], pts[(k + 1) % n]) for k in range(n)]
    if any(a == b for a, b in edges):
        return False
    for i, j in itertools.combinations(range(n), 2):
        (a, b), (c, d) = edges[i], edges[j]
        if (j - i) % n in (1, n - 1):  # neighbours share one vertex and may only meet there
            shared, p, q = (b, a, d) if j == i + 1 else (a, b, c)
            v = (p[0] - shared[0]) * (q[1] - shared[1]) - (p[1] - shared[1]) * (q[0] - shared[0])
            if v == 0 and (p[0] - shared[0]) * (q[0] - shared[0]) + (p[1] - shared[1]) * (q[1] - shared[1]) > 0:
                return False  # collinear, on the same side: they overlap
            continue
        if _segments_meet(a, b, c, d):
            return False
    return True


@settings(derandomize=True, max_examples=400, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 4), st.integers(0, 4)), min_size=3, max_size=7))
def test_the_simple_polygon_test_agrees_with_a_plain_reference_on_small_grids(pts):
    fault = simple_polygon_fault([p[0] for p in pts], [p[1] for p in pts])
    assert (fault is None) == _simple_reference(pts), (pts, fault)


def test_the_simple_polygon_test_is_exact_far_apart():
    big = 10_000_000  # 1° in degrees × 1e7
    assert simple_polygon_fault([0, 0, big, big], [0, big, big, 0]) is None
    # a notch whose tip is 1 unit (1e-7°, 1 cm) clear of the opposite edge, on it, and 1 unit past it
    north = [0, 0, big, 1, big]
    east = [0, big, big, big // 2, 0]
    assert simple_polygon_fault(north, east) is None
    assert simple_polygon_fault([0, 0, big, 0, big], east) == ("cross", 0, 2)
    assert simple_polygon_fault([0, 0, big, -1, big], east) == ("cross", 0, 2)
    assert simple_polygon_fault([0, big, 0, big], [0, big, big, 0])[0] == "cross"


# ---------------------------------------------------------------------- geometry
def test_polygon_signed_distance_inside_outside_on_the_edge_and_past_a_corner():
    sq = [(0.0, 0.0), (0.0, 10.0), (10.0, 10.0), (10.0, 0.0)]
    assert polygon_signed_distance(5.0, 5.0, sq) == pytest.approx(-5.0)
    assert polygon_signed_distance(2.0, 5.0, sq) == pytest.approx(-2.0)
    assert polygon_signed_distance(12.0, 5.0, sq) == pytest.approx(2.0)
    assert polygon_signed_distance(13.0, 14.0, sq) == pytest.approx(5.0)  # past the corner: 3-4-5
    assert abs(polygon_signed_distance(10.0, 5.0, sq)) < 1e-12  # on an edge: zero, either side
    assert abs(polygon_signed_distance(10.0, 10.0, sq)) < 1e-12  # on a vertex
    # the crossing ray through a vertex (north equal to a vertex's) counts it once
    diamond = [(0.0, 0.0), (10.0, 10.0), (20.0, 0.0), (10.0, -10.0)]
    assert polygon_signed_distance(10.0, 0.0, diamond) < 0.0
    assert polygon_signed_distance(10.0, -20.0, diamond) > 0.0 and polygon_signed_distance(10.0, 20.0, diamond) > 0.0
    el = [(0.0, 0.0), (0.0, 30.0), (10.0, 30.0), (10.0, 10.0), (30.0, 10.0), (30.0, 0.0)]
    assert polygon_signed_distance(20.0, 20.0, el) == pytest.approx(10.0)  # in the notch: outside
    assert polygon_signed_distance(20.0, 5.0, el) == pytest.approx(-5.0)


@settings(derandomize=True, max_examples=300, deadline=None)
@given(st.floats(-40, 40), st.floats(-40, 40), st.floats(0, math.pi / 2))
def test_polygon_signed_distance_matches_a_rotated_rectangle_in_closed_form(n, e, angle):
    c, s = math.cos(angle), math.sin(angle)
    half = (12.0, 5.0)
    local = [(-half[0], -half[1]), (-half[0], half[1]), (half[0], half[1]), (half[0], -half[1])]
    rect = [(c * a - s * b, s * a + c * b) for a, b in local]
    u, v = c * n + s * e, -s * n + c * e  # the point in the rectangle's frame
    qu, qv = abs(u) - half[0], abs(v) - half[1]
    want = math.hypot(max(qu, 0.0), max(qv, 0.0)) + min(max(qu, qv), 0.0)
    assert polygon_signed_distance(n, e, rect) == pytest.approx(want, abs=1e-9)


def test_zones_give_the_distance_outside_the_fence_as_intersection_or_union():
    a = Zone("circle 1", True, centre=(0.0, 0.0), radius_m=10.0)
    b = Zone("circle 2", True, centre=(0.0, 15.0), radius_m=10.0)
    hole = Zone("no-fly circle 3", False, centre=(0.0, 0.0), radius_m=2.0)
    assert zone_distance(a, 0.0, 3.0) == pytest.approx(-7.0) and zone_distance(hole, 0.0, 3.0) == pytest.approx(-1.0)
    assert zones_distance([], 0.0, 0.0) is None
    # at (0, 20): outside a by 10, inside b by 5
    inter = zones_distance([a, b], 0.0, 20.0)
    assert inter == ZoneDistance(pytest.approx(10.0), "circle 1", True)
    union = zones_distance([a, b], 0.0, 20.0, union=True)
    assert union.outside_m == pytest.approx(-5.0) and union.label == "circle 2"
    assert zones_distance([a, b], 0.0, 40.0, union=True).outside_m == pytest.approx(15.0)  # outside both
    # in the overlap, near the hole: the hole decides
    d = zones_distance([a, b, hole], 0.0, 1.0, union=True)
    assert (d.label, d.inclusion) == ("no-fly circle 3", False) and d.outside_m == pytest.approx(1.0)
    assert zones_distance([hole], 0.0, 5.0).outside_m == pytest.approx(-3.0)  # exclusion alone: fly elsewhere


def test_the_words_fit_a_statustext_and_the_margin_counts():
    assert ZoneDistance(3.04, "polygon 1", True).words() == "polygon 1: 3.0 m outside"
    assert ZoneDistance(0.5, "no-fly circle 2", False).words() == "no-fly circle 2: 0.5 m inside"
    assert ZoneDistance(-1.5, "polygon 1", True).words() is None
    assert ZoneDistance(-1.5, "polygon 1", True).words(2.0) == "polygon 1: 1.5 m from edge"
    assert ZoneDistance(-2.0, "polygon 1", True).words(2.0) is None  # inside by exactly the margin
    assert len("Fence breach: " + ZoneDistance(1234.5, "no-fly polygon 99", False).words()) <= 50


def test_compiled_zones_sit_where_they_were_drawn_in_the_vehicles_frame():
    zones = compile_zones(GOOD, ORIGIN)
    assert [(z.label, z.inclusion) for z in zones] == [("polygon 1", True), ("no-fly circle 2", False),
                                                        ("no-fly polygon 3", False)]
    for got, want in zip(zones[0].vertices, SQUARE, strict=True):
        assert math.dist(got, want) < 0.02  # degrees × 1e7 are 1.1 cm
    assert math.dist(zones[1].centre, (20.0, 20.0)) < 0.02 and zones[1].radius_m == 5.0
    # the same lat/lon about another origin: the same place
    other = ned_to_geo(ORIGIN, (300.0, -200.0, 0.0))
    moved = compile_zones(GOOD, other)
    n, e, _ = geo_to_ned(other, ORIGIN.lat_deg, ORIGIN.lon_deg, other.alt_amsl_m)
    for got, want in zip(moved[0].vertices, SQUARE, strict=True):
        assert math.dist(got, (want[0] + n, want[1] + e)) < 0.05


def test_polyfence_caches_by_version_and_origin_and_reports_a_bad_blob_until_replaced():
    storage = MemoryStorage()
    fence = PolyFence(storage)
    assert fence.load() is None and fence.problem is None and fence.zone_count == 0
    assert fence.distance(ORIGIN, (0.0, 0.0)) is None  # no zones: no verdict
    fence.store.replace(GOOD)
    assert fence.zone_count == 3
    assert fence.distance(None, (0.0, 0.0)) is None  # no origin yet
    # at the origin: 50 m inside the square, 23.3 m clear of the no-fly circle, 14.1 m of the no-fly triangle
    d = fence.distance(ORIGIN, (0.0, 0.0))
    assert d.label == "no-fly polygon 3" and d.outside_m == pytest.approx(-math.hypot(10.0, 10.0), abs=0.05)
    assert fence.zones(ORIGIN) is fence.zones(ORIGIN)  # projected once
    assert fence.distance(ORIGIN, (60.0, 0.0)).words() == "polygon 1: 10.0 m outside"
    # a blob this firmware refuses (a bow-tie written behind the checks' back) loads empty, with a reason
    storage.storage_write(FENCE_STORAGE_NAME, encode_mission(polygon(0, BOWTIE)))
    problem = fence.load()
    assert problem is not None and "stored item 3: edge 1-2 meets edge 3-0" in problem and fence.problem == problem
    assert fence.store.items == () and fence.zone_count == 0
    fence.store.clear()
    assert fence.problem is None  # cleared (or a new fence uploaded): the problem is gone


def test_the_fence_store_keeps_its_own_blob_and_the_missions_default_rules():
    storage = MemoryStorage()
    store = fence_store(storage)
    store.replace(GOOD)
    assert storage.storage_read(STORAGE_NAME) is None and storage.storage_read(FENCE_STORAGE_NAME) is not None
    again = fence_store(storage)
    assert again.load() is None and [wire(x) for x in again.items] == [wire(x) for x in GOOD]
    assert store.capacity == FENCE_CAPACITY
    # the mission store refuses a fence blob (its commands are not mission commands), and vice versa
    storage.storage_write(STORAGE_NAME, storage.storage_read(FENCE_STORAGE_NAME))
    assert "unsupported" in MissionStore(storage).load()


# ---------------------------------------------------------------------- the mission protocol, type FENCE
class FenceRig(Rig):
    """The protocol rig with a fence store attached, as the vehicle has."""

    def __init__(self) -> None:
        super().__init__()
        self.fence = fence_store(self.storage)
        self.fence.load()
        self.fence_changed = 0
        self.proto.attach_fence(self.fence, self._on_fence_changed)

    def _on_fence_changed(self) -> None:
        self.fence_changed += 1

    def fence_blob(self) -> bytes | None:
        return self.storage.storage_read(FENCE_STORAGE_NAME)


@pytest.fixture
def frig() -> Iterator[FenceRig]:
    r = FenceRig()
    yield r
    r.assert_clean()


def upload(rig: Rig, gcs: Gcs, items: list[MissionItem], mission_type: int = FENCE, legacy: bool = False):
    """MISSION_COUNT, then each requested item; returns (the vehicle's MISSION_ACK, the requests)."""
    gcs.send(gcs.count(len(items), mission_type))
    requests = []
    for _ in range(10_000):
        rig.tick()
        for m in gcs.take():
            if m.get_type() in REQUESTS:
                requests.append(m)
                it = items[m.seq]
                if legacy:
                    gcs.send(gcs.mav.mission_item_encode(*VEHICLE, it.seq, it.frame, it.command, 0, 1, it.param1,
                                                         it.param2, it.param3, it.param4, it.x / 1e7, it.y / 1e7,
                                                         it.z, mission_type))
                else:
                    gcs.send(gcs.item_int(it, mission_type))
            elif m.get_type() == "MISSION_ACK":
                return m, requests
    raise AssertionError("no MISSION_ACK")


def download(rig: Rig, gcs: Gcs, mission_type: int = FENCE, legacy: bool = False) -> list:
    gcs.send(gcs.mav.mission_request_list_encode(*VEHICLE, mission_type))
    rig.tick()
    (count,) = gcs.take()
    assert count.get_type() == "MISSION_COUNT" and count.mission_type == mission_type
    got = []
    encode = gcs.mav.mission_request_encode if legacy else gcs.mav.mission_request_int_encode
    for seq in range(count.count):
        gcs.send(encode(*VEHICLE, seq, mission_type))
        rig.tick()
        (m,) = gcs.take()
        assert m.seq == seq and m.mission_type == mission_type
        got.append(m)
    return got


def test_a_fence_uploads_and_downloads_bit_exact_and_leaves_the_mission_alone(frig):
    gcs = frig.add_gcs()
    frig.store.replace(OLD)
    mission_blob = frig.blob()
    ack, requests = upload(frig, gcs, GOOD)
    assert (ack.type, ack.mission_type) == (ACCEPTED, FENCE)
    assert [(r.get_type(), r.seq, r.mission_type) for r in requests] == [
        ("MISSION_REQUEST_INT", k, FENCE) for k in range(len(GOOD))]
    assert [wire(x) for x in frig.fence.items] == [wire(x) for x in GOOD] and frig.fence_changed == 1
    assert [wire(m) for m in download(frig, gcs)] == [wire(x) for x in GOOD]  # item 0 is no home
    assert frig.blob() == mission_blob and frig.changed == 0
    assert [wire(m) for m in download(frig, gcs, 0)] == [wire(x) for x in OLD]
    legacy = download(frig, gcs, legacy=True)
    assert [m.get_type() for m in legacy] == ["MISSION_ITEM"] * len(GOOD)
    assert all(abs(round(m.x * 1e7) - it.x) <= 20 for m, it in zip(legacy, GOOD, strict=True))  # float32 degrees
    fresh = fence_store(frig.storage)
    assert fresh.load() is None and [wire(x) for x in fresh.items] == [wire(x) for x in GOOD]


def test_a_legacy_fence_upload_is_converted_once(frig):
    gcs = frig.add_gcs()
    items = polygon(0, SQUARE)
    ack, requests = upload(frig, gcs, items, legacy=True)
    assert ack.type == ACCEPTED and requests[-1].get_type() == "MISSION_REQUEST"
    for got, want in zip(frig.fence.items, items, strict=True):
        assert abs(got.x - want.x) <= 20 and abs(got.y - want.y) <= 20  # float32 degrees: half an ulp, 0.2 m


@pytest.mark.parametrize(("bad", "result", "words"), [
    (polygon(0, BOWTIE), INVALID, "Item 3: edge 1-2 meets edge 3-0"),  # found when the fence is whole
    (polygon(0, SQUARE[:3], count=4), PARAM1, "Item 0: polygon has 3 of 4"),
    ([*polygon(0, SQUARE[:2], count=4), circle(2, (0, 0), 0.0)], PARAM1, "Item 2: radius 0 m"),  # on arrival
    ([_with(circle(0, (0, 0), 5.0), x=950_000_000)], PARAM5, "Item 0: latitude 95 beyond ±90 deg"),
])
def test_a_refused_fence_upload_leaves_the_stored_fence_as_it_was(frig, bad, result, words):
    gcs = frig.add_gcs()
    assert upload(frig, gcs, GOOD)[0].type == ACCEPTED
    old_blob, version = frig.fence_blob(), frig.fence.version
    ack, _ = upload(frig, gcs, bad)
    assert (ack.type, ack.mission_type) == (result, FENCE)
    assert any(words in text for _, text in frig.texts), frig.texts
    assert frig.fence_blob() == old_blob and frig.fence.version == version and frig.fence_changed == 1
    assert [wire(m) for m in download(frig, gcs)] == [wire(x) for x in GOOD]


def test_clearing_the_fence_the_mission_or_all(frig):
    gcs = frig.add_gcs()
    frig.store.replace(OLD)
    upload(frig, gcs, GOOD)
    gcs.send(gcs.mav.mission_clear_all_encode(*VEHICLE, 0))  # the mission only
    frig.tick()
    assert [(m.type, m.mission_type) for m in gcs.take()] == [(ACCEPTED, 0)]
    assert frig.store.items == () and len(frig.fence.items) == len(GOOD)
    frig.store.replace(OLD)
    gcs.send(gcs.mav.mission_clear_all_encode(*VEHICLE, FENCE))  # the fence only
    frig.tick()
    assert [(m.type, m.mission_type) for m in gcs.take()] == [(ACCEPTED, FENCE)]
    assert frig.fence.items == () and frig.store.count == len(OLD)
    upload(frig, gcs, GOOD)
    gcs.send(gcs.mav.mission_clear_all_encode(*VEHICLE, MAV.MAV_MISSION_TYPE_ALL))
    frig.tick()
    assert [(m.type, m.mission_type) for m in gcs.take()] == [(ACCEPTED, MAV.MAV_MISSION_TYPE_ALL)]
    assert frig.fence.items == () and frig.store.items == ()
    assert fence_store(frig.storage).load() is None and MissionStore(frig.storage).load() is None
    upload(frig, gcs, GOOD)
    assert upload(frig, gcs, [])[0].type == ACCEPTED and frig.fence.items == ()  # an empty upload clears


def test_fence_and_mission_uploads_run_side_by_side_and_another_gcs_is_denied(frig):
    a, b = frig.add_gcs(0), frig.add_gcs(1, sysid=254)
    mission = OLD
    a.send(a.count(len(mission), 0))
    a.send(a.count(len(GOOD), FENCE))
    b.send(b.count(3, FENCE))  # a fence upload is under way: another GCS must wait
    b.send(b.mav.mission_clear_all_encode(*VEHICLE, MAV.MAV_MISSION_TYPE_ALL))
    acks = {}
    for _ in range(200):
        frig.tick()
        for m in a.take():
            if m.get_type() in REQUESTS:
                src = mission if m.mission_type == 0 else GOOD
                a.send(a.item_int(src[m.seq], m.mission_type))
            elif m.get_type() == "MISSION_ACK":
                acks[m.mission_type] = m.type
        if len(acks) == 2:
            break
    assert acks == {0: ACCEPTED, FENCE: ACCEPTED}
    assert [(m.type, m.mission_type) for m in b.take()] == [(MAV.MAV_MISSION_DENIED, FENCE),
                                                             (MAV.MAV_MISSION_DENIED, MAV.MAV_MISSION_TYPE_ALL)]
    assert any("Fence upload denied: another GCS uploading" in t for _, t in frig.texts)
    assert [wire(x) for x in frig.store.items] == [wire(x) for x in mission] and len(frig.fence.items) == len(GOOD)


def test_a_fence_over_capacity_times_out_and_rally_stays_empty(frig):
    gcs = frig.add_gcs()
    gcs.send(gcs.count(FENCE_CAPACITY + 1, FENCE))
    gcs.send(gcs.count(2, MAV.MAV_MISSION_TYPE_RALLY))
    gcs.send(gcs.mav.mission_request_list_encode(*VEHICLE, MAV.MAV_MISSION_TYPE_RALLY))
    gcs.send(gcs.count(3, FENCE))
    frig.tick()
    got = [(m.get_type(), getattr(m, "type", getattr(m, "count", None)), m.mission_type) for m in gcs.take()]
    assert got[:3] == [("MISSION_ACK", MAV.MAV_MISSION_NO_SPACE, FENCE),
                       ("MISSION_ACK", MAV.MAV_MISSION_UNSUPPORTED, MAV.MAV_MISSION_TYPE_RALLY),
                       ("MISSION_COUNT", 0, MAV.MAV_MISSION_TYPE_RALLY)]
    assert got[3][0] == "MISSION_REQUEST_INT" and got[3][2] == FENCE
    frig.tick(6_000_000)  # silence: the fence upload is given up
    acks = [(m.type, m.mission_type) for m in gcs.take() if m.get_type() == "MISSION_ACK"]
    assert acks == [(MAV.MAV_MISSION_OPERATION_CANCELLED, FENCE)]
    assert any("Fence upload timed out at item 0" in t for _, t in frig.texts)
    assert frig.fence.items == ()


# ---------------------------------------------------------------------- the failsafe's polygon fence
def zone_inputs(t_s: float, outside_m: float | None, rel=(0.0, 0.0, -5.0), flying=True) -> FailsafeInputs:
    zone = None if outside_m is None else ZoneDistance(outside_m, "polygon 1", True)
    return FailsafeInputs(round(t_s * S), True, flying, None, 50.0, 0.0, rel, zone)


def test_the_polygon_fence_breaches_clears_inside_the_margin_and_backs_up_like_the_others():
    p = FailsafeParams(fence_enable=1, fence_type=4, fence_margin=2, fence_action=1)
    m = FailsafeMonitor(p)
    assert m.update(zone_inputs(0.0, -0.5)) == []
    assert m.update(zone_inputs(0.1, None)) == []  # no zones (no fence, or no origin): no verdict
    (t,) = m.update(zone_inputs(0.2, 0.4))
    assert (t.kind, t.action, t.text) == ("fence", Action.RTL, "Fence breach: polygon 1: 0.4 m outside")
    assert m.fence_breached
    assert m.update(zone_inputs(0.3, -1.5)) == []  # inside, not yet by the margin
    assert m.update(zone_inputs(0.4, -2.0))[0].kind == "fence cleared"
    assert m.update(zone_inputs(0.5, 1.0))[0].kind == "fence"
    assert m.update(zone_inputs(0.6, 20.9)) == []  # within the 20 m backup
    (t,) = m.update(zone_inputs(0.7, 21.5))
    assert "again: 22 m outside" in t.text and t.action == Action.RTL
    (t,) = m.update(zone_inputs(0.8, 100.6))
    assert t.action == Action.LAND and "101 m outside, landing" in t.text
    p.fence_type = 3  # no polygon bit: the zones are not looked at
    assert FailsafeMonitor(p).update(zone_inputs(1.0, 50.0)) == []
    p.fence_type = 7
    assert FailsafeMonitor(p).update(zone_inputs(1.0, 50.0))[0].text.startswith("Fence breach: polygon 1")
    assert FailsafeMonitor(p).update(zone_inputs(1.0, 50.0, flying=False)) == []


def test_fence_breach_words_the_zones_for_the_prearm_check():
    p = FailsafeParams(fence_enable=1, fence_type=4, fence_margin=2)
    inside = ZoneDistance(-3.0, "polygon 1", True)
    near = ZoneDistance(-1.0, "polygon 1", True)
    assert fence_breach(p, None, p.fence_margin, inside) is None
    assert fence_breach(p, None, p.fence_margin, near) == "polygon 1: 1.0 m from edge"
    assert fence_breach(p, (0.0, 0.0, -500.0), 0.0, inside) is None  # the altitude fence is off (type 4)
    p.fence_type = 5
    assert fence_breach(p, (0.0, 0.0, -500.0), 0.0, inside).startswith("altitude")


def test_float32_radius_survives_the_round_trip(frig):
    gcs = frig.add_gcs()
    items = [circle(0, (0.0, 0.0), f32(12.3)), circle(1, (5.0, 5.0), f32(0.1), FENCE_CIRCLE_EXCLUSION)]
    assert upload(frig, gcs, items)[0].type == ACCEPTED
    assert [m.param1 for m in download(frig, gcs)] == [f32(12.3), f32(0.1)]


_any = st.one_of(st.integers(-2**70, 2**70), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                 st.none(), st.text(max_size=3))
_hostile_item = st.builds(MissionItem, st.integers(0, 3), st.one_of(st.sampled_from([0, 3, 5, 6]), _any),
                          st.one_of(st.sampled_from(sorted({5000, 5001, 5002, 5003, 5004})), _any),
                          st.one_of(st.sampled_from([3.0, 4.0, 5.0, 0.0]), _any), _any, _any, _any,
                          st.one_of(st.integers(LAT - 1000, LAT + 1000), _any),
                          st.one_of(st.integers(LON - 1000, LON + 1000), _any), _any, _any)


@settings(derandomize=True, max_examples=300, deadline=None)
@given(st.lists(_hostile_item, max_size=6))
def test_the_checks_answer_any_items_and_never_raise(items):
    items = [it.with_seq(k) if isinstance(it.seq, int) else it for k, it in enumerate(items)]
    result, why, seq = check_fence(items)
    assert isinstance(result, int) and isinstance(why, str) and len(why) <= 40
    assert (result == ACCEPTED) == (seq == -1)


_actions = st.lists(st.one_of(
    st.tuples(st.just("upload"), st.sampled_from(["good", "bowtie", "short", "radius0"]), st.integers(0, 1)),
    st.tuples(st.just("clear"), st.sampled_from([0, FENCE, MAV.MAV_MISSION_TYPE_ALL, 2, 7]), st.integers(0, 1)),
    st.tuples(st.just("count"), st.integers(0, FENCE_CAPACITY + 3), st.integers(0, 1)),
    st.tuples(st.just("item"), st.integers(0, 6), st.integers(0, 1)),
    st.tuples(st.just("wait"), st.sampled_from([1, 300_000, 6_000_000]), st.integers(0, 1)),
), min_size=1, max_size=10)
FENCES = {"good": GOOD, "bowtie": polygon(0, BOWTIE), "short": polygon(0, SQUARE[:3], count=4),
          "radius0": [circle(0, (0, 0), 0.0)]}


@settings(derandomize=True, max_examples=60, deadline=None)
@given(_actions)
def test_hostile_fence_traffic_leaves_the_old_or_a_good_fence_and_never_raises(actions):
    rig = FenceRig()
    gcss = [rig.add_gcs(0), rig.add_gcs(1, sysid=254)]
    rig.store.replace(OLD)
    mission = [wire(x) for x in OLD]
    allowed = {tuple(wire(x) for x in GOOD[:k]) for k in (0, 4, 5, 6, len(GOOD))}  # what "item" can build too
    for kind, arg, who in actions:
        g = gcss[who]
        if kind == "upload":
            g.send(g.count(len(FENCES[arg]), FENCE))
            for _ in range(len(FENCES[arg]) + 2):
                rig.tick()
                for m in g.take():
                    if m.get_type() in REQUESTS and m.mission_type == FENCE and m.seq < len(FENCES[arg]):
                        g.send(g.item_int(FENCES[arg][m.seq], FENCE))
        elif kind == "clear":
            g.send(g.mav.mission_clear_all_encode(*VEHICLE, arg))
        elif kind == "count":
            g.send(g.count(arg, FENCE))
        elif kind == "item":
            g.send(g.item_int(GOOD[arg], FENCE))
        else:
            rig.clock_us += arg
        rig.tick()
        for gg in gcss:
            gg.take()
        assert tuple(wire(x) for x in rig.fence.items) in allowed
        assert [wire(x) for x in rig.store.items] in (mission, [])
        fresh = fence_store(rig.storage)
        fresh.load()
        assert [wire(x) for x in fresh.items] == [wire(x) for x in rig.fence.items]
    rig.assert_clean()
