"""MAVLink2 signing without a simulator: the vehicle on a NullHal, pymavlink encoders writing to its links.

The vehicle (``fcu.copter.Copter`` on :class:`fcu.hal.NullHal`) is ticked by hand; each
ground station here is a pymavlink ``MAVLink`` codec whose bytes go straight into the
HAL's receive buffer of one channel, and whose decoder reads what the vehicle wrote on it.
The SITL tests (tests/sitl/test_signing.py) do the same over sockets, with MAVProxy and the
``quadarm`` tools; these check the details that are cheaper to reach here: the store format,
the order of the checks, streams across channels, the timestamps, refusals.
"""

from __future__ import annotations

import hashlib
import os

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.copter import Copter
from fcu.hal import NullHal
from fcu.mavlink.signing import (
    MAX_STREAMS,
    NEW_STREAM_WINDOW,
    STORAGE_NAME,
    STORE_BYTES,
    TIMESTAMP_MAX,
    decode_store,
    encode_store,
)
from gcs_tools.signing import KeyFileError, passphrase_to_key, read_key_file

MAV = mavlink
KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
T0 = 300_000_000_000  # a signing timestamp (10 µs units; about 95 years' worth is 2**48)
TICK_US = 2500


class _Buffer:
    def __init__(self) -> None:
        self.data = bytearray()

    def write(self, b: bytes) -> None:
        self.data += b


