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

Load. The work per tick per channel is bounded on both sides, so that a flood on one link
cannot stop the main loop or starve the other links (docs/mavlink.md, "Load"):

- **input**: :meth:`GcsLink.service` reads at most :data:`RX_BYTES_PER_TICK` bytes per channel
  (the rest waits in the HAL's link buffer: TCP flow control, a UART's FIFO), parses them into
  the channel's receive queue and dispatches at most :data:`RX_MSGS_PER_TICK` messages from it,
  oldest first. The queue holds at most :data:`RX_QUEUE_MAX` messages (a burst of a ground
  station connecting is smoothed over a few ticks); a message that finds it full is dropped
  and counted (``ChannelStats.rx_dropped``; SYS_STATUS.drop_rate_comm).
- **output**: each channel has a byte budget (:class:`TxBudget`: a token bucket of
  :data:`TX_RATE_BYTES_S` with :data:`TX_BURST_BYTES` of depth, in the HAL's clock) and every
  message a priority (:func:`priority_of`): 0 HEARTBEAT, acknowledgements, STATUSTEXT; 1
  position and attitude; 2 the rest. A message of priority p is sent only if the bucket keeps
  :data:`TX_RESERVE_BYTES` [p] for the priorities above it, so when a link's output is over
  budget the rest goes first, then position and attitude, and HEARTBEAT is never dropped.
  Dropped messages are not encoded; they are counted per priority (``tx_dropped``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.mavlink.signing import INVALID_SIGNATURE, UNSIGNED_HANDLED, Signing, SigningCodec

MAV = mavlink
GCS_TIMEOUT_US = 5_000_000  # a channel not heard from for this long no longer counts as having a GCS

# -- the input budget, per channel and per service call (one call per 2.5 ms main-loop tick) --------------
RX_BYTES_PER_TICK = 1024  # bytes read from the HAL per tick (410 kB/s per link at 400 Hz); the rest waits there
RX_MSGS_PER_TICK = 8  # messages dispatched per tick (3,200 msg/s per link at 400 Hz); the others stay queued
RX_QUEUE_MAX = 128  # messages parsed and waiting for dispatch (16 ticks, 40 ms); one more is dropped and counted

# -- the output budget, per channel (a token bucket in bytes, in the HAL's clock) ------------------------------
PRIO_CRITICAL = 0  # HEARTBEAT, COMMAND_ACK, MISSION_ACK, STATUSTEXT, MISSION_ITEM_REACHED: acks and one-off events
PRIO_NAV = 1  # position and attitude: ATTITUDE(_QUATERNION), GLOBAL_POSITION_INT, LOCAL_POSITION_NED, home, origin
PRIO_OTHER = 2  # everything else: other streams, parameter and mission replies, TIMESYNC, counters
PRIORITIES = (PRIO_CRITICAL, PRIO_NAV, PRIO_OTHER)
PRIORITY_NAMES = ("critical", "position_attitude", "other")
TX_RATE_BYTES_S = 65_536  # bytes/s a link may carry (512 kbit/s: a fast telemetry radio, a serial at 921600 baud)
TX_BURST_BYTES = 4096  # bytes the bucket holds: a tick where every stream falls due at once goes out whole
# Bytes of the bucket a message of each priority must leave for the priorities above it: priority 2 sends
# only while 1536 bytes would remain, priority 1 while 512 would, priority 0 down to empty; HEARTBEAT always.
TX_RESERVE_BYTES = (0, 512, 1536)
MAVLINK2_OVERHEAD = 12  # bytes: the MAVLink 2 header (10) and CRC (2) around the payload
SIGNATURE_BYTES = 13  # bytes: link id, timestamp, signature


def _ids(*names: str) -> frozenset[int]:
    return frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{n}") for n in names)


_CRITICAL_IDS = _ids("HEARTBEAT", "COMMAND_ACK", "MISSION_ACK", "STATUSTEXT", "MISSION_ITEM_REACHED")
_NAV_IDS = _ids("ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "HOME_POSITION",
                "GPS_GLOBAL_ORIGIN")
_HEARTBEAT_ID = mavlink.MAVLINK_MSG_ID_HEARTBEAT


def priority_of(msg_id: int) -> int:
    """The output priority of a message id: :data:`PRIO_CRITICAL`, :data:`PRIO_NAV` or :data:`PRIO_OTHER`."""
    if msg_id in _CRITICAL_IDS:
        return PRIO_CRITICAL
    if msg_id in _NAV_IDS:
        return PRIO_NAV
    return PRIO_OTHER


_MAX_FRAME: dict[type, int] = {}


def max_frame_bytes(msg: mavlink.MAVLink_message) -> int:
    """The most bytes ``msg`` takes on the wire unsigned (MAVLink 2 trims trailing zero bytes, so often fewer)."""
    cls = type(msg)
    n = _MAX_FRAME.get(cls)
    if n is None:
        unpacker = getattr(cls, "unpacker", None)
        n = MAVLINK2_OVERHEAD + (unpacker.size if unpacker is not None else 255)
        _MAX_FRAME[cls] = n
    return n


@dataclass(slots=True)
class TxBudget:
    """A channel's output budget: a token bucket of ``rate_bytes_s`` bytes/s holding at most ``burst_bytes``.

    ``refill(now_us)`` adds what the HAL clock's advance allows; ``allows(priority, nbytes)``
    says whether a message of ``nbytes`` (bytes) may go, leaving :data:`TX_RESERVE_BYTES`
    [priority] for the priorities above; ``charge(nbytes)`` takes what was sent.
    """

    rate_bytes_s: float = TX_RATE_BYTES_S
    burst_bytes: float = TX_BURST_BYTES
    reserve_bytes: tuple[int, int, int] = TX_RESERVE_BYTES
    tokens: float = TX_BURST_BYTES
    last_us: int | None = None

    def refill(self, now_us: int) -> None:
        last = self.last_us
        self.last_us = now_us
        if last is None or now_us <= last:
            return
        self.tokens = min(self.burst_bytes, self.tokens + (now_us - last) * self.rate_bytes_s * 1e-6)

    def allows(self, priority: int, nbytes: int) -> bool:
        return self.tokens - nbytes >= self.reserve_bytes[priority]

    def charge(self, nbytes: int) -> None:
        self.tokens -= nbytes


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
    """Counters of one channel (messages unless said): in and out, parse errors, handler errors, not for us,
    and what the load budgets did (see the module docstring)."""

    rx_msgs: int = 0
    tx_msgs: int = 0
    rx_bad: int = 0
    handler_errors: int = 0
    not_for_us: int = 0
    last_error: str = ""
    rx_dropped: int = 0  # parsed, but the receive queue was full: never handled
    rx_deferred: int = 0  # left in the queue at the end of a tick by RX_MSGS_PER_TICK (counted each tick)
    rx_byte_limited: int = 0  # ticks on which RX_BYTES_PER_TICK bytes were read (more may have waited)
    rx_queue_peak: int = 0  # the most messages the receive queue held
    tx_sent: list[int] = field(default_factory=lambda: [0, 0, 0])  # sent, per priority
    tx_dropped: list[int] = field(default_factory=lambda: [0, 0, 0])  # refused by the output budget, per priority
    tx_dropped_types: dict[str, int] = field(default_factory=dict)  # refused by the output budget, per type


class Channel:
    """One MAVLink channel over one HAL byte link: an encoder and a parser."""

    def __init__(self, index: int, write: Callable[[int, bytes], None], sysid: int, compid: int,
                 now_us: Callable[[], int] | None = None) -> None:
        self.index = index
        self._sink = _Sink(write, index)
        self.mav = SigningCodec(self._sink, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True  # bad bytes become MAVLink_bad_data, not exceptions
        self.signing: Signing | None = None  # set while signing is on (Signing.configure)
        self.stats = ChannelStats()
        self.last_heard_us: int | None = None  # last valid message from a ground station
        self.peer: tuple[int, int] | None = None  # (sysid, compid) of the last sender
        self.rx_queue: deque[mavlink.MAVLink_message] = deque()  # parsed, waiting for dispatch
        # The output budget (None: unlimited); it needs the HAL clock, so a channel without one has none.
        self._now_us = now_us
        self.budget: TxBudget | None = TxBudget() if now_us is not None else None

    def send(self, msg: mavlink.MAVLink_message) -> bool:
        """Encode and queue one message on this channel (signed while signing is on); False when the
        output budget refused it (counted in ``stats.tx_dropped`` by priority, not encoded)."""
        msg_id = msg.get_msgId()
        prio = priority_of(msg_id)
        stats = self.stats
        budget = self.budget
        signing = self.signing
        if budget is not None and self._now_us is not None:
            budget.refill(self._now_us())
            size = max_frame_bytes(msg) + (SIGNATURE_BYTES if signing is not None else 0)
            if msg_id != _HEARTBEAT_ID and not budget.allows(prio, size):
                stats.tx_dropped[prio] += 1
                name = msg.get_type()
                stats.tx_dropped_types[name] = stats.tx_dropped_types.get(name, 0) + 1
                return False
        if signing is not None:
            signing.stamp(self.mav.signing)
        before = self._sink.bytes_out
        self.mav.send(msg)
        if budget is not None:
            budget.charge(self._sink.bytes_out - before)
        stats.tx_msgs += 1
        stats.tx_sent[prio] += 1
        return True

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
        self.channels = [Channel(k, write, sysid, compid, now_us) for k in range(n_channels)]
        # The input budget (see the module docstring); a test or a fuzzer may change it on the instance.
        self.rx_bytes_per_tick = RX_BYTES_PER_TICK
        self.rx_msgs_per_tick = RX_MSGS_PER_TICK
        self.rx_queue_max = RX_QUEUE_MAX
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
        """One tick of input on ``channels`` (default: every channel): read at most ``rx_bytes_per_tick``
        bytes of each from the HAL, parse them into its receive queue (a message finding the queue
        full is dropped and counted), dispatch at most ``rx_msgs_per_tick`` from the queue, oldest
        first. Returns the messages handled."""
        handled = 0
        read = self._read
        for ch in self.channels if channels is None else channels:
            data = read(ch.index, self.rx_bytes_per_tick)
            if data:
                if len(data) >= self.rx_bytes_per_tick:
                    ch.stats.rx_byte_limited += 1
                self._receive(ch, data)
            if ch.rx_queue:
                handled += self._dispatch_queued(ch)
        return handled

    def _receive(self, ch: Channel, data: bytes) -> None:
        """Parse ``data`` into ``ch``'s receive queue; bad frames are counted here and go no further."""
        try:
            msgs = ch.mav.parse_buffer(data) or []
        except Exception as err:  # the parser must never take the vehicle down
            ch.stats.rx_bad += 1
            ch.stats.last_error = f"parse: {type(err).__name__}"
            return
        queue = ch.rx_queue
        limit = self.rx_queue_max
        stats = ch.stats
        for msg in msgs:
            mtype = msg.get_type()
            if mtype == "BAD_DATA" or mtype == "UNKNOWN":
                self.dispatch(ch, msg)  # counted as bad (or by signing); costs nothing more
            elif len(queue) >= limit:
                stats.rx_dropped += 1
            else:
                queue.append(msg)
        if len(queue) > stats.rx_queue_peak:
            stats.rx_queue_peak = len(queue)

    def _dispatch_queued(self, ch: Channel) -> int:
        queue = ch.rx_queue
        handled = 0
        for _ in range(min(self.rx_msgs_per_tick, len(queue))):
            if self.dispatch(ch, queue.popleft()):
                handled += 1
        if queue:
            ch.stats.rx_deferred += len(queue)
        return handled

    def load_counters(self) -> dict[str, object]:
        """What the load budgets did on every channel since boot (messages), for reports and tests:
        ``{"rx_dropped": [...per channel], "tx_sent": [per priority, summed over channels], "tx_dropped": [...],
        "channels": [{per-channel counters}]}``."""
        per = []
        for ch in self.channels:
            st = ch.stats
            per.append({"channel": ch.index, "rx_msgs": st.rx_msgs, "rx_dropped": st.rx_dropped,
                        "rx_deferred": st.rx_deferred, "rx_byte_limited": st.rx_byte_limited,
                        "rx_queue_peak": st.rx_queue_peak, "rx_bad": st.rx_bad, "tx_msgs": st.tx_msgs,
                        "tx_sent": list(st.tx_sent), "tx_dropped": list(st.tx_dropped),
                        "tx_dropped_types": dict(st.tx_dropped_types)})
        return {"rx_dropped": [c["rx_dropped"] for c in per],
                "tx_sent": [sum(c["tx_sent"][p] for c in per) for p in PRIORITIES],
                "tx_dropped": [sum(c["tx_dropped"][p] for c in per) for p in PRIORITIES],
                "channels": per}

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
