"""The vehicle's MAVLink mission protocol, driven over a real GcsLink by a pymavlink ground station.

The HAL links are in-memory byte buffers; the ground station is pymavlink's ArduPilot dialect
(sysid 255) encoding requests and parsing replies; the clock is an integer we advance. Every
test ends by checking that no handler raised (the link counts exceptions it caught).
"""

from __future__ import annotations

import itertools
import math
import struct
from collections import Counter
from collections.abc import Callable, Iterator
from fractions import Fraction
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.hal import MemoryStorage
from fcu.mavlink.link import GcsLink
from fcu.mavlink.mission_protocol import UPLOAD_GIVE_UP_US, UPLOAD_RETRY_US, MissionProtocol
from fcu.mission.items import MissionItem
from fcu.mission.store import MISSION_CAPACITY, STORAGE_NAME, MissionStore, encode_mission
from fcu.mission.validate import check_item

MAV = mavlink
TICK_US = 2500  # the FCU's 400 Hz tick
VEHICLE = (1, MAV.MAV_COMP_ID_AUTOPILOT1)
LAT, LON = 473_977_240, 85_455_675  # degrees × 1e7
NAN = math.nan
REQUESTS = ("MISSION_REQUEST_INT", "MISSION_REQUEST")


def f32(value: float) -> float:
    """The float32 nearest ``value``, as MAVLink carries every float field."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def bits(value: float) -> bytes:
    return struct.pack("<f", value)


def wire(obj: object) -> tuple:
    """An item's (or a MISSION_ITEM(_INT) message's) fields as they travel: floats as float32 bits."""
    floats = tuple(bits(getattr(obj, f)) for f in ("param1", "param2", "param3", "param4", "z"))
    xy = tuple(bits(v) if isinstance(v, float) else v for v in (obj.x, obj.y))
    return (obj.seq, obj.frame, obj.command, obj.autocontinue, *floats, *xy)


class _Append:
    """The "file" of a ground station's encoder: bytes go to the vehicle's receive buffer."""

    def __init__(self, buf: bytearray) -> None:
        self.buf = buf

    def write(self, data: bytes) -> None:
        self.buf += data


class Gcs:
    """One ground station on one vehicle channel."""

    def __init__(self, rig: Rig, channel: int, sysid: int = 255, compid: int = 190) -> None:
        self.rig = rig
        self.channel = channel
        self.mav = mavlink.MAVLink(_Append(rig.uplink[channel]), srcSystem=sysid, srcComponent=compid)
        self.sysid, self.compid = sysid, compid
        self.inbox: list = []

    def send(self, msg) -> None:
        self.mav.send(msg)

    def take(self) -> list:
        msgs, self.inbox = self.inbox, []
        return msgs

    # message builders, addressed to the vehicle
    def count(self, n: int, mission_type: int = 0):
        return self.mav.mission_count_encode(*VEHICLE, n, mission_type)

    def item_int(self, item: MissionItem, mission_type: int = 0):
        return self.mav.mission_item_int_encode(*VEHICLE, item.seq, item.frame, item.command, 0, item.autocontinue,
                                                item.param1, item.param2, item.param3, item.param4, item.x, item.y,
                                                item.z, mission_type)

    def item_legacy(self, item: MissionItem, x: float, y: float):
        return self.mav.mission_item_encode(*VEHICLE, item.seq, item.frame, item.command, 0, item.autocontinue,
                                            item.param1, item.param2, item.param3, item.param4, x, y, item.z, 0)

    def ack(self, result: int, mission_type: int = 0):
        return self.mav.mission_ack_encode(*VEHICLE, result, mission_type)


class Rig:
    """A vehicle's GcsLink + MissionProtocol + MissionStore over in-memory links, and a fake clock."""

    def __init__(self, n_channels: int = 2, storage: MemoryStorage | None = None, capacity: int = MISSION_CAPACITY,
                 home: MissionItem | None = None) -> None:
        self.clock_us = 1_000_000
        self.uplink = [bytearray() for _ in range(n_channels)]  # GCS → vehicle
        self.downlink = [bytearray() for _ in range(n_channels)]  # vehicle → GCS
        self.storage = storage if storage is not None else MemoryStorage()
        self.store = MissionStore(self.storage, capacity=capacity)
        self.store.load()
        self.link = GcsLink(n_channels, self._read, self._write, lambda: self.clock_us,
                            on_error=lambda text: self.errors.append(text))
        self.errors: list[str] = []
        self.texts: list[tuple[int, str]] = []
        self.changed = 0
        self.home = home
        self.current: list[int] = []
        self.accept_current = True
        self.proto = MissionProtocol(self.store, lambda: self.clock_us, self._statustext, lambda: self.home,
                                     self._on_changed, self._set_current)
        self.proto.register(self.link)
        self.gcs: list[Gcs] = []
        self._parsers = [mavlink.MAVLink(None, srcSystem=0) for _ in range(n_channels)]

    def _read(self, channel: int, max_bytes: int) -> bytes:
        data = bytes(self.uplink[channel][:max_bytes])
        del self.uplink[channel][:max_bytes]
        return data

    def _write(self, channel: int, data: bytes) -> None:
        self.downlink[channel] += data

    def _statustext(self, severity: int, text: str) -> None:
        self.texts.append((severity, text))

    def _on_changed(self) -> None:
        self.changed += 1

    def _set_current(self, seq: int) -> bool:
        self.current.append(seq)
        return self.accept_current

    def add_gcs(self, channel: int = 0, sysid: int = 255, compid: int = 190) -> Gcs:
        g = Gcs(self, channel, sysid, compid)
        self.gcs.append(g)
        return g

    def tick(self, dt_us: int = TICK_US) -> None:
        """One FCU tick: the clock moves, the link is serviced, the protocol's timers run,
        and each ground station receives what the vehicle sent to it."""
        self.clock_us += dt_us
        self.link.service()
        self.proto.update()
        for ch, buf in enumerate(self.downlink):
            if not buf:
                continue
            msgs = self._parsers[ch].parse_buffer(bytes(buf)) or []
            buf.clear()
            for g in self.gcs:
                if g.channel == ch:
                    g.inbox += [m for m in msgs if getattr(m, "target_system", 0) in (0, g.sysid)]

    def blob(self) -> bytes | None:
        return self.storage.storage_read(STORAGE_NAME)

    def assert_clean(self) -> None:
        for ch in self.link.channels:
            assert ch.stats.handler_errors == 0, ch.stats.last_error
            assert ch.stats.rx_bad == 0
        assert not self.errors


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.assert_clean()


