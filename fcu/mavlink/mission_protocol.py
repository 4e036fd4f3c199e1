"""The MAVLink mission protocol, vehicle side: upload, download, clear and set-current.

Upload (ground station → vehicle)::

    GCS  MISSION_COUNT n  ─►                      (n > capacity: ACK NO_SPACE; n = 0: clear, ACK ACCEPTED)
         ◄─ MISSION_REQUEST_INT 0
    GCS  MISSION_ITEM_INT 0  ─►                   checked on arrival; a bad item: ACK <its code>, STATUSTEXT
         ◄─ MISSION_REQUEST_INT 1                 (sent in the same handler, the same tick)
         ...
    GCS  MISSION_ITEM_INT n-1  ─►                 check_mission, store.replace, ACK ACCEPTED, on_changed()

Items are staged; the stored mission changes only when the last item has arrived and the
whole mission has passed :func:`~fcu.mission.validate.check_mission`, so a refused, cancelled
or timed-out upload leaves it exactly as it was. A legacy MISSION_ITEM (float degrees) is
accepted in place of MISSION_ITEM_INT; from then on the vehicle requests with the legacy
MISSION_REQUEST, as that ground station evidently speaks it, and back with MISSION_REQUEST_INT
when a MISSION_ITEM_INT comes. An item for another seq than the one requested is not
stored; the vehicle requests the expected one again at once (a duplicate of the previous item
means the GCS missed the request). With no item for :data:`UPLOAD_RETRY_US` the request is
repeated; with no progress for :data:`UPLOAD_GIVE_UP_US` the upload is given up
(ACK OPERATION_CANCELLED, STATUSTEXT). A MISSION_ACK with an error from the uploading GCS
cancels it.

One upload at a time per mission type: the upload belongs to the (channel, sysid, compid)
that sent its MISSION_COUNT. A new MISSION_COUNT from that GCS restarts the upload; a
MISSION_COUNT or a MISSION_CLEAR_ALL of that type (or of ALL) from any other GCS is refused
with MAV_MISSION_DENIED while it lasts (it lasts at most :data:`UPLOAD_GIVE_UP_US` after the
owner falls silent), so that two ground stations cannot interleave their missions.

Download (vehicle → ground station) keeps no state: MISSION_REQUEST_LIST is answered with
MISSION_COUNT, each MISSION_REQUEST_INT with MISSION_ITEM_INT and each MISSION_REQUEST with a
legacy MISSION_ITEM, so several ground stations can download at once; their final
MISSION_ACK needs no answer. Item 0 goes out as the vehicle's real home (``home_item()``),
or the stored item 0 while there is none.

Mission types MISSION and, once a fence store is attached (:meth:`MissionProtocol.attach_fence`,
as the vehicle does), FENCE are stored, each in its own store, with its own upload in progress
(as ArduPilot's MissionItemProtocol has one per type: a fence upload neither disturbs nor waits
for a mission upload), its own checks and its own capacity. A fence has no home item: its item 0
is a fence item and goes out as stored; its items are checked by
:func:`~fcu.mission.fence.check_fence_item` as they arrive and the whole fence by
:func:`~fcu.mission.fence.check_fence` before it replaces the old one, all or nothing as a
mission. A fence may be uploaded or cleared while armed, as ArduPilot allows: the failsafe flies
the new one from its next update. RALLY (and FENCE without a store) downloads report 0 items;
their uploads are refused with MAV_MISSION_UNSUPPORTED, except an empty one (already true:
ACCEPTED). MISSION_CLEAR_ALL with MAV_MISSION_TYPE_ALL clears the mission and the fence.
Every reply echoes the request's mission_type and is addressed to the requesting channel's
peer. MISSION_WRITE_PARTIAL_LIST is refused with MAV_MISSION_UNSUPPORTED.

Legacy conversion: x / y of a global frame are degrees in MISSION_ITEM and degrees × 1e7 in
MISSION_ITEM_INT (rounded to the nearest integer); in other frames they are the plain number
(MANIP_REACH's elbow in frame MISSION) and are rounded to an integer. An x or y the command
does not use and that has no integer form (NaN, 1e30) is stored as 0.

Every handler is total: fields of the wrong type, NaN, inf, out-of-range seq or counts are
answered with the MAVLink result that fits, or ignored and counted, never raised.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from fcu.mavlink.link import MAV, Channel, GcsLink
from fcu.mission.fence import check_fence, check_fence_item
from fcu.mission.items import DEG_E7, FRAME_GLOBAL_TERRAIN_ALT, GLOBAL_FRAMES, MissionItem
from fcu.mission.store import MissionStore
from fcu.mission.validate import (
    ACCEPTED,
    INT32_MAX,
    INT32_MIN,
    INVALID_PARAM,
    check_item,
    check_mission,
    uses_x,
    uses_y,
)

UPLOAD_RETRY_US = 250_000  # no item for this long after a request: request it again, µs
UPLOAD_GIVE_UP_US = 5_000_000  # no progress for this long: the upload is cancelled, µs
UPLOAD_REACK_US = 5_000_000  # after an upload, the last item repeated (our ACK lost) is ACKed again for this long, µs
STATUSTEXT_MAX_CHARS = 50  # STATUSTEXT's text field

MISSION_TYPE_MISSION = MAV.MAV_MISSION_TYPE_MISSION  # 0, stored
MISSION_TYPE_FENCE = MAV.MAV_MISSION_TYPE_FENCE  # 1, stored once a fence store is attached
MISSION_TYPE_RALLY = MAV.MAV_MISSION_TYPE_RALLY  # 2
MISSION_TYPE_ALL = MAV.MAV_MISSION_TYPE_ALL  # 255 (clear only)
KNOWN_TYPES = frozenset({MISSION_TYPE_MISSION, MISSION_TYPE_FENCE, MISSION_TYPE_RALLY})

SEV_ERROR = MAV.MAV_SEVERITY_ERROR
SEV_WARNING = MAV.MAV_SEVERITY_WARNING
SEV_INFO = MAV.MAV_SEVERITY_INFO

_TYPE_NAMES = {MISSION_TYPE_MISSION: "Mission", MISSION_TYPE_FENCE: "Fence", MISSION_TYPE_RALLY: "Rally"}


def _int_field(msg: object, name: str, default: int | None = None) -> int | None:
    """An integer field of ``msg``, or None when it is missing or not an integer."""
    value = getattr(msg, name, default)
    if isinstance(value, bool) or not isinstance(value, int):
        return None
    return value


def _float_field(msg: object, name: str) -> float | None:
    """A real-number field of ``msg`` as a float (NaN and inf kept), or None when it is not a number."""
    value = getattr(msg, name, None)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        return float(value)
    except OverflowError:
        return None


def _global(frame: int) -> bool:
    return frame in GLOBAL_FRAMES or frame == FRAME_GLOBAL_TERRAIN_ALT


def legacy_to_int_xy(value: float, frame: int) -> int | None:
    """x or y of a legacy MISSION_ITEM as MISSION_ITEM_INT carries it: degrees → degrees × 1e7
    (rounded to nearest) in global frames, the number rounded otherwise; None when it has no int32 form."""
    scaled = value * DEG_E7 if _global(frame) else value
    if not INT32_MIN <= scaled <= INT32_MAX:  # NaN, inf and products that overflowed fail this too
        return None
    return round(scaled)


def int_to_legacy_xy(value: int, frame: int) -> float:
    """x or y of a stored item as a legacy MISSION_ITEM carries it (degrees in global frames)."""
    return value / DEG_E7 if _global(frame) else float(value)


_ITEM_INTS = ("seq", "frame", "command", "autocontinue")
_ITEM_FLOATS = ("param1", "param2", "param3", "param4", "z")


@dataclass(frozen=True, slots=True)
class ItemRules:
    """How the items of one mission type are checked: each on arrival (``check_item``), all before they
    are stored (``check_all``); which x / y mean something (``uses_x``, ``uses_y``); whether item 0 is
    home (its x / y not looked at)."""

    check_item: Callable[[MissionItem], tuple[int, str]]
    check_all: Callable[[Sequence[MissionItem]], tuple[int, str, int]]
    uses_x: Callable[[MissionItem], bool]
    uses_y: Callable[[MissionItem], bool]
    has_home: bool


MISSION_RULES = ItemRules(check_item, check_mission, uses_x, uses_y, has_home=True)
FENCE_RULES = ItemRules(check_fence_item, check_fence, lambda item: True, lambda item: True, has_home=False)


def item_from_message(msg: object, rules: ItemRules = MISSION_RULES) -> tuple[MissionItem | None, int, str]:
    """A received MISSION_ITEM_INT or MISSION_ITEM as an item checked by ``rules`` (the mission's by default).

    Returns (item, ACCEPTED, "") or (None, MAV_MISSION_RESULT, reason). Never raises.
    """
    ints = [_int_field(msg, name) for name in _ITEM_INTS]
    floats = [_float_field(msg, name) for name in _ITEM_FLOATS]
    seq, frame, command, auto = ints
    if seq is None or frame is None or command is None or auto is None or None in floats:
        return None, MAV.MAV_MISSION_ERROR, "item fields not numbers"
    p1, p2, p3, p4, z = (f for f in floats if f is not None)
    legacy = getattr(msg, "get_type", lambda: "")() == "MISSION_ITEM"
    if not legacy:
        x, y = _int_field(msg, "x"), _int_field(msg, "y")
        if x is None or y is None:
            return None, MAV.MAV_MISSION_ERROR, "item x/y not integers"
        item = MissionItem(seq, frame, command, p1, p2, p3, p4, x, y, z, auto)
        result, why = rules.check_item(item)
        return (item if result == ACCEPTED else None), result, why
    xf, yf = _float_field(msg, "x"), _float_field(msg, "y")
    x = None if xf is None else legacy_to_int_xy(xf, frame)
    y = None if yf is None else legacy_to_int_xy(yf, frame)
    item = MissionItem(seq, frame, command, p1, p2, p3, p4, 0 if x is None else x, 0 if y is None else y, z, auto)
    result, why = rules.check_item(item)
    late = (ACCEPTED, INVALID_PARAM["x"], INVALID_PARAM["y"], INVALID_PARAM["z"])
    if result not in late:  # the command, frame or param1..4 is wrong: that comes first
        return None, result, why
    if seq != 0 or not rules.has_home:  # home's x / y are not looked at (the vehicle reports its own)
        place = _global(frame)
        if x is None and rules.uses_x(item):
            what = "latitude" if place else "param5/x"
            return None, INVALID_PARAM["x"], f"{what} {xf:g} has no int form" if xf is not None else "x not a number"
        if y is None and rules.uses_y(item):
            what = "longitude" if place else "param6/y"
            return None, INVALID_PARAM["y"], f"{what} {yf:g} has no int form" if yf is not None else "y not a number"
    return (item if result == ACCEPTED else None), result, why


@dataclass(slots=True)
class _Upload:
    """An upload in progress: who owns it, how far it is, and its timers (µs, injected clock)."""

    channel: Channel
    peer: tuple[int, int]
    count: int
    last_progress_us: int  # last accepted item (or the start)
    last_request_us: int
    items: list[MissionItem] = field(default_factory=list)
    use_int: bool = True  # request with MISSION_REQUEST_INT (else the legacy MISSION_REQUEST)
    mission_type: int = MISSION_TYPE_MISSION

    @property
    def expected(self) -> int:
        return len(self.items)


@dataclass(slots=True)
class _Finished:
    """The last completed upload, to answer a repeated last item (our ACK was lost)."""

    channel: Channel
    peer: tuple[int, int]
    count: int
    at_us: int


@dataclass(slots=True)
class MissionProtocolStats:
    """Counters for telemetry and tests."""

    uploads_accepted: int = 0
    uploads_refused: int = 0  # a bad item, a failed whole-mission check or save, no space, denied
    uploads_timed_out: int = 0
    uploads_cancelled: int = 0  # by the GCS (error ACK, clear, or restart)
    rerequests: int = 0  # requests repeated (time-out, duplicate or unexpected item)
    items_ignored: int = 0  # items outside an upload, from another GCS, or malformed
    items_sent: int = 0  # download replies


@dataclass(slots=True)
class _Book:
    """One stored mission type: its store, its rules, what to call when it changed, its name for messages."""

    store: MissionStore
    rules: ItemRules
    on_changed: Callable[[], None]
    name: str


class MissionProtocol:
    """The mission protocol services of the vehicle (see the module docstring).

    store: the mission store. now_us: the injected clock, µs. statustext(severity, text):
    queues a STATUSTEXT (MAV_SEVERITY). home_item(): the vehicle's home as item 0, or None
    when it has none. on_changed(): called after the stored mission changed (upload, clear).
    set_current(seq) -> bool: MISSION_SET_CURRENT, owned by the mission runner; False = refused.
    The fence store comes in with :meth:`attach_fence`; until then FENCE has 0 items.
    """

    def __init__(self, store: MissionStore, now_us: Callable[[], int], statustext: Callable[[int, str], None],
                 home_item: Callable[[], MissionItem | None], on_changed: Callable[[], None],
                 set_current: Callable[[int], bool]) -> None:
        self._store = store
        self._now_us = now_us
        self._statustext = statustext
        self._home_item = home_item
        self._on_changed = on_changed
        self._set_current = set_current
        self._books: dict[int, _Book] = {MISSION_TYPE_MISSION: _Book(store, MISSION_RULES, on_changed, "Mission")}
        self._uploads: dict[int, _Upload] = {}  # per mission type
        self._finished: dict[int, _Finished] = {}  # per mission type
        self.stats = MissionProtocolStats()

    def attach_fence(self, store: MissionStore, on_changed: Callable[[], None] = lambda: None) -> None:
        """Store MAV_MISSION_TYPE_FENCE in ``store`` (:func:`fcu.mission.fence.fence_store`), checked by the
        fence's rules; ``on_changed()`` is called after it changed (upload, clear)."""
        self._books[MISSION_TYPE_FENCE] = _Book(store, FENCE_RULES, on_changed, "Fence")

    @property
    def uploading(self) -> bool:
        """An upload (of any mission type) is in progress."""
        return bool(self._uploads)

    def register(self, link: GcsLink) -> None:
        """Install the protocol's handlers in ``link``'s table."""
        for mtype, handler in (
                ("MISSION_COUNT", self._on_count),
                ("MISSION_ITEM_INT", self._on_item),
                ("MISSION_ITEM", self._on_item),
                ("MISSION_REQUEST_LIST", self._on_request_list),
                ("MISSION_REQUEST_INT", self._on_request),
                ("MISSION_REQUEST", self._on_request),
                ("MISSION_ACK", self._on_ack),
                ("MISSION_CLEAR_ALL", self._on_clear_all),
                ("MISSION_SET_CURRENT", self._on_set_current),
                ("MISSION_WRITE_PARTIAL_LIST", self._on_write_partial)):
            link.register(mtype, handler)

    def update(self) -> None:
        """Time-outs of the uploads in progress; call every main-loop tick."""
        for mtype, up in list(self._uploads.items()):
            self._update_upload(mtype, up)

    def _update_upload(self, mtype: int, up: _Upload) -> None:
        now = self._now_us()
        if now < up.last_request_us or now < up.last_progress_us:  # the clock went back: restart the timers
            up.last_request_us = up.last_progress_us = now
        if now - up.last_progress_us >= UPLOAD_GIVE_UP_US:
            del self._uploads[mtype]
            self.stats.uploads_timed_out += 1
            self._ack(up.channel, up.peer, MAV.MAV_MISSION_OPERATION_CANCELLED, mtype)
            self._say(SEV_WARNING, f"{self._books[mtype].name} upload timed out at item {up.expected}")
        elif now - up.last_request_us >= UPLOAD_RETRY_US:
            self.stats.rerequests += 1
            self._request(up)

    # -- sending -------------------------------------------------------------------------

    def _say(self, severity: int, text: str) -> None:
        self._statustext(severity, text[:STATUSTEXT_MAX_CHARS])

    @staticmethod
    def _peer(ch: Channel) -> tuple[int, int]:
        return ch.peer if ch.peer is not None else (0, 0)

    @staticmethod
    def _ack(ch: Channel, peer: tuple[int, int], result: int, mission_type: int) -> None:
        ch.send(ch.mav.mission_ack_encode(peer[0], peer[1], result, mission_type))

    def _request(self, up: _Upload) -> None:
        mav = up.channel.mav
        encode = mav.mission_request_int_encode if up.use_int else mav.mission_request_encode
        up.channel.send(encode(up.peer[0], up.peer[1], up.expected, up.mission_type))
        up.last_request_us = self._now_us()

    def _owns(self, up: _Upload | None, ch: Channel) -> bool:
        return up is not None and up.channel is ch and up.peer == self._peer(ch)

    def _mission_type(self, ch: Channel, msg: object) -> int | None:
        """The message's mission_type, or None (after an ACK UNSUPPORTED) when it is not an integer."""
        mtype = _int_field(msg, "mission_type", MISSION_TYPE_MISSION)
        if mtype is None or not 0 <= mtype <= 255:
            self._ack(ch, self._peer(ch), MAV.MAV_MISSION_UNSUPPORTED, MISSION_TYPE_MISSION)
            return None
        return mtype

    def _empty_type(self, mtype: int) -> bool:
        """A known mission type that this vehicle does not store: it always has 0 items."""
        return mtype in KNOWN_TYPES and mtype not in self._books

    # -- upload --------------------------------------------------------------------------

    def _on_count(self, ch: Channel, msg: object) -> None:
        peer = self._peer(ch)
        mtype = self._mission_type(ch, msg)
        if mtype is None:
            return
        count = _int_field(msg, "count")
        book = self._books.get(mtype)
        if book is None:
            if self._empty_type(mtype) and count == 0:
                self._ack(ch, peer, ACCEPTED, mtype)  # nothing stored, nothing to clear
                return
            self._ack(ch, peer, MAV.MAV_MISSION_UNSUPPORTED, mtype)
            self._say(SEV_WARNING, f"{_TYPE_NAMES.get(mtype, f'Mission type {mtype}')} upload unsupported")
            return
        up = self._uploads.get(mtype)
        if up is not None and not self._owns(up, ch):
            self.stats.uploads_refused += 1
            self._ack(ch, peer, MAV.MAV_MISSION_DENIED, mtype)
            self._say(SEV_WARNING, f"{book.name} upload denied: another GCS uploading")
            return
        if up is not None:  # the same GCS starts again
            self.stats.uploads_cancelled += 1
            del self._uploads[mtype]
        if count is None or count < 0:
            self.stats.uploads_refused += 1
            self._ack(ch, peer, MAV.MAV_MISSION_INVALID, mtype)
            return
        if count > book.store.capacity:
            self.stats.uploads_refused += 1
            self._ack(ch, peer, MAV.MAV_MISSION_NO_SPACE, mtype)
            self._say(SEV_WARNING, f"{book.name} of {count} items > capacity {book.store.capacity}")
            return
        if count == 0:
            self._clear(ch, peer, mtype, (mtype,))
            return
        now = self._now_us()
        self._finished.pop(mtype, None)
        up = self._uploads[mtype] = _Upload(ch, peer, count, last_progress_us=now, last_request_us=now,
                                            mission_type=mtype)
        self._request(up)

    def _on_item(self, ch: Channel, msg: object) -> None:
        seq = _int_field(msg, "seq")
        mtype = _int_field(msg, "mission_type", MISSION_TYPE_MISSION)
        up = self._uploads.get(mtype) if mtype is not None else None
        if up is None or not self._owns(up, ch):
            # Outside an upload of its type, from another GCS, or of another type than the upload's.
            self.stats.items_ignored += 1
            done = self._finished.get(mtype) if mtype is not None else None
            if (up is None and done is not None and done.channel is ch and done.peer == self._peer(ch)
                    and seq == done.count - 1 and self._now_us() - done.at_us <= UPLOAD_REACK_US):
                self._ack(ch, done.peer, ACCEPTED, mtype)
            return
        up.use_int = getattr(msg, "get_type", lambda: "")() != "MISSION_ITEM"
        if seq != up.expected:
            # A duplicate of the previous item (the GCS missed our request) or one out of order:
            # not stored; ask for the expected one again now rather than after the time-out.
            self.stats.items_ignored += 1
            self.stats.rerequests += 1
            self._request(up)
            return
        book = self._books[mtype]
        item, result, why = item_from_message(msg, book.rules)
        if item is None:
            del self._uploads[mtype]
            self.stats.uploads_refused += 1
            self._ack(ch, up.peer, result, mtype)
            self._say(SEV_WARNING, f"Item {up.expected}: {why}")
            return
        up.items.append(item)
        up.last_progress_us = self._now_us()
        if up.expected < up.count:
            self._request(up)
        else:
            self._complete(up)

    def _complete(self, up: _Upload) -> None:
        mtype = up.mission_type
        book = self._books[mtype]
        del self._uploads[mtype]
        result, why, seq = book.rules.check_all(up.items)
        if result != ACCEPTED:
            self.stats.uploads_refused += 1
            self._ack(up.channel, up.peer, result, mtype)
            self._say(SEV_WARNING, f"Item {seq}: {why}")
            return
        try:
            book.store.replace(up.items)
        except (OSError, ValueError) as err:  # storage failed: the old mission is still in place
            self.stats.uploads_refused += 1
            self._ack(up.channel, up.peer, MAV.MAV_MISSION_ERROR, mtype)
            self._say(SEV_ERROR, f"{book.name} save failed: {type(err).__name__}")
            return
        self.stats.uploads_accepted += 1
        self._finished[mtype] = _Finished(up.channel, up.peer, up.count, self._now_us())
        self._ack(up.channel, up.peer, ACCEPTED, mtype)
        book.on_changed()

    def _on_ack(self, ch: Channel, msg: object) -> None:
        # The end of a download needs nothing; an error from the uploading GCS ends its upload.
        result = _int_field(msg, "type")
        mtype = _int_field(msg, "mission_type", MISSION_TYPE_MISSION)
        up = self._uploads.get(mtype) if mtype is not None else None
        if self._owns(up, ch) and result != ACCEPTED:
            del self._uploads[mtype]
            self.stats.uploads_cancelled += 1
            self._say(SEV_INFO, f"{self._books[mtype].name} upload cancelled by GCS")

    def _on_write_partial(self, ch: Channel, msg: object) -> None:
        mtype = self._mission_type(ch, msg)
        if mtype is None:
            return
        self._ack(ch, self._peer(ch), MAV.MAV_MISSION_UNSUPPORTED, mtype)
        self._say(SEV_WARNING, "Partial mission write unsupported; send all")

    # -- clear, set current ----------------------------------------------------------------

    def _on_clear_all(self, ch: Channel, msg: object) -> None:
        peer = self._peer(ch)
        mtype = self._mission_type(ch, msg)
        if mtype is None:
            return
        if self._empty_type(mtype):
            self._ack(ch, peer, ACCEPTED, mtype)
            return
        if mtype not in self._books and mtype != MISSION_TYPE_ALL:
            self._ack(ch, peer, MAV.MAV_MISSION_UNSUPPORTED, mtype)
            return
        types = tuple(self._books) if mtype == MISSION_TYPE_ALL else (mtype,)
        for t in types:
            up = self._uploads.get(t)
            if up is not None and not self._owns(up, ch):
                self._ack(ch, peer, MAV.MAV_MISSION_DENIED, mtype)
                self._say(SEV_WARNING, f"{self._books[t].name} clear denied: another GCS uploading")
                return
        for t in types:
            if self._uploads.pop(t, None) is not None:
                self.stats.uploads_cancelled += 1
        self._clear(ch, peer, mtype, types)

    def _clear(self, ch: Channel, peer: tuple[int, int], mtype: int, types: tuple[int, ...]) -> None:
        """Clear the stores of ``types`` (in order) and ACK with ``mtype``; a failed write ends it there."""
        for t in types:
            book = self._books[t]
            try:
                book.store.clear()
            except OSError as err:
                self._ack(ch, peer, MAV.MAV_MISSION_ERROR, mtype)
                self._say(SEV_ERROR, f"{book.name} clear failed: {type(err).__name__}")
                return
            self._finished.pop(t, None)
        self._ack(ch, peer, ACCEPTED, mtype)
        for t in types:
            self._books[t].on_changed()

    def _on_set_current(self, ch: Channel, msg: object) -> None:
        seq = _int_field(msg, "seq")
        if seq is None or seq < 0 or not self._set_current(seq):
            self._say(SEV_WARNING, f"Mission set current {seq} refused")

    # -- download ----------------------------------------------------------------------------

    def _on_request_list(self, ch: Channel, msg: object) -> None:
        peer = self._peer(ch)
        mtype = self._mission_type(ch, msg)
        if mtype is None:
            return
        book = self._books.get(mtype)
        if book is not None:
            count = book.store.count
        elif self._empty_type(mtype):
            count = 0
        else:
            self._ack(ch, peer, MAV.MAV_MISSION_UNSUPPORTED, mtype)
            return
        ch.send(ch.mav.mission_count_encode(peer[0], peer[1], count, mtype))

    def _on_request(self, ch: Channel, msg: object) -> None:
        peer = self._peer(ch)
        mtype = self._mission_type(ch, msg)
        if mtype is None:
            return
        book = self._books.get(mtype)
        if book is None and not self._empty_type(mtype):
            self._ack(ch, peer, MAV.MAV_MISSION_UNSUPPORTED, mtype)
            return
        seq = _int_field(msg, "seq")
        items = book.store.items if book is not None else ()
        if seq is None or not 0 <= seq < len(items):
            self._ack(ch, peer, MAV.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        item = items[seq]
        if seq == 0 and book is not None and book.rules.has_home:
            home = self._home_item()
            if home is not None:
                item = home.with_seq(0)
        self.stats.items_sent += 1
        if getattr(msg, "get_type", lambda: "")() == "MISSION_REQUEST":
            ch.send(ch.mav.mission_item_encode(
                peer[0], peer[1], item.seq, item.frame, item.command, 0, item.autocontinue, item.param1,
                item.param2, item.param3, item.param4, int_to_legacy_xy(item.x, item.frame),
                int_to_legacy_xy(item.y, item.frame), item.z, mtype))
        else:
            ch.send(ch.mav.mission_item_int_encode(
                peer[0], peer[1], item.seq, item.frame, item.command, 0, item.autocontinue, item.param1,
                item.param2, item.param3, item.param4, item.x, item.y, item.z, mtype))
