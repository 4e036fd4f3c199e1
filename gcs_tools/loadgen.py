"""A load generator for the vehicle's MAVLink links: many ground stations on a few links, and floods.

Used by ``tests/sitl/test_link_load.py`` (the vehicle stepped by the test, time = simulated µs) and by
``bench/link_stress.py`` (``quadarm sitl`` in its own process, time = the wall clock); every time here is
whatever the ``clock_us`` callable given says, in µs.

A vehicle has few links (the SITL four: UDP channel 0, TCP 1-3), so ground stations share them, as they
do behind a MAVLink router (mavlink-router, MAVProxy's ``--out``): a :class:`Port` is one link's socket
(a pymavlink connection), a :class:`Station` one ground station on it with its own system id and encoder.
Every message the vehicle sends on a link reaches every station on it (the router forwards it all); a
station takes as its own only what is broadcast or addressed to it (``target_system``) and counts the
rest. A station's behaviour is a script, a generator resumed once per :meth:`Station.step` (``yield`` =
"until the next step"), so its answers go out as soon as the caller steps it: after every FCU tick in a
test, every loop pass in the benchmark.

The scenario of the issue ("8 ground stations at once"): :func:`pilot_script` flies the route in AUTO and
starts it again whenever an upload replaced it in flight; :func:`load_script` requests streams, reads the
whole parameter list, then cycles through a parameter set, uploads of the route with a tag of its own
(NAV_WAYPOINT's unused param2, so every downloaded item says which upload it came from) and downloads;
:func:`check_download` says whether a download holds only items of accepted uploads. :class:`Flooder`
writes pre-encoded frames (:func:`flood_frames`) at a given rate.
"""

from __future__ import annotations

import math
import os
import random
import struct
from collections import Counter
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil speaks MAVLink 2 only when asked, before import

from pymavlink import mavutil

mavutil.set_dialect("ardupilotmega")
MAV = mavutil.mavlink

GCS_COMPID = MAV.MAV_COMP_ID_MISSIONPLANNER  # 190
VEHICLE_SYSID = 1
VEHICLE_COMPID = 1
PARAM_INDEX_NONE = 65535  # PARAM_VALUE.param_index of a value not sent as part of the list
M_PER_DEG_LAT = 111_195.0  # metres per degree of latitude (spherical earth, as fcu/geo.py)
STREAM_HZ = 10  # REQUEST_DATA_STREAM (all groups) by the first station of each link, Hz
QUAT_INTERVAL_US = 50_000  # SET_MESSAGE_INTERVAL of ATTITUDE_QUATERNION by the second (20 Hz), µs
# Messages the vehicle addresses to the requester (target_system / target_component).
TARGETED = frozenset({"COMMAND_ACK", "MISSION_ACK", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
                      "MISSION_REQUEST_INT", "MISSION_REQUEST"})
# One parameter per load station, harmless in an AUTO flight that neither lands nor returns, and its base value.
STATION_PARAMS = (("RTL_ALT", 1600), ("RTL_LOIT_TIME", 4000), ("RTL_ALT_FINAL", 100), ("RTL_CLIMB_MIN", 50),
                  ("DISARM_DELAY", 12), ("FS_GCS_TIMEOUT", 6), ("FS_EKF_TIME", 21), ("PLDP_DELAY", 3))
_F32 = struct.Struct("<f")


def float32(x: float) -> float:
    """``x`` as the float32 a MAVLink float field carries."""
    return _F32.unpack(_F32.pack(x))[0]


ITEM_FIELDS = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "param4", "x", "y", "z")


def item_tuple(m: object) -> tuple:
    """The fields that say what a mission item is (a MISSION_ITEM_INT or a stored item), floats as float32."""
    out: list[object] = []
    for name in ITEM_FIELDS:
        v = getattr(m, name)
        if isinstance(v, float):
            v = "nan" if math.isnan(v) else float32(v)
        out.append(v)
    return tuple(out)


@dataclass(slots=True)
class Rx:
    """One message as received: the time it arrived at (µs of the generator's clock) and the message."""

    t_us: int
    msg: object

    @property
    def type(self) -> str:
        return self.msg.get_type()