# -- missions ------------------------------------------------------------------------------

HOME = MissionItem(0, 0, 16, 0.0, 0.0, 0.0, 0.0, LAT, LON, 488.0)


def make_mission(n: int, lat: int = LAT, lon: int = LON) -> list[MissionItem]:
    """Home and n - 1 valid items of assorted commands; every float is a float32 already."""
    out = [HOME.with_seq(0)] if n else []
    templates: list[Callable[[int], MissionItem]] = [
        lambda k: MissionItem(k, 3, 16, f32(k % 7 * 0.5), 0.0, 0.0, NAN, lat + 37 * k, lon - 53 * k, f32(5 + k % 11)),
        lambda k: MissionItem(k, 2, 178, 1.0, f32(0.1 + k % 19), -1.0, 0.0),
        lambda k: MissionItem(k, 6, 82, f32(k % 5), 0.0, 0.0, 0.0, lat - 11 * k, lon + 7 * k, f32(7.25)),
        lambda k: MissionItem(k, 2, 115, f32(k % 360), 20.0, [-1.0, 0.0, 1.0][k % 3], float(k % 2)),
        lambda k: MissionItem(k, 2, 183, float(10 + k % 7), float(1000 + k % 1000), NAN, NAN),
        lambda k: MissionItem(k, 2, 31010, f32(0.3), f32(-0.2), f32(0.9), NAN, [-1, 0, 1][k % 3], 0, 0.0),
        lambda k: MissionItem(k, 3, 18, f32(1 + k % 3), f32(2.5), f32(-12.0), 0.0, lat, lon, f32(15.0), 0),
        lambda k: MissionItem(k, 0, 211, 1.0, float(k % 2), 0.0, 0.0, 0, 0, 0.0),
        lambda k: MissionItem(k, 3, 21, 0.0, 0.0, 0.0, NAN, 0, 0, 0.0),
    ]
    out += [templates[k % len(templates)](k) for k in range(1, n)]
    assert all(check_item(it) == (0, "") for it in out), "the test mission must be valid"
    return out


OLD = make_mission(4, lat=LAT + 5000)


def drive_upload(rig: Rig, gcs: Gcs, items: list[MissionItem], *, legacy: bool = False,
                 answer: Callable[[object], bool] | None = None, max_ticks: int = 10_000) -> tuple[object, list]:
    """Upload ``items`` as a ground station does; ``answer(request)`` may take over a request
    (return True when it did). Returns the vehicle's MISSION_ACK and the requests it sent."""
    requests = []
    gcs.send(gcs.count(len(items)))
    for _ in range(max_ticks):
        rig.tick()
        for m in gcs.take():
            if m.get_type() in REQUESTS:
                requests.append(m)
                if answer is not None and answer(m):
                    continue
                item = items[m.seq]
                gcs.send(gcs.item_legacy(item, *legacy_xy(item)) if legacy else gcs.item_int(item))
            elif m.get_type() == "MISSION_ACK":
                return m, requests
    raise AssertionError("the vehicle never sent MISSION_ACK")


def legacy_xy(item: MissionItem) -> tuple[float, float]:
    """What a legacy ground station sends as x / y: degrees in global frames."""
    scale = 1e7 if item.frame in (0, 3, 5, 6) else 1.0
    return item.x / scale, item.y / scale


def drive_download(rig: Rig, gcs: Gcs, *, legacy: bool = False, max_ticks: int = 10_000) -> list:
    """Download the mission as a ground station does; returns the MISSION_ITEM(_INT) messages."""
    gcs.send(gcs.mav.mission_request_list_encode(*VEHICLE, 0))
    encode = gcs.mav.mission_request_encode if legacy else gcs.mav.mission_request_int_encode
    got: list = []
    count = None
    asked = 0
    for _ in range(max_ticks):
        rig.tick()
        for m in gcs.take():
            if m.get_type() == "MISSION_COUNT":
                count = m.count
            elif m.get_type() in ("MISSION_ITEM_INT", "MISSION_ITEM"):
                assert m.seq == len(got)
                got.append(m)
            else:
                raise AssertionError(f"unexpected {m}")
        if count is not None and len(got) == count:
            gcs.send(gcs.ack(MAV.MAV_MISSION_ACCEPTED))
            rig.tick()
            return got
        if count is not None and asked == len(got):  # one request at a time, as QGC does
            gcs.send(encode(*VEHICLE, asked, 0))
            asked += 1
    raise AssertionError("download did not finish")


def same(a, b) -> bool:
    """Two missions are the same on the wire (NaN parameters included, which == cannot say)."""
    return [wire(x) for x in a] == [wire(x) for x in b]


def preload(rig: Rig, items: list[MissionItem]) -> bytes:
    rig.store.replace(items)
    blob = rig.blob()
    assert blob is not None
    return blob


# -- round trips ------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 10, 700])
def test_upload_then_download_is_bit_exact_with_mission_item_int(rig, n):
    gcs = rig.add_gcs()
    items = make_mission(n)
    ack, requests = drive_upload(rig, gcs, items)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED and ack.mission_type == 0
    assert [r.seq for r in requests] == list(range(n))
    assert all(r.get_type() == "MISSION_REQUEST_INT" for r in requests)
    assert [wire(it) for it in rig.store.items] == [wire(it) for it in items]
    assert rig.changed == 1
    down = drive_download(rig, gcs)
    assert all(m.get_type() == "MISSION_ITEM_INT" for m in down)
    assert [wire(m) for m in down] == [wire(it) for it in items]


def legacy_mission(n: int) -> list[tuple[MissionItem, float, float]]:
    """Items with the x / y a legacy GCS sends (float32 degrees), and the item the vehicle must store.

    Latitudes and longitudes are kept at |value| ≥ 1°: there a float32 is coarser than 1e-7°, so
    degrees → ×1e7 integer → degrees comes back to the same float32 (near 0° it cannot).
    """
    out = []
    for it in make_mission(n):
        if it.frame in (0, 3, 5, 6) and (it.x, it.y) != (0, 0):
            lat = f32(it.x / 1e7 * (-1 if it.seq % 4 == 1 else 1))
            lon = f32(it.y / 1e7 + (it.seq % 90))
            # the expected integer, computed exactly (not with the vehicle's float arithmetic)
            x, y = (round(Fraction(v) * 10**7) for v in (lat, lon))
            out.append((MissionItem(it.seq, it.frame, it.command, it.param1, it.param2, it.param3, it.param4, x, y,
                                    it.z, it.autocontinue), lat, lon))
        else:
            out.append((it, float(it.x), float(it.y)))
    return out