class Ground:
    """One ground station on channel ``ch`` of the vehicle's NullHal: an encoder and a decoder."""

    def __init__(self, hal: NullHal, ch: int, sysid: int = 255, compid: int = 190) -> None:
        self.hal, self.ch = hal, ch
        self.out = _Buffer()
        self.enc = MAV.MAVLink(self.out, srcSystem=sysid, srcComponent=compid)
        self.dec = MAV.MAVLink(_Buffer(), srcSystem=sysid, srcComponent=compid)
        self.dec.robust_parsing = True
        self.inbox: list = []

    def sign(self, key: bytes | None, timestamp: int = T0, link_id: int = 3) -> None:
        """Sign what this station sends with ``key`` (None: unsigned) and check what it receives."""
        for codec in (self.enc, self.dec):
            codec.signing.secret_key = key
            codec.signing.sign_outgoing = key is not None
            codec.signing.link_id = link_id
            codec.signing.timestamp = timestamp

    def flush(self) -> bytes:
        """Hand what was encoded to the vehicle's channel; returns those bytes."""
        data = bytes(self.out.data)
        self.hal.rx[self.ch] += data
        self.out.data.clear()
        return data

    def raw(self, data: bytes) -> None:
        self.hal.rx[self.ch] += data

    def read(self) -> list:
        data = bytes(self.hal.tx[self.ch])
        self.hal.tx[self.ch].clear()
        msgs = [m for m in (self.dec.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        self.inbox += msgs
        return msgs

    def texts(self) -> list[str]:
        return [m.text for m in self.inbox if m.get_type() == "STATUSTEXT"]

    def acks(self, command: int) -> list:
        return [m for m in self.inbox if m.get_type() == "COMMAND_ACK" and m.command == command]


def run(copter: Copter, hal: NullHal, ticks: int, *grounds: Ground) -> None:
    for _ in range(ticks):
        copter.tick()
        hal.t_us += TICK_US
        for g in grounds:
            g.read()


def vehicle(hal: NullHal | None = None) -> tuple[Copter, NullHal]:
    hal = hal if hal is not None else NullHal(n_links=3)
    return Copter(hal, load_params=True), hal


def setup(copter: Copter, hal: NullHal, g: Ground, key: bytes = KEY, timestamp: int = T0) -> None:
    g.enc.setup_signing_send(1, 1, list(key), timestamp)
    g.flush()
    run(copter, hal, 2, g)


def request_version(g: Ground) -> bytes:
    """A COMMAND_LONG the vehicle always accepts (REQUEST_MESSAGE AUTOPILOT_VERSION); returns its bytes."""
    g.enc.command_long_send(1, 1, MAV.MAV_CMD_REQUEST_MESSAGE, 0, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                            0, 0, 0, 0, 0, 0)
    return g.flush()


# ---------------------------------------------------------------------- the store
def test_store_round_trip_and_every_corruption_is_refused():
    blob = encode_store(KEY, T0)
    assert len(blob) == STORE_BYTES == 50
    assert decode_store(blob) == (KEY, T0)
    assert "CRC" in decode_store(blob[:10] + bytes([blob[10] ^ 1]) + blob[11:])
    assert "bytes" in decode_store(blob[:-1])
    assert "bytes" in decode_store(b"")
    body = b"XXXX" + blob[4:46]
    import zlib

    assert "header" in decode_store(body + zlib.crc32(body).to_bytes(4, "little"))
    assert decode_store(encode_store(KEY, TIMESTAMP_MAX + 5)) == (KEY, TIMESTAMP_MAX)  # clamped to 48 bits
    with pytest.raises(ValueError):
        encode_store(KEY[:31], 0)


def test_a_corrupt_key_store_boots_unsigned_says_so_and_refuses_to_arm():
    hal = NullHal(n_links=2)
    good = encode_store(KEY, T0)
    hal.storage_write(STORAGE_NAME, good[:-1] + bytes([good[-1] ^ 0xFF]))
    copter, hal = vehicle(hal)
    assert not copter.gcs.signing.on
    assert "CRC" in copter.gcs.signing.store_fault
    assert any("Signing: key store bad" in t for t in copter.statustext.texts())
    assert any(p.startswith("signing:") for p in copter.param_problems)
    ok, reason = copter.prearm_check()
    assert not ok and reason == "PreArm: signing key store bad, redo SETUP_SIGNING"
    g = Ground(hal, 1)
    setup(copter, hal, g)  # a new SETUP_SIGNING (signing is off, so unsigned) clears the fault
    assert copter.gcs.signing.on and copter.gcs.signing.store_fault == ""
    assert decode_store(hal.storage_read(STORAGE_NAME)) == (KEY, T0)


# ---------------------------------------------------------------------- SETUP_SIGNING
def test_setup_signs_every_link_from_the_injected_clock_and_survives_a_restart():
    copter, hal = vehicle()
    g1, g2 = Ground(hal, 1), Ground(hal, 2)
    run(copter, hal, 4, g1, g2)
    setup(copter, hal, g1)
    assert g1.texts()[-1] == "Signing: on, key set"  # the answer went out before the switch: unsigned
    g1.sign(KEY)
    g2.sign(KEY)
    g1.inbox.clear()
    g2.inbox.clear()
    run(copter, hal, 400, g1, g2)  # 1 s: HEARTBEAT, streams, the counters
    for g in (g1, g2):
        assert g.inbox and all(m.get_signed() for m in g.inbox)
    link_ids = {m._link_id for m in g1.inbox} | {m._link_id for m in g2.inbox}
    assert link_ids == {1, 2}  # ArduPilot's convention: the link id is the channel
    stamps = [int.from_bytes(m.get_msgbuf()[-12:-6], "little") for m in g1.inbox]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    # the injected clock drives it: 1 s of simulated time is 100 000 units (plus one per frame sent)
    assert T0 + 95_000 <= stamps[-1] <= T0 + 100_000 + len(stamps) + 1000
    # the key and the timestamp are stored, the key nowhere else
    assert decode_store(hal.storage_read(STORAGE_NAME))[0] == KEY
    copter.params.save(hal)
    assert KEY not in hal.storage_read("params.txt") and KEY.hex() not in hal.storage_read("params.txt").decode()
    # while signing is on, the stored timestamp is refreshed every 10 s (the 1 Hz parameter-save task)
    run(copter, hal, 4000)
    assert decode_store(hal.storage_read(STORAGE_NAME))[1] >= T0 + 1_000_000
    # a new vehicle on the same storage signs with the stored key, from the stored timestamp on
    hal.t_us = 0
    hal.tx = [bytearray() for _ in hal.tx]
    again, hal = vehicle(hal)
    assert again.gcs.signing.on
    stored = decode_store(hal.storage_read(STORAGE_NAME))[1]
    assert again.gcs.signing.state.floor == stored >= T0 + 1_000_000
    old_frame = Ground(hal, 1, sysid=240)  # a frame signed before the restart, from a stream not seen since
    old_frame.sign(KEY, timestamp=stored - 50)
    request_version(old_frame)
    run(again, hal, 2)
    assert again.gcs.signing.counters.replayed == 1
    g3 = Ground(hal, 1)
    g3.sign(KEY, timestamp=T0)
    run(again, hal, 400, g3)
    assert g3.inbox and all(m.get_signed() for m in g3.inbox)
    assert int.from_bytes(g3.inbox[0].get_msgbuf()[-12:-6], "little") >= T0


def test_setup_is_refused_armed_on_another_link_broadcast_and_with_a_bad_timestamp():
    copter, hal = vehicle()
    g = Ground(hal, 1)
    copter.params.set("SIGN_SETUP_CHAN", 2)
    setup(copter, hal, g)
    assert not copter.gcs.signing.on and "Signing: setup refused: only on link 2" in g.texts()
    copter.params.set("SIGN_SETUP_CHAN", 1)
    g.enc.setup_signing_send(0, 0, list(KEY), T0)  # to every system: not addressed to this vehicle
    g.flush()
    run(copter, hal, 2, g)
    assert "Signing: setup refused: not for this vehicle" in g.texts()
    g.enc.setup_signing_send(1, 1, list(KEY), TIMESTAMP_MAX + 1)
    g.flush()
    run(copter, hal, 2, g)
    assert "Signing: setup refused: bad initial_timestamp" in g.texts()
    copter.sup_state = copter.sup_state._replace(phase=copter.sup_state.phase.__class__.GROUND)  # armed
    assert copter.armed
    setup(copter, hal, g)
    assert "Signing: setup refused: armed" in g.texts()
    assert not copter.gcs.signing.on and hal.storage_read(STORAGE_NAME) is None
    assert copter.gcs.signing.counters.setup_refused == 4


def test_a_failed_store_write_refuses_the_setup_and_changes_nothing():
    copter, hal = vehicle()
    g = Ground(hal, 1)

    def broken(name: str, data: bytes) -> None:
        raise OSError("disk full")

    hal.storage_write = broken  # type: ignore[method-assign]
    setup(copter, hal, g)
    assert not copter.gcs.signing.on and "Signing: setup refused: not saved (OSError)" in g.texts()


def test_an_all_zero_key_turns_signing_off_and_only_a_signed_setup_may_do_it():
    copter, hal = vehicle()
    g = Ground(hal, 1)
    setup(copter, hal, g)
    g.enc.setup_signing_send(1, 1, [0] * 32, 0)  # unsigned: refused by the codec, counted
    g.flush()
    run(copter, hal, 2, g)
    assert copter.gcs.signing.on and copter.gcs.signing.counters.unsigned_rejected == 1
    g.sign(KEY)
    g.enc.setup_signing_send(1, 1, [0] * 32, 0)
    g.flush()
    run(copter, hal, 2, g)
    assert not copter.gcs.signing.on and "Signing: off" in g.texts()
    assert decode_store(hal.storage_read(STORAGE_NAME))[0] == bytes(32)
    g.sign(None)
    request_version(g)
    run(copter, hal, 2, g)
    assert g.acks(MAV.MAV_CMD_REQUEST_MESSAGE)[-1].result == MAV.MAV_RESULT_ACCEPTED


# ---------------------------------------------------------------------- checking what comes in
def signed_vehicle() -> tuple[Copter, NullHal, Ground]:
    copter, hal = vehicle()
    g = Ground(hal, 1)
    setup(copter, hal, g)
    g.sign(KEY)
    g.inbox.clear()
    return copter, hal, g


def test_unsigned_and_wrongly_signed_commands_are_ignored_counted_and_reported():
    copter, hal, g = signed_vehicle()
    g.sign(None)
    for _ in range(3):
        request_version(g)
    run(copter, hal, 10, g)
    c = copter.gcs.signing.counters
    assert c.unsigned_rejected == 3 and not g.acks(MAV.MAV_CMD_REQUEST_MESSAGE)
    wrong = Ground(hal, 1)  # another station on the same link, with another key
    wrong.sign(OTHER_KEY)
    request_version(wrong)
    run(copter, hal, 10, g)
    assert c.bad_signature == 1 and not g.acks(MAV.MAV_CMD_REQUEST_MESSAGE)
    g.sign(KEY, timestamp=T0 + 10)
    request_version(g)
    run(copter, hal, 400, g)
    assert g.acks(MAV.MAV_CMD_REQUEST_MESSAGE)[-1].result == MAV.MAV_RESULT_ACCEPTED
    texts = g.texts()
    assert "Signing: 3 unsigned msgs rejected (COMMAND_LONG)" in texts
    assert "Signing: 1 bad-signature msgs rejected" in texts
    assert all(len(t) <= 50 for t in texts)
    named = {m.name: m.value for m in g.inbox if m.get_type() == "NAMED_VALUE_INT"}
    assert named == {"SGN_UNSIGN": 3, "SGN_BADSIG": 1, "SGN_REPLAY": 0}
    assert copter.gcs.link.channels[1].stats.rx_bad == 0  # refused by signing, not counted as garbage


def test_rejection_texts_are_rate_limited():
    copter, hal, g = signed_vehicle()
    g.sign(None)
    for _ in range(200):  # one unsigned command per tick for half a second
        request_version(g)
        run(copter, hal, 1, g)
    texts = [t for t in g.texts() if "unsigned msgs rejected" in t]
    assert len(texts) == 1 and copter.gcs.signing.counters.unsigned_rejected == 200
    run(copter, hal, 2400, g)  # 6 s later: the rest, in one text
    texts = [t for t in g.texts() if "unsigned msgs rejected" in t]
    assert texts[-1] == "Signing: 199 unsigned msgs rejected (COMMAND_LONG)"


def test_a_replayed_frame_is_refused_also_on_another_link():
    copter, hal, g = signed_vehicle()
    frame = request_version(g)
    run(copter, hal, 2, g)
    assert len(g.acks(MAV.MAV_CMD_REQUEST_MESSAGE)) == 1
    g.raw(frame)  # the same bytes again: the same timestamp
    run(copter, hal, 2, g)
    assert len(g.acks(MAV.MAV_CMD_REQUEST_MESSAGE)) == 1 and copter.gcs.signing.counters.replayed == 1
    other = Ground(hal, 2)
    other.sign(KEY)
    other.raw(frame)  # caught on link 1, replayed on link 2
    run(copter, hal, 2, other)
    assert not other.acks(MAV.MAV_CMD_REQUEST_MESSAGE) and copter.gcs.signing.counters.replayed == 2


def test_a_forged_frame_cannot_push_a_streams_timestamp_ahead():
    """pymavlink records a stream's timestamp before checking the signature; the vehicle checks first."""
    copter, hal, g = signed_vehicle()
    forger = Ground(hal, 1)
    forger.sign(OTHER_KEY, timestamp=TIMESTAMP_MAX - 10, link_id=3)  # same stream as g, far in the future
    request_version(forger)
    run(copter, hal, 2, g)
    assert copter.gcs.signing.counters.bad_signature == 1
    request_version(g)  # the real ground station, on its own timestamps, is still heard
    run(copter, hal, 2, g)
    assert g.acks(MAV.MAV_CMD_REQUEST_MESSAGE)[-1].result == MAV.MAV_RESULT_ACCEPTED


def test_a_new_stream_more_than_a_minute_behind_is_refused_and_streams_are_bounded():
    copter, hal, g = signed_vehicle()
    request_version(g)  # moves the vehicle's timestamp to T0
    run(copter, hal, 2, g)
    late = Ground(hal, 1, sysid=250)
    late.sign(KEY, timestamp=T0 - NEW_STREAM_WINDOW - 1000, link_id=9)
    request_version(late)
    run(copter, hal, 2, late)
    assert not late.acks(MAV.MAV_CMD_REQUEST_MESSAGE) and copter.gcs.signing.counters.replayed == 1
    for k in range(MAX_STREAMS + 5):
        s = Ground(hal, 1, sysid=200, compid=k + 1)
        s.sign(KEY, timestamp=T0 + 5000)
        s.enc.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        s.flush()
        run(copter, hal, 1)
    assert len(copter.gcs.signing.state.streams) == MAX_STREAMS
    assert copter.gcs.signing.counters.streams_full >= 5


def test_an_unsigned_heartbeat_marks_the_link_but_not_the_gcs_failsafe():
    copter, hal, g = signed_vehicle()
    gcs = copter.gcs
    before = gcs.gcs_heartbeat_us
    g.sign(None)
    hal.t_us += 1_000_000
    g.enc.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    g.enc.radio_status_send(200, 190, 0, 0, 0, 0, 0)
    g.flush()
    run(copter, hal, 2, g)
    assert gcs.gcs_heartbeat_us == before  # a forged heartbeat must not hide the loss of the GCS
    assert gcs.link.channels[1].last_heard_us == hal.t_us - 2 * TICK_US
    assert gcs.signing.counters.unsigned_accepted == 2 and gcs.signing.counters.unsigned_rejected == 0
    g.sign(KEY, timestamp=T0 + 100)
    g.enc.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    g.flush()
    run(copter, hal, 2, g)
    assert gcs.gcs_heartbeat_us == hal.t_us - 2 * TICK_US


def test_garbage_and_truncated_signed_frames_never_raise():
    copter, hal, g = signed_vehicle()
    frame = request_version(g)
    rng = __import__("random").Random(13)
    for _ in range(300):
        cut = bytearray(frame)
        for _ in range(rng.randint(1, 4)):
            cut[rng.randrange(len(cut))] = rng.randrange(256)
        g.raw(bytes(cut[: rng.randint(1, len(cut))]) + os.urandom(rng.randint(0, 20)))
        run(copter, hal, 1)
    assert copter.scheduler is not None
    assert all(ch.stats.handler_errors == 0 for ch in copter.gcs.link.channels)
    request_version(g)
    run(copter, hal, 200, g)  # the parser resynchronises; the real station is still heard
    assert g.acks(MAV.MAV_CMD_REQUEST_MESSAGE)


def test_the_key_is_never_sent_back():
    copter, hal, g = signed_vehicle()
    g.enc.param_request_list_send(1, 1)
    g.enc.command_long_send(1, 1, MAV.MAV_CMD_REQUEST_MESSAGE, 0, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                            0, 0, 0, 0, 0, 0)
    g.flush()
    wire = bytearray()
    for _ in range(800):
        copter.tick()
        hal.t_us += TICK_US
        wire += hal.tx[1]
        g.read()
    names = {m.param_id for m in g.inbox if m.get_type() == "PARAM_VALUE"}
    assert "SIGN_SETUP_CHAN" in names and len(names) == len(copter.params)
    assert KEY not in wire and KEY.hex() not in copter.log.to_text()
    assert all(KEY.hex() not in t and "secret" not in t for t in copter.statustext.texts())
    assert KEY.hex() not in repr(copter.gcs.signing.state)


# ---------------------------------------------------------------------- key files (the ground side)
def test_key_files_raw_and_passphrase_as_mavproxy_derives_it(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(OTHER_KEY)
    assert read_key_file(raw) == OTHER_KEY
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct-horse-battery\n")
    want = hashlib.sha256(b"correct-horse-battery").digest()
    assert read_key_file(phrase) == passphrase_to_key("correct-horse-battery") == want
    signing = pytest.importorskip("MAVProxy.modules.mavproxy_signing")
    assert signing.SigningModule.passphrase_to_key(None, "correct-horse-battery") == want  # MAVProxy's own


@pytest.mark.parametrize(("content", "why"), [
    (None, "does not exist"),
    (b"", "is empty"),
    (bytes(range(200, 231)), "31 bytes and not a one-line passphrase"),
    (b"two\nlines\n", "not a one-line passphrase"),
    (b"has space\n", "not a one-line passphrase"),
    (b"x" * 5000, "larger than"),
])
def test_a_bad_key_file_says_what_a_key_file_holds(tmp_path, content, why):
    path = tmp_path / "bad.key"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(KeyFileError, match=why) as err:
        read_key_file(path)
    assert "32 raw bytes" in str(err.value) or "cannot read" in str(err.value)