# ---------------------------------------------------------------------- missions
def route_items(tag: float, home: tuple[float, float, float], alt_m: float = 4.0, side_m: float = 15.0,
                laps: int = 2) -> list:
    """MISSION_ITEM_INT messages: home (lat, lon in deg, ground altitude in m AMSL), take-off to ``alt_m`` (m
    above home), then ``laps`` laps of a square of ``side_m`` (m) north-east of home; every waypoint carries
    ``tag`` in param2 (unused by NAV_WAYPOINT)."""
    lat, lon, ground = home
    dlat = side_m / M_PER_DEG_LAT
    dlon = side_m / (M_PER_DEG_LAT * math.cos(math.radians(lat)))

    def item(seq: int, command: int, frame: int, la: float, lo: float, z: float, p2: float = 0.0) -> object:
        return MAV.MAVLink_mission_item_int_message(VEHICLE_SYSID, VEHICLE_COMPID, seq, frame, command, 0, 1, 0.0,
                                                    p2, 0.0, 0.0, round(la * 1e7), round(lo * 1e7), z,
                                                    MAV.MAV_MISSION_TYPE_MISSION)

    rel = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT
    items = [item(0, MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_FRAME_GLOBAL, lat, lon, ground),
             item(1, MAV.MAV_CMD_NAV_TAKEOFF, rel, 0.0, 0.0, alt_m)]
    for _ in range(laps):
        for n, e in ((dlat, 0.0), (dlat, dlon), (0.0, dlon), (0.0, 0.0)):
            items.append(item(len(items), MAV.MAV_CMD_NAV_WAYPOINT, rel, lat + n, lon + e, alt_m, tag))
    return items


def tag_of(item: object) -> float:
    """The upload tag a route item carries (param2, as float32)."""
    return float32(item.param2)


# ---------------------------------------------------------------------- links and stations
class Port:
    """One vehicle link as a router's end: a pymavlink connection shared by several :class:`Station` s.

    Messages come in by :meth:`deliver` (the caller reads the socket: :meth:`poll`, or a test's client
    handler); each goes to every member. ``inbox`` keeps all of them; ``foreign`` the targeted ones
    addressed to no member (an answer gone to the wrong link)."""

    def __init__(self, conn: object, channel: int, clock_us: Callable[[], int]) -> None:
        self.conn = conn
        self.channel = channel
        self.clock_us = clock_us
        self.members: list[Station] = []
        self.inbox: list[Rx] = []
        self.foreign: list[Rx] = []

    def write(self, data: bytes) -> None:
        """A member's bytes onto the link's socket."""
        self.conn.write(data)

    def poll(self) -> int:
        """Read and deliver every message waiting on the socket; returns how many."""
        n = 0
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                return n
            self.deliver(Rx(self.clock_us(), msg))
            n += 1

    def deliver(self, rx: Rx) -> None:
        self.inbox.append(rx)
        if rx.type in TARGETED and rx.msg.target_system not in {m.sysid for m in self.members}:
            self.foreign.append(rx)
        for m in self.members:
            m.receive(rx)

    def count(self, mtype: str, t0_us: int, t1_us: int, src_system: int | None = VEHICLE_SYSID) -> int:
        """Messages of ``mtype`` (from ``src_system``) that arrived in [t0, t1) µs."""
        return sum(1 for rx in self.inbox if rx.type == mtype and t0_us <= rx.t_us < t1_us
                   and (src_system is None or rx.msg.get_srcSystem() == src_system))


@dataclass
class Upload:
    """One mission upload by a station: what, with which tag, the vehicle's result and when (µs)."""

    tag: float
    items: list
    result: int | None = None
    ack_us: int | None = None
    denied: int = 0  # MAV_MISSION_DENIED answers (another station was uploading), each retried