@pytest.mark.parametrize("n", [1, 10, 700])
def test_upload_then_download_is_bit_exact_with_legacy_mission_item(rig, n):
    gcs = rig.add_gcs()
    rows = legacy_mission(n)
    sent = {it.seq: (it, x, y) for it, x, y in rows}

    def answer(req) -> bool:
        it, x, y = sent[req.seq]
        gcs.send(gcs.item_legacy(it, x, y))
        return True

    ack, requests = drive_upload(rig, gcs, [it for it, _, _ in rows], answer=answer)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED
    # MISSION_REQUEST_INT first; once the GCS answered with legacy items, legacy requests
    assert [r.get_type() for r in requests] == ["MISSION_REQUEST_INT"] + ["MISSION_REQUEST"] * (n - 1)
    assert [(it.x, it.y) for it in rig.store.items] == [(it.x, it.y) for it, _, _ in rows]
    down = drive_download(rig, gcs, legacy=True)
    assert all(m.get_type() == "MISSION_ITEM" for m in down)
    expect = [(*wire(it)[:-2], bits(x), bits(y)) for it, x, y in rows]
    assert [wire(m) for m in down] == expect


def test_legacy_degrees_are_rounded_to_the_nearest_1e7_not_truncated(rig):
    gcs = rig.add_gcs()
    # float32 latitudes whose ×1e7 has a fractional part above one half, north and south
    lats = [v for v in (f32(47.0 + k * 1.37e-6) for k in range(200))
            if Fraction(v) * 10**7 % 1 > Fraction(6, 10)][:1]
    lats += [-v for v in lats]
    assert len(lats) == 2
    items = [HOME] + [MissionItem(k, 3, 16, 0.0, 0.0, 0.0, 0.0, 0, LON, 10.0) for k in (1, 2)]

    def answer(req) -> bool:
        it = items[req.seq]
        gcs.send(gcs.item_legacy(it, lats[req.seq - 1] if req.seq else 47.0, 8.5))
        return True

    ack, _ = drive_upload(rig, gcs, items, answer=answer)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED
    for lat, it in zip(lats, rig.store.items[1:], strict=True):
        exact = Fraction(lat) * 10**7
        assert it.x == round(exact) and it.x != math.trunc(exact)


@pytest.mark.parametrize(("item", "x", "y", "code", "stored_xy"), [
    # a command without a position: a NaN or huge x / y means nothing and is kept as 0
    (MissionItem(1, 3, 178, 1.0, 5.0), NAN, 1e30, MAV.MAV_MISSION_ACCEPTED, (0, 0)),
    # frame MISSION: x is a plain number (MANIP_REACH's elbow), rounded
    (MissionItem(1, 2, 31010, 0.5, 0.0, 0.5, NAN), -1.0, 0.0, MAV.MAV_MISSION_ACCEPTED, (-1, 0)),
    (MissionItem(1, 3, 16, 0.0, 0.0, 0.0, 0.0, 0, 0, 5.0), NAN, 8.5, MAV.MAV_MISSION_INVALID_PARAM5_X, None),
    (MissionItem(1, 3, 16, 0.0, 0.0, 0.0, 0.0, 0, 0, 5.0), 47.0, 1e30, MAV.MAV_MISSION_INVALID_PARAM6_Y, None),
    (MissionItem(1, 2, 31010, 0.5, 0.0, 0.5, NAN), math.inf, 0.0, MAV.MAV_MISSION_INVALID_PARAM5_X, None),
], ids=["unused NaN", "elbow", "latitude NaN", "longitude 1e30", "elbow inf"])
def test_legacy_x_and_y_without_an_integer_form(rig, item, x, y, code, stored_xy):
    gcs = rig.add_gcs()

    def answer(req) -> bool:
        gcs.send(gcs.item_legacy(HOME, *legacy_xy(HOME)) if req.seq == 0 else gcs.item_legacy(item, x, y))
        return True

    ack, _ = drive_upload(rig, gcs, [HOME, item], answer=answer)
    assert ack.type == code
    if stored_xy is not None:
        assert (rig.store.items[1].x, rig.store.items[1].y) == stored_xy


def test_download_reports_the_real_home_as_item_0(rig):
    gcs = rig.add_gcs()
    items = make_mission(5)
    preload(rig, items)
    down = drive_download(rig, gcs)
    assert wire(down[0]) == wire(items[0])  # no home yet: the stored item 0
    rig.home = MissionItem(7, 0, 16, 0.0, 0.0, 0.0, 0.0, LAT + 123, LON - 456, 501.5)
    down = drive_download(rig, gcs)
    assert (down[0].seq, down[0].x, down[0].y, down[0].z) == (0, LAT + 123, LON - 456, 501.5)
    assert [wire(m) for m in down[1:]] == [wire(it) for it in items[1:]]
    assert same(rig.store.items, items)  # the stored home is not changed by reporting


# -- refusals keep the old mission ----------------------------------------------------------------

BAD_ITEMS = [
    ("unsupported command", MissionItem(5, 2, 176, 1.0, 4.0), MAV.MAV_MISSION_UNSUPPORTED),
    ("bad frame", MissionItem(5, 1, 16, 0.0, 0.0, 0.0, 0.0, 10, 10, 5.0), MAV.MAV_MISSION_UNSUPPORTED_FRAME),
    ("terrain frame", MissionItem(5, 10, 16, 0.0, 0.0, 0.0, 0.0, LAT, LON, 5.0), MAV.MAV_MISSION_UNSUPPORTED_FRAME),
    ("NaN hold time", MissionItem(5, 3, 16, NAN, 0.0, 0.0, 0.0, LAT, LON, 5.0), MAV.MAV_MISSION_INVALID_PARAM1),
    ("servo pwm out of range", MissionItem(5, 2, 183, 10.0, 3000.0), MAV.MAV_MISSION_INVALID_PARAM2),
    ("latitude out of range", MissionItem(5, 3, 16, 0.0, 0.0, 0.0, 0.0, 950_000_000, LON, 5.0),
     MAV.MAV_MISSION_INVALID_PARAM5_X),
    ("altitude NaN", MissionItem(5, 3, 16, 0.0, 0.0, 0.0, 0.0, LAT, LON, NAN), MAV.MAV_MISSION_INVALID_PARAM7),
]


