"""Hostile MAVLink traffic thrown at the vehicle through its real input path, the HAL byte links.

:func:`fuzz_vehicle` builds a vehicle, connects two ground stations to it and, for a given
span of simulated time, writes hostile bytes into one of its links every 2.5 ms FCU tick,
while the other link is a well-behaved ground station that watches. Everything is seeded
(one :class:`random.Random`); the same seed gives the same bytes and the same result.

What is sent (``by_kind`` in the result counts each):

- ``raw``: random bytes; ``raw_magic``: random bytes behind a MAVLink 2 (or 1) start byte and a
  plausible length; ``corrupt``: a valid frame with a few bytes changed (its CRC then fails).
- ``frame``: a valid MAVLink 2 frame (right CRC) for a message id the vehicle has a handler for,
  addressed to it most of the time, every field drawn from a hostile set: NaN, ±inf, ±1e38,
  the float32 limits, 0, integer extremes, out-of-range enums, wrong target ids, names of 16
  characters without a NUL, undecodable bytes; or plausible values, so that the handlers get
  past their first checks.
- ``truncated`` and ``oversized``: such a frame with its payload cut short or padded beyond the
  message's length (the CRC recomputed, so the parser takes it); ``unknown_id``: frames of ids the
  dialect has but the vehicle does not handle (TERRAIN_CHECK, PARAM_EXT_SET ...) and of ids the
  dialect does not have.
- ``mission``: scripted uploads answered as the vehicle requests items: one hostile item among
  valid ones (NaN or out-of-range coordinates, unknown commands and frames, NaN parameters, a
  DO_JUMP nowhere), items out of order, counts of 0, 1025 and 65535, uploads abandoned half way,
  cancelled or restarted, other mission types; fences with bad vertices; and valid uploads.
- ``param``: PARAM_SET that must be refused: NaN, ±inf, 1e30 (on every parameter, the INT32 ones
  too), out of range, not an integer, not an allowed value, a bad ``param_type``, unknown names,
  16-character names without a NUL, names with bytes beyond ASCII.

SETUP_SIGNING is fuzzed too. One that the vehicle takes (it says ``Signing: on, key set``)
switches signing on, and from then on the harness signs what it sends with the key it sent, as a
ground station would; raw bytes stay unsigned (and are refused and counted by the signing checks).

The vehicle: ``mode`` ``"ground"`` is the whole FCU on a :class:`~fcu.hal.NullHal` (no sensors: it
never arms; the fastest, for the protocol handlers); ``"sitl"`` the PyBullet SITL vehicle on the
ground, aligned and free to arm, take off and fly wherever the traffic sends it; ``"flying"`` the
SITL vehicle flying a mission in AUTO, fuzzed with traffic that must not change what it flies
(commands and messages that legitimately change the flight, such as LAND, SET_MODE or a valid
PARAM_SET, are left out; see :data:`FLIGHT_COMMANDS`), which must keep flying it; ``"all"`` runs
the three in turn, ``seconds`` each.

Afterwards (and a quiet settling time of :data:`SETTLE_S`) it checks, through the watching ground
station's link where it can:

- no handler raised (the link counts what it catches: ``GcsServices.handler_errors``), no
  scheduler task raised;
- the heartbeat kept its 1 Hz on the watching link;
- every parameter reads back (PARAM_REQUEST_LIST) finite and within its range;
- the stored mission and fence changed only in a tick where the vehicle acknowledged a change
  (MISSION_ACK ACCEPTED, PREFLIGHT_STORAGE ACCEPTED), byte for byte otherwise; a complete valid
  upload is stored exactly; no upload is left in progress; a download gives the stored mission;
- every refused PARAM_SET left its parameter as it was and was answered with its value;
- ``"flying"``: the mission kept going (items reached during the fuzzing, still AUTO, airborne).

A failed check is a line in ``violations``; ``ok`` is True when there is none. When a handler
raises, the frames of that tick and the link's message are kept in ``exceptions``, to reproduce it.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import random
import struct
import time
import traceback
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.copter import Copter
from fcu.hal import NullHal
from fcu.mavlink.param_protocol import float32
from fcu.mission import items as mi
from fcu.mission.fence import FENCE_STORAGE_NAME
from fcu.mission.store import STORAGE_NAME as MISSION_STORAGE_NAME

MAV = mavlink
TICK_US = 2500  # the FCU's main-loop period, µs
OBSERVER_CH, FUZZ_CH = 1, 2  # HAL channels of the watching ground station and of the hostile one
GCS_IDS = (255, 190)  # (sysid, compid) of both ground stations (the scripts'); random frames use others
VEHICLE_COMPID = MAV.MAV_COMP_ID_AUTOPILOT1
RX_BUDGET_BYTES = 3800  # hostile bytes written per tick at most (the link reads 4096 per channel per tick)
MAX_ITEM_BYTES = 300  # the longest thing generated at once (a signed frame of 255 bytes is 280)
SETTLE_S = 6.0  # quiet time after the fuzzing, s: an abandoned upload times out (5 s) within it
SCRIPT_TIMEOUT_US = 7_000_000  # a mission script the vehicle stopped answering is dropped after this, µs
MAX_EXCEPTIONS_KEPT = 10
F32_MAX = 3.4028234663852886e38
HOME_LAT_E7, HOME_LON_E7 = 473_977_240, 85_455_675  # the SITL's home (sitl.runner.DEFAULT_HOME), deg × 1e7
HOME_ALT_M = 488.0
HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, F32_MAX, -F32_MAX, 0.0, -0.0, 1e-45, -1.0,
                  1e30, -1e30, 65535.0, 4294967296.0, 2.5, 1e9, -1e9, 21196.0)
TRAFFIC_KINDS = ("raw", "raw_magic", "corrupt", "frame", "truncated", "oversized", "unknown_id", "mission", "param")
MODES = ("ground", "sitl", "flying")

# Commands and messages that change what a flying vehicle flies when they are valid: left out of the
# "flying" variant's traffic, which must leave the mission alone (their hostile forms are fuzzed on the
# ground). ARM_DISARM is among them because 21196 (the force magic) is one of the hostile floats.
FLIGHT_COMMANDS = frozenset({
    MAV.MAV_CMD_NAV_LAND, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_CMD_MISSION_START,
    MAV.MAV_CMD_DO_SET_MISSION_CURRENT, MAV.MAV_CMD_DO_PAUSE_CONTINUE, MAV.MAV_CMD_COMPONENT_ARM_DISARM,
    MAV.MAV_CMD_DO_REPOSITION, MAV.MAV_CMD_DO_SET_HOME, MAV.MAV_CMD_DO_CHANGE_SPEED,
})
FLIGHT_MESSAGES = frozenset({"SET_MODE", "MISSION_SET_CURRENT", "MISSION_CLEAR_ALL", "MISSION_COUNT",
                             "MISSION_ITEM", "MISSION_ITEM_INT", "PARAM_SET", "RC_CHANNELS_OVERRIDE",
                             "MANUAL_CONTROL"})

_INT_CODES = {"int8_t": "b", "uint8_t": "B", "uint8_t_mavlink_version": "B", "int16_t": "h", "uint16_t": "H",
              "int32_t": "i", "uint32_t": "I", "int64_t": "q", "uint64_t": "Q"}
_INT_RANGE = {"b": (-128, 127), "B": (0, 255), "h": (-32768, 32767), "H": (0, 65535),
              "i": (-(2 ** 31), 2 ** 31 - 1), "I": (0, 2 ** 32 - 1), "q": (-(2 ** 63), 2 ** 63 - 1),
              "Q": (0, 2 ** 64 - 1)}


# ---------------------------------------------------------------------- frames
def _crc(data: bytes, extra: int) -> int:
    """MAVLink's X.25 CRC of ``data`` followed by the message's CRC_EXTRA byte."""
    crc = mavlink.x25crc(data)
    crc.accumulate(bytes((extra & 0xFF,)))
    return crc.crc


@dataclass(slots=True)
class Signer:
    """What a ground station signs with once signing is on: the key, its link id and the 48-bit
    timestamp (10 µs units), which only moves forward."""

    key: bytes
    link_id: int
    timestamp: int

    def next_timestamp(self, floor: int) -> int:
        """The next frame's timestamp: after the last, at least ``floor``, at most 2**48 - 1 (the field's end)."""
        self.timestamp = min(max(self.timestamp + 1, floor), (1 << 48) - 1)
        return self.timestamp


class FrameEncoder:
    """Builds MAVLink frames byte by byte, for any payload: valid, truncated or too long.

    ``sysid`` / ``compid`` are the sender's; a frame may name others. ``signer`` (None: unsigned)
    signs every frame built after it is set, as MAVLink 2 signing does (SHA-256 over the key, the
    frame, the link id and the timestamp; the first 6 bytes).
    """

    def __init__(self, sysid: int, compid: int) -> None:
        self.sysid = sysid
        self.compid = compid
        self.seq = 0
        self.signer: Signer | None = None
        self.timestamp_floor: Callable[[], int] = lambda: 0

    def frame(self, msgid: int, payload: bytes, crc_extra: int, sysid: int | None = None,
              compid: int | None = None, trim: bool = True) -> bytes:
        """A MAVLink 2 frame of message ``msgid`` carrying ``payload`` (trailing zeros trimmed, as MAVLink 2
        senders do, unless ``trim`` is False), signed when a signer is set."""
        if trim:
            n = len(payload)
            while n > 1 and payload[n - 1] == 0:
                n -= 1
            payload = payload[:n]
        payload = payload[:255]
        signer = self.signer
        header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 1 if signer is not None else 0, 0, self.seq & 0xFF,
                             self.sysid if sysid is None else sysid, self.compid if compid is None else compid,
                             msgid & 0xFFFF, (msgid >> 16) & 0xFF)
        self.seq = (self.seq + 1) & 0xFF
        body = header + payload
        out = body + struct.pack("<H", _crc(body[1:], crc_extra))
        if signer is not None:
            ts = signer.next_timestamp(self.timestamp_floor())
            tail = struct.pack("<BQ", signer.link_id, ts)[:7]
            out += tail + hashlib.sha256(signer.key + out + tail).digest()[:6]
        return out

    def message(self, msg_type: str, values: dict[str, Any], sysid: int | None = None,
                compid: int | None = None) -> bytes:
        """A valid frame of ``msg_type`` (e.g. ``"PARAM_SET"``) with the fields in ``values`` (missing: 0)."""
        cls = message_class(msg_type)
        return self.frame(cls.id, pack_payload(cls, values), cls.crc_extra, sysid, compid)


def message_class(msg_type: str) -> type:
    """The pymavlink class of ``msg_type`` in the ArduPilot dialect."""
    return mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{msg_type}")]


def wire_fields(cls: type) -> list[tuple[str, str, int]]:
    """(name, C type, array length) of every field of message class ``cls`` in wire order."""
    cached = _WIRE_FIELDS.get(cls)
    if cached is None:  # fieldtypes are in declaration order, array_lengths in wire order (pymavlink's layout)
        cached = _WIRE_FIELDS[cls] = [(name, cls.fieldtypes[cls.fieldnames.index(name)], cls.array_lengths[w])
                                      for w, name in enumerate(cls.ordered_fieldnames)]
    return cached


_WIRE_FIELDS: dict[type, list[tuple[str, str, int]]] = {}


def _pack_one(ftype: str, value: Any) -> bytes:
    """One field value as its C type: a float beyond float32 becomes ±inf, a non-finite float for an integer
    field 0, an integer out of its type's range its nearest limit."""
    if ftype == "float":
        v = float(value)
        if math.isfinite(v) and abs(v) > F32_MAX:
            v = math.copysign(math.inf, v)
        return struct.pack("<f", v)
    if ftype == "double":
        return struct.pack("<d", float(value))
    code = _INT_CODES[ftype]
    lo, hi = _INT_RANGE[code]
    if isinstance(value, float):
        value = round(value) if math.isfinite(value) else 0
    return struct.pack("<" + code, min(max(int(value), lo), hi))


