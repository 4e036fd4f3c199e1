"""The stored mission: home (item 0) and the items after it, persisted through the HAL's storage.

The mission is replaced whole or not at all (:meth:`MissionStore.replace`): the new blob is
built and written (the HAL's ``storage_write`` is atomic) before the items in memory change,
so a failed write leaves both the old file and the old mission. :attr:`MissionStore.version`
counts changes, so that the mission runner notices a new mission without comparing items.
The stored fence (MAVLink mission type FENCE) is a store of the same kind under another name,
with the fence's checks (:func:`fcu.mission.fence.fence_store`).

Blob format (little-endian), version :data:`FORMAT_VERSION`::

    header  magic b"QAMS" | u16 format version | u16 item count | u32 CRC-32 of the records
    record  u16 seq | u8 frame | u16 command | u8 autocontinue | f64 param1..param4 | i32 x | i32 y | f64 z

Parameters are kept as doubles, so any float a caller stores (a float32 from MAVLink, a NaN
with its payload) comes back bit for bit. A blob that fails any check (size, magic, version,
count, CRC, item checks) loads as an empty mission and a reason (:attr:`MissionStore.fault`, on
which the vehicle refuses to arm until a mission is uploaded or cleared); it is left in storage as
it is, for a look afterwards, until the next mission overwrites it. Every header field is checked
(magic, version, the count against the length) and the CRC-32 covers the records, so any change of
a single byte anywhere in the blob is refused (tests/sitl/test_storage_kill.py flips every bit).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Sequence
from typing import Protocol

from fcu.mission.items import MissionItem
from fcu.mission.validate import ACCEPTED, check_mission

MISSION_CAPACITY = 1024  # items, home included (MISSION_COUNT's count): 1023 after home
STORAGE_NAME = "mission.dat"
MAGIC = b"QAMS"
FORMAT_VERSION = 1
_HEADER = struct.Struct("<4sHHI")
_RECORD = struct.Struct("<HBHB4dii d")
HEADER_BYTES = _HEADER.size  # 12
RECORD_BYTES = _RECORD.size  # 54

ListCheck = Callable[[Sequence[MissionItem]], tuple[int, str, int]]
"""A whole-list check: items → (MAV_MISSION_RESULT, reason, offending seq), as :func:`check_mission`."""


class Storage(Protocol):
    """The HAL's storage calls (``fcu.hal.Hal`` or ``fcu.hal.MemoryStorage``)."""

    def storage_read(self, name: str) -> bytes | None: ...

    def storage_write(self, name: str, data: bytes) -> None: ...


def encode_mission(items: Sequence[MissionItem]) -> bytes:
    """The blob of ``items``; raises ValueError when an item does not fit the record."""
    try:
        records = b"".join(
            _RECORD.pack(it.seq, it.frame, it.command, it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                         it.x, it.y, it.z)
            for it in items)
    except (struct.error, TypeError, OverflowError) as err:
        raise ValueError(f"mission item does not fit the stored record: {err}") from err
    return _HEADER.pack(MAGIC, FORMAT_VERSION, len(items), zlib.crc32(records)) + records


def decode_mission(blob: bytes, capacity: int = MISSION_CAPACITY,
                   check: ListCheck = check_mission) -> tuple[tuple[MissionItem, ...], str | None]:
    """Items of a blob and None, or () and the reason the blob is refused (``check`` refuses the
    items as an upload would: the mission's rules, or the fence's). Never raises."""
    if len(blob) < HEADER_BYTES:
        return (), f"mission blob truncated ({len(blob)} bytes)"
    magic, version, count, crc = _HEADER.unpack_from(blob)
    if magic != MAGIC:
        return (), "mission blob has no QAMS magic"
    if version != FORMAT_VERSION:
        return (), f"mission blob format {version} unknown"
    if count > capacity:
        return (), f"mission blob holds {count} items > capacity {capacity}"
    want = HEADER_BYTES + count * RECORD_BYTES
    if len(blob) != want:
        return (), f"mission blob is {len(blob)} bytes, want {want} (partial write?)"
    records = blob[HEADER_BYTES:]
    if zlib.crc32(records) != crc:
        return (), "mission blob CRC mismatch"
    items = []
    for seq, frame, command, auto, p1, p2, p3, p4, x, y, z in _RECORD.iter_unpack(records):
        items.append(MissionItem(seq, frame, command, p1, p2, p3, p4, x, y, z, auto))
    # A mission that this firmware would refuse on upload is not flown either (rules may have tightened).
    result, why, seq = check(items)
    if result != ACCEPTED:
        return (), f"stored item {seq}: {why}"
    return tuple(items), None


class MissionStore:
    """Home and mission items, replaced whole and persisted under ``name`` in ``storage``.

    capacity: most items the store holds, home included. check: the rules a stored blob must pass
    at :meth:`load` (the mission's by default; the fence store passes the fence's,
    :func:`fcu.mission.fence.check_fence`). The store starts empty; call :meth:`load` at boot.
    """

    def __init__(self, storage: Storage, name: str = STORAGE_NAME, capacity: int = MISSION_CAPACITY,
                 check: ListCheck = check_mission) -> None:
        if not 1 <= capacity <= 65_535:  # MISSION_COUNT's count is a u16
            raise ValueError(f"capacity {capacity} not 1..65535")
        self._storage = storage
        self.name = name
        self.capacity = capacity
        self.check = check
        self._items: tuple[MissionItem, ...] = ()
        self.version = 0  # bumped on every change of the items (replace, clear, load)
        self._fault: str | None = None
        self._fault_version = -1

    @property
    def items(self) -> tuple[MissionItem, ...]:
        """The mission, home first (an immutable view)."""
        return self._items

    @property
    def count(self) -> int:
        """Number of items, home included (what MISSION_COUNT reports)."""
        return len(self._items)

    def replace(self, items: Sequence[MissionItem]) -> None:
        """Store ``items`` (home first, ``items[k].seq == k``) as the mission, persisted.

        Raises ValueError when the items break the store's invariants (too many, seq out of
        order, a field that does not fit) and whatever ``storage_write`` raises (OSError) when
        the write fails; in both cases nothing has changed.
        """
        new = tuple(items)
        if len(new) > self.capacity:
            raise ValueError(f"{len(new)} items > capacity {self.capacity}")
        for index, item in enumerate(new):
            if item.seq != index:
                raise ValueError(f"item at index {index} has seq {item.seq}")
        blob = encode_mission(new)
        self._storage.storage_write(self.name, blob)
        self._items = new
        self.version += 1

    def clear(self) -> None:
        """Remove every item, home included (persisted; raises as :meth:`replace` does)."""
        self.replace(())

    @property
    def fault(self) -> str | None:
        """Why the stored blob was refused at the last :meth:`load`, until a mission replaces it
        (an upload, a clear); else None. The vehicle refuses to arm while there is one."""
        return self._fault if self.version == self._fault_version else None

    def load(self) -> str | None:
        """Read the persisted mission (at boot). Returns None when it loaded or none is stored,
        else the reason the blob was refused (also :attr:`fault`); the mission is then empty.
        Never raises: a storage that cannot be read (OSError) is refused like a bad blob."""
        try:
            blob = self._storage.storage_read(self.name)
        except OSError as err:
            blob, reason = None, f"{self.name} unreadable: {type(err).__name__}"
        else:
            reason = None
        if blob is None:
            items: tuple[MissionItem, ...] = ()
        else:
            items, reason = decode_mission(bytes(blob), self.capacity, self.check)
        self._items = items
        self.version += 1
        self._fault, self._fault_version = reason, self.version
        return reason
