"""The ground-station link: one sans-I/O MAVLink 2 codec per HAL channel and a handler table.

The codec is pymavlink's generated ArduPilot dialect (``pymavlink.dialects.v20.ardupilotmega``),
which does no I/O of its own: a :class:`Channel` is the "file" its encoder writes to (the
bytes go to ``hal.link_write(channel, ...)``) and it parses whatever bytes the HAL hands
it. Nothing here reads a clock or a socket; time comes from the HAL's injected clock.

:class:`GcsLink` owns the channels and a table from message type to handler. A handler is
``handler(channel, msg) -> None``; it answers on the channel the request came from
(``channel.send``) or on every channel (``GcsLink.send_all``). Messages addressed to another
system or component are dropped before dispatch, as ArduPilot's routing does for a
vehicle that routes nothing. A handler that raises is counted and reported, never
propagated: a malformed packet must not stop the vehicle.

MAVLink2 signing (:mod:`fcu.mavlink.signing`) lives in the codec: with a key set, a frame
that fails the signature check, or an unsigned one not on the unsigned list, is refused by
the parser and never dispatched (counted by signing, not as a bad frame). An unsigned frame
of the unsigned list (HEARTBEAT, RADIO_STATUS, RADIO) marks its channel as heard from and
reaches no handler but RADIO_STATUS's and RADIO's: nothing unsigned commands the vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.mavlink.signing import INVALID_SIGNATURE, UNSIGNED_HANDLED, Signing, SigningCodec

MAV = mavlink
RX_CHUNK_BYTES = 4096  # bytes read per channel per service call (a 400 Hz loop: 1.6 MB/s per channel)
GCS_TIMEOUT_US = 5_000_000  # a channel not heard from for this long no longer counts as having a GCS


class _Sink:
    """The "file" of a channel's encoder: writes go to the HAL link of that channel."""

    __slots__ = ("_channel", "_write", "bytes_out")

    def __init__(self, write: Callable[[int, bytes], None], channel: int) -> None:
        self._write = write
        self._channel = channel
        self.bytes_out = 0

    def write(self, data: bytes) -> None:
        self.bytes_out += len(data)
        self._write(self._channel, data)


@dataclass(slots=True)
class ChannelStats:
    """Counters of one channel: messages in and out, parse errors, handler errors, dropped (not for us)."""

    rx_msgs: int = 0
    tx_msgs: int = 0
    rx_bad: int = 0
    handler_errors: int = 0
    not_for_us: int = 0
    last_error: str = ""