def pack_payload(cls: type, values: dict[str, Any]) -> bytes:
    """The payload of message class ``cls`` with ``values`` (wire order; missing fields 0; char fields as
    bytes or str, cut or NUL-padded to their length; integers clamped to their C type)."""
    out = bytearray()
    for name, ftype, alen in wire_fields(cls):
        v = values.get(name, 0)
        if ftype == "char":
            raw = v.encode("latin-1") if isinstance(v, str) else bytes(v or b"")
            out += raw[:max(alen, 1)].ljust(max(alen, 1), b"\0")
        elif alen:
            seq = list(v) if isinstance(v, list | tuple | bytes | bytearray) else [v] * alen
            seq = (seq + [0] * alen)[:alen]
            for x in seq:
                out += _pack_one(ftype, x)
        else:
            out += _pack_one(ftype, v)
    return bytes(out)


def _unpack_fields(cls: type, payload: bytes) -> list[Any]:
    """The wire-order field values of a full-length payload of message class ``cls`` (arrays as lists)."""
    flat = list(cls.unpacker.unpack(payload))
    out: list[Any] = []
    for _name, ftype, alen in wire_fields(cls):
        if ftype == "char" or not alen:
            out.append(flat.pop(0))
        else:
            out.append(flat[:alen])
            del flat[:alen]
    return out


# ---------------------------------------------------------------------- hostile values
@dataclass(slots=True)
class FuzzContext:
    """What the value generator knows of the vehicle: its ids, its commands, its parameters."""

    sysid: int = 1
    commands: tuple[int, ...] = ()
    param_names: tuple[str, ...] = ()
    modes: tuple[int, ...] = (0, 2, 3, 4, 5, 6, 9, 17)
    flying: bool = False


class HostileValues:
    """Field values for random frames: hostile (NaN, inf, extremes, wrong ids, garbage names) about half
    the time, plausible the rest (small integers that are valid enums, the vehicle's own ids, real
    parameter names and commands), so that the handlers get past their first checks."""

    def __init__(self, rng: random.Random, ctx: FuzzContext) -> None:
        self.rng = rng
        self.ctx = ctx

    def floats(self) -> float:
        """A float field: one of :data:`HOSTILE_FLOATS`, a small whole number, or anything in ±200."""
        r = self.rng
        x = r.random()
        if x < 0.45:
            return r.choice(HOSTILE_FLOATS)
        if x < 0.75:
            return float(r.randint(-2, 20))
        return r.uniform(-200.0, 200.0)

    def ints(self, code: str) -> int:
        """An integer field of struct ``code`` (``B``, ``h`` ...): its extremes, a small enum-like value, or any."""
        r = self.rng
        lo, hi = _INT_RANGE[code]
        x = r.random()
        if x < 0.35:
            return r.choice((lo, hi, hi - 1, 0, 1, -1 if lo < 0 else 2, lo + 1))
        if x < 0.75:
            return min(max(r.randint(-1 if lo < 0 else 0, 20), lo), hi)
        return r.randint(lo, hi)

    def name(self) -> bytes:
        """A param_id: a real name, garbage, 16 characters without NUL, undecodable, empty."""
        r = self.rng
        x = r.random()
        names = self.ctx.param_names
        if x < 0.45 and names:
            return r.choice(names).encode("ascii")
        if x < 0.6:
            return bytes(r.choice(b"ABCDEFGHIJKLMNOPQRSTUVWXYZ_0123456789") for _ in range(16))
        if x < 0.7:
            return r.randbytes(16)
        if x < 0.8 and names:
            return r.choice(names).encode("ascii")[:8] + b"\0" + r.randbytes(7)
        if x < 0.9:
            return b""
        return (r.choice(names).encode("ascii") if names else b"X") + b" " + bytes((0xFF,))

    def value(self, msg_type: str, fname: str, ftype: str, alen: int) -> Any:
        """One field value (a list for arrays, bytes for char fields)."""
        r = self.rng
        if ftype == "char":
            if fname == "param_id":
                return self.name()
            return r.randbytes(r.randint(0, max(alen, 1)))
        if alen:
            if fname == "secret_key" and r.random() < 0.15:
                return [0] * alen
            code = _INT_CODES.get(ftype)
            return [self.floats() if code is None else self.ints(code) for _ in range(alen)]
        hint = _HINTS.get(fname)
        if hint is not None and r.random() < 0.8:
            return hint(self, msg_type)
        if ftype in ("float", "double"):
            return self.floats()
        return self.ints(_INT_CODES[ftype])


def _target(h: HostileValues, msg_type: str) -> int:
    return h.ctx.sysid if h.rng.random() < 0.7 else h.rng.choice((0, 2, 42, 254, 255))


def _target_comp(h: HostileValues, msg_type: str) -> int:
    x = h.rng.random()
    return VEHICLE_COMPID if x < 0.65 else 0 if x < 0.8 else h.rng.choice((2, 100, 190, 255))


def _command(h: HostileValues, msg_type: str) -> int:
    cmds = h.ctx.commands
    return h.rng.choice(cmds) if cmds and h.rng.random() < 0.8 else h.rng.randint(0, 65535)


def _seq(h: HostileValues, msg_type: str) -> int:
    return h.rng.choice((0, 0, 1, 2, 3, 4, 5, 1023, 1024, 1025, 32767, 65534, 65535))


def _mission_type(h: HostileValues, msg_type: str) -> int:
    return h.rng.choice((0, 0, 0, 1, 1, 2, 3, 254, 255))


def _frame_hint(h: HostileValues, msg_type: str) -> int:
    return h.rng.choice((0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 20, 21, 255))


def _param_index(h: HostileValues, msg_type: str) -> int:
    n = len(h.ctx.param_names)
    return h.rng.choice((-1, -1, 0, 1, n - 1, n, 32767, -32768, -2))


def _custom_mode(h: HostileValues, msg_type: str) -> int:
    return h.rng.choice((*h.ctx.modes, 1, 7, 99, 1000, 2 ** 32 - 1))


def _base_mode(h: HostileValues, msg_type: str) -> int:
    return h.rng.choice((0, 1, 129, 209, 217, 255))


def _lat_lon(h: HostileValues, msg_type: str) -> int:
    r = h.rng
    if r.random() < 0.5:
        return r.choice((HOME_LAT_E7, HOME_LON_E7)) + r.randint(-20_000, 20_000)
    return r.choice((0, 900_000_000, 900_000_001, -900_000_001, 1_800_000_001, 2 ** 31 - 1, -(2 ** 31)))


def _pwm(h: HostileValues, msg_type: str) -> int:
    return h.rng.choice((0, 65535, 65534, 799, 800, 1100, 1500, 1900, 2200, 2201, 1, 3000))


def _axis(h: HostileValues, msg_type: str) -> int:
    return h.rng.choice((0, 1000, -1000, 1001, -1001, 32767, -32768, 500, -1))


def _timestamp(h: HostileValues, msg_type: str) -> int:
    return h.rng.choice((0, 1, 2 ** 48 - 1, 2 ** 48, 2 ** 64 - 1, h.rng.randint(0, 2 ** 48)))


