"""A small ground station for the SITL protocol tests: pymavlink clients on real loopback sockets.

The vehicle is a :class:`~sitl.server.SitlServer` stepped by the test's own thread
(:meth:`Bench.run_until`); after every FCU tick, whose output is already on the sockets,
every client drains its socket and stamps each message with the simulated time it
arrived at (``sim.t_us``). A client's automatic answers (the mission upload below) are
sent from inside that poll, so they reach the vehicle before its next tick, exactly as
a ground station on the same machine would. Nothing here depends on the wall clock but
the safety limit on each wait (:data:`WALL_LIMIT_S`), so a result is the same on a busy
machine as on an idle one.

Clients: :meth:`Bench.tcp` (a pymavlink ``tcp:`` connection to the server's TCP port)
and :meth:`Bench.udp` (a pymavlink ``udpin:`` socket on an ephemeral loopback port,
which the bench passes to the server as ``udp_out``; the vehicle's datagrams arrive
there and replies go back to where they came from).

The GCS side of the mission protocol (pymavlink has :class:`~pymavlink.mavwp.MAVWPLoader`
for files but no uploader) is :class:`MissionUpload` and :meth:`Gcs.download`.
"""

from __future__ import annotations

import math
import os
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # speak MAVLink 2 from the first byte (pymavlink reads this)

from pymavlink import mavutil, mavwp  # after MAVLINK20 is set

from gcs_tools.loadgen import Rx  # one message as received: the time it arrived at (µs) and the message
from sitl.runner import Simulation
from sitl.server import SitlOptions, SitlServer, build_simulation

mavutil.set_dialect("ardupilotmega")
MAV = mavutil.mavlink

LOOPBACK = "127.0.0.1"
GCS_SYSID = 255  # MAVProxy's and QGroundControl's system id
GCS_COMPID = MAV.MAV_COMP_ID_MISSIONPLANNER  # 190
WALL_LIMIT_S = 60.0  # wall-clock safety limit of any one wait; the deadlines proper are in simulated time
DEFAULT_WAIT_S = 2.0  # simulated seconds a reply may take by default (replies come within a tick or two)
GLOBAL_FRAMES = frozenset({MAV.MAV_FRAME_GLOBAL, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV.MAV_FRAME_GLOBAL_INT,
                           MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                           MAV.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})


class WaitTimeoutError(AssertionError):
    """A wait ran out of simulated time (an assertion: the vehicle did not do what was expected)."""


Handler = Callable[["Gcs", Rx], None]


