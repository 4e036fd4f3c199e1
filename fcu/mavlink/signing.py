"""MAVLink2 message signing on the vehicle: SETUP_SIGNING, the stored key, verification, signed output.

What the MAVLink 2 signature is (the MAVLink developer guide, "Message signing"): a 13-byte
trailer after the CRC, flagged by ``incompat_flags`` bit 0 — the link id (u8), a 48-bit
timestamp in units of 10 µs since 1 January 2015, and the first 6 bytes of
SHA-256(secret key ‖ header ‖ payload ‖ CRC ‖ link id ‖ timestamp). The codec is pymavlink's
(:class:`SigningCodec` is its ``MAVLink`` class with :meth:`SigningCodec.check_signature`
replaced): pymavlink frames and signs outgoing packets itself (``signing.secret_key``,
``sign_outgoing``, ``link_id``, ``timestamp``), and calls ``check_signature`` and
``allow_unsigned_callback`` while it decodes; a frame they refuse becomes ``BAD_DATA``
("Invalid signature") and never reaches a handler.

The check here differs from pymavlink's own in three ways, on purpose:

- the signature is checked *before* the timestamp is recorded: pymavlink records a stream's
  timestamp first, so one forged frame with a timestamp near 2**48 would lock that ground
  station out until a restart;
- the table of streams, ``(link id, system, component) → last timestamp``, is one for the
  whole vehicle (as ArduPilot's ``GCS_MAVLINK::signing_streams``), not one per channel, so a
  frame caught on one link cannot be replayed on another; at most :data:`MAX_STREAMS`;
- a signed frame whose check fails is dropped even if its type is on the unsigned list.

Per stream the timestamp must move forward (a replay, or a frame older than the last one
of that stream, is refused); a stream not seen before is accepted if its timestamp is no
more than :data:`NEW_STREAM_WINDOW` (1 min, as pymavlink and the MAVLink C library) behind
the vehicle's own and, after a restart, later than the stored timestamp (:attr:`Signing.floor`:
the stream table is not stored, and without this the last minute of traffic before a restart
could be replayed after it). The vehicle's timestamp is ``base + now_us // 10`` (the HAL's injected
clock; no wall time), never goes back, and is pulled forward by every good incoming
timestamp (as pymavlink and ArduPilot do); ``base`` comes from SETUP_SIGNING's
``initial_timestamp`` and, after a restart, from the stored timestamp.

Key store: the blob :data:`STORAGE_NAME` beside the parameters, written through the HAL's
atomic ``storage_write``; see :func:`encode_store`. The key is never sent in any message,
STATUSTEXT or log; this module's objects do not print it either.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.params import param

if TYPE_CHECKING:
    from fcu.mavlink.link import Channel, GcsLink

MAV = mavlink
STORAGE_NAME = "signing.dat"
KEY_BYTES = 32
TIMESTAMP_MAX = (1 << 48) - 1  # the signature's timestamp field is 48 bits (10 µs units)
US_PER_TIMESTAMP = 10  # µs per timestamp unit
# SETUP_SIGNING's initial_timestamp must leave this many units (10 years) before the field's end: a timestamp
# at 2**48 - 1 never moves again, so every stream's second frame is refused as a replay, and after a restart
# (the stored timestamp is the floor) every signed frame is, SETUP_SIGNING included: signing locked for good.
TIMESTAMP_HEADROOM = 10 * 365 * 86_400 * 100_000
INITIAL_TIMESTAMP_MAX = TIMESTAMP_MAX - TIMESTAMP_HEADROOM  # about the year 2094 (the field counts from 2015)
NEW_STREAM_WINDOW = 6_000_000  # timestamp units (60 s) a new stream may lag the vehicle's timestamp
MAX_STREAMS = 64  # (link id, sysid, compid) streams remembered; a further new stream is refused
SAVE_PERIOD_TS = 1_000_000  # timestamp units (10 s): the stored timestamp is refreshed this often
TEXT_PERIOD_US = 5_000_000  # at most one STATUSTEXT per kind of rejection every 5 s
COUNTER_PERIOD_US = 1_000_000  # the rejection counters (NAMED_VALUE_INT) go out at 1 Hz while signing is on
SETUP_ANY_CHANNEL = -1  # SIGN_SETUP_CHAN: SETUP_SIGNING is taken on every link
# Accepted unsigned while signing is on (ArduPilot's list has RADIO_STATUS; MAVProxy's adds RADIO): what a
# telemetry radio injects on its own, and HEARTBEAT for link liveness. None of them commands anything: an
# unsigned HEARTBEAT marks its channel as heard from and nothing else (not the GCS failsafe's heartbeat).
UNSIGNED_ALLOWED: dict[int, str] = {
    MAV.MAVLINK_MSG_ID_RADIO_STATUS: "RADIO_STATUS",
    MAV.MAVLINK_MSG_ID_RADIO: "RADIO",
    MAV.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT",
}
UNSIGNED_HANDLED = frozenset({"RADIO_STATUS", "RADIO"})  # unsigned ones still reach their handlers (none yet)
# The rejection counters as a ground station reads them: NAMED_VALUE_INT names (at most 10 characters).
COUNTER_NAMES = (("unsigned_rejected", "SGN_UNSIGN"), ("bad_signature", "SGN_BADSIG"),
                 ("replayed", "SGN_REPLAY"))
INVALID_SIGNATURE = "Invalid signature"  # pymavlink's BAD_DATA reason for a frame refused by signing

_STORE = struct.Struct("<4sH32sQ")  # magic, format version, key, timestamp
_CRC = struct.Struct("<I")
STORE_MAGIC = b"QASK"
STORE_VERSION = 1
STORE_BYTES = _STORE.size + _CRC.size  # 50


class Storage(Protocol):
    """The HAL's storage calls."""

    def storage_read(self, name: str) -> bytes | None: ...

    def storage_write(self, name: str, data: bytes) -> None: ...


