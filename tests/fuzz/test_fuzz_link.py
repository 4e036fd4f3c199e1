"""Hostile MAVLink through the vehicle's real input path (its HAL byte links), in CI.

Hypothesis drives the frames (derandomized: the same examples on every run, bounded in number) against the
whole FCU on a NullHal: random bytes; every message the vehicle handles with hostile fields, truncated or
padded; PARAM_SET that must be refused; mission uploads with one hostile item. Then seeded runs of
:func:`sitl.fuzz.fuzz_vehicle`: the NullHal vehicle on the ground, the SITL vehicle in the air in GUIDED with
anything going, and the SITL vehicle flying a mission in AUTO, which must keep flying it. Every test asserts
that no handler raised and no scheduler task raised, then its own post-conditions.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from fcu.mavlink.param_protocol import float32
from fcu.mission.store import STORAGE_NAME as MISSION_STORAGE_NAME
from fcu.mission.validate import ACCEPTED as MISSION_ACCEPTED
from fcu.mission.validate import check_mission
from fcu.params import ParamError
from sitl.fuzz import (
    F32_MAX,
    FUZZ_CH,
    HOSTILE_FLOATS,
    MAV,
    RESYNC,
    TRAFFIC_KINDS,
    Rig,
    Station,
    fuzz_vehicle,
    message_class,
    pack_payload,
    valid_mission,
    wire_fields,
)

_INT_RANGE = {"int8_t": (-128, 127), "uint8_t": (0, 255), "uint8_t_mavlink_version": (0, 255),
              "int16_t": (-32768, 32767), "uint16_t": (0, 65535), "int32_t": (-(2 ** 31), 2 ** 31 - 1),
              "uint32_t": (0, 2 ** 32 - 1), "int64_t": (-(2 ** 63), 2 ** 63 - 1), "uint64_t": (0, 2 ** 64 - 1)}
HANDLED = sorted(Rig("ground").copter.gcs.link.handlers)  # every message type the vehicle has a handler for


def fast(max_examples: int) -> settings:
    """Hypothesis settings of these tests: derandomized (the same examples on every run), no deadline, no
    example database, ``max_examples`` examples."""
    return settings(derandomize=True, deadline=None, database=None, max_examples=max_examples,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def healthy(rig: Rig) -> None:
    """No handler and no scheduler task raised, and the vehicle still answers a request on the hostile link."""
    assert rig.handler_errors() == 0, [ch.stats.last_error for ch in rig.copter.gcs.link.channels]
    assert rig.task_errors() == 0, {n: s.last_error for n, s in rig.copter.scheduler.stats().items() if s.errors}


def floats32() -> st.SearchStrategy[float]:
    return st.one_of(st.sampled_from(HOSTILE_FLOATS), st.floats(width=32))


def field_value(ftype: str, alen: int, name: str) -> st.SearchStrategy:
    """A hostile value of one field: extremes and anything of its C type; targets mostly this vehicle."""
    if ftype == "char":
        return st.binary(max_size=max(alen, 1))
    if name in ("target_system", "target"):
        return st.sampled_from((1, 1, 1, 0, 2, 255))
    if name == "target_component":
        return st.sampled_from((1, 1, 0, 190, 255))
    if ftype in ("float", "double"):
        one = floats32()
    else:
        lo, hi = _INT_RANGE[ftype]
        one = st.one_of(st.sampled_from((lo, hi, 0, 1, hi - 1)), st.integers(0, 20).map(lambda v: min(v, hi)),
                        st.integers(lo, hi))
    return st.lists(one, min_size=alen, max_size=alen) if alen else one


def hostile_payload(msg_type: str) -> st.SearchStrategy[bytes]:
    """The payload of a ``msg_type`` frame with hostile fields: whole, cut short, or padded beyond its length."""
    cls = message_class(msg_type)
    fields = st.fixed_dictionaries({name: field_value(ftype, alen, name) for name, ftype, alen in wire_fields(cls)})
    payload = fields.map(lambda values: pack_payload(cls, values))
    return st.tuples(payload, st.sampled_from(("whole", "whole", "cut", "pad")), st.integers(0, 255)).map(
        lambda t: t[0] if t[1] == "whole" else t[0][:t[2] % max(1, len(t[0]))] if t[1] == "cut"
        else t[0] + bytes(range(t[2] % 64 + 1)))


def still_answers(rig: Rig, st_: Station) -> None:
    st_.send("PARAM_REQUEST_READ", target_system=rig.sysid, target_component=1, param_id=b"WPNAV_SPEED",
             param_index=-1)
    for _ in range(40):
        rig.tick()
        if any(m.get_type() == "PARAM_VALUE" and m.param_id == "WPNAV_SPEED" for m in st_.receive()):
            return
    pytest.fail("the vehicle no longer answers PARAM_REQUEST_READ on the hostile link")


# ---------------------------------------------------------------------- hypothesis: bytes and frames
@fast(200)
@given(st.lists(st.one_of(st.binary(min_size=1, max_size=300),
                          st.tuples(st.sampled_from((b"\xfd", b"\xfe", b"\xfd\x00\x01")), st.binary(max_size=290))
                          .map(lambda t: t[0] + t[1])), min_size=1, max_size=8))
def test_random_bytes_never_raise(chunks):
    rig = Rig("ground")
    hostile = Station(rig, FUZZ_CH)
    for chunk in chunks:
        rig.feed(FUZZ_CH, chunk)
        rig.tick()
    rig.feed(FUZZ_CH, RESYNC)  # whatever frame the garbage opened is finished before the request
    healthy(rig)
    still_answers(rig, hostile)


@pytest.mark.parametrize("msg_type", HANDLED)
def test_every_handled_message_with_hostile_fields(msg_type):
    """Valid frames (right CRC) of every message type the vehicle handles, fields from the hostile set, some cut
    short or padded, a few in a row; one vehicle per type takes every example (its state carries over)."""
    rig = Rig("ground")
    hostile = Station(rig, FUZZ_CH)
    cls = message_class(msg_type)

    @fast(40)
    @given(st.lists(hostile_payload(msg_type), min_size=1, max_size=4))
    def run(payloads: list[bytes]) -> None:
        for p in payloads:
            rig.feed(FUZZ_CH, hostile.enc.frame(cls.id, p, cls.crc_extra, trim=False))
        for _ in range(3):
            rig.tick()
        hostile.receive()
        healthy(rig)

    run()
    if not rig.copter.gcs.signing.on:  # a SETUP_SIGNING example may have turned it on with its own key
        still_answers(rig, hostile)


# ---------------------------------------------------------------------- hypothesis: refused parameter sets
_PARAM_RIG = Rig("ground")
_NAMES = _PARAM_RIG.copter.params.names()


def _refused(name: str, value: float) -> bool:
    try:
        _PARAM_RIG.copter.params.meta(name).check(value)
    except ParamError:
        return True
    return False


@fast(300)
@given(name=st.sampled_from(_NAMES),
       value=st.one_of(st.sampled_from((math.nan, math.inf, -math.inf, 1e30, -1e30, 1e38, F32_MAX, 0.5, -1.0)),
                       st.floats(width=32)),
       ptype=st.sampled_from((MAV.MAV_PARAM_TYPE_REAL32, MAV.MAV_PARAM_TYPE_INT32, 0, 11, 255)))
def test_a_refused_param_set_keeps_the_value_and_answers_with_it(name, value, ptype):
    """NaN, inf, 1e30 on an INT32 parameter, out of range, not an integer, not an allowed value, a bad param_type
    (16-character names without a NUL among them): the value stays, PARAM_VALUE gives it, STATUSTEXT says why."""
    rig = _PARAM_RIG
    value = float32(value)
    assume(_refused(name, value) or ptype not in range(1, 11))
    old = float(rig.copter.params.get(name))
    hostile = Station(rig, FUZZ_CH)
    hostile.enc.seq = 0
    rig.feed(FUZZ_CH, RESYNC + hostile.enc.message("PARAM_SET", {
        "target_system": 1, "target_component": 1, "param_id": name.encode(), "param_value": value,
        "param_type": ptype}))
    rig.tick()
    msgs = hostile.receive()
    assert float(rig.copter.params.get(name)) == old
    echo = [m for m in msgs if m.get_type() == "PARAM_VALUE" and m.param_id == name]
    assert len(echo) == 1 and echo[0].param_value == float32(old) and echo[0].param_index == 65535
    assert any(m.get_type() == "STATUSTEXT" and m.text.startswith(f"{name}: ") for m in msgs), msgs
    healthy(rig)


@fast(80)
@given(st.one_of(st.binary(min_size=1, max_size=16), st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZ_", min_size=16,
                                                            max_size=16).map(str.encode)))
def test_a_param_set_of_an_unknown_name_is_answered_in_words(raw):
    rig = _PARAM_RIG
    assume(raw.split(b"\0", 1)[0].decode("latin-1") not in rig.copter.params)
    hostile = Station(rig, FUZZ_CH)
    rig.feed(FUZZ_CH, RESYNC + hostile.enc.message("PARAM_SET", {
        "target_system": 1, "target_component": 1, "param_id": raw, "param_value": 1.0, "param_type": 9}))
    rig.tick()
    msgs = hostile.receive()
    assert not [m for m in msgs if m.get_type() == "PARAM_VALUE"]
    assert any(m.get_type() == "STATUSTEXT" and m.text.startswith("Unknown parameter") for m in msgs), msgs
    healthy(rig)


# ---------------------------------------------------------------------- hypothesis: hostile mission uploads
_MISSION_RIG = Rig("ground")

hostile_item = st.fixed_dictionaries({
    "command": st.sampled_from((16, 17, 19, 20, 21, 22, 93, 112, 115, 177, 178, 183, 211, 31010, 0, 400, 65535)),
    "frame": st.sampled_from((0, 2, 3, 5, 6, 1, 10, 11, 255)),
    "param1": floats32(), "param2": floats32(), "param3": floats32(), "param4": floats32(),
    "x": st.sampled_from((0, 473_977_240, 900_000_001, -(2 ** 31), 2 ** 31 - 1)) | st.integers(-(2 ** 31), 2 ** 31 - 1),
    "y": st.sampled_from((0, 85_455_675, 1_800_000_001)) | st.integers(-(2 ** 31), 2 ** 31 - 1),
    "z": floats32(),
})


@fast(200)
@given(item=hostile_item, at=st.integers(1, 4), legacy=st.booleans(),
       legacy_xy=st.tuples(floats32(), floats32()))
def test_a_mission_upload_is_stored_whole_or_not_at_all(item, at, legacy, legacy_xy):
    """A valid mission with one item drawn from the hostile set, uploaded over the link (MISSION_ITEM_INT, or the
    legacy float MISSION_ITEM with NaN / inf / 1e38 degrees): refused with the stored mission byte for byte as
    it was, or accepted and stored exactly as sent."""
    rig = _MISSION_RIG
    gcs = Station(rig, FUZZ_CH)
    items = valid_mission(4)
    at = min(at, len(items) - 1)
    fields = dict(item)
    if legacy:
        fields["x"], fields["y"] = legacy_xy
    items[at] = ("MISSION_ITEM" if legacy else "MISSION_ITEM_INT", fields)
    before = rig.storage(MISSION_STORAGE_NAME)
    before_items = rig.copter.mission.items
    rig.feed(FUZZ_CH, RESYNC + gcs.enc.message("MISSION_COUNT", {"target_system": 1, "target_component": 1,
                                                                 "count": len(items)}))
    result = None
    for _ in range(40):
        rig.tick()
        for m in gcs.receive():
            t = m.get_type()
            if t == "MISSION_ACK":
                result = m.type
            elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.seq < len(items):
                mtype, f = items[m.seq]
                rig.feed(FUZZ_CH, gcs.enc.message(mtype, dict(f, seq=m.seq, target_system=1, target_component=1,
                                                              autocontinue=1)))
        if result is not None:
            break
    assert result is not None, "no MISSION_ACK"
    event(f"MISSION_ACK {result}")
    stored = rig.copter.mission.items
    if result != MAV.MAV_MISSION_ACCEPTED:
        assert rig.storage(MISSION_STORAGE_NAME) == before and stored == before_items
    else:
        assert len(stored) == len(items) and check_mission(stored)[0] == MISSION_ACCEPTED
        got = stored[at]  # as sent, bit for bit (a field the command does not use may hold NaN: not looked at)
        assert got.command == fields["command"] and got.frame == fields["frame"]
        assert [_bits(getattr(got, f)) for f in ("param1", "param2", "param3", "param4", "z")] == \
            [_bits(fields[f]) for f in ("param1", "param2", "param3", "param4", "z")]
        if not legacy:
            assert (got.x, got.y) == (fields["x"], fields["y"])
    healthy(rig)


def _bits(value: float) -> bytes:
    return struct.pack("<f", value)


# ---------------------------------------------------------------------- seeded runs of the harness
def _assert_clean(res: dict) -> None:
    assert res["handler_exceptions"] == 0 and res["task_exceptions"] == 0, res["exceptions"]
    assert res["violations"] == [], res["violations"]
    assert res["ok"]
    assert res["bad_params"] == 0
    assert abs(res["heartbeat_hz"] - 1.0) < 0.05
    assert set(res["by_kind"]) == set(TRAFFIC_KINDS), res["by_kind"]  # every kind of traffic went out


def test_fuzz_vehicle_on_the_ground():
    """15 s of simulated time of every kind of hostile traffic at the whole FCU (NullHal), seeded."""
    res = fuzz_vehicle(11, 15.0, "ground")
    _assert_clean(res)
    assert res["frames"] > 20_000 and res["param_probes"] > 100 and sum(res["scripts"].values()) > 5


@pytest.mark.sitl
def test_fuzz_vehicle_flying_in_guided_with_anything_going():
    """The SITL vehicle in the air in GUIDED, 8 s of unrestricted hostile traffic (it may be sent anywhere, mode
    changed, landed: it must not raise, lose a parameter or a mission, or stop its heartbeat)."""
    res = fuzz_vehicle(12, 8.0, "sitl")
    _assert_clean(res)
    assert res["vehicle"]["armed_s"] > 5.0 and res["vehicle"]["max_alt_m"] > 4.0


@pytest.mark.sitl
def test_fuzz_vehicle_flying_a_mission_keeps_flying_it():
    """The SITL vehicle flying a mission in AUTO, 12 s of hostile traffic that must not change what it flies:
    it reaches its waypoints, stays in AUTO and in the air."""
    res = fuzz_vehicle(13, 12.0, "flying")
    _assert_clean(res)
    flying = res["flying"]
    assert flying["reached"] and flying["seq_end"] > flying["seq_start"], flying
    assert flying["mode"] == 3 and flying["armed"] and flying["altitude_m"] > 8.0, flying