class Gcs:
    """One ground station: a pymavlink connection, everything it received, and its automatic answers."""

    def __init__(self, bench: Bench, conn, name: str) -> None:
        self.bench = bench
        self.conn = conn
        self.name = name
        self.inbox: list[Rx] = []
        self.handlers: list[Handler] = []
        self.target_system = 1
        self.target_component = MAV.MAV_COMP_ID_AUTOPILOT1

    @property
    def mav(self):
        """The pymavlink encoder of this connection (``gcs.mav.heartbeat_send(...)`` writes to the socket)."""
        return self.conn.mav

    def close(self) -> None:
        self.conn.close()

    # -- receiving -------------------------------------------------------------------
    def poll(self) -> int:
        """Read every message waiting on the socket; returns how many."""
        n = 0
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                return n
            rx = Rx(self.bench.sim.t_us, msg)
            self.inbox.append(rx)
            n += 1
            for handler in list(self.handlers):
                handler(self, rx)

    def mark(self) -> int:
        """A position in the inbox: later searches with ``since=mark`` look only at what came after."""
        return len(self.inbox)

    def received(self, mtype: str | Iterable[str], cond: Callable[[object], bool] | None = None,
                 since: int = 0) -> list[Rx]:
        """Messages of ``mtype`` (one name or several) received from the inbox position ``since`` on."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        return [rx for rx in self.inbox[since:] if rx.type in types and (cond is None or cond(rx.msg))]

    def wait(self, mtype: str | Iterable[str], cond: Callable[[object], bool] | None = None,
             since: int | None = None, timeout_s: float = DEFAULT_WAIT_S) -> Rx:
        """The first message of ``mtype`` matching ``cond`` from ``since`` on (default: from now),
        running the vehicle up to ``timeout_s`` of simulated time for it; raises :class:`WaitTimeoutError`."""
        start = self.mark() if since is None else since
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        state: dict[str, object] = {"pos": start, "hit": None}

        def found() -> bool:  # looks only at what arrived since the last look
            inbox = self.inbox
            for i in range(state["pos"], len(inbox)):
                rx = inbox[i]
                if rx.type in types and (cond is None or cond(rx.msg)):
                    state["hit"] = rx
                    return True
            state["pos"] = len(inbox)
            return False

        if not found() and not self.bench.run_until(found, timeout_s):
            seen = sorted({rx.type for rx in self.inbox[start:]})
            raise WaitTimeoutError(f"{self.name}: no {mtype} within {timeout_s} s of simulated time "
                              f"(t = {self.bench.sim.t_us * 1e-6:.3f} s; received meanwhile: {seen})")
        hit = state["hit"]
        assert isinstance(hit, Rx)
        return hit

    def statustexts(self, since: int = 0) -> list[tuple[int, str]]:
        """(severity, text) of every STATUSTEXT from ``since`` on."""
        return [(rx.msg.severity, rx.msg.text) for rx in self.received("STATUSTEXT", since=since)]

    def wait_text(self, fragment: str, since: int | None = None, timeout_s: float = DEFAULT_WAIT_S) -> Rx:
        """The first STATUSTEXT containing ``fragment``."""
        return self.wait("STATUSTEXT", lambda m: fragment in m.text, since, timeout_s)

    # -- commands --------------------------------------------------------------------
    def command_long(self, command: int, *params: float, confirmation: int = 0) -> int:
        """Send a COMMAND_LONG (params 1-7, missing ones 0); returns the inbox mark before it."""
        p = [*params, *([0.0] * (7 - len(params)))]
        start = self.mark()
        self.mav.command_long_send(self.target_system, self.target_component, command, confirmation, *p)
        return start

    def command_int(self, command: int, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0, p4: float = 0.0,
                    x: int = 0, y: int = 0, z: float = 0.0, frame: int = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) -> int:
        """Send a COMMAND_INT; returns the inbox mark before it."""
        start = self.mark()
        self.mav.command_int_send(self.target_system, self.target_component, frame, command, 0, 0,
                                  p1, p2, p3, p4, x, y, z)
        return start

    def ack(self, command: int, since: int, timeout_s: float = DEFAULT_WAIT_S, final: bool = True) -> object:
        """The COMMAND_ACK of ``command`` after ``since``: the final one (not IN_PROGRESS) unless ``final`` is False."""

        def match(m) -> bool:
            return m.command == command and (not final or m.result != MAV.MAV_RESULT_IN_PROGRESS)

        return self.wait("COMMAND_ACK", match, since, timeout_s).msg

    def long(self, command: int, *params: float, timeout_s: float = DEFAULT_WAIT_S) -> int:
        """COMMAND_LONG and its final result (MAV_RESULT)."""
        return self.ack(command, self.command_long(command, *params), timeout_s).result

    def int_(self, command: int, timeout_s: float = DEFAULT_WAIT_S, **kw) -> int:
        """COMMAND_INT and its final result (MAV_RESULT)."""
        return self.ack(command, self.command_int(command, **kw), timeout_s).result

    # -- parameters ------------------------------------------------------------------
    def param_set(self, name: str, value: float, param_type: int = MAV.MAV_PARAM_TYPE_REAL32,
                  target_system: int | None = None) -> int:
        start = self.mark()
        target = self.target_system if target_system is None else target_system
        self.mav.param_set_send(target, self.target_component, name.encode(), value, param_type)
        return start

    def param_value(self, name: str, since: int, timeout_s: float = DEFAULT_WAIT_S) -> object:
        return self.wait("PARAM_VALUE", lambda m: m.param_id == name, since, timeout_s).msg

    def param_read(self, name: str = "", index: int = -1) -> object:
        """PARAM_REQUEST_READ by name (index -1) or by index; the PARAM_VALUE."""
        start = self.mark()
        self.mav.param_request_read_send(self.target_system, self.target_component, name.encode(), index)
        if index >= 0:
            return self.wait("PARAM_VALUE", lambda m: m.param_index == index, start).msg
        return self.param_value(name, start)

    # -- missions --------------------------------------------------------------------
    def upload(self, items: Sequence[object], **kw) -> MissionUpload:
        """Upload ``items`` (MISSION_ITEM_INT or MISSION_ITEM messages) and run until the MISSION_ACK."""
        up = MissionUpload(self, items, **kw)
        up.start()
        up.finish()
        return up

    def download(self, legacy: bool = False, mission_type: int = MAV.MAV_MISSION_TYPE_MISSION,
                 timeout_s: float = DEFAULT_WAIT_S) -> list[object]:
        """MISSION_REQUEST_LIST, then each item by MISSION_REQUEST_INT (or legacy MISSION_REQUEST), then the ACK."""
        ts, tc = self.target_system, self.target_component
        start = self.mark()
        self.mav.mission_request_list_send(ts, tc, mission_type)
        count = self.wait("MISSION_COUNT", since=start, timeout_s=timeout_s).msg.count
        reply = "MISSION_ITEM" if legacy else "MISSION_ITEM_INT"
        out = []
        for seq in range(count):
            start = self.mark()
            if legacy:
                self.mav.mission_request_send(ts, tc, seq, mission_type)
            else:
                self.mav.mission_request_int_send(ts, tc, seq, mission_type)
            out.append(self.wait(reply, lambda m, s=seq: m.seq == s, start, timeout_s).msg)
        self.mav.mission_ack_send(ts, tc, MAV.MAV_MISSION_ACCEPTED, mission_type)
        return out


@dataclass
class MissionUpload:
    """The GCS side of a mission upload, answering the vehicle's requests from inside :meth:`Gcs.poll`.

    MISSION_COUNT goes out at :meth:`start`; each MISSION_REQUEST_INT (or legacy
    MISSION_REQUEST) is answered with the item asked for, converted to the kind of
    message the vehicle asked for unless ``as_sent`` (then each item goes as given).
    Faults to inject: ``ignore_once`` (seqs whose first request is not answered),
    ``silent_from`` (no answers from that seq on: the GCS has gone). The upload is over
    at the vehicle's MISSION_ACK (``result``).
    """

    gcs: Gcs
    items: Sequence[object]
    ignore_once: frozenset[int] = frozenset()
    silent_from: int | None = None
    as_sent: bool = False
    count: int | None = None  # MISSION_COUNT to announce (default: len(items))
    requests: list[Rx] = field(default_factory=list)
    ignored: list[int] = field(default_factory=list)
    result: int | None = None
    ack: Rx | None = None
    started_us: int = 0

    def start(self) -> None:
        self.started_us = self.gcs.bench.sim.t_us
        self.gcs.handlers.append(self._on_message)
        n = len(self.items) if self.count is None else self.count
        self.gcs.mav.mission_count_send(self.gcs.target_system, self.gcs.target_component, n,
                                        MAV.MAV_MISSION_TYPE_MISSION)

    def finish(self, timeout_s: float = 10.0) -> int:
        """Run until the vehicle's MISSION_ACK; returns its result (MAV_MISSION_RESULT)."""
        try:
            if self.result is None and not self.gcs.bench.run_until(lambda: self.result is not None, timeout_s):
                raise WaitTimeoutError(f"no MISSION_ACK within {timeout_s} s of simulated time "
                                  f"({len(self.requests)} requests)")
        finally:
            if self._on_message in self.gcs.handlers:
                self.gcs.handlers.remove(self._on_message)
        assert self.result is not None
        return self.result

    def _on_message(self, gcs: Gcs, rx: Rx) -> None:
        t = rx.type
        if t == "MISSION_ACK" and self.result is None:
            self.result, self.ack = rx.msg.type, rx
            return
        if t not in ("MISSION_REQUEST_INT", "MISSION_REQUEST") or self.result is not None:
            return
        self.requests.append(rx)
        seq = rx.msg.seq
        if self.silent_from is not None and seq >= self.silent_from:
            return
        if seq in self.ignore_once and seq not in self.ignored:
            self.ignored.append(seq)
            return
        if not 0 <= seq < len(self.items):
            return
        item = self.items[seq]
        if not self.as_sent:
            item = to_int_item(item) if t == "MISSION_REQUEST_INT" else to_legacy_item(item)
        item.target_system, item.target_component = gcs.target_system, gcs.target_component
        gcs.mav.send(item)