@dataclass
class SigningParams:
    """MAVLink2 signing (the key itself is not a parameter: it is set by SETUP_SIGNING only)."""

    setup_chan: int = param("SIGN_SETUP_CHAN", SETUP_ANY_CHANNEL, "", -1, 15,
                            "The only link (HAL channel; SITL: 0 UDP, 1-3 TCP clients) on which SETUP_SIGNING is "
                            "accepted; -1 = any link. SETUP_SIGNING is refused while armed in any case.",
                            integer=True)


# ---------------------------------------------------------------------- the key store
def encode_store(key: bytes, timestamp: int) -> bytes:
    """The stored blob: magic ``b"QASK"`` | u16 version | 32-byte key | u64 timestamp (10 µs units) |
    u32 CRC-32 of what precedes it (little-endian, :data:`STORE_BYTES` bytes)."""
    if len(key) != KEY_BYTES:
        raise ValueError(f"a signing key is {KEY_BYTES} bytes")
    body = _STORE.pack(STORE_MAGIC, STORE_VERSION, bytes(key), max(0, min(int(timestamp), TIMESTAMP_MAX)))
    return body + _CRC.pack(zlib.crc32(body))


def decode_store(blob: bytes) -> tuple[bytes, int] | str:
    """(key, timestamp) of a stored blob, or the reason it is refused (never raises)."""
    if len(blob) != STORE_BYTES:
        return f"{STORAGE_NAME} is {len(blob)} bytes, want {STORE_BYTES}"
    body = blob[:_STORE.size]
    (crc,) = _CRC.unpack_from(blob, _STORE.size)
    if zlib.crc32(body) != crc:
        return f"{STORAGE_NAME} CRC mismatch"
    magic, version, key, timestamp = _STORE.unpack(body)
    if magic != STORE_MAGIC or version != STORE_VERSION:
        return f"{STORAGE_NAME} has no QASK v{STORE_VERSION} header"
    if timestamp > TIMESTAMP_MAX:
        return f"{STORAGE_NAME} timestamp out of range"
    return key, timestamp


# ---------------------------------------------------------------------- the codec
class SigningCodec(mavlink.MAVLink):
    """pymavlink's codec whose signature check is :meth:`Signing.verify` (when signing is attached)."""

    def __init__(self, file: Any, srcSystem: int = 0, srcComponent: int = 0) -> None:
        super().__init__(file, srcSystem=srcSystem, srcComponent=srcComponent)
        self.verifier: Signing | None = None
        self.sig_failed = False  # the frame being decoded carried a signature that failed

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        verifier = self.verifier
        if verifier is None:
            return super().check_signature(msgbuf, srcSystem, srcComponent)
        ok = verifier.verify(msgbuf, srcSystem, srcComponent)
        self.sig_failed = not ok
        return ok