@pytest.mark.parametrize(("bad", "code"), [b[1:] for b in BAD_ITEMS], ids=[b[0] for b in BAD_ITEMS])
@pytest.mark.parametrize("legacy", [False, True], ids=["int", "legacy"])
def test_a_bad_item_in_the_middle_aborts_the_upload_and_keeps_the_old_mission(rig, bad, code, legacy):
    gcs = rig.add_gcs()
    old_blob = preload(rig, OLD)
    version = rig.store.version
    items = make_mission(10)
    items[5] = bad
    ack, requests = drive_upload(rig, gcs, items, legacy=legacy)
    assert ack.type == code and ack.mission_type == 0
    assert [r.seq for r in requests] == list(range(6))
    assert rig.blob() == old_blob and rig.store.items == tuple(OLD) and rig.store.version == version
    assert rig.changed == 0
    assert any("Item 5" in text for _, text in rig.texts)
    assert all(len(text) <= 50 for _, text in rig.texts)
    # the upload is over: the rest of the items are not asked for, even after the retry time
    for _ in range(2 * UPLOAD_RETRY_US // TICK_US):
        rig.tick()
    assert not [m for m in gcs.take() if m.get_type() in REQUESTS]
    assert not rig.proto.uploading


def test_whole_mission_check_failure_keeps_the_old_mission(rig):
    gcs = rig.add_gcs()
    old_blob = preload(rig, OLD)
    items = make_mission(6)
    items[4] = MissionItem(4, 2, 177, 9.0, 1.0)  # DO_JUMP beyond the end (checkable only at the end)
    ack, _ = drive_upload(rig, gcs, items)
    assert ack.type == MAV.MAV_MISSION_INVALID_PARAM1
    assert rig.blob() == old_blob and rig.changed == 0
    assert any(text.startswith("Item 4: jump target 9") for _, text in rig.texts)


def test_a_storage_failure_is_reported_and_the_old_mission_kept(rig):
    gcs = rig.add_gcs()
    preload(rig, OLD)

    def broken(name: str, data: bytes) -> None:
        raise OSError("flash worn out")

    rig.storage.storage_write = broken  # type: ignore[method-assign]
    ack, _ = drive_upload(rig, gcs, make_mission(5))
    assert ack.type == MAV.MAV_MISSION_ERROR
    assert rig.store.items == tuple(OLD) and rig.changed == 0
    assert any("save failed" in text for _, text in rig.texts)


# -- time-outs, lost and repeated messages ----------------------------------------------------------

def test_a_silent_gcs_is_asked_again_on_the_clock_then_the_upload_is_cancelled(rig):
    gcs = rig.add_gcs()
    old_blob = preload(rig, OLD)
    items = make_mission(10)
    silent_from = 4

    def answer(req) -> bool:
        return req.seq >= silent_from  # answers 0..3, then nothing

    gcs.send(gcs.count(len(items)))
    seen: list[tuple[int, int]] = []  # (time since the GCS fell silent, seq)
    ack = None
    t_silent = None
    for _ in range((UPLOAD_GIVE_UP_US + 1_000_000) // TICK_US):
        rig.tick()
        for m in gcs.take():
            if m.get_type() in REQUESTS:
                if t_silent is None and m.seq == silent_from:
                    t_silent = rig.clock_us
                if t_silent is not None:
                    seen.append((rig.clock_us - t_silent, m.seq))
                if not answer(m):
                    gcs.send(gcs.item_int(items[m.seq]))
            elif m.get_type() == "MISSION_ACK":
                ack = (rig.clock_us - t_silent, m)
        if ack:
            break
    assert ack is not None
    elapsed, msg = ack
    assert msg.type == MAV.MAV_MISSION_OPERATION_CANCELLED and msg.mission_type == 0
    # given up after 5 s without progress (item 3 came one tick before the first request for 4), not before
    assert UPLOAD_GIVE_UP_US - TICK_US <= elapsed <= UPLOAD_GIVE_UP_US + TICK_US
    assert all(seq == silent_from for _, seq in seen)
    times = [t for t, _ in seen]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert gaps and all(UPLOAD_RETRY_US <= g <= UPLOAD_RETRY_US + TICK_US for g in gaps)
    assert len(times) >= UPLOAD_GIVE_UP_US // (UPLOAD_RETRY_US + TICK_US)
    assert rig.blob() == old_blob and rig.store.items == tuple(OLD) and rig.changed == 0
    assert any("timed out" in text and "4" in text for _, text in rig.texts)


def test_a_lost_request_is_repeated_after_the_retry_time(rig):
    gcs = rig.add_gcs()
    items = make_mission(8)
    ignored = []

    def answer(req) -> bool:
        if req.seq == 3 and not ignored:
            ignored.append(rig.clock_us)
            return True  # as if the request never arrived
        return False

    ack, requests = drive_upload(rig, gcs, items, answer=answer)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED
    assert [r.seq for r in requests] == [0, 1, 2, 3, 3, 4, 5, 6, 7]
    assert [wire(it) for it in rig.store.items] == [wire(it) for it in items]
    assert rig.proto.stats.rerequests == 1


def test_no_request_is_repeated_before_the_retry_time(rig):
    gcs = rig.add_gcs()
    gcs.send(gcs.count(3))
    rig.tick()
    assert [m.seq for m in gcs.take()] == [0]
    for _ in range(UPLOAD_RETRY_US // TICK_US - 2):
        rig.tick()
    assert gcs.take() == []
    for _ in range(3):
        rig.tick()
    assert [(m.get_type(), m.seq) for m in gcs.take()] == [("MISSION_REQUEST_INT", 0)]


def test_a_duplicate_item_is_answered_with_the_next_request_again(rig):
    gcs = rig.add_gcs()
    items = make_mission(6)
    dup = []

    def answer(req) -> bool:
        if req.seq == 3 and not dup:
            dup.append(True)
            gcs.send(gcs.item_int(items[2]))  # the GCS missed request 3 and repeats item 2
            return True
        return False

    ack, requests = drive_upload(rig, gcs, items, answer=answer)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED
    assert [r.seq for r in requests] == [0, 1, 2, 3, 3, 4, 5]
    assert [wire(it) for it in rig.store.items] == [wire(it) for it in items]


def test_an_item_out_of_order_is_ignored_and_the_expected_one_asked_for(rig):
    gcs = rig.add_gcs()
    items = make_mission(8)
    jumped = []

    def answer(req) -> bool:
        if req.seq == 3 and not jumped:
            jumped.append(True)
            gcs.send(gcs.item_int(items[5]))  # ahead of time
            return True
        return False

    ack, requests = drive_upload(rig, gcs, items, answer=answer)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED
    assert [r.seq for r in requests] == [0, 1, 2, 3, 3, 4, 5, 6, 7]
    assert [wire(it) for it in rig.store.items] == [wire(it) for it in items]


def test_a_repeated_last_item_after_the_upload_gets_the_ack_again(rig):
    gcs = rig.add_gcs()
    items = make_mission(3)
    ack, _ = drive_upload(rig, gcs, items)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED
    gcs.send(gcs.item_int(items[2]))  # our ACK was lost; the GCS repeats its last item
    rig.tick()
    assert [(m.get_type(), m.type) for m in gcs.take()] == [("MISSION_ACK", MAV.MAV_MISSION_ACCEPTED)]
    assert rig.changed == 1 and rig.store.version == 2  # load + one upload; the repeat changed nothing
    gcs.send(gcs.item_int(items[1]))  # any other stray item is ignored
    rig.tick()
    assert gcs.take() == []


def test_an_error_ack_from_the_gcs_cancels_its_upload(rig):
    gcs, other = rig.add_gcs(0), rig.add_gcs(1)
    old_blob = preload(rig, OLD)
    items = make_mission(6)

    def answer(req) -> bool:
        if req.seq == 2:
            gcs.send(gcs.ack(MAV.MAV_MISSION_OPERATION_CANCELLED))
            return True
        return False

    gcs.send(gcs.count(6))
    for _ in range(20):
        rig.tick()
        for m in gcs.take():
            if not answer(m):
                gcs.send(gcs.item_int(items[m.seq]))
    assert not rig.proto.uploading
    for _ in range(2 * UPLOAD_RETRY_US // TICK_US):
        rig.tick()
    assert gcs.take() == []  # no more requests
    assert rig.blob() == old_blob
    ack, _ = drive_upload(rig, other, items)  # and another GCS may upload now
    assert ack.type == MAV.MAV_MISSION_ACCEPTED


# -- several ground stations -----------------------------------------------------------------------------

def test_a_second_gcs_is_denied_while_an_upload_is_in_progress(rig):
    a, b = rig.add_gcs(0), rig.add_gcs(1, sysid=254)
    items = make_mission(6)

    def answer(req) -> bool:
        if req.seq == 2:
            b.send(b.count(3))
            b.send(b.mav.mission_clear_all_encode(*VEHICLE, 0))
        return False

    ack, requests = drive_upload(rig, a, items, answer=answer)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED
    assert [r.seq for r in requests] == list(range(6))
    assert [(m.get_type(), m.type) for m in b.take()] == [("MISSION_ACK", MAV.MAV_MISSION_DENIED)] * 2
    assert same(rig.store.items, items)


def test_a_second_gcs_on_the_same_channel_is_told_apart_by_its_sysid(rig):
    a, b = rig.add_gcs(0, sysid=255), rig.add_gcs(0, sysid=200, compid=5)
    items = make_mission(4)

    def answer(req) -> bool:
        if req.seq == 1:
            b.send(b.count(2))
        return False

    ack, _ = drive_upload(rig, a, items, answer=answer)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED
    got = b.take()
    assert [(m.get_type(), m.type, m.target_system, m.target_component) for m in got] == [
        ("MISSION_ACK", MAV.MAV_MISSION_DENIED, 200, 5)]


def test_a_new_count_from_the_same_gcs_restarts_the_upload(rig):
    gcs = rig.add_gcs()
    first, second = make_mission(8), make_mission(3, lat=LAT - 999)
    restarted = []

    def answer(req) -> bool:
        if req.seq == 4 and not restarted:
            restarted.append(True)
            gcs.send(gcs.count(len(second)))
            return True
        if restarted:
            gcs.send(gcs.item_int(second[req.seq]))
            return True
        return False

    ack, requests = drive_upload(rig, gcs, first, answer=answer)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED
    assert [r.seq for r in requests] == [0, 1, 2, 3, 4, 0, 1, 2]
    assert same(rig.store.items, second)


def test_two_gcs_can_download_at_once(rig):
    a, b = rig.add_gcs(0), rig.add_gcs(1, sysid=254)
    items = make_mission(6)
    preload(rig, items)
    for g in (a, b):
        g.send(g.mav.mission_request_list_encode(*VEHICLE, 0))
    rig.tick()
    assert [m.count for m in a.take()] == [6] and [m.count for m in b.take()] == [6]
    got: dict[int, list] = {0: [], 1: []}
    for seq in range(6):  # interleaved, b backwards
        a.send(a.mav.mission_request_int_encode(*VEHICLE, seq, 0))
        b.send(b.mav.mission_request_int_encode(*VEHICLE, 5 - seq, 0))
        rig.tick()
        got[0] += a.take()
        got[1] += b.take()
    assert [wire(m) for m in got[0]] == [wire(it) for it in items]
    assert [wire(m) for m in reversed(got[1])] == [wire(it) for it in items]
    assert all(m.target_system == 254 for m in got[1]) and all(m.target_system == 255 for m in got[0])


def test_download_of_a_seq_beyond_the_mission_is_an_invalid_sequence(rig):
    gcs = rig.add_gcs()
    preload(rig, make_mission(3))
    for seq in (3, 65535):
        for encode in (gcs.mav.mission_request_int_encode, gcs.mav.mission_request_encode):
            gcs.send(encode(*VEHICLE, seq, 0))
    rig.tick()
    assert [(m.get_type(), m.type) for m in gcs.take()] == [("MISSION_ACK", MAV.MAV_MISSION_INVALID_SEQUENCE)] * 4


# -- other messages ----------------------------------------------------------------------------------

def test_partial_write_is_refused_and_nothing_changes(rig):
    gcs = rig.add_gcs()
    old_blob = preload(rig, OLD)
    gcs.send(gcs.mav.mission_write_partial_list_encode(*VEHICLE, 1, 2, 0))
    rig.tick()
    assert [(m.get_type(), m.type, m.mission_type) for m in gcs.take()] == [
        ("MISSION_ACK", MAV.MAV_MISSION_UNSUPPORTED, 0)]
    assert any("Partial" in text for _, text in rig.texts)
    assert rig.blob() == old_blob and rig.changed == 0


@pytest.mark.parametrize("how", ["clear_all", "count_0"])
def test_clear_all_and_an_empty_upload_clear_the_mission(rig, how):
    gcs = rig.add_gcs()
    preload(rig, OLD)
    version = rig.store.version
    msg = gcs.mav.mission_clear_all_encode(*VEHICLE, 0) if how == "clear_all" else gcs.count(0)
    gcs.send(msg)
    rig.tick()
    assert [(m.get_type(), m.type, m.mission_type) for m in gcs.take()] == [
        ("MISSION_ACK", MAV.MAV_MISSION_ACCEPTED, 0)]
    assert rig.store.items == () and rig.store.version == version + 1 and rig.changed == 1
    fresh = MissionStore(rig.storage)
    assert fresh.load() is None and fresh.items == ()
    assert drive_download(rig, gcs) == []


@pytest.mark.parametrize("mission_type", [MAV.MAV_MISSION_TYPE_FENCE, MAV.MAV_MISSION_TYPE_RALLY])
def test_fence_and_rally_are_empty_and_cannot_be_uploaded(rig, mission_type):
    gcs = rig.add_gcs()
    old_blob = preload(rig, OLD)
    t = mission_type
    gcs.send(gcs.mav.mission_request_list_encode(*VEHICLE, t))
    gcs.send(gcs.count(3, t))
    gcs.send(gcs.count(0, t))
    gcs.send(gcs.mav.mission_request_int_encode(*VEHICLE, 0, t))
    gcs.send(gcs.mav.mission_clear_all_encode(*VEHICLE, t))
    rig.tick()
    got = [(m.get_type(), getattr(m, "count", getattr(m, "type", None)), m.mission_type) for m in gcs.take()]
    assert got == [("MISSION_COUNT", 0, t),
                   ("MISSION_ACK", MAV.MAV_MISSION_UNSUPPORTED, t),
                   ("MISSION_ACK", MAV.MAV_MISSION_ACCEPTED, t),
                   ("MISSION_ACK", MAV.MAV_MISSION_INVALID_SEQUENCE, t),
                   ("MISSION_ACK", MAV.MAV_MISSION_ACCEPTED, t)]
    assert rig.blob() == old_blob and rig.store.items == tuple(OLD) and rig.changed == 0
    assert any(("Fence" if t == 1 else "Rally") in text for _, text in rig.texts)


def test_a_mission_over_capacity_is_refused_with_no_space():
    rig = Rig(capacity=20)
    gcs = rig.add_gcs()
    old_blob = preload(rig, OLD)
    gcs.send(gcs.count(21))
    gcs.send(gcs.count(65535))
    rig.tick()
    assert [(m.get_type(), m.type) for m in gcs.take()] == [("MISSION_ACK", MAV.MAV_MISSION_NO_SPACE)] * 2
    assert rig.blob() == old_blob
    ack, _ = drive_upload(rig, gcs, make_mission(20))  # exactly the capacity fits
    assert ack.type == MAV.MAV_MISSION_ACCEPTED and rig.store.count == 20
    rig.assert_clean()


def test_the_default_capacity_holds_a_thousand_items():
    assert MISSION_CAPACITY >= 1000


def test_set_current_goes_to_the_runner_and_a_refusal_is_reported(rig):
    gcs = rig.add_gcs()
    gcs.send(gcs.mav.mission_set_current_encode(*VEHICLE, 4))
    rig.tick()
    assert rig.current == [4] and rig.texts == []
    rig.accept_current = False
    gcs.send(gcs.mav.mission_set_current_encode(*VEHICLE, 9))
    rig.tick()
    assert rig.current == [4, 9] and any("9" in text and "refused" in text for _, text in rig.texts)


def test_replies_go_to_the_requesting_gcs():
    rig = Rig()
    gcs = rig.add_gcs(1, sysid=42, compid=7)
    ack, requests = drive_upload(rig, gcs, make_mission(3))
    assert all((m.target_system, m.target_component) == (42, 7) for m in [ack, *requests])
    rig.assert_clean()


# -- persistence ------------------------------------------------------------------------------------

def test_a_new_store_on_the_same_storage_has_the_uploaded_mission(rig):
    gcs = rig.add_gcs()
    items = make_mission(50)
    drive_upload(rig, gcs, items)
    fresh = MissionStore(rig.storage)
    assert fresh.load() is None
    assert [wire(it) for it in fresh.items] == [wire(it) for it in items]
    # NaN parameters come back with their bits
    assert [struct.pack("<d", it.param4) for it in fresh.items] == [struct.pack("<d", it.param4) for it in items]


def corruptions(blob: bytes) -> list[tuple[str, bytes]]:
    flipped = bytearray(blob)
    flipped[len(blob) // 2] ^= 0x10
    bad_magic = b"XXXX" + blob[4:]
    bad_version = blob[:4] + struct.pack("<H", 99) + blob[6:]
    huge_count = blob[:6] + struct.pack("<H", 65535) + blob[8:]
    return [("empty", b""), ("header only, cut", blob[:7]), ("truncated", blob[:-3]), ("extra bytes", blob + b"\0"),
            ("flipped bit", bytes(flipped)), ("bad magic", bad_magic), ("unknown version", bad_version),
            ("count beyond capacity", huge_count), ("text", b"QGC WPL 110\n0\t1\t0\t16\n")]


@pytest.mark.parametrize("which", range(9), ids=[name for name, _ in corruptions(bytes(100))])
def test_a_corrupt_blob_loads_as_an_empty_mission_with_a_reason(which):
    storage = MemoryStorage()
    MissionStore(storage).replace(make_mission(5))
    name, bad = corruptions(storage.storage_read(STORAGE_NAME))[which]
    storage.storage_write(STORAGE_NAME, bad)
    store = MissionStore(storage)
    reason = store.load()
    assert isinstance(reason, str) and reason, name
    assert store.items == () and store.count == 0


def test_a_blob_with_an_item_the_firmware_refuses_is_not_loaded():
    storage = MemoryStorage()
    store = MissionStore(storage)
    bad = [HOME, MissionItem(1, 3, 16, -5.0, 0.0, 0.0, 0.0, LAT, LON, 5.0)]  # negative hold time
    with pytest.raises(ValueError):  # the store's invariants are the caller's to keep...
        store.replace([HOME, MissionItem(3, 3, 16)])
    storage.storage_write(STORAGE_NAME, encode_mission(bad))  # ...but storage may hold anything
    reason = store.load()
    assert reason is not None and "item 1" in reason and "hold time" in reason and store.items == ()


@settings(derandomize=True, max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_load_never_raises_on_arbitrary_bytes(blob):
    storage = MemoryStorage()
    storage.storage_write(STORAGE_NAME, blob)
    store = MissionStore(storage)
    reason = store.load()
    assert store.items == () or reason is None


# -- handlers are total --------------------------------------------------------------------------------

class Junk(SimpleNamespace):
    """A message object with hostile field values (no parser could make it; a handler must still cope)."""

    def get_type(self) -> str:
        return self._type

    def get_srcSystem(self) -> int:
        return 255

    def get_srcComponent(self) -> int:
        return 190


HOSTILE_VALUES = [NAN, math.inf, -1, 2**40, 1e308, 10**400, "7", None, 1.5, True]


@pytest.mark.parametrize("value", HOSTILE_VALUES, ids=repr)
def test_no_handler_raises_on_hostile_fields(rig, value):
    preload(rig, OLD)
    ch = rig.link.channels[0]
    fields = ("seq", "count", "frame", "command", "autocontinue", "param1", "param2", "param3", "param4", "x", "y",
              "z", "mission_type", "type", "start_index", "end_index", "current")
    for mtype in rig.link.handlers:
        for name in fields:
            msg = Junk(_type=mtype, target_system=1, target_component=1, **{f: 0 for f in fields})
            setattr(msg, name, value)
            rig.link.dispatch(ch, msg)
            # and in the middle of an upload
            rig.link.dispatch(ch, Junk(_type="MISSION_COUNT", target_system=1, target_component=1, count=3,
                                       mission_type=0))
            rig.link.dispatch(ch, msg)
            rig.proto.update()
    assert ch.stats.handler_errors == 0, ch.stats.last_error
    assert rig.store.items in (tuple(OLD), ())  # the hostile clears may empty it; never a part of anything


# -- hypothesis: random items, hostile sequences ------------------------------------------------------------

finite32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def _range(lo: float, hi: float) -> st.SearchStrategy[float]:
    """float32 values within [lo, hi] (the bounds moved inwards to float32 values)."""
    lo32, hi32 = np.float32(lo), np.float32(hi)
    lo32 = lo32 if lo32 >= lo else np.nextafter(lo32, np.float32(np.inf))
    hi32 = hi32 if hi32 <= hi else np.nextafter(hi32, np.float32(-np.inf))
    return st.floats(float(lo32), float(hi32), width=32)


def _whole(lo: int, hi: int) -> st.SearchStrategy[float]:
    return st.integers(lo, hi).map(float)


lat_e7 = st.integers(-900_000_000, 900_000_000)
lon_e7 = st.integers(-1_800_000_000, 1_800_000_000)
alt = _range(-10_000, 10_000)
pos_frame = st.sampled_from([0, 3, 5, 6])
any_frame = st.sampled_from([0, 2, 3, 5, 6])
unused = st.one_of(st.just(NAN), finite32)


def _pos(command: int, p1, p2, p3, p4) -> st.SearchStrategy[MissionItem]:
    return st.builds(lambda f, a, b, c, d, x, y, z: MissionItem(1, f, command, a, b, c, d, x, y, z),
                     pos_frame, p1, p2, p3, p4, lat_e7, lon_e7, alt)


NO_X = st.just(0)


def _do(command: int, p1, p2, p3, p4, x=NO_X) -> st.SearchStrategy[MissionItem]:
    return st.builds(lambda f, a, b, c, d, xx: MissionItem(1, f, command, a, b, c, d, xx, 0, 0.0),
                     any_frame.filter(lambda f: f == 2 or x is NO_X), p1, p2, p3, p4, x)


yaw = st.one_of(st.just(NAN), _range(-360, 360))
valid_item = st.one_of(
    _pos(16, _range(0, 3600), unused, unused, yaw),
    _pos(18, _range(0.5, 255), unused, _range(-1000, 1000), unused),
    _pos(21, unused, unused, unused, yaw),
    _pos(94, _range(0, 100), unused, unused, unused),
    _do(178, _whole(0, 3), st.one_of(st.just(-1.0), _range(0.1, 20)), unused, unused),
    _do(115, _range(0, 360), _range(0, 360), _whole(-1, 1), _whole(0, 1)),
    _do(183, _whole(10, 16), _range(500, 2500), unused, unused),
    _do(211, unused, _whole(0, 1), unused, unused),
    _do(31010, _range(-0.8, 0.8), _range(-0.8, 0.8), _range(-0.8, 0.8), st.one_of(st.just(NAN), _range(-180, 180)),
        x=st.sampled_from([-1, 0, 1])),
    _do(31011, unused, unused, unused, unused),
    _do(112, _range(0, 86_400), unused, unused, unused),
)


@settings(derandomize=True, max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(valid_item, min_size=0, max_size=25))
def test_random_missions_round_trip_bit_exact(body):
    items = [HOME] + [it.with_seq(k) for k, it in enumerate(body, start=1)]
    assert all(check_item(it)[0] == 0 for it in items), "the strategy must make valid items"
    rig = Rig()
    gcs = rig.add_gcs()
    ack, _ = drive_upload(rig, gcs, items)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED
    down = drive_download(rig, gcs)
    assert [wire(m) for m in down] == [wire(it) for it in items]
    fresh = MissionStore(rig.storage)
    assert fresh.load() is None and [wire(it) for it in fresh.items] == [wire(it) for it in items]
    rig.assert_clean()


def snap_e7(value: int) -> int:
    """A degrees × 1e7 integer that a legacy GCS can send exactly: the one its float32 degrees round to."""
    return round(Fraction(f32(value / 1e7)) * 10**7)


def snapped(it: MissionItem) -> MissionItem:
    if it.frame not in (0, 3, 5, 6):
        return it
    return MissionItem(it.seq, it.frame, it.command, it.param1, it.param2, it.param3, it.param4, snap_e7(it.x),
                       snap_e7(it.y), it.z, it.autocontinue)


NEW = [snapped(it) for it in make_mission(12, lat=LAT - 77_777)]


def test_the_new_mission_of_the_hostile_test_survives_legacy_degrees():
    # so that a legacy item of NEW stores the very item NEW holds (else "old or new" could not be judged)
    for it in NEW:
        x, y = legacy_xy(it)
        scale = 10**7 if it.frame in (0, 3, 5, 6) else 1
        assert (round(Fraction(f32(x)) * scale), round(Fraction(f32(y)) * scale)) == (it.x, it.y)


def _corrupt(item: MissionItem, how: str) -> MissionItem:
    if how == "nan":
        return MissionItem(item.seq, 3, 16, NAN, 0.0, 0.0, 0.0, LAT, LON, 5.0)
    if how == "command":
        return MissionItem(item.seq, 2, 176, 1.0)
    return MissionItem(item.seq, 10, 16, 0.0, 0.0, 0.0, 0.0, LAT, LON, 5.0)  # terrain frame


actions = st.one_of(
    st.tuples(st.just("count"), st.integers(0, 1), st.sampled_from([len(NEW), len(NEW), 0, MISSION_CAPACITY + 1])),
    # seq -1: the one the vehicle asked this GCS for last (so that bad items land where they count)
    st.tuples(st.just("item"), st.integers(0, 1), st.one_of(st.just(-1), st.integers(0, len(NEW) + 2)),
              st.sampled_from(["int", "int", "int", "legacy", "nan", "command", "frame"])),
    st.tuples(st.just("item"), st.integers(0, 1), st.just(-1), st.sampled_from(["nan", "command", "frame"])),
    st.tuples(st.just("ack"), st.integers(0, 1), st.sampled_from([0, 1, 15])),
    st.tuples(st.just("clear"), st.integers(0, 1), st.just(0)),
    st.tuples(st.just("partial"), st.integers(0, 1), st.just(0)),
    st.tuples(st.just("fence"), st.integers(0, 1), st.integers(0, 5)),
    st.tuples(st.just("download"), st.integers(0, 1), st.integers(0, len(NEW) + 2)),
    st.tuples(st.just("wait"), st.just(0), st.sampled_from([TICK_US, 100_000, UPLOAD_RETRY_US, 2_000_000,
                                                            UPLOAD_GIVE_UP_US])),
    st.tuples(st.just("garbage"), st.integers(0, 1), st.binary(min_size=1, max_size=40)),
    # the GCS answers what the vehicle asked for, for a number of ticks (so uploads can finish)
    st.tuples(st.just("answer"), st.integers(0, 1), st.integers(1, 30), st.booleans(), st.just(None)),
    # ... and answers its last round with a bad item
    st.tuples(st.just("answer"), st.integers(0, 1), st.integers(1, 30), st.booleans(),
              st.sampled_from(["nan", "command", "frame"])),
)


HOSTILE_OUTCOMES: Counter = Counter()  # what the vehicle answered over all examples (see the next test)


# A script is a few episodes, each an upload of NEW begun by one GCS, a run of hostile actions, and
# perhaps a silence long enough for the vehicle to give up (wherever the upload got to).
SILENCE = ("wait", 0, UPLOAD_GIVE_UP_US)
episodes = st.tuples(st.tuples(st.just("count"), st.integers(0, 1), st.just(len(NEW))),
                     st.lists(actions, min_size=1, max_size=12), st.sampled_from([(), (SILENCE,)]))
scripts = st.lists(episodes, min_size=1, max_size=5).map(
    lambda eps: [a for first, rest, end in eps for a in (first, *rest, *end)])


@settings(derandomize=True, max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scripts)
def test_hostile_sequences_leave_the_old_or_the_new_mission_in_full(script):
    rig = Rig()
    preload(rig, OLD)
    gcss = [rig.add_gcs(0), rig.add_gcs(1, sysid=254)]
    # Home (item 0) is taken as it comes (the vehicle reports its own), so NEW may be stored with
    # any of the home items a script sends; the rest must be NEW's, all of them.
    homes = [NEW[0], _corrupt(NEW[0], "nan"), _corrupt(NEW[0], "command")]
    allowed = {tuple(map(wire, OLD)), ()} | {tuple(map(wire, [h, *NEW[1:]])) for h in homes}
    outcomes: Counter = Counter()
    last_request = [0, 0]
    for action, who, arg, *rest in script:
        g = gcss[who]
        if action == "count":
            g.send(g.count(arg))
        elif action == "item":
            seq = last_request[who] if arg == -1 else arg
            base = NEW[seq] if seq < len(NEW) else NEW[-1].with_seq(seq)
            how = rest[0]
            if how == "int":
                g.send(g.item_int(base))
            elif how == "legacy":
                g.send(g.item_legacy(base, *legacy_xy(base)))
            else:
                g.send(g.item_int(_corrupt(base, how)))
        elif action == "ack":
            g.send(g.ack(arg))
        elif action == "clear":
            g.send(g.mav.mission_clear_all_encode(*VEHICLE, 0))
        elif action == "partial":
            g.send(g.mav.mission_write_partial_list_encode(*VEHICLE, 0, 1, 0))
        elif action == "fence":
            g.send(g.count(arg, MAV.MAV_MISSION_TYPE_FENCE))
        elif action == "download":
            g.send(g.mav.mission_request_int_encode(*VEHICLE, arg, 0))
        elif action == "wait":
            rig.clock_us += arg
        elif action == "garbage":
            rig.uplink[who] += arg  # line noise: may also swallow the next message, as on a radio
        elif action == "answer":
            legacy, spoil = rest
            for k in range(arg):
                rig.tick()
                for m in g.take():  # stale requests too: they become duplicates and items out of order
                    if m.get_type() in REQUESTS:
                        last_request[who] = m.seq
                    if m.get_type() in REQUESTS and m.seq < len(NEW):
                        it = NEW[m.seq]
                        if spoil and k == arg - 1:
                            g.send(g.item_int(_corrupt(it, spoil)))
                        else:
                            g.send(g.item_legacy(it, *legacy_xy(it)) if legacy else g.item_int(it))
                    outcomes[m.get_type(), getattr(m, "type", None)] += 1
        rig.tick()
        for k, gg in enumerate(gcss):  # note the replies; leave the requests for a later "answer"
            outcomes.update((m.get_type(), getattr(m, "type", None)) for m in gg.inbox)
            last_request[k] = next((m.seq for m in reversed(gg.inbox) if m.get_type() in REQUESTS), last_request[k])
            gg.inbox = [m for m in gg.inbox if m.get_type() in REQUESTS]
        assert tuple(map(wire, rig.store.items)) in allowed
        fresh = MissionStore(rig.storage)
        fresh.load()
        assert same(fresh.items, rig.store.items)
    HOSTILE_OUTCOMES.update(outcomes)
    for ch in rig.link.channels:
        assert ch.stats.handler_errors == 0, ch.stats.last_error
    assert not rig.errors


def test_the_hostile_sequences_reached_every_outcome():
    """The hostile test proves little if no upload ever finished, failed or timed out in it."""
    if not HOSTILE_OUTCOMES:
        test_hostile_sequences_leave_the_old_or_the_new_mission_in_full()
    acks = {t for (mtype, t), n in HOSTILE_OUTCOMES.items() if mtype == "MISSION_ACK" and n}
    assert {MAV.MAV_MISSION_ACCEPTED, MAV.MAV_MISSION_DENIED, MAV.MAV_MISSION_OPERATION_CANCELLED} <= acks, acks
    assert acks & {MAV.MAV_MISSION_UNSUPPORTED_FRAME, MAV.MAV_MISSION_INVALID_PARAM1}, "no bad item was refused"