# -- mission items ---------------------------------------------------------------------
def _global(frame: int) -> bool:
    return frame in GLOBAL_FRAMES


def to_int_item(m) -> object:
    """A MISSION_ITEM or MISSION_ITEM_INT as MISSION_ITEM_INT (degrees × 1e7 in global frames)."""
    if m.get_type() == "MISSION_ITEM_INT":
        return MAV.MAVLink_mission_item_int_message(*(getattr(m, f) for f in m.get_fieldnames()))
    scale = 1e7 if _global(m.frame) else 1.0  # x / y as the float32 the legacy message carries them
    return MAV.MAVLink_mission_item_int_message(
        m.target_system, m.target_component, m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1,
        m.param2, m.param3, m.param4, round(float32(m.x) * scale), round(float32(m.y) * scale), m.z,
        m.mission_type)


def to_legacy_item(m) -> object:
    """A MISSION_ITEM_INT or MISSION_ITEM as legacy MISSION_ITEM (float degrees)."""
    if m.get_type() == "MISSION_ITEM":
        return MAV.MAVLink_mission_item_message(*(getattr(m, f) for f in m.get_fieldnames()))
    scale = 1e-7 if _global(m.frame) else 1.0
    return MAV.MAVLink_mission_item_message(
        m.target_system, m.target_component, m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1,
        m.param2, m.param3, m.param4, m.x * scale, m.y * scale, m.z, m.mission_type)