_HINTS: dict[str, Callable[[HostileValues, str], Any]] = {
    "target_system": _target, "target": _target, "target_component": _target_comp, "command": _command,
    "seq": _seq, "count": _seq, "start_index": _seq, "end_index": _seq, "mission_type": _mission_type,
    "frame": _frame_hint, "coordinate_frame": _frame_hint, "param_index": _param_index,
    "custom_mode": _custom_mode, "base_mode": _base_mode, "lat_int": _lat_lon, "lon_int": _lat_lon,
    "initial_timestamp": _timestamp,
    "param_type": lambda h, t: h.rng.choice((0, 1, 2, 4, 5, 6, 9, 10, 11, 255)),
    "start_stop": lambda h, t: h.rng.choice((0, 1, 1, 2, 255)),
    "req_stream_id": lambda h, t: h.rng.choice((0, 1, 2, 3, 6, 10, 11, 12, 13, 255)),
    "req_message_rate": lambda h, t: h.rng.choice((0, 1, 4, 50, 51, 400, 65535)),
    "tc1": lambda h, t: 0 if h.rng.random() < 0.7 else h.rng.randint(-(2 ** 63), 2 ** 63 - 1),
    "type_mask": lambda h, t: h.rng.choice((0, 0x0DF8, 0x0DC7, 0x09F8, 0x0FFF, 0x0BF8, 0xFFFF, 0x05F8)),
    "autocontinue": lambda h, t: h.rng.choice((0, 1, 2, 255)),
    "current": lambda h, t: h.rng.choice((0, 1, 2, 255)),
    "confirmation": lambda h, t: h.rng.choice((0, 1, 255)),
    "type": lambda h, t: h.rng.choice((0, 1, 2, 5, 13, 14, 15, 16, 255)),
    "x": lambda h, t: _axis(h, t) if t == "MANUAL_CONTROL" else _lat_lon(h, t) if t.endswith("_INT") else h.floats(),
    "y": lambda h, t: _axis(h, t) if t == "MANUAL_CONTROL" else _lat_lon(h, t) if t.endswith("_INT") else h.floats(),
    "z": lambda h, t: _axis(h, t) if t == "MANUAL_CONTROL" else h.floats(),
    "r": lambda h, t: _axis(h, t),
}
for _k in range(1, 19):
    _HINTS[f"chan{_k}_raw"] = _pwm


# ---------------------------------------------------------------------- the vehicle under fuzz
class Rig:
    """A vehicle and its byte links as a ground station sees them: feed bytes, run one FCU tick, take replies.

    ``mode`` ``"ground"``: the FCU on a :class:`~fcu.hal.NullHal` with three links; ``"sitl"`` or
    ``"flying"``: the SITL's rigid vehicle (PyBullet, sensors, the ESKF) with its four links.
    """

    def __init__(self, mode: str = "ground", seed: int = 1) -> None:
        if mode not in MODES:
            raise ValueError(f"mode {mode!r} is not one of {', '.join(MODES)}")
        self.mode = mode
        self.sim = None
        if mode == "ground":
            self.hal = NullHal(n_links=3)
            self.copter = Copter(self.hal)
        else:
            from sitl.physics import PhysicsConfig
            from sitl.runner import SimConfig, Simulation
            from sitl.server import sitl_defaults

            cfg = SimConfig(physics=PhysicsConfig(payload=True), seed=seed)
            self.sim = Simulation(cfg, copter_factory=lambda hal: Copter(hal, defaults=sitl_defaults(hal, "rtk")))
            self.hal = self.sim.hal
            self.copter = self.sim.fcu
            for ch in (OBSERVER_CH, FUZZ_CH):
                self.hal.set_link_connected(ch, True)
        self.vehicle_s = 0.0  # wall time spent inside the vehicle's ticks (and the physics), s

    @property
    def now_us(self) -> int:
        """The vehicle's clock, µs."""
        return self.hal.now_us()

    @property
    def sysid(self) -> int:
        """The vehicle's system id now (SYSID_THISMAV: the traffic may change it)."""
        return int(self.copter.mav_params.sysid_thismav)

    def feed(self, channel: int, data: bytes) -> None:
        """Bytes from a ground station on ``channel``."""
        self.hal.rx[channel] += data

    def take(self, channel: int) -> bytes:
        """Everything the vehicle wrote on ``channel`` since the last call."""
        buf = self.hal.tx[channel]
        data = bytes(buf)
        buf.clear()
        return data

    def tick(self) -> None:
        """One FCU tick (and, in the SITL, the physics steps up to it)."""
        t0 = time.perf_counter()
        sim = self.sim
        if sim is None:
            self.copter.tick()
            self.hal.t_us += TICK_US
        else:
            due = sim.next_fcu_us
            while sim.next_fcu_us == due:
                sim.step()
        self.vehicle_s += time.perf_counter() - t0

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()

    def storage(self, name: str) -> bytes | None:
        """The blob ``name`` in the vehicle's storage, as stored (None: none)."""
        return self.hal.storage_read(name)

    def handler_errors(self) -> int:
        """MAVLink handlers that raised since boot (the link counts them)."""
        return self.copter.gcs.handler_errors

    def task_errors(self) -> int:
        """Scheduler tasks that raised since boot."""
        return sum(st.errors for st in self.copter.scheduler.stats().values())


class Station:
    """A ground station on one of the rig's channels: a frame encoder and a parser of the replies."""

    def __init__(self, rig: Rig, channel: int, sysid: int = GCS_IDS[0], compid: int = GCS_IDS[1]) -> None:
        self.rig = rig
        self.channel = channel
        self.enc = FrameEncoder(sysid, compid)
        self.dec = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.dec.robust_parsing = True
        self.inbox: list = []  # the replies of the last tick

    def send(self, msg_type: str, **values: Any) -> bytes:
        """Write one valid frame of ``msg_type`` with ``values`` into the channel; returns its bytes."""
        data = self.enc.message(msg_type, values)
        self.rig.feed(self.channel, data)
        return data

    def receive(self) -> list:
        """Parse what the vehicle sent on this channel since the last call (kept in :attr:`inbox`)."""
        data = self.rig.take(self.channel)
        msgs = [m for m in (self.dec.parse_buffer(data) or []) if m.get_type() not in ("BAD_DATA", "UNKNOWN")]
        self.inbox = msgs
        return msgs


# ---------------------------------------------------------------------- scripted uploads
def valid_mission(n_waypoints: int = 3, leg_m: float = 20.0, alt_m: float = 10.0,
                  origin: tuple[int, int] = (HOME_LAT_E7, HOME_LON_E7)) -> list[tuple[str, dict[str, Any]]]:
    """Home, take-off to ``alt_m``, ``n_waypoints`` waypoints ``leg_m`` apart in a zig-zag north of home,
    RTL: as (message type, MISSION_ITEM_INT fields) per seq."""
    lat0, lon0 = origin
    rel = mi.FRAME_GLOBAL_RELATIVE_ALT_INT
    items: list[tuple[str, dict[str, Any]]] = [
        ("MISSION_ITEM_INT", {"frame": mi.FRAME_GLOBAL, "command": mi.NAV_WAYPOINT, "x": lat0, "y": lon0,
                              "z": HOME_ALT_M}),
        ("MISSION_ITEM_INT", {"frame": rel, "command": mi.NAV_TAKEOFF, "z": alt_m})]
    dlat = round(leg_m / 111_195.0 * 1e7)
    dlon = round(leg_m / (111_195.0 * math.cos(math.radians(lat0 / 1e7))) * 1e7)
    for k in range(n_waypoints):
        items.append(("MISSION_ITEM_INT", {"frame": rel, "command": mi.NAV_WAYPOINT, "x": lat0 + dlat * (k + 1),
                                           "y": lon0 + (dlon if k % 2 else 0), "z": alt_m}))
    items.append(("MISSION_ITEM_INT", {"frame": rel, "command": mi.NAV_RETURN_TO_LAUNCH}))
    return items


def valid_fence() -> list[tuple[str, dict[str, Any]]]:
    """A square inclusion polygon of 4 vertices about home (about 110 m a side)."""
    d = 5_000
    corners = ((-d, -d), (-d, d), (d, d), (d, -d))
    return [("MISSION_ITEM_INT", {"frame": mi.FRAME_GLOBAL, "command": MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                                  "param1": 4.0, "x": HOME_LAT_E7 + a, "y": HOME_LON_E7 + b, "mission_type": 1})
            for a, b in corners]