@dataclass(slots=True)
class SigningCounters:
    """What signing refused and let through since boot (messages)."""

    signed_ok: int = 0  # signed frames that passed
    unsigned_rejected: int = 0  # unsigned frames refused (not on the unsigned list)
    bad_signature: int = 0  # signature did not match the key
    replayed: int = 0  # timestamp not after the stream's last, or a new stream too far behind
    unsigned_accepted: int = 0  # unsigned frames of the unsigned list (liveness only)
    streams_full: int = 0  # new streams refused because MAX_STREAMS were known
    setup_refused: int = 0  # SETUP_SIGNING refused (armed, wrong link, not addressed to us, bad fields)


class Signing:
    """The vehicle's signing state: the key (or none), the timestamp, the stream table, the counters.

    ``now_us`` is the HAL clock (µs). With no key every frame is accepted as pymavlink
    accepts it and nothing is signed.
    """

    def __init__(self, now_us: Callable[[], int]) -> None:
        self._now_us = now_us
        self._key: bytes | None = None
        self._base = 0  # timestamp units: the clock's timestamp is _base + now_us // 10
        self.timestamp = 0  # the highest timestamp used or accepted (10 µs units)
        self.streams: dict[tuple[int, int, int], int] = {}
        self.floor = 0  # a new stream's timestamp must be above this: the stored timestamp after a restart
        self.counters = SigningCounters()
        self.last_unsigned = ""  # type name of the last unsigned message refused

    def __repr__(self) -> str:  # never the key
        return f"Signing(on={self.on}, timestamp={self.timestamp}, streams={len(self.streams)})"

    @property
    def on(self) -> bool:
        """A key is set: incoming frames are checked and outgoing ones signed."""
        return self._key is not None

    def key_to_store(self) -> bytes:
        """The key as the store keeps it (all zero when signing is off); only for :func:`encode_store`."""
        return self._key if self._key is not None else bytes(KEY_BYTES)

    def set_key(self, key: bytes | None, timestamp: int) -> None:
        """Use ``key`` (None or all zero: signing off) from ``timestamp`` (10 µs units) on; the
        vehicle's timestamp never goes back, so a lower one only moves nothing."""
        self._key = None if key is None or not any(key) else bytes(key)
        self._adopt(max(0, min(int(timestamp), TIMESTAMP_MAX)))

    def _adopt(self, timestamp: int) -> None:
        """Move the vehicle's timestamp (and the clock behind it) forward to ``timestamp`` if it is later."""
        if timestamp > self.now_timestamp():
            self._base = timestamp - self._now_us() // US_PER_TIMESTAMP
        if timestamp > self.timestamp:
            self.timestamp = timestamp

    def now_timestamp(self) -> int:
        """The vehicle's timestamp now (10 µs units): the clock's, or the highest used or accepted."""
        clock = self._base + self._now_us() // US_PER_TIMESTAMP
        return min(TIMESTAMP_MAX, clock if clock > self.timestamp else self.timestamp)

    # -- wiring pymavlink ------------------------------------------------------------
    def configure(self, channel: Channel) -> None:
        """Set up one channel's codec for the current key (or none)."""
        codec = channel.mav
        s = codec.signing
        if isinstance(codec, SigningCodec):
            codec.verifier = self if self.on else None
        s.secret_key = self._key
        s.sign_outgoing = self.on
        s.link_id = channel.index & 0xFF  # ArduPilot: the link id is the channel number
        s.allow_unsigned_callback = self._allow_unsigned if self.on else None
        s.stream_timestamps = self.streams
        channel.signing = self if self.on else None

    def stamp(self, s: mavlink.MAVLinkSigning) -> None:
        """Before a channel sends: its codec's ``signing.timestamp`` catches up with the vehicle's
        (pymavlink then adds one per packet)."""
        t = self.now_timestamp()
        if t > s.timestamp:
            s.timestamp = t
        if s.timestamp >= self.timestamp:
            self.timestamp = min(TIMESTAMP_MAX, s.timestamp + 1)

    def verify(self, msgbuf: bytearray, sysid: int, compid: int) -> bool:
        """Check one signed frame (``msgbuf``: the whole frame, signature included); True if it passes."""
        key = self._key
        if key is None or len(msgbuf) < 13:
            self.counters.bad_signature += 1
            return False
        digest = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            self.counters.bad_signature += 1
            return False
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (link_id, sysid, compid)
        last = self.streams.get(stream)
        if last is None:
            if timestamp <= self.floor or timestamp + NEW_STREAM_WINDOW < self.now_timestamp():
                self.counters.replayed += 1
                return False
            if len(self.streams) >= MAX_STREAMS:
                self.counters.streams_full += 1
                return False
        elif timestamp <= last:
            self.counters.replayed += 1
            return False
        self.streams[stream] = timestamp
        self._adopt(timestamp)
        self.counters.signed_ok += 1
        return True

    def _allow_unsigned(self, codec: mavlink.MAVLink, msg_id: int) -> bool:
        """pymavlink's ``allow_unsigned_callback``: also called for a signed frame that failed :meth:`verify`."""
        if getattr(codec, "sig_failed", False):
            codec.sig_failed = False
            return False
        if msg_id in UNSIGNED_ALLOWED:
            self.counters.unsigned_accepted += 1
            return True
        self.counters.unsigned_rejected += 1
        cls = mavlink.mavlink_map.get(msg_id)
        self.last_unsigned = cls.msgname if cls is not None else str(msg_id)
        return False