@dataclass
class Station:
    """A ground station with its own system id on a shared :class:`Port`, run as a script (see the module)."""

    port: Port
    sysid: int
    name: str
    inbox: list[Rx] = field(default_factory=list)  # ours: broadcast, or addressed to us
    not_ours: int = 0  # targeted messages for another station of the link (seen, left alone)
    uploads: list[Upload] = field(default_factory=list)
    downloads: list[tuple[int, list]] = field(default_factory=list)  # (start µs, items)
    param_sets: list[tuple[str, float, int]] = field(default_factory=list)  # (name, value, µs confirmed)
    params_seen: dict[int, float] = field(default_factory=dict)  # param_index -> value from the lists
    param_count: int = 0
    acks: Counter = field(default_factory=Counter)  # (command, result) of COMMAND_ACKs addressed to us
    commands_sent: Counter = field(default_factory=Counter)  # command -> COMMAND_LONGs sent
    failures: list[str] = field(default_factory=list)
    script: Generator | None = None
    done: bool = False

    def __post_init__(self) -> None:
        self.mav = MAV.MAVLink(self.port, srcSystem=self.sysid, srcComponent=GCS_COMPID)
        self.port.members.append(self)
        self._next_heartbeat_us = 0

    @property
    def now_us(self) -> int:
        return self.port.clock_us()

    def receive(self, rx: Rx) -> None:
        """A message the vehicle sent on our link (the port calls this)."""
        if rx.type in TARGETED:
            if rx.msg.target_system != self.sysid:
                self.not_ours += 1
                return
            if rx.type == "COMMAND_ACK":
                self.acks[(rx.msg.command, rx.msg.result)] += 1
        elif rx.type == "PARAM_VALUE" and rx.msg.param_index != PARAM_INDEX_NONE:
            self.params_seen[rx.msg.param_index] = rx.msg.param_value
            self.param_count = rx.msg.param_count
        self.inbox.append(rx)

    def step(self) -> None:
        """Our HEARTBEAT once a second, then the script up to its next ``yield``."""
        if self.now_us >= self._next_heartbeat_us:
            self._next_heartbeat_us = self.now_us + 1_000_000
            self.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if self.script is not None and not self.done:
            try:
                next(self.script)
            except StopIteration:
                self.done = True

    def run(self, script: Generator) -> None:
        """Start ``script`` (replacing the one before) at the next step."""
        self.script, self.done = script, False

    # -- script helpers: generators, ``yield`` = wait for the next step --------------------------------
    def sleep(self, seconds: float) -> Iterator[None]:
        end = self.now_us + round(seconds * 1e6)
        while self.now_us < end:
            yield

    def wait_for(self, mtype: str | tuple[str, ...], cond: Callable[[object], bool], since: int,
                 timeout_s: float) -> Generator[None, None, Rx | None]:
        """Our first message of ``mtype`` matching ``cond`` from inbox position ``since``; None after ``timeout_s``."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        end = self.now_us + round(timeout_s * 1e6)
        pos = since
        while True:
            inbox = self.inbox
            for i in range(pos, len(inbox)):
                if inbox[i].type in types and cond(inbox[i].msg):
                    return inbox[i]
            pos = len(inbox)
            if self.now_us >= end:
                return None
            yield

    def command(self, command: int, *params: float, retries: int = 5,
                retry_s: float = 0.5) -> Generator[None, None, int | None]:
        """COMMAND_LONG (params 1-7) until a COMMAND_ACK of it addressed to us; its MAV_RESULT, or None."""
        p = [*params, *([0.0] * (7 - len(params)))]
        for _ in range(retries):
            mark = len(self.inbox)
            self.commands_sent[command] += 1
            self.mav.command_long_send(VEHICLE_SYSID, VEHICLE_COMPID, command, 0, *p)
            rx = yield from self.wait_for("COMMAND_ACK", lambda m: m.command == command, mark, retry_s)
            if rx is not None:
                return rx.msg.result
        self.failures.append(f"{self.name}: no COMMAND_ACK for {command}")
        return None

    def request_streams(self, first: bool) -> Iterator[None]:
        """The first station of a link: every stream group at :data:`STREAM_HZ`; the second: ATTITUDE_QUATERNION
        every :data:`QUAT_INTERVAL_US` (a message of no group, so the two requests do not interfere)."""
        if first:
            self.mav.request_data_stream_send(VEHICLE_SYSID, VEHICLE_COMPID, MAV.MAV_DATA_STREAM_ALL, STREAM_HZ, 1)
            return
        result = yield from self.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                                         QUAT_INTERVAL_US)
        if result != MAV.MAV_RESULT_ACCEPTED:
            self.failures.append(f"{self.name}: SET_MESSAGE_INTERVAL -> {result}")

    def read_all_params(self, timeout_s: float = 10.0) -> Iterator[None]:
        """PARAM_REQUEST_LIST, then each index still missing 0.3 s after the list went quiet, read by index."""
        self.params_seen.clear()
        self.mav.param_request_list_send(VEHICLE_SYSID, VEHICLE_COMPID)
        end = self.now_us + round(timeout_s * 1e6)
        last_n, quiet_since = -1, self.now_us
        while self.now_us < end:
            yield
            n = len(self.params_seen)
            if self.param_count and n >= self.param_count:
                return
            if n != last_n:
                last_n, quiet_since = n, self.now_us
            elif self.now_us - quiet_since > 300_000 and self.param_count:
                missing = [i for i in range(self.param_count) if i not in self.params_seen]
                for i in missing[:20]:
                    self.mav.param_request_read_send(VEHICLE_SYSID, VEHICLE_COMPID, b"", i)
                quiet_since = self.now_us
        self.failures.append(f"{self.name}: parameter list incomplete ({len(self.params_seen)}/{self.param_count})")

    def set_param(self, name: str, value: float) -> Iterator[None]:
        """PARAM_SET until the PARAM_VALUE of ``name`` comes back; recorded in ``param_sets`` if it holds ``value``."""
        for _ in range(5):
            mark = len(self.inbox)
            self.mav.param_set_send(VEHICLE_SYSID, VEHICLE_COMPID, name.encode(), value, MAV.MAV_PARAM_TYPE_REAL32)
            rx = yield from self.wait_for("PARAM_VALUE", lambda m: m.param_id == name, mark, 0.5)
            if rx is not None:
                if float32(rx.msg.param_value) != float32(value):
                    self.failures.append(f"{self.name}: {name} set to {value}, the vehicle holds {rx.msg.param_value}")
                else:
                    self.param_sets.append((name, value, rx.t_us))
                return
        self.failures.append(f"{self.name}: no PARAM_VALUE for {name}")

    def upload(self, items: Sequence[object], tag: float, timeout_s: float = 6.0) -> Generator[None, None, Upload]:
        """MISSION_COUNT, then every item the vehicle requests of us, until its MISSION_ACK. DENIED (another
        station is uploading) is tried again after a pause that depends on our system id."""
        up = Upload(tag, list(items))
        self.uploads.append(up)
        for _ in range(200):
            pos = len(self.inbox)
            self.mav.mission_count_send(VEHICLE_SYSID, VEHICLE_COMPID, len(items), MAV.MAV_MISSION_TYPE_MISSION)
            end = self.now_us + round(timeout_s * 1e6)
            while up.result is None and self.now_us < end:
                yield
                for rx in self.inbox[pos:]:
                    if rx.type == "MISSION_REQUEST_INT" and 0 <= rx.msg.seq < len(items):
                        self.mav.send(items[rx.msg.seq])
                    elif rx.type == "MISSION_ACK":
                        up.result, up.ack_us = rx.msg.type, rx.t_us
                pos = len(self.inbox)
            if up.result != MAV.MAV_MISSION_DENIED:
                break
            up.denied += 1
            up.result = None
            yield from self.sleep(0.05 + 0.013 * (self.sysid % 8))
        if up.result != MAV.MAV_MISSION_ACCEPTED:
            self.failures.append(f"{self.name}: upload {tag} ended with {up.result}")
        return up

    def download(self, retry_s: float = 0.3) -> Generator[None, None, list | None]:
        """MISSION_REQUEST_LIST, then each item by MISSION_REQUEST_INT (asked again after ``retry_s``), our ACK."""
        start = self.now_us
        count = None
        for _ in range(5):
            mark = len(self.inbox)
            self.mav.mission_request_list_send(VEHICLE_SYSID, VEHICLE_COMPID, MAV.MAV_MISSION_TYPE_MISSION)
            rx = yield from self.wait_for("MISSION_COUNT", lambda m: True, mark, retry_s)
            if rx is not None:
                count = rx.msg.count
                break
        if count is None:
            self.failures.append(f"{self.name}: no MISSION_COUNT")
            return None
        items = []
        for seq in range(count):
            for _ in range(10):
                mark = len(self.inbox)
                self.mav.mission_request_int_send(VEHICLE_SYSID, VEHICLE_COMPID, seq, MAV.MAV_MISSION_TYPE_MISSION)
                rx = yield from self.wait_for("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s, mark, retry_s)
                if rx is not None:
                    items.append(rx.msg)
                    break
            else:
                self.failures.append(f"{self.name}: item {seq} never came")
                return None
        self.mav.mission_ack_send(VEHICLE_SYSID, VEHICLE_COMPID, MAV.MAV_MISSION_ACCEPTED, MAV.MAV_MISSION_TYPE_MISSION)
        self.downloads.append((start, items))
        return items


# ---------------------------------------------------------------------- the eight-station scenario
def pilot_script(pilot: Station, home: tuple[float, float, float], state: dict) -> Iterator[None]:
    """The station in command: streams, upload the route (tag 1), arm, MISSION_START, and once above 3.5 m
    ``state["flying_us"]`` is set; from then on, whenever an upload has replaced the mission in flight
    (STATUSTEXT "changed while running"), MISSION_START again at the item it was flying to
    (``state["restarts"]`` counts them)."""
    yield from pilot.request_streams(first=True)
    up = yield from pilot.upload(route_items(1.0, home), 1.0)
    if up.result != MAV.MAV_MISSION_ACCEPTED:
        return
    prearm = MAV.MAV_SYS_STATUS_PREARM_CHECK
    if (yield from pilot.wait_for("SYS_STATUS", lambda m: m.onboard_control_sensors_health & prearm, 0, 20.0)) is None:
        pilot.failures.append("the pre-arm checks never passed")
        return
    for command in (MAV.MAV_CMD_COMPONENT_ARM_DISARM, MAV.MAV_CMD_MISSION_START):
        result = yield from pilot.command(command, 1 if command == MAV.MAV_CMD_COMPONENT_ARM_DISARM else 0)
        if result != MAV.MAV_RESULT_ACCEPTED:
            pilot.failures.append(f"command {command} -> {result}")
            return
    if (yield from pilot.wait_for("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 3500, 0, 30.0)) is None:
        pilot.failures.append("never reached the take-off altitude")
        return
    state["flying_us"] = pilot.now_us
    pos = len(pilot.inbox)
    last_seq = 2
    while True:
        yield
        inbox = pilot.inbox
        changed = False
        while pos < len(inbox):
            rx = inbox[pos]
            pos += 1
            if rx.type == "MISSION_CURRENT" and rx.msg.mission_state == MAV.MISSION_STATE_ACTIVE:
                last_seq = max(2, rx.msg.seq)
            elif rx.type == "STATUSTEXT" and "changed while running" in rx.msg.text:
                changed = True
                break
        if changed:
            state["restarts"] += 1
            result = yield from pilot.command(MAV.MAV_CMD_MISSION_START, last_seq)
            if result != MAV.MAV_RESULT_ACCEPTED:
                pilot.failures.append(f"MISSION_START {last_seq} -> {result}")


def load_script(st: Station, index: int, home: tuple[float, float, float], state: dict,
                uploads_at: tuple[int, ...] = (0, 2)) -> Iterator[None]:
    """Once ``state["flying_us"]`` is set: streams, the whole parameter list, then cycles of a set of our own
    parameter (:data:`STATION_PARAMS` [index]), an upload of the route tagged ``1000 sysid + cycle`` on the
    cycles ``uploads_at``, and a download, until ``state["stop"]``."""
    while "flying_us" not in state:
        yield
    yield from st.request_streams(first=index % 2 == 0)
    yield from st.read_all_params()
    name, base = STATION_PARAMS[index % len(STATION_PARAMS)]
    cycle = 0
    while not state["stop"]:
        yield from st.set_param(name, base + cycle)
        if cycle in uploads_at:
            tag = 1000.0 * st.sysid + cycle
            yield from st.upload(route_items(tag, home), tag)
        yield from st.download()
        yield from st.sleep(0.4 + 0.05 * index)
        cycle += 1


def final_script(st: Station, results: dict, names: Sequence[str]) -> Iterator[None]:
    """Once quiet: a download, and the parameters ``names`` read back by name; into ``results[st.sysid]``."""
    results[st.sysid] = {"mission": (yield from st.download()), "params": {}}
    for name in names:
        mark = len(st.inbox)
        st.mav.param_request_read_send(VEHICLE_SYSID, VEHICLE_COMPID, name.encode(), -1)
        rx = yield from st.wait_for("PARAM_VALUE", lambda m, n=name: m.param_id == n, mark, 0.5)
        results[st.sysid]["params"][name] = None if rx is None else rx.msg.param_value


def check_download(items: Sequence[object], accepted: dict[float, Upload], route: Sequence[object]) -> str | None:
    """None if every item after home equals that item of the accepted upload its tag names (a download that
    spans an upload holds items of two accepted missions); else what is wrong."""
    if len(items) != len(route):
        return f"{len(items)} items, the route has {len(route)}"
    for got in items[1:]:
        if got.command == MAV.MAV_CMD_NAV_WAYPOINT:
            up = accepted.get(tag_of(got))
            if up is None:
                return f"item {got.seq}: tag {tag_of(got)} of no accepted upload"
            want = up.items[got.seq]
        else:
            want = route[got.seq]
        if item_tuple(got) != item_tuple(want):
            return f"item {got.seq} differs from its upload's"
    return None


def last_param_sets(stations: Sequence[Station]) -> dict[str, tuple[float, int]]:
    """name -> (value, µs) of the last confirmed set of each parameter, over every station."""
    last: dict[str, tuple[float, int]] = {}
    for s in stations:
        for name, value, t_us in s.param_sets:
            if name not in last or t_us >= last[name][1]:
                last[name] = (value, t_us)
    return last


# ---------------------------------------------------------------------- floods
FLOOD_KINDS = ("param", "command", "mission", "garbage")
GARBAGE_BYTES = 30  # bytes of one "garbage" frame


def flood_frames(sysid: int, seed: int, n: int, kinds: Sequence[str] = FLOOD_KINDS) -> list[bytes]:
    """``n`` frames from ``sysid``, cycling through ``kinds``: PARAM_REQUEST_READ by name ("param"),
    COMMAND_LONG REQUEST_MESSAGE SYSTEM_TIME ("command"), MISSION_REQUEST_LIST ("mission"), or
    :data:`GARBAGE_BYTES` random bytes from ``seed`` ("garbage")."""
    rng = random.Random(seed)
    out: list[bytes] = []

    class _Sink:
        def write(self, data: bytes) -> None:
            out.append(bytes(data))

    mav = MAV.MAVLink(_Sink(), srcSystem=sysid, srcComponent=GCS_COMPID)
    names = (b"WPNAV_SPEED", b"RTL_ALT", b"ANGLE_MAX", b"PSC_POSXY_P")
    for i in range(n):
        kind = kinds[i % len(kinds)]
        if kind == "param":
            mav.param_request_read_send(VEHICLE_SYSID, VEHICLE_COMPID, names[i % len(names)], -1)
        elif kind == "command":
            mav.command_long_send(VEHICLE_SYSID, VEHICLE_COMPID, MAV.MAV_CMD_REQUEST_MESSAGE, 0,
                                  MAV.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0)
        elif kind == "mission":
            mav.mission_request_list_send(VEHICLE_SYSID, VEHICLE_COMPID, MAV.MAV_MISSION_TYPE_MISSION)
        elif kind == "garbage":
            out.append(bytes(rng.getrandbits(8) for _ in range(GARBAGE_BYTES)))
        else:
            raise ValueError(f"unknown flood kind {kind!r}")
    return out


class Flooder:
    """Writes ``frames`` (cycling) with ``write`` at ``rate_per_s`` frames a second of ``clock_us``, while ``on``.

    Each call sends what is due since the flood started (so at 2,000/s, called every 2.5 ms, 5 frames a call)."""

    def __init__(self, write: Callable[[bytes], None], frames: Sequence[bytes], rate_per_s: float,
                 clock_us: Callable[[], int]) -> None:
        self.write = write
        self.frames = list(frames)
        self.rate_per_s = rate_per_s
        self.clock_us = clock_us
        self.sent = 0
        self._t0_us: int | None = None
        self.on = False

    def start(self) -> None:
        self.on, self.sent, self._t0_us = True, 0, self.clock_us()

    def __call__(self) -> None:
        if not self.on or self._t0_us is None:
            return
        due = math.floor((self.clock_us() - self._t0_us) * 1e-6 * self.rate_per_s + 1e-9)
        n = len(self.frames)
        if due > self.sent:
            self.write(b"".join(self.frames[k % n] for k in range(self.sent, due)))
            self.sent = due