def _hostile_item(rng: random.Random, fields: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """One item made hostile in one way (what the vehicle must refuse)."""
    f = dict(fields)
    how = rng.randrange(9)
    if how == 0:  # a legacy item with non-finite or off-the-globe degrees
        f["x"], f["y"] = rng.choice(((math.nan, 8.5), (47.4, math.inf), (1e38, -1e38), (91.0, 8.5), (47.4, -181.0)))
        f["command"] = mi.NAV_WAYPOINT
        f["frame"] = mi.FRAME_GLOBAL_RELATIVE_ALT
        return "MISSION_ITEM", f
    if how == 1:
        f["command"], f["frame"] = mi.NAV_WAYPOINT, mi.FRAME_GLOBAL_RELATIVE_ALT_INT
        f["x"], f["y"] = rng.choice(((900_000_001, HOME_LON_E7), (HOME_LAT_E7, 1_800_000_001),
                                     (2 ** 31 - 1, -(2 ** 31))))
    elif how == 2:
        f["z"] = rng.choice((math.nan, math.inf, -math.inf, 1e38, 20_000.0))
        f["command"], f["frame"] = mi.NAV_WAYPOINT, mi.FRAME_GLOBAL_RELATIVE_ALT_INT
    elif how == 3:
        f["command"] = rng.choice((0, 1, 400, 31000, 65535))
    elif how == 4:
        f["frame"] = rng.choice((1, 4, 10, 11, 200))
        f["command"] = mi.NAV_WAYPOINT
    elif how == 5:
        f["command"], f["frame"] = rng.choice(((mi.NAV_LOITER_TIME, 3), (mi.CONDITION_DELAY, 2),
                                               (mi.DO_CHANGE_SPEED, 2)))
        f["param1"] = f["param2"] = rng.choice((math.nan, math.inf, -1e38))
    elif how == 6:
        f["command"], f["frame"], f["param1"], f["param2"] = mi.DO_JUMP, 2, rng.choice((500.0, -3.0, 1e38)), 1.0
    elif how == 7:
        f["command"], f["frame"], f["param1"], f["param2"] = mi.DO_SET_SERVO, 2, rng.choice((1.0, 3.0, 99.0)), 1500.0
    else:
        f["command"], f["frame"] = mi.NAV_TAKEOFF, mi.FRAME_GLOBAL_RELATIVE_ALT_INT
        f["z"] = rng.choice((math.nan, -1e38, 1e38))
    return "MISSION_ITEM_INT", f


def _hostile_vertex(rng: random.Random, fields: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """One fence vertex made hostile in one way (a bad count, NaN degrees, too far, not a fence command ...)."""
    f = dict(fields)
    how = rng.randrange(5)
    if how == 0:
        f["param1"] = rng.choice((math.nan, math.inf, 2.0, 256.0, 3.5))
    elif how == 1:
        f["x"], f["y"] = rng.choice(((math.nan, 8.5), (47.4, math.inf), (100.0, 8.5)))
        return "MISSION_ITEM", f
    elif how == 2:
        f["x"] = HOME_LAT_E7 + 30_000_000  # three degrees from the first vertex
    elif how == 3:
        f["command"] = rng.choice((mi.NAV_WAYPOINT, 5005, 0))
    else:
        f["command"], f["param1"] = MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, rng.choice((0.0, -5.0, math.inf, 1e6))
    return "MISSION_ITEM_INT", f


@dataclass(slots=True)
class MissionScript:
    """One scripted upload on the hostile link: MISSION_COUNT, then an answer to every request.

    ``wrong`` maps a requested seq to the seqs sent instead, one per request, before the right one;
    ``stop_at`` abandons the upload when that seq is requested; ``cancel_at`` answers that request
    with an error MISSION_ACK; ``restart_at`` with a new MISSION_COUNT. ``valid``: a complete valid
    upload, which must be ACCEPTED and stored exactly (when it is accepted).
    """

    name: str
    mission_type: int
    count: int
    items: list[tuple[str, dict[str, Any]]]
    valid: bool = False
    wrong: dict[int, list[int]] = field(default_factory=dict)
    stop_at: int | None = None
    cancel_at: int | None = None
    restart_at: int | None = None
    last_us: int = 0
    result: int | None = None


def make_mission_script(rng: random.Random, allow_valid: bool) -> MissionScript:
    """A scripted upload, hostile (must be refused) or, with ``allow_valid``, sometimes valid."""
    base = valid_mission(rng.randint(1, 4))
    n = len(base)
    kinds = ["bad_item", "bad_item", "bad_item", "jump", "abandon", "cancel", "restart", "no_space", "rally",
             "bad_type", "fence_bad"]
    if allow_valid:
        kinds += ["valid", "valid_ooo", "valid_legacy", "fence_valid", "clear"]
    kind = rng.choice(kinds)
    if kind == "bad_item":
        k = rng.randrange(1, n)
        base[k] = _hostile_item(rng, base[k][1])
        return MissionScript(kind, 0, n, base)
    if kind == "jump":
        base.insert(n - 1, ("MISSION_ITEM_INT", {"frame": 2, "command": mi.DO_JUMP, "param1": float(n + 5),
                                                 "param2": 1.0}))
        return MissionScript(kind, 0, n + 1, base)
    if kind == "abandon":
        return MissionScript(kind, 0, n, base, stop_at=rng.randrange(0, n))
    if kind == "cancel":
        return MissionScript(kind, 0, n, base, cancel_at=rng.randrange(0, n))
    if kind == "restart":
        bad = list(base)
        k = rng.randrange(1, n)
        bad[k] = _hostile_item(rng, bad[k][1])
        return MissionScript(kind, 0, n, bad, restart_at=rng.randrange(1, n))
    if kind == "no_space":
        return MissionScript(kind, rng.choice((0, 1, 2)), rng.choice((1025, 65535, 5000)), base)
    if kind == "rally":
        return MissionScript(kind, 2, 3, base)
    if kind == "bad_type":
        return MissionScript(kind, rng.choice((3, 7, 128, 254)), n, base)
    if kind == "fence_bad":
        fence = valid_fence()
        k = rng.randrange(0, len(fence))
        fence[k] = _hostile_vertex(rng, fence[k][1])
        return MissionScript(kind, 1, len(fence), fence)
    if kind == "fence_valid":
        fence = valid_fence()
        return MissionScript(kind, 1, len(fence), fence, valid=True)
    if kind == "clear":
        return MissionScript(kind, rng.choice((0, 1)), 0, [], valid=True)
    if kind == "valid_ooo":
        wrong = {k: [rng.choice((k + 1, k - 1 if k else k + 2, 65535))] for k in range(n) if rng.random() < 0.5}
        return MissionScript(kind, 0, n, base, valid=True, wrong=wrong)
    if kind == "valid_legacy":
        legacy = []
        for t, f in base:
            g = dict(f)
            if g.get("frame") in mi.GLOBAL_FRAMES and (g.get("x") or g.get("y")):
                g["x"], g["y"] = g.get("x", 0) / 1e7, g.get("y", 0) / 1e7
                g["frame"] = {mi.FRAME_GLOBAL_INT: mi.FRAME_GLOBAL,
                              mi.FRAME_GLOBAL_RELATIVE_ALT_INT: mi.FRAME_GLOBAL_RELATIVE_ALT}.get(g["frame"],
                                                                                                 g["frame"])
                legacy.append(("MISSION_ITEM", g))
            else:
                legacy.append((t, g))
        # degrees survive the legacy float32 only to about 1e-6: the stored items are compared to what arrived
        return MissionScript(kind, 0, n, legacy, valid=True)
    return MissionScript("valid", 0, n, base, valid=True)


# ---------------------------------------------------------------------- parameter sets that must be refused
@dataclass(slots=True)
class ParamProbe:
    """One PARAM_SET that must be refused: the name as sent, the parameter it names (None: unknown), the
    value held before, the refused value (None when only the ``param_type`` is wrong) and the tick it
    was sent at."""

    raw_name: bytes
    name: str | None
    old: float | None
    value: float | None
    sent_tick: int = 0
    answered: bool = False
    reason: bool = False
    shed_before: int = 0  # PARAM_VALUE the hostile link's output budget had dropped when it was sent
    lost_before: int = 0  # messages the vehicle's receive queue and signing checks had refused when it was sent


def make_param_probe(rng: random.Random, copter: Copter) -> tuple[ParamProbe, dict[str, Any]]:
    """A PARAM_SET the vehicle must refuse, and its fields."""
    reg = copter.params
    names = reg.names()
    how = rng.randrange(8)
    ptype = MAV.MAV_PARAM_TYPE_REAL32
    if how >= 6:  # a name that is no parameter
        raw = rng.choice((bytes(rng.choice(b"ABCDEFGHIJKLMNOPQRSTUVWXYZ_") for _ in range(16)),
                          b"NO_SUCH_PARAM", rng.randbytes(16), b"WPNAV_SPEED\x01", b"", b" WPNAV_SPEED",
                          bytes((0xC3, 0xA9)) + b"TE"))
        if raw.split(b"\0", 1)[0].decode("latin-1") in reg:
            raw = b"NO_SUCH_PARAM"
        return ParamProbe(raw, None, None, None), {"param_id": raw, "param_value": rng.choice((1.0, math.nan)),
                                                   "param_type": ptype}
    name = rng.choice(names)
    meta = reg.meta(name)
    value: float
    if how == 0:
        value = rng.choice((math.nan, math.inf, -math.inf))
    elif how == 1:
        value = rng.choice((1e30, -1e30, 1e38, -F32_MAX))
    elif how == 2:
        value = meta.max + max(1.0, abs(meta.max - meta.min))
    elif how == 3:
        value = meta.min - max(1.0, abs(meta.max - meta.min))
    elif how == 4 and meta.integer and meta.max - meta.min >= 1:
        value = meta.min + 0.5
    elif how == 4 and meta.values:
        allowed = {v for v, _ in meta.values}
        spare = [v for v in range(int(meta.min), int(meta.max) + 1) if v not in allowed]
        value = float(spare[0]) if spare else math.nan
    else:
        value = float(reg.get(name))
        ptype = rng.choice((0, 11, 200, 255))  # a param_type that is no MAV_PARAM_TYPE
    value = float32(value)
    if meta.min <= value <= meta.max and ptype in range(1, 11) and not (meta.integer and value != round(value)) \
            and not (meta.values and int(value) not in {v for v, _ in meta.values}):
        value = math.nan  # the draw happened to be a valid set: make it a refused one
    probe = ParamProbe(name.encode("ascii"), name, float(reg.get(name)), None if ptype not in range(1, 11) else value)
    return probe, {"param_id": name.encode("ascii"), "param_value": value, "param_type": ptype}


def _changes_store(m: Any) -> bool:
    """A reply that says the stored mission or fence changed: MISSION_ACK ACCEPTED, PREFLIGHT_STORAGE or
    PREFLIGHT_REBOOT_SHUTDOWN accepted."""
    t = m.get_type()
    if t == "MISSION_ACK":
        return m.type == MAV.MAV_MISSION_ACCEPTED
    return t == "COMMAND_ACK" and m.result == MAV.MAV_RESULT_ACCEPTED and m.command in (
        MAV.MAV_CMD_PREFLIGHT_STORAGE, MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)


def _same_f32(a: float, b: float) -> bool:
    """The same float32 (NaN equal to NaN)."""
    fa, fb = float32(a), float32(b)
    return fa == fb or (math.isnan(fa) and math.isnan(fb))


# ---------------------------------------------------------------------- the fuzzer
@dataclass
class FuzzStats:
    """What one run did and found."""

    frames: int = 0
    bytes: int = 0
    by_kind: Counter = field(default_factory=Counter)
    replies: Counter = field(default_factory=Counter)  # what the vehicle answered on the hostile link
    scripts: Counter = field(default_factory=Counter)  # mission scripts: name/result
    violations: list[str] = field(default_factory=list)
    exceptions: list[dict[str, Any]] = field(default_factory=list)
    signing_on: int = 0
    param_probes: int = 0
    param_unanswered: int = 0  # refused sets whose PARAM_VALUE did not come, and not for the output budget
    param_answer_shed: int = 0  # ... whose PARAM_VALUE the hostile link's output budget dropped
    param_reason_missing: int = 0  # ... whose STATUSTEXT did not come on the hostile link
    store_changes: int = 0  # ticks in which the stored mission or fence changed (with an acknowledgement)

    def violate(self, text: str) -> None:
        if len(self.violations) < 50:
            self.violations.append(text)


QUIET_TYPES = frozenset({"HEARTBEAT", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "MISSION_REQUEST_LIST", "TIMESYNC",
                         "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "REQUEST_DATA_STREAM"})
RESYNC = bytes(280)  # zeros that finish any frame a garbage start byte opened, so a scripted frame arrives whole
PROBE_WINDOW_TICKS = 80  # a refused PARAM_SET is answered within this many ticks (the link may queue it), 0.2 s
SIGNING_GAP_TICKS = 100  # one SETUP_SIGNING in flight at a time (its answer names its key), 0.25 s


class Fuzzer:
    """Drives one rig: the hostile station on :data:`FUZZ_CH`, the watching one on :data:`OBSERVER_CH`.

    ``restricted``: leave out what legitimately changes a flight (:data:`FLIGHT_COMMANDS`,
    :data:`FLIGHT_MESSAGES`, valid uploads). Every handler of the vehicle is wrapped so that an
    exception is recorded with the message that raised it (and still raised to the link, which counts it).
    """

    def __init__(self, rig: Rig, seed: int, kinds: tuple[str, ...] = TRAFFIC_KINDS, frames_per_tick: int = 8,
                 restricted: bool = False) -> None:
        self.rig = rig
        self.rng = random.Random(seed)
        self.kinds = kinds
        self.frames_per_tick = frames_per_tick
        self.restricted = restricted
        copter = rig.copter
        link = copter.gcs.link
        self.rx_per_tick = int(getattr(link, "rx_bytes_per_tick", 4096))
        handled = sorted(link.handlers)
        commands = tuple(sorted(copter.gcs.commands.table))
        if restricted:
            handled = [t for t in handled if t not in FLIGHT_MESSAGES]
            commands = tuple(c for c in commands if c not in FLIGHT_COMMANDS)
        self.handled = handled
        self.unhandled = sorted(c.msgname for c in mavlink.mavlink_map.values() if c.msgname not in link.handlers)
        self.ctx = FuzzContext(rig.sysid, commands, tuple(copter.params.names()), flying=restricted)
        self.values = HostileValues(self.rng, self.ctx)
        self.hostile = Station(rig, FUZZ_CH)
        self.observer = Station(rig, OBSERVER_CH)
        self.random_enc = FrameEncoder(7, 3)  # random frames: sender ids drawn per frame, never the scripts'
        for enc in (self.hostile.enc, self.observer.enc, self.random_enc):
            enc.timestamp_floor = self._timestamp_floor
        self.stats = FuzzStats()
        self.recent: deque[tuple[int, Any]] = deque(maxlen=200)  # the last messages handled: (µs, message)
        self.tick_count = 0
        self.script: MissionScript | None = None
        self.probe: ParamProbe | None = None
        self._signing_sent: tuple[bytes, int, int] | None = None  # key, initial timestamp, time sent (µs)
        self._signing_tick = -SIGNING_GAP_TICKS
        self._signing_base: tuple[int, int] | None = None  # (timestamp, µs) when signing went on
        self._heard_ts = 0  # the newest signing timestamp in a frame from the vehicle
        self.heartbeats: list[int] = []  # arrival times (µs) on the watching link
        self.reached: list[tuple[int, int]] = []  # (µs, seq) of MISSION_ITEM_REACHED on the watching link
        self.modes_seen: Counter = Counter()
        self.armed_ticks = 0  # ticks the vehicle was armed (the hostile traffic may arm it on the ground)
        self.max_alt_m = 0.0  # the highest the simulated vehicle went (truth, m above the ground origin)
        self._next_obs_hb_us = 0
        self._stores = self._read_stores()
        for mtype, handler in list(link.handlers.items()):
            link.handlers[mtype] = self._recording(mtype, handler)
        sched = copter.scheduler
        on_error = sched._on_error

        def task_error(task: str, err: Exception) -> None:  # called inside the scheduler's except clause
            if len(self.stats.exceptions) < MAX_EXCEPTIONS_KEPT:
                self.stats.exceptions.append({"t_us": self.rig.now_us, "task": task,
                                              "error": f"{type(err).__name__}: {err}",
                                              "where": traceback.format_exc(limit=-4),
                                              "recent_messages": [f"{t} {m}" for t, m in self.recent
                                                                  if m.get_type() not in QUIET_TYPES][-12:]})
            if on_error is not None:
                on_error(task, err)

        sched._on_error = task_error

    def _recording(self, mtype: str, handler: Callable[[Any, Any], None]) -> Callable[[Any, Any], None]:
        def wrapped(ch: Any, msg: Any) -> None:
            self.recent.append((self.rig.now_us, msg))
            try:
                handler(ch, msg)
            except Exception as err:
                if len(self.stats.exceptions) < MAX_EXCEPTIONS_KEPT:
                    self.stats.exceptions.append({
                        "t_us": self.rig.now_us, "message": mtype, "error": f"{type(err).__name__}: {err}",
                        "fields": str(msg), "frame_hex": bytes(msg.get_msgbuf()).hex(),
                        "where": traceback.format_exc(limit=-3)})
                raise
        return wrapped

    # -- signing ----------------------------------------------------------------------
    def _timestamp_floor(self) -> int:
        """Where the stations' signing timestamps must be: the key's initial timestamp plus the time since, or
        after the newest timestamp heard from the vehicle (as pymavlink moves its own up to what it hears)."""
        base = self._signing_base
        if base is None:
            return 0
        return max(base[0] + max(0, self.rig.now_us - base[1]) // 10, self._heard_ts + 1)

    def _hear_timestamps(self, msgs: list) -> None:
        for m in msgs:
            buf = m.get_msgbuf()
            if len(buf) > 25 and buf[0] == 0xFD and buf[2] & 1:  # a signed MAVLink 2 frame
                ts = int.from_bytes(bytes(buf[-12:-6]), "little")
                if ts > self._heard_ts:
                    self._heard_ts = ts

    def _signing_reply(self, msgs: list) -> None:
        for m in msgs:
            if m.get_type() != "STATUSTEXT":
                continue
            if m.text.startswith("Signing: on") and self._signing_sent is not None:
                key, ts, at = self._signing_sent
                self._signing_sent = None
                self._signing_base = (ts, at)
                for k, enc in enumerate((self.hostile.enc, self.observer.enc, self.random_enc)):
                    enc.signer = Signer(key, 10 + k, ts)
                self.stats.signing_on += 1
            elif m.text.startswith("Signing: off"):
                self._signing_base = None
                for enc in (self.hostile.enc, self.observer.enc, self.random_enc):
                    enc.signer = None

    # -- generating ---------------------------------------------------------------------
    def _random_ids(self) -> tuple[int, int]:
        r = self.rng
        sysid = r.choice((255, 255, 1, 0, 2, 42, 254, 245))
        compid = r.choice((0, 1, 191, 250, 158, 255, 190))
        if (sysid, compid) == GCS_IDS:
            compid = 191
        return sysid, compid

    def _random_frame(self, msg_type: str) -> tuple[bytes, type]:
        cls = message_class(msg_type)
        v = self.values
        values = {name: v.value(msg_type, name, ftype, alen) for name, ftype, alen in wire_fields(cls)}
        if self.restricted and msg_type in ("COMMAND_LONG", "COMMAND_INT") and values["command"] in FLIGHT_COMMANDS:
            # a small integer drawn for the command field happened to name one
            values["command"] = self.rng.choice(self.ctx.commands)
        return pack_payload(cls, values), cls

    def _note_setup_signing(self, cls: type, payload: bytes) -> None:
        """Remember the key and timestamp of a SETUP_SIGNING as the vehicle will read them (a short payload
        is zero-filled), to sign with them if the vehicle says it took it."""
        full = payload.ljust(cls.unpacker.size, b"\0")[:cls.unpacker.size]
        msg = dict(zip(cls.ordered_fieldnames, _unpack_fields(cls, full), strict=True))
        self._signing_sent = (bytes(msg["secret_key"]), int(msg["initial_timestamp"]), self.rig.now_us)
        self._signing_tick = self.tick_count

    def _one(self, kind: str) -> bytes | None:
        """One piece of hostile traffic of ``kind`` (None: nothing this time, e.g. a SETUP_SIGNING while another
        may be in flight)."""
        r = self.rng
        enc = self.random_enc
        if kind == "raw":
            return r.randbytes(r.randint(1, 300))
        if kind == "raw_magic":
            if r.random() < 0.8:
                n = r.randint(0, 255)
                signed = r.random() < 0.2
                return bytes((0xFD, n, 1 if signed else r.choice((0, 0, 2, 255)))) + r.randbytes(
                    7 + n + 2 + (13 if signed else 0))
            n = r.randint(0, 255)
            return bytes((0xFE, n)) + r.randbytes(4 + n + 2)
        sysid, compid = self._random_ids()
        if kind == "unknown_id":
            if r.random() < 0.5:
                payload, cls = self._random_frame(r.choice(self.unhandled))
                return enc.frame(cls.id, payload, cls.crc_extra, sysid, compid)
            msgid = r.randint(0, 0xFFFFFF)
            while msgid in mavlink.mavlink_map:
                msgid = r.randint(0, 0xFFFFFF)
            return enc.frame(msgid, r.randbytes(r.randint(0, 60)), r.randint(0, 255), sysid, compid)
        msg_type = r.choice(self.handled)
        if msg_type == "SETUP_SIGNING" and self.tick_count - self._signing_tick < SIGNING_GAP_TICKS:
            return None
        payload, cls = self._random_frame(msg_type)
        if kind == "truncated":
            payload = payload[:r.randint(0, max(0, len(payload) - 1))]
            if self.restricted and msg_type in ("COMMAND_LONG", "COMMAND_INT"):
                full = payload.ljust(cls.unpacker.size, b"\0")
                fields = dict(zip(cls.ordered_fieldnames, _unpack_fields(cls, full), strict=True))
                if fields["command"] in FLIGHT_COMMANDS:  # the zero-filled command names one (20 of 0x3014)
                    return None
        elif kind == "oversized":
            payload += r.randbytes(r.randint(1, max(1, 255 - len(payload))))
        if msg_type == "SETUP_SIGNING":
            self._note_setup_signing(cls, payload)
        if kind in ("truncated", "oversized"):
            return enc.frame(cls.id, payload, cls.crc_extra, sysid, compid, trim=False)
        data = enc.frame(cls.id, payload, cls.crc_extra, sysid, compid)
        if kind == "corrupt":
            b = bytearray(data)
            for _ in range(r.randint(1, 3)):
                b[r.randrange(len(b))] = r.getrandbits(8)
            return bytes(b)
        return data

    # -- scripts ------------------------------------------------------------------------
    def _start_script(self) -> bytes:
        s = make_mission_script(self.rng, allow_valid=not self.restricted)
        if self.restricted and s.mission_type == 0 and s.count == 0:
            s = MissionScript("no_space", 0, 1025, [])
        s.last_us = self.rig.now_us
        self.script = s
        self.stats.by_kind["mission"] += 1
        return self._count(s)

    def _count(self, s: MissionScript) -> bytes:
        return RESYNC + self.hostile.enc.message("MISSION_COUNT", {
            "target_system": self.rig.sysid, "target_component": VEHICLE_COMPID, "count": s.count,
            "mission_type": s.mission_type})

    def _script_replies(self, msgs: list) -> bytes:
        """Answer the vehicle's requests and acknowledgements for the scripted upload; returns what to send."""
        s = self.script
        if s is None:
            return b""
        out = b""
        for m in msgs:
            t = m.get_type()
            if not t.startswith("MISSION_") or getattr(m, "mission_type", None) != s.mission_type \
                    or (getattr(m, "target_system", None), getattr(m, "target_component", None)) != GCS_IDS:
                continue
            if t == "MISSION_ACK":
                s.result = m.type
                k = msgs.index(m)
                self._script_done(s, overwritten=any(_changes_store(later) for later in msgs[k + 1:]))
                return out
            if t not in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                continue
            k = m.seq
            s.last_us = self.rig.now_us
            if s.stop_at is not None and k >= s.stop_at:
                continue
            if s.cancel_at is not None and k == s.cancel_at:
                out += RESYNC + self.hostile.enc.message("MISSION_ACK", {
                    "target_system": self.rig.sysid, "target_component": VEHICLE_COMPID,
                    "type": MAV.MAV_MISSION_ERROR, "mission_type": s.mission_type})
                s.result = -1  # cancelled by us: nothing stored
                self._script_done(s)
                return out
            if s.restart_at is not None and k == s.restart_at:
                s.restart_at = None
                out += self._count(s)
                continue
            wrong = s.wrong.get(k)
            send = wrong.pop(0) if wrong else k
            if not 0 <= send < len(s.items):
                send = k
            if not 0 <= send < len(s.items):
                continue
            mtype, fields = s.items[send]
            values = dict(fields, seq=send, target_system=self.rig.sysid, target_component=VEHICLE_COMPID,
                          mission_type=s.mission_type, autocontinue=fields.get("autocontinue", 1))
            out += RESYNC + self.hostile.enc.message(mtype, values)
            self.stats.by_kind["mission"] += 1
        if self.rig.now_us - s.last_us > SCRIPT_TIMEOUT_US:
            s.result = -2
            self._script_done(s)
        return out

    def _script_done(self, s: MissionScript, overwritten: bool = False) -> None:
        """The scripted upload ended (``overwritten``: another change was acknowledged after it in the tick)."""
        self.script = None
        result = {-1: "cancelled", -2: "no answer"}.get(s.result, str(s.result))
        self.stats.scripts[f"{s.name}:{result}"] += 1
        accepted = s.result == MAV.MAV_MISSION_ACCEPTED
        if accepted and not s.valid and s.count > 0:
            self.stats.violate(f"hostile upload {s.name} (type {s.mission_type}) was ACCEPTED")
        if accepted and s.valid and not overwritten:
            self._check_stored(s)

    def _check_stored(self, s: MissionScript) -> None:
        """A valid upload was accepted: the store holds exactly what was sent (legacy degrees as float32)."""
        copter = self.rig.copter
        store = copter.mission if s.mission_type == 0 else copter.polyfence.store
        got = store.items
        if len(got) != s.count:
            self.stats.violate(f"{s.name}: {len(got)} items stored, {s.count} sent")
            return
        for k, (mtype, f) in enumerate(s.items):
            it = got[k]
            if mtype == "MISSION_ITEM":
                x = round(float32(f.get("x", 0)) * 1e7) if it.frame in mi.GLOBAL_FRAMES else it.x
                y = round(float32(f.get("y", 0)) * 1e7) if it.frame in mi.GLOBAL_FRAMES else it.y
            else:
                x, y = f.get("x", 0), f.get("y", 0)
            want = (f.get("command", 0), x, y, float32(f.get("z", 0.0)), float32(f.get("param1", 0.0)))
            have = (it.command, it.x, it.y, float32(it.z), float32(it.param1))
            if want != have:
                self.stats.violate(f"{s.name}: item {k} stored as {have}, sent {want}")
                return

    def _param_probe(self) -> bytes:
        probe, values = make_param_probe(self.rng, self.rig.copter)
        probe.sent_tick = self.tick_count
        probe.shed_before = self._shed("PARAM_VALUE")
        probe.lost_before = self._lost()
        self.probe = probe
        self.stats.param_probes += 1
        self.stats.by_kind["param"] += 1
        return RESYNC + self.hostile.enc.message("PARAM_SET", dict(values, target_system=self.rig.sysid,
                                                                   target_component=VEHICLE_COMPID))

    def _watch_probe(self, msgs: list) -> None:
        """A refused PARAM_SET: never stored (nor echoed with the refused value); answered with a PARAM_VALUE
        and a STATUSTEXT within :data:`PROBE_WINDOW_TICKS`."""
        probe = self.probe
        if probe is None:
            return
        for m in msgs:
            t = m.get_type()
            if t == "STATUSTEXT":
                if (probe.name is None and m.text.startswith("Unknown parameter")) or \
                        (probe.name is not None and m.text.startswith(probe.name + ":")):
                    probe.reason = True
            elif t == "PARAM_VALUE" and probe.name is not None and m.param_id == probe.name:
                probe.answered = True
                if probe.value is not None and _same_f32(m.param_value, probe.value) \
                        and not _same_f32(probe.value, probe.old):
                    self.stats.violate(f"PARAM_SET {probe.name} = {probe.value} was taken (PARAM_VALUE echoes it)")
            elif t == "PARAM_VALUE" and probe.name is None and m.param_id.encode("latin-1") == probe.raw_name \
                    and probe.raw_name:
                self.stats.violate(f"PARAM_SET of unknown {probe.raw_name!r} answered as if it existed")
        if probe.name is not None and probe.value is not None:
            held = float(self.rig.copter.params.get(probe.name))
            if _same_f32(held, probe.value) and not _same_f32(probe.value, probe.old):
                self.stats.violate(f"PARAM_SET {probe.name} = {probe.value} was stored")
        done = (probe.answered or probe.name is None) and probe.reason
        if done or self.tick_count - probe.sent_tick >= PROBE_WINDOW_TICKS:
            if probe.name is not None and not probe.answered:
                if self._shed("PARAM_VALUE") > probe.shed_before:
                    self.stats.param_answer_shed += 1  # the link's output budget dropped it (low priority)
                elif self._lost() > probe.lost_before:
                    self.stats.param_unanswered += 1  # the set itself may not have been taken in
                else:
                    self.stats.param_unanswered += 1
                    self.stats.violate(f"refused PARAM_SET of {probe.name} not answered with a PARAM_VALUE")
            if not probe.reason:
                self.stats.param_reason_missing += 1
            self.probe = None

    # -- the tick -------------------------------------------------------------------------
    def _read_stores(self) -> tuple[bytes | None, bytes | None]:
        return self.rig.storage(MISSION_STORAGE_NAME), self.rig.storage(FENCE_STORAGE_NAME)

    def _check_stores(self, msgs: list, sent: bytes, dropped_critical: bool) -> None:
        """The stored mission and fence change only in a tick whose replies acknowledge a change (or whose
        acknowledgements the link's output budget may have dropped: ``dropped_critical``)."""
        before = self._stores
        after = self._read_stores()
        self._stores = after
        if before == after:
            return
        self.stats.store_changes += 1
        acks_m = any(m.get_type() == "MISSION_ACK" and m.type == MAV.MAV_MISSION_ACCEPTED
                     and m.mission_type in (0, 255) for m in msgs)
        acks_f = any(m.get_type() == "MISSION_ACK" and m.type == MAV.MAV_MISSION_ACCEPTED
                     and m.mission_type in (1, 255) for m in msgs)
        storage_ack = any(m.get_type() == "COMMAND_ACK" and m.result == MAV.MAV_RESULT_ACCEPTED
                          and m.command in (MAV.MAV_CMD_PREFLIGHT_STORAGE, MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)
                          for m in msgs)
        for k, (what, acked) in enumerate((("mission", acks_m), ("fence", acks_f))):
            if before[k] != after[k] and not (acked or storage_ack or dropped_critical):
                self.stats.violate(f"stored {what} changed at t={self.rig.now_us / 1e6:.4f} s without an ACCEPTED "
                                   f"acknowledgement (recent bytes {sent[:64].hex()}...)")

    def _observer_tick(self) -> None:
        """The watching station: what the vehicle sent it this tick, and its own 1 Hz HEARTBEAT."""
        obs = self.observer
        now = self.rig.now_us
        if now >= self._next_obs_hb_us:
            self._next_obs_hb_us = now + 1_000_000
            obs.send("HEARTBEAT", type=MAV.MAV_TYPE_GCS, autopilot=MAV.MAV_AUTOPILOT_INVALID, mavlink_version=3)
        for m in obs.receive():
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcComponent() == VEHICLE_COMPID:
                self.heartbeats.append(now)
                self.modes_seen[m.custom_mode] += 1
            elif t == "MISSION_ITEM_REACHED":
                self.reached.append((now, m.seq))

    def _shed(self, msg_type: str) -> int:
        """Messages of ``msg_type`` the hostile link's output budget has dropped so far (0 without one)."""
        ch = self.rig.copter.gcs.link.channels[FUZZ_CH]
        return int(getattr(ch.stats, "tx_dropped_types", {}).get(msg_type, 0))

    def _lost(self) -> int:
        """Messages the vehicle did not take in on the hostile link: its receive queue was full, or signing
        refused them."""
        ch = self.rig.copter.gcs.link.channels[FUZZ_CH]
        c = self.rig.copter.gcs.signing.counters
        return int(getattr(ch.stats, "rx_dropped", 0)) + c.unsigned_rejected + c.bad_signature + c.replayed

    def _critical_dropped(self) -> int:
        ch = self.rig.copter.gcs.link.channels[FUZZ_CH]
        dropped = getattr(ch.stats, "tx_dropped", None)
        return int(dropped[0]) if dropped else 0

    def step(self, fuzz: bool = True) -> None:
        """One tick: the hostile bytes (when ``fuzz``; as many as the link reads in a tick, less what still
        waits in the HAL), the watching station's heartbeat, the vehicle's tick, the checks on what came back."""
        rig = self.rig
        self.ctx.sysid = rig.sysid
        self.tick_count += 1
        r = self.rng
        chunks: list[bytes] = []
        stats = self.stats
        if fuzz:
            budget = min(RX_BUDGET_BYTES, 2 * self.rx_per_tick) - len(rig.hal.rx[FUZZ_CH])
            size = 0
            for _ in range(self.frames_per_tick):
                if size > budget - MAX_ITEM_BYTES:
                    break
                kind = r.choice(self.kinds)
                if kind == "mission":
                    if self.script is not None:
                        continue
                    data = self._start_script()
                elif kind == "param":
                    if self.probe is not None:
                        continue
                    data = self._param_probe()
                else:
                    one = self._one(kind)
                    if one is None:
                        continue
                    data = one
                    stats.by_kind[kind] += 1
                chunks.append(data)
                size += len(data)
                stats.frames += 1
        data = b"".join(chunks)
        if data:
            rig.feed(FUZZ_CH, data)
            stats.bytes += len(data)
        dropped = self._critical_dropped()
        rig.tick()
        if rig.copter.armed:
            self.armed_ticks += 1
            if rig.sim is not None:
                self.max_alt_m = max(self.max_alt_m, -rig.sim.physics.truth().pos_ned_m[2])
        msgs = self.hostile.receive()
        for m in msgs:
            stats.replies[m.get_type()] += 1
        self._observer_tick()
        if self._signing_base is not None:
            self._hear_timestamps(msgs)
        self._signing_reply(msgs + self.observer.inbox)
        self._check_stores(msgs + self.observer.inbox, data, self._critical_dropped() != dropped)
        self._watch_probe(msgs)
        follow = self._script_replies(msgs)
        if follow:
            rig.feed(FUZZ_CH, follow)
            stats.bytes += len(follow)


    # -- the watching station's own requests ------------------------------------------
    def run_until(self, done: Callable[[], bool], timeout_s: float, fuzz: bool = False) -> bool:
        """Step (fuzzing when ``fuzz``) until ``done()`` or ``timeout_s`` s of simulated time; True if done."""
        end = self.rig.now_us + round(timeout_s * 1e6)
        while self.rig.now_us < end:
            self.step(fuzz)
            if done():
                return True
        return False

    def observer_upload(self, items: list[tuple[str, dict[str, Any]]], mission_type: int = 0) -> int | None:
        """Upload ``items`` from the watching station; returns the MISSION_ACK's result (None: no answer)."""
        obs = self.observer
        rig = self.rig
        result: list[int] = []
        obs.send("MISSION_COUNT", target_system=rig.sysid, target_component=VEHICLE_COMPID, count=len(items),
                 mission_type=mission_type)

        def answer() -> bool:
            for m in obs.inbox:
                t = m.get_type()
                if t == "MISSION_ACK" and m.mission_type == mission_type:
                    result.append(m.type)
                    return True
                if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.seq < len(items):
                    mtype, f = items[m.seq]
                    obs.send(mtype, **dict(f, seq=m.seq, target_system=rig.sysid, target_component=VEHICLE_COMPID,
                                           mission_type=mission_type, autocontinue=1))
            return False

        self.run_until(answer, 5.0)
        return result[0] if result else None

    def observer_command(self, command: int, *params: float) -> int | None:
        """A COMMAND_LONG from the watching station; returns the COMMAND_ACK result (None: no answer)."""
        p = (list(params) + [0.0] * 7)[:7]
        obs = self.observer
        obs.send("COMMAND_LONG", target_system=self.rig.sysid, target_component=VEHICLE_COMPID, command=command,
                 **{f"param{k + 1}": v for k, v in enumerate(p)})
        got: list[int] = []

        def acked() -> bool:
            got.extend(m.result for m in obs.inbox if m.get_type() == "COMMAND_ACK" and m.command == command)
            return bool(got)

        self.run_until(acked, 2.0)
        return got[0] if got else None

    def read_all_params(self) -> dict[int, tuple[str, float]]:
        """PARAM_REQUEST_LIST from the watching station, then PARAM_REQUEST_READ by index for what the list
        did not bring within 2 s (its pace is SRn_PARAMS, which the traffic may have set low): index ->
        (name, value) of every PARAM_VALUE received."""
        obs = self.observer
        obs.send("PARAM_REQUEST_LIST", target_system=self.rig.sysid, target_component=VEHICLE_COMPID)
        got: dict[int, tuple[str, float]] = {}
        total = [len(self.rig.copter.params)]

        def collect() -> bool:
            for m in obs.inbox:
                if m.get_type() == "PARAM_VALUE" and m.param_index != 65535:
                    got[m.param_index] = (m.param_id, m.param_value)
                    total[0] = m.param_count
            return len(got) >= total[0]

        if self.run_until(collect, 2.0):
            return got
        for _ in range(3):  # each missing one by index, a few per tick
            missing = [k for k in range(total[0]) if k not in got]
            for start in range(0, len(missing), 4):
                for k in missing[start:start + 4]:
                    obs.send("PARAM_REQUEST_READ", target_system=self.rig.sysid, target_component=VEHICLE_COMPID,
                             param_index=k)
                self.step(False)
                collect()
            if self.run_until(collect, 0.5):
                break
        return got

    def download_mission(self) -> list | None:
        """MISSION_REQUEST_LIST and every item from the watching station (None: no complete answer)."""
        obs = self.observer
        rig = self.rig
        obs.send("MISSION_REQUEST_LIST", target_system=rig.sysid, target_component=VEHICLE_COMPID)
        state: dict[str, Any] = {"count": None, "items": {}}

        def collect() -> bool:
            for m in obs.inbox:
                t = m.get_type()
                if t == "MISSION_COUNT" and m.mission_type == 0 and state["count"] is None:
                    state["count"] = m.count
                    if m.count:
                        obs.send("MISSION_REQUEST_INT", target_system=rig.sysid, target_component=VEHICLE_COMPID,
                                 seq=0)
                elif t == "MISSION_ITEM_INT" and m.mission_type == 0 and state["count"] is not None:
                    state["items"][m.seq] = m
                    if m.seq + 1 < state["count"]:
                        obs.send("MISSION_REQUEST_INT", target_system=rig.sysid, target_component=VEHICLE_COMPID,
                                 seq=m.seq + 1)
            return state["count"] is not None and len(state["items"]) >= state["count"]

        if not self.run_until(collect, 5.0):
            return None
        return [state["items"][k] for k in range(state["count"])]


# ---------------------------------------------------------------------- the checks after
def _check_heartbeat(fz: Fuzzer, t0_us: int, t1_us: int) -> float:
    """The vehicle's HEARTBEAT on the watching link between ``t0_us`` and ``t1_us`` (µs): 1 Hz, no gap over
    1.05 s; returns the rate, Hz."""
    beats = [t for t in fz.heartbeats if t0_us <= t <= t1_us]
    span = (t1_us - t0_us) * 1e-6
    if len(beats) < 2:
        fz.stats.violate(f"{len(beats)} heartbeats in {span:.1f} s on the watching link")
        return 0.0
    gaps = [(b - a) * 1e-6 for a, b in itertools.pairwise(beats)]
    rate = (len(beats) - 1) / ((beats[-1] - beats[0]) * 1e-6)
    if max(gaps) > 1.05 or not 0.95 <= rate <= 1.05 or len(beats) < math.floor(span) - 1:
        fz.stats.violate(f"heartbeat {rate:.3f} Hz, longest gap {max(gaps):.3f} s, {len(beats)} in {span:.1f} s")
    return rate


def _check_params(fz: Fuzzer) -> int:
    """Every parameter finite and within its range, in the registry and as PARAM_REQUEST_LIST reads it back."""
    reg = fz.rig.copter.params
    bad = 0
    for name in reg.names():
        v = float(reg.get(name))
        meta = reg.meta(name)
        if not math.isfinite(v) or not meta.min <= v <= meta.max or (meta.integer and v != round(v)):
            fz.stats.violate(f"parameter {name} = {v} (range {meta.min:g}..{meta.max:g})")
            bad += 1
    got = fz.read_all_params()
    names = reg.names()
    if len(got) != len(names):
        fz.stats.violate(f"PARAM_REQUEST_LIST gave {len(got)} of {len(names)} parameters")
    for index, (name, value) in got.items():
        if not 0 <= index < len(names) or names[index] != name:
            fz.stats.violate(f"PARAM_VALUE index {index} named {name!r}")
            bad += 1
            continue
        meta = reg.meta(name)
        if not math.isfinite(value) or value != float32(float(reg.get(name))) \
                or not float32(meta.min) <= value <= float32(meta.max):
            fz.stats.violate(f"PARAM_VALUE {name} = {value} (held {reg.get(name)})")
            bad += 1
    return bad


def _check_mission_download(fz: Fuzzer) -> None:
    """No upload left open, and a download from the watching station gives the stored mission."""
    copter = fz.rig.copter
    if copter.gcs.missions.uploading:
        fz.stats.violate("an upload is still in progress after the quiet time")
    got = fz.download_mission()
    stored = copter.mission.items
    if got is None:
        fz.stats.violate("mission download did not complete")
        return
    if len(got) != len(stored):
        fz.stats.violate(f"mission download: {len(got)} items, {len(stored)} stored")
        return
    for it, m in zip(stored[1:], got[1:], strict=True):
        if (it.command, it.frame, it.x, it.y, float32(it.z)) != (m.command, m.frame, m.x, m.y, m.z):
            fz.stats.violate(f"mission download: item {it.seq} differs from the stored one")
            return


def _fly_mission(fz: Fuzzer, seconds: float) -> int:
    """Put the SITL vehicle in the air on a mission in AUTO long enough for ``seconds`` of fuzzing; returns
    the current mission seq when it is on its way."""
    rig = fz.rig
    copter = rig.copter
    if not fz.run_until(lambda: copter.prearm_check()[0] and copter.home_ned_m is not None, 30.0):
        raise RuntimeError(f"SITL vehicle not ready to arm: {copter.prearm_check()[1]}")
    legs = min(40, math.ceil(seconds * 5.0 / 20.0) + 3)  # 20 m legs at WPNAV_SPEED's 5 m/s, with a margin
    if fz.observer_upload(valid_mission(legs)) != MAV.MAV_MISSION_ACCEPTED:
        raise RuntimeError("mission upload refused")
    if fz.observer_command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) != MAV.MAV_RESULT_ACCEPTED:
        raise RuntimeError("arming refused")
    if fz.observer_command(MAV.MAV_CMD_DO_SET_MODE, 1.0, 3.0) != MAV.MAV_RESULT_ACCEPTED:
        raise RuntimeError("AUTO refused")
    runner = copter.auto.runner
    if not fz.run_until(lambda: runner.current_seq >= 3, 40.0):
        raise RuntimeError("the mission did not get going")
    return runner.current_seq


def _take_off_guided(fz: Fuzzer, alt_m: float = 5.0) -> None:
    """Put the SITL vehicle in the air in GUIDED, ``alt_m`` up, from the watching station."""
    rig = fz.rig
    copter = rig.copter
    if not fz.run_until(lambda: copter.prearm_check()[0] and copter.home_ned_m is not None, 30.0):
        raise RuntimeError(f"SITL vehicle not ready to arm: {copter.prearm_check()[1]}")
    if fz.observer_command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) != MAV.MAV_RESULT_ACCEPTED:
        raise RuntimeError("arming refused")
    if fz.observer_command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) != MAV.MAV_RESULT_ACCEPTED:
        raise RuntimeError("take-off refused")
    if not fz.run_until(lambda: -rig.sim.physics.truth().pos_ned_m[2] > alt_m - 1.0, 30.0):
        raise RuntimeError("the take-off did not climb")


def _check_flying(fz: Fuzzer, seq0: int, t0_us: int) -> dict[str, Any]:
    """The mission went on while fuzzed from ``t0_us`` (µs): items reached, still AUTO, airborne above 5 m."""
    copter = fz.rig.copter
    runner = copter.auto.runner
    reached = [s for t, s in fz.reached if t >= t0_us]
    truth = copter.hal.truth_state()
    alt = -truth.pos_ned_m[2] if truth is not None else math.nan
    out = {"seq_start": seq0, "seq_end": runner.current_seq, "reached": reached, "mode": copter.modes.number,
           "armed": copter.armed, "altitude_m": round(alt, 2)}
    if not reached or runner.current_seq <= seq0:
        fz.stats.violate(f"the mission stopped progressing: seq {seq0} -> {runner.current_seq}, reached {reached}")
    if copter.modes.number != 3 or not copter.flying:
        fz.stats.violate(f"no longer flying the mission: mode {copter.modes.number}, flying {copter.flying}")
    if not alt > 5.0:
        fz.stats.violate(f"altitude {alt:.1f} m during the mission (10 m planned)")
    return out


def _run_one(seed: int, seconds: float, mode: str, kinds: tuple[str, ...], frames_per_tick: int) -> dict[str, Any]:
    """One run of :func:`fuzz_vehicle` on a fresh vehicle of ``mode``."""
    rig = Rig(mode, seed)
    try:
        fz = Fuzzer(rig, seed, kinds, frames_per_tick, restricted=mode == "flying")
        flying: dict[str, Any] = {}
        seq0 = 0
        if mode == "flying":
            seq0 = _fly_mission(fz, seconds)
        else:
            fz.run_until(lambda: False, 0.5)  # the watching station is heard
            if fz.observer_upload(valid_mission(3)) != MAV.MAV_MISSION_ACCEPTED:
                fz.stats.violate("the initial mission upload was refused")
            if mode == "sitl":
                _take_off_guided(fz)
        fz._stores = fz._read_stores()
        errors0 = rig.handler_errors(), rig.task_errors()
        t0 = rig.now_us
        wall0 = time.perf_counter()
        vehicle0 = rig.vehicle_s
        fz.run_until(lambda: False, seconds, fuzz=True)
        wall = time.perf_counter() - wall0
        vehicle_s = rig.vehicle_s - vehicle0
        t1 = rig.now_us
        if mode == "flying":
            flying = _check_flying(fz, seq0, t0)
        fz.script = None
        fz.run_until(lambda: False, SETTLE_S)
        hb_rate = _check_heartbeat(fz, t0, rig.now_us)
        handler_errors = rig.handler_errors() - errors0[0]
        task_errors = rig.task_errors() - errors0[1]
        if handler_errors:
            fz.stats.violate(f"{handler_errors} handler exceptions")
        if task_errors:
            fz.stats.violate(f"{task_errors} scheduler task exceptions")
        _check_mission_download(fz)
        bad_params = _check_params(fz)
        st = fz.stats
        copter = rig.copter
        result = {
            "mode": mode, "seed": seed, "sim_s": round((t1 - t0) * 1e-6, 3), "wall_s": round(wall, 3),
            "frames": st.frames, "bytes": st.bytes, "frames_per_s": round(st.frames / wall, 1) if wall > 0 else 0.0,
            "vehicle_s": round(vehicle_s, 3), "handler_exceptions": handler_errors, "task_exceptions": task_errors,
            "by_kind": dict(st.by_kind), "replies": dict(st.replies.most_common(12)), "scripts": dict(st.scripts),
            "param_probes": st.param_probes, "param_unanswered": st.param_unanswered,
            "param_answer_shed": st.param_answer_shed,
            "param_reason_missing": st.param_reason_missing, "store_changes": st.store_changes,
            "bad_params": bad_params, "signing_turned_on": st.signing_on, "heartbeat_hz": round(hb_rate, 4),
            "rx_bad": sum(ch.stats.rx_bad for ch in copter.gcs.link.channels),
            "nonfinite": {"estimates": getattr(copter.ahrs, "nonfinite_estimates", 0),
                          "outputs": copter.nonfinite_outputs},
            "vehicle": {"armed_s": round(fz.armed_ticks * TICK_US * 1e-6, 2), "max_alt_m": round(fz.max_alt_m, 2),
                        "modes": sorted(fz.modes_seen), "reboots": copter.reboots},
            "violations": list(st.violations), "exceptions": list(st.exceptions),
        }
        if flying:
            result["flying"] = flying
        result["ok"] = not st.violations
        return result
    finally:
        rig.close()


def fuzz_vehicle(seed: int, seconds: float, mode: str = "all", *, kinds: tuple[str, ...] | None = None,
                 frames_per_tick: int = 8) -> dict[str, Any]:
    """Throw ``seconds`` of simulated time of hostile traffic at a vehicle and check it afterwards.

    ``mode``: ``"ground"``, ``"sitl"``, ``"flying"`` (see the module docstring) or ``"all"`` (each of the
    three, ``seconds`` each). ``kinds``: a subset of :data:`TRAFFIC_KINDS` (default: all of them);
    ``frames_per_tick``: hostile frames written per 2.5 ms tick at most (8: 3200 per simulated second).

    Returns ``frames``, ``frames_per_s`` (per wall-clock second of the fuzzing, harness included),
    ``handler_exceptions``, ``by_kind`` and the rest described in the module docstring; ``ok`` is True
    when no check failed. With ``"all"``, the totals and ``runs``: the three results.
    """
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be a positive number, got {seconds}")
    kinds = TRAFFIC_KINDS if kinds is None else tuple(kinds)
    unknown = set(kinds) - set(TRAFFIC_KINDS)
    if unknown or not kinds:
        raise ValueError(f"kinds must be among {', '.join(TRAFFIC_KINDS)}, got {sorted(unknown) or 'none'}")
    if mode != "all":
        return _run_one(seed, seconds, mode, kinds, frames_per_tick)
    runs = [_run_one(seed, seconds, m, kinds, frames_per_tick) for m in MODES]
    by_kind: Counter = Counter()
    for r in runs:
        by_kind.update(r["by_kind"])
    frames = sum(r["frames"] for r in runs)
    wall = sum(r["wall_s"] for r in runs)
    return {"mode": "all", "seed": seed, "sim_s": sum(r["sim_s"] for r in runs), "wall_s": round(wall, 3),
            "frames": frames, "frames_per_s": round(frames / wall, 1) if wall > 0 else 0.0,
            "handler_exceptions": sum(r["handler_exceptions"] for r in runs),
            "task_exceptions": sum(r["task_exceptions"] for r in runs), "by_kind": dict(by_kind),
            "violations": [f"{r['mode']}: {v}" for r in runs for v in r["violations"]],
            "ok": all(r["ok"] for r in runs), "runs": runs}


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl.fuzz [--seed N] [--seconds S] [--mode M]``: one run, its result as JSON."""
    import argparse
    import json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds of fuzzing (per mode)")
    ap.add_argument("--mode", default="all", choices=(*MODES, "all"))
    ap.add_argument("--frames-per-tick", type=int, default=8)
    args = ap.parse_args(argv)
    res = fuzz_vehicle(args.seed, args.seconds, args.mode, frames_per_tick=args.frames_per_tick)
    print(json.dumps(res, default=str))
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