class Channel:
    """One MAVLink channel over one HAL byte link: an encoder and a parser."""

    def __init__(self, index: int, write: Callable[[int, bytes], None], sysid: int, compid: int) -> None:
        self.index = index
        self._sink = _Sink(write, index)
        self.mav = SigningCodec(self._sink, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True  # bad bytes become MAVLink_bad_data, not exceptions
        self.signing: Signing | None = None  # set while signing is on (Signing.configure)
        self.stats = ChannelStats()
        self.last_heard_us: int | None = None  # last valid message from a ground station
        self.peer: tuple[int, int] | None = None  # (sysid, compid) of the last sender

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Encode and queue one message on this channel (signed while signing is on)."""
        signing = self.signing
        if signing is not None:
            signing.stamp(self.mav.signing)
        self.mav.send(msg)
        self.stats.tx_msgs += 1

    @property
    def bytes_out(self) -> int:
        return self._sink.bytes_out

    def active(self, now_us: int) -> bool:
        """A ground station has spoken on this channel within :data:`GCS_TIMEOUT_US`."""
        return self.last_heard_us is not None and now_us - self.last_heard_us <= GCS_TIMEOUT_US

    def set_sysid(self, sysid: int) -> None:
        self.mav.srcSystem = sysid


Handler = Callable[[Channel, mavlink.MAVLink_message], None]


def is_finite(*values: float) -> bool:
    """True when every value is a finite number (a cheap guard for handler inputs)."""
    try:
        return math.isfinite(math.fsum(values))
    except (TypeError, OverflowError):
        return False


class GcsLink:
    """All ground-station channels of the vehicle, a handler table, and routing.

    ``read(channel, max_bytes)`` and ``write(channel, data)`` are the HAL's link calls;
    ``now_us`` is the HAL clock; ``on_error(text)`` reports a handler fault (STATUSTEXT).
    """

    def __init__(self, n_channels: int, read: Callable[[int, int], bytes], write: Callable[[int, bytes], None],
                 now_us: Callable[[], int], sysid: int = 1, compid: int = MAV.MAV_COMP_ID_AUTOPILOT1,
                 on_error: Callable[[str], None] | None = None,
                 connected: Callable[[int], bool] | None = None) -> None:
        self.sysid = sysid
        self.compid = compid
        self._read = read
        self._now_us = now_us
        self._on_error = on_error
        self._connected = connected
        self.channels = [Channel(k, write, sysid, compid) for k in range(n_channels)]
        self.handlers: dict[str, Handler] = {}
        self.sniffers: list[Handler] = []  # see every message for us (e.g. to note the GCS's heartbeat)

    def register(self, msg_type: str, handler: Handler) -> None:
        """Route messages of ``msg_type`` (e.g. ``"PARAM_SET"``) to ``handler``; one handler per type."""
        if msg_type in self.handlers:
            raise ValueError(f"a handler for {msg_type} is registered already")
        if not hasattr(mavlink, f"MAVLINK_MSG_ID_{msg_type}"):
            raise ValueError(f"{msg_type} is not a message of the ArduPilot dialect")
        self.handlers[msg_type] = handler

    def set_sysid(self, sysid: int) -> None:
        """SYSID_THISMAV changed: every channel sends as the new system from now on."""
        self.sysid = sysid
        for ch in self.channels:
            ch.set_sysid(sysid)

    def live_channels(self) -> list[Channel]:
        """Channels someone may listen on: connected (the HAL says so: a UART, a TCP client, a UDP
        destination) or heard from within :data:`GCS_TIMEOUT_US`. Without a ``connected``
        callback every channel counts as connected."""
        conn = self._connected
        if conn is None:
            return list(self.channels)
        now = self._now_us()
        return [ch for ch in self.channels if conn(ch.index) or ch.active(now)]

    def send_all(self, msg: mavlink.MAVLink_message) -> None:
        """Send one message on every live channel (see :meth:`live_channels`)."""
        for ch in self.live_channels():
            ch.send(msg)

    def active_channels(self) -> list[Channel]:
        now = self._now_us()
        return [ch for ch in self.channels if ch.active(now)]

    def service(self, channels: list[Channel] | None = None) -> int:
        """Read and dispatch everything the HAL has for ``channels`` (default: every channel); returns
        messages handled."""
        handled = 0
        read = self._read
        for ch in self.channels if channels is None else channels:
            data = read(ch.index, RX_CHUNK_BYTES)
            if data:
                handled += self._receive(ch, data)
        return handled

    def _receive(self, ch: Channel, data: bytes) -> int:
        try:
            msgs = ch.mav.parse_buffer(data) or []
        except Exception as err:  # the parser must never take the vehicle down
            ch.stats.rx_bad += 1
            ch.stats.last_error = f"parse: {type(err).__name__}"
            return 0
        handled = 0
        for msg in msgs:
            if self.dispatch(ch, msg):
                handled += 1
        return handled

    def dispatch(self, ch: Channel, msg: mavlink.MAVLink_message) -> bool:
        """Route one parsed message; returns True if a handler took it."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA" or mtype == "UNKNOWN":
            if ch.signing is None or getattr(msg, "reason", None) != INVALID_SIGNATURE:
                ch.stats.rx_bad += 1  # a frame refused by signing is counted there
            return False
        ch.stats.rx_msgs += 1
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid):
            ch.stats.not_for_us += 1
            return False
        tcomp = getattr(msg, "target_component", 0)
        if tcomp not in (0, self.compid) and mtype != "HEARTBEAT":
            ch.stats.not_for_us += 1
            return False
        if ch.signing is not None and not msg.get_signed():
            # on the unsigned list (the codec refused every other unsigned frame): liveness only
            ch.last_heard_us = self._now_us()
            if mtype not in UNSIGNED_HANDLED:
                return False
        else:
            ch.last_heard_us = self._now_us()
            ch.peer = (msg.get_srcSystem(), msg.get_srcComponent())
        try:
            for sniff in self.sniffers:
                sniff(ch, msg)
            handler = self.handlers.get(mtype)
            if handler is None:
                return False
            handler(ch, msg)
            return True
        except Exception as err:  # a handler bug or a hostile field must not stop the loop
            ch.stats.handler_errors += 1
            ch.stats.last_error = f"{mtype}: {type(err).__name__}: {err}"
            if self._on_error is not None:
                self._on_error(f"MAVLink {mtype} handler: {type(err).__name__}")
            return False