def item_int(seq: int, command: int, lat_deg: float = 0.0, lon_deg: float = 0.0, alt_m: float = 0.0,
             p1: float = 0.0, p2: float = 0.0, p3: float = 0.0, p4: float = 0.0,
             frame: int = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT) -> object:
    """A MISSION_ITEM_INT (target ids are filled when it is sent)."""
    return MAV.MAVLink_mission_item_int_message(0, 0, seq, frame, command, 0, 1, p1, p2, p3, p4,
                                                round(lat_deg * 1e7), round(lon_deg * 1e7), alt_m,
                                                MAV.MAV_MISSION_TYPE_MISSION)


def load_waypoints(path: Path) -> list[object]:
    """A QGC WPL file as MISSION_ITEM_INT messages, read with pymavlink's MAVWPLoader."""
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    return [to_int_item(loader.wp(i)) for i in range(loader.count())]


ITEM_FIELDS = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "param4", "x", "y", "z")


def float32(x: float) -> float:
    """``x`` as the float32 a MAVLink float field carries."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def item_tuple(m) -> tuple:
    """The fields of a MISSION_ITEM(_INT) that say what the item is, floats as the float32 the wire carries
    (NaN made comparable), so that a sent and a received item compare equal."""
    out = []
    for name in ITEM_FIELDS:
        v = getattr(m, name)
        if isinstance(v, float):
            v = "nan" if math.isnan(v) else float32(v)
        out.append(v)
    return tuple(out)


# -- the bench -------------------------------------------------------------------------
class Bench:
    """A SITL vehicle behind a real :class:`SitlServer` on loopback, and its ground stations.

    ``sim``: a built :class:`Simulation` (default: :func:`build_simulation` of ``opts``).
    ``udp``: open a pymavlink ``udpin`` client first and give the server its address as
    ``udp_out``. The server runs at ``speedup`` 0, stepped by :meth:`run_until`.
    """

    def __init__(self, opts: SitlOptions | None = None, sim: Simulation | None = None, udp: bool = False) -> None:
        self.sim = sim if sim is not None else build_simulation(opts or SitlOptions())
        self.clients: list[Gcs] = []
        self.udp_client: Gcs | None = None
        udp_out = None
        try:
            if udp:
                conn = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:0", source_system=GCS_SYSID,
                                                  source_component=GCS_COMPID)
                self.udp_client = Gcs(self, conn, "udp")
                self.clients.append(self.udp_client)
                udp_out = conn.port.getsockname()[:2]
            self.server = SitlServer(self.sim, tcp=(LOOPBACK, 0), udp_out=udp_out, speedup=0.0)
        except BaseException:
            self.close()
            raise

    @property
    def fcu(self):
        return self.sim.fcu

    @property
    def t_s(self) -> float:
        return self.sim.t_us * 1e-6

    def tcp(self, name: str = "tcp", source_system: int = GCS_SYSID) -> Gcs:
        """A new pymavlink TCP client, connected and accepted by the server (one tick run)."""
        conn = mavutil.mavlink_connection(f"tcp:{LOOPBACK}:{self.server.bound_tcp_port}",
                                          source_system=source_system, source_component=GCS_COMPID, retries=1)
        gcs = Gcs(self, conn, name)
        self.clients.append(gcs)
        n = len(self.server.client_channels())
        self.run_until(lambda: len(self.server.client_channels()) > n, 1.0)
        return gcs

    def drop(self, gcs: Gcs) -> None:
        gcs.close()
        if gcs in self.clients:
            self.clients.remove(gcs)

    def poll(self) -> None:
        for gcs in self.clients:
            gcs.poll()

    def run_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Run the vehicle until ``done()`` (checked after each tick, every client polled first) or
        ``timeout_s`` of simulated time; raises TimeoutError past :data:`WALL_LIMIT_S` of wall time."""
        wall_end = time.monotonic() + WALL_LIMIT_S

        def check() -> bool:
            self.poll()
            if done():
                return True
            if time.monotonic() > wall_end:
                raise TimeoutError(f"wall-clock safety limit of {WALL_LIMIT_S} s hit")
            return False

        return self.server.run_until(check, timeout_s)

    def run_for(self, seconds: float) -> None:
        self.run_until(lambda: False, seconds)

    def close(self) -> None:
        for gcs in self.clients:
            gcs.close()
        self.clients.clear()
        server = getattr(self, "server", None)
        if server is not None:
            server.close()
        self.sim.close()