# ---------------------------------------------------------------------- the service
class SigningService:
    """SETUP_SIGNING, the key store, the rejection reports; owns the vehicle's :class:`Signing`.

    ``storage``: the HAL; ``now_us``: its clock (µs); ``statustext(severity, text)`` queues a
    STATUSTEXT for every link; ``armed()``: the vehicle is armed; ``time_boot_ms()``: for
    NAMED_VALUE_INT.
    """

    def __init__(self, link: GcsLink, storage: Storage, now_us: Callable[[], int],
                 statustext: Callable[[int, str], None], armed: Callable[[], bool], params: SigningParams,
                 time_boot_ms: Callable[[], int]) -> None:
        self.link = link
        self.storage = storage
        self.now_us = now_us
        self.statustext = statustext
        self.armed = armed
        self.params = params
        self.time_boot_ms = time_boot_ms
        self.state = Signing(now_us)
        self.store_fault = ""  # why the stored key could not be used (empty: none); the pre-arm check reads it
        self._saved_ts = 0
        self._counters_us: int | None = None
        self._reported = {"unsigned_rejected": 0, "bad_signature": 0, "replayed": 0}
        self._text_us: dict[str, int] = {}

    @property
    def on(self) -> bool:
        return self.state.on

    @property
    def counters(self) -> SigningCounters:
        return self.state.counters

    def register(self, link: GcsLink) -> None:
        link.register("SETUP_SIGNING", self.handle_setup)

    def _apply(self) -> None:
        for ch in self.link.channels:
            self.state.configure(ch)

    # -- the store --------------------------------------------------------------------
    def load(self) -> str | None:
        """Read the stored key at boot; returns None, or the reason it was refused (signing stays off,
        :attr:`store_fault` is set and the vehicle will not arm until a new SETUP_SIGNING). Never raises."""
        try:
            blob = self.storage.storage_read(STORAGE_NAME)
        except OSError as err:
            blob, why = None, f"{STORAGE_NAME} unreadable: {type(err).__name__}"
        else:
            why = None
        if blob is not None:
            got = decode_store(blob)
            if isinstance(got, str):
                why = got
            else:
                key, timestamp = got
                self.state.set_key(key, timestamp)
                # The stream table starts empty: a frame from before the last save is not taken as a new stream.
                self.state.floor = timestamp
                self._saved_ts = timestamp
        self.store_fault = why or ""
        self._apply()
        return why

    def save(self) -> None:
        """Persist the key and the timestamp now (raises what ``storage_write`` raises)."""
        ts = self.state.now_timestamp()
        self.storage.storage_write(STORAGE_NAME, encode_store(self.state.key_to_store(), ts))
        self._saved_ts = ts

    def save_if_due(self) -> None:
        """While signing is on, refresh the stored timestamp every :data:`SAVE_PERIOD_TS` (so that a restart
        goes on from close to where it was); a failed write is reported and tried again later."""
        if not self.on or self.state.now_timestamp() - self._saved_ts < SAVE_PERIOD_TS:
            return
        try:
            self.save()
        except OSError as err:
            self._saved_ts = self.state.now_timestamp()  # once per period, not every second
            self.statustext(MAV.MAV_SEVERITY_ERROR, f"Signing: timestamp not saved ({type(err).__name__})")

    # -- SETUP_SIGNING ----------------------------------------------------------------
    def _refuse(self, why: str) -> None:
        self.counters.setup_refused += 1
        self.statustext(MAV.MAV_SEVERITY_WARNING, f"Signing: setup refused: {why}")

    def handle_setup(self, ch: Channel, msg: mavlink.MAVLink_setup_signing_message) -> None:
        """SETUP_SIGNING: only addressed to this system, only disarmed, only on SIGN_SETUP_CHAN (if set).
        An all-zero key turns signing off. Answered by a STATUSTEXT on the sender's channel, sent
        before the change (so the sender reads it with the settings it sent with)."""
        if msg.target_system != self.link.sysid:
            self._refuse("not for this vehicle")
            return
        if self.armed():
            self._refuse("armed")
            return
        chan = self.params.setup_chan
        if chan != SETUP_ANY_CHANNEL and ch.index != chan:
            self._refuse(f"only on link {chan}")
            return
        raw = msg.secret_key
        try:
            key = bytes(raw)
        except (TypeError, ValueError):
            key = b""
        if len(key) != KEY_BYTES:
            self._refuse("key is not 32 bytes")
            return
        timestamp = msg.initial_timestamp
        if not isinstance(timestamp, int) or not 0 <= timestamp <= INITIAL_TIMESTAMP_MAX:
            self._refuse("bad initial_timestamp")
            return
        on = any(key)
        previous = self.state.key_to_store()
        self.state.set_key(key, timestamp)
        try:
            self.save()
        except OSError as err:
            self.state.set_key(previous, 0)
            self._refuse(f"not saved ({type(err).__name__})")
            return
        self.store_fault = ""
        text = "Signing: on, key set" if on else "Signing: off"
        ch.send(ch.mav.statustext_encode(MAV.MAV_SEVERITY_NOTICE, text.encode(), 0, 0))
        self._apply()

    # -- reports ----------------------------------------------------------------------
    def update(self) -> None:
        """At 50 Hz: the rate-limited STATUSTEXT for what was rejected, the counters at 1 Hz while on."""
        if not self.on:
            return
        now = self.now_us()
        c = self.counters
        for attr, what in (("unsigned_rejected", "unsigned"), ("bad_signature", "bad-signature"),
                           ("replayed", "replayed/old")):
            count = getattr(c, attr)
            new = count - self._reported[attr]
            last = self._text_us.get(attr)
            if new > 0 and (last is None or now - last >= TEXT_PERIOD_US):
                self._reported[attr] = count
                self._text_us[attr] = now
                tail = f" ({self.state.last_unsigned})" if attr == "unsigned_rejected" else ""
                self.statustext(MAV.MAV_SEVERITY_WARNING, f"Signing: {new} {what} msgs rejected{tail}")
        last = self._counters_us
        if last is None or now - last >= COUNTER_PERIOD_US:
            self._counters_us = now
            self.send_counters(self.link.live_channels())

    def send_counters(self, channels: Iterable[Channel]) -> None:
        """The rejection counters since boot as NAMED_VALUE_INT (SGN_UNSIGN, SGN_BADSIG, SGN_REPLAY)."""
        boot_ms = self.time_boot_ms() & 0xFFFFFFFF
        c = self.counters
        for ch in channels:
            for attr, name in COUNTER_NAMES:
                value = min(getattr(c, attr), 0x7FFFFFFF)
                ch.send(ch.mav.named_value_int_encode(boot_ms, name.encode(), value))


__all__ = [
    "STORAGE_NAME",
    "UNSIGNED_ALLOWED",
    "Signing",
    "SigningCodec",
    "SigningCounters",
    "SigningParams",
    "SigningService",
    "decode_store",
    "encode_store",
]
