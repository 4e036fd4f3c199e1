"""SITL transport: the ground-station sockets, the pacing, the home, and the ``quadarm sitl`` command.

The FCU does not speak MAVLink yet, so most tests fly a stand-in FCU (:class:`EchoFcu`)
that answers every channel with what it received, prefixed by the channel number; the
sockets are real, on 127.0.0.1 only, with ephemeral ports.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from fcu.geo import GeoPoint, geo_to_ned
from fcu.geometry import quat_to_euler
from fcu.params import STORAGE_NAME
from gcs_tools.cli import main
from sitl.hal_sim import LINK_CHANNELS, SimHal
from sitl.physics import PhysicsConfig, QuadPhysics
from sitl.runner import DEFAULT_HOME, SimConfig, Simulation
from sitl.server import SitlServer, split_datagrams

pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[2]
LOOPBACK = "127.0.0.1"
IO_TIMEOUT_S = 5.0  # wall-clock bound on every blocking socket call in these tests
BARE = SimConfig(physics=PhysicsConfig(payload=False), sensors=False)  # the cheapest world


class _Params:
    """Stand-in parameter registry: counts saves."""

    def __init__(self) -> None:
        self.saves = 0
        self.listeners: list = []

    def subscribe(self, listener) -> None:  # the runner listens for SIM_PRESET
        self.listeners.append(listener)

    def save(self, storage) -> None:
        self.saves += 1
        storage.storage_write("params.txt", b"STANDIN,1\n")


class EchoFcu:
    """Stand-in FCU: each tick, answers every channel with ``b"<channel>>" + what it received``.

    With ``beacon_every`` ticks, it also writes ``b"<channel>!"`` on every channel that often,
    as a real FCU sends HEARTBEAT whether anybody listens or not.
    """

    def __init__(self, hal: SimHal, beacon_every: int | None = None) -> None:
        self.hal = hal
        self.params = _Params()
        self.ticks = 0
        self.beacon_every = beacon_every

    def tick(self) -> None:
        hal = self.hal
        self.ticks += 1
        for ch in range(hal.link_channels()):
            data = hal.link_read(ch, 1 << 16)
            if data:
                hal.link_write(ch, b"%d>" % ch + data)
            if self.beacon_every and self.ticks % self.beacon_every == 0:
                hal.link_write(ch, b"%d!" % ch)


@contextlib.contextmanager
def echo_server(speedup: float = 1.0, udp_out=None, tcp=(LOOPBACK, 0), beacon_every=None) -> Iterator[SitlServer]:
    """A SitlServer over the stand-in FCU, driven by the test's own thread (closed on exit)."""
    sim = Simulation(BARE, copter_factory=lambda hal: EchoFcu(hal, beacon_every))
    try:
        with SitlServer(sim, tcp=tcp, udp_out=udp_out, speedup=speedup) as server:
            yield server
    finally:
        sim.close()


@contextlib.contextmanager
def serving_in_thread(server: SitlServer) -> Iterator[threading.Thread]:
    """Run ``server.serve_forever`` in a thread for the block; stop and join it after."""
    thread = threading.Thread(target=server.serve_forever, name="sitl-server", daemon=True)
    thread.start()
    try:
        yield thread
    finally:
        server.stop()
        thread.join(IO_TIMEOUT_S)
        assert not thread.is_alive(), "the server loop did not stop"


@contextlib.contextmanager
def tcp_client(port: int) -> Iterator[socket.socket]:
    s = socket.create_connection((LOOPBACK, port), timeout=IO_TIMEOUT_S)
    try:
        yield s
    finally:
        s.close()


def pump_until_received(server: SitlServer, sock: socket.socket, n_bytes: int, sim_timeout_s: float = 1.0) -> bytes:
    """Run the server (in this thread) until ``sock`` has received ``n_bytes``; returns them."""
    got = bytearray()
    sock.setblocking(False)

    def arrived() -> bool:
        with contextlib.suppress(BlockingIOError):
            while len(got) < n_bytes:
                data = sock.recv(n_bytes - len(got))
                if not data:
                    return True  # closed by the server
                got.extend(data)
        return len(got) >= n_bytes

    server.run_until(arrived, sim_timeout_s)
    sock.setblocking(True)
    return bytes(got)


def closed_by_peer(server: SitlServer, sock: socket.socket, sim_timeout_s: float = 0.5) -> bool:
    """Run the server until ``sock`` sees the server close it (True) or the time is up (False)."""
    sock.setblocking(False)
    state = {"closed": False}

    def check() -> bool:
        try:
            state["closed"] = sock.recv(1) == b""
        except BlockingIOError:
            return False
        except ConnectionResetError:
            state["closed"] = True
        return state["closed"]

    server.run_until(check, sim_timeout_s)
    return state["closed"]


# ---------------------------------------------------------------------- home, heading, origin
def test_the_default_configuration_starts_exactly_as_before():
    sim = Simulation(BARE, copter_factory=EchoFcu)
    ref = QuadPhysics(PhysicsConfig(payload=False))  # the world every flight had before homes existed
    try:
        assert sim.physics.cfg == PhysicsConfig(payload=False)  # the physics is built from the unchanged config
        assert sim.physics.cfg.start_yaw_enu_rad == 0.0
        assert sim.physics.pos_enu == ref.pos_enu == (0.0, 0.0, ref.rest_height_m)
        assert sim.physics.orn_xyzw == ref.orn_xyzw == (0.0, 0.0, 0.0, 1.0)
        for _ in range(500):
            sim.physics.step()
            ref.step()
        assert sim.physics.truth()[1:] == ref.truth()[1:]  # bit for bit
        assert sim.hal.gnss_origin() == DEFAULT_HOME == GeoPoint(47.3977240337, 8.5455674582, 488.0)
    finally:
        sim.close()
        ref.close()


@pytest.mark.parametrize(("heading_deg", "yaw_ned_deg"), [(0.0, 0.0), (90.0, 90.0), (180.0, 180.0),
                                                          (225.0, -135.0), (-30.0, -30.0), (359.0, -1.0)])
def test_the_heading_sets_the_start_yaw(heading_deg, yaw_ned_deg):
    sim = Simulation(SimConfig(physics=PhysicsConfig(payload=False), sensors=False, heading_deg=heading_deg),
                     copter_factory=EchoFcu)
    try:
        yaw = math.degrees(quat_to_euler(sim.physics.truth().att_q)[2])
        assert (yaw - yaw_ned_deg + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1e-9)
        assert sim.hal.gnss_origin() == DEFAULT_HOME
    finally:
        sim.close()


def test_a_start_yaw_that_contradicts_the_heading_is_refused():
    with pytest.raises(ValueError, match="heading_deg"):
        Simulation(SimConfig(physics=PhysicsConfig(payload=False, start_yaw_enu_rad=1.0), sensors=False),
                   copter_factory=EchoFcu)


def test_the_gnss_origin_is_the_world_origin_below_a_home_away_from_it():
    home = GeoPoint(-33.8568, 151.2153, 12.5)  # not the default: the origin must follow the home
    sim = Simulation(SimConfig(physics=PhysicsConfig(payload=False, start_enu_m=(30.0, -40.0, 0.0)), sensors=False,
                               home=home), copter_factory=EchoFcu)
    try:
        origin = sim.hal.gnss_origin()
        assert origin.alt_amsl_m == home.alt_amsl_m  # the world's ground is the home's
        north, east, down = geo_to_ned(origin, *home)
        # the home is where the vehicle starts: 40 m south and 30 m east of the world origin
        assert (north, east, down) == pytest.approx((-40.0, 30.0, 0.0), abs=0.01)
    finally:
        sim.close()


@pytest.mark.parametrize("home", [GeoPoint(91.0, 8.0, 400.0), GeoPoint(47.0, 181.0, 400.0),
                                  GeoPoint(47.0, 8.0, math.nan)])
def test_a_home_off_the_globe_is_refused(home):
    with pytest.raises(ValueError, match="home"):
        Simulation(SimConfig(physics=PhysicsConfig(payload=False), sensors=False, home=home), copter_factory=EchoFcu)


# ---------------------------------------------------------------------- TCP
def test_tcp_client_gets_its_bytes_back_through_the_fcu():
    with echo_server() as server, tcp_client(server.bound_tcp_port) as c:
        c.sendall(b"hello")
        assert pump_until_received(server, c, 7) == b"1>hello"
        assert server.client_channels().keys() == {1}


def test_three_clients_at_once_get_distinct_channels_and_a_fourth_is_refused(caplog):
    with echo_server() as server, contextlib.ExitStack() as stack:
        clients = [stack.enter_context(tcp_client(server.bound_tcp_port)) for _ in range(3)]
        server.run_for(0.02)
        assert sorted(server.client_channels()) == [1, 2, 3]
        for i, c in enumerate(clients):
            c.sendall(b"c%d" % i)
        replies = [pump_until_received(server, c, 4) for c in clients]
        channels = {r[:2] for r in replies}
        assert channels == {b"1>", b"2>", b"3>"}, replies
        assert sorted(r[2:] for r in replies) == [b"c0", b"c1", b"c2"]
        fourth = stack.enter_context(tcp_client(server.bound_tcp_port))
        assert closed_by_peer(server, fourth)
        assert server.stats.tcp_refused == 1 and len(server.client_channels()) == 3
        assert any("refused TCP client" in r.getMessage() for r in caplog.records)


def test_a_client_that_leaves_frees_its_channel_and_what_it_left_behind():
    with echo_server() as server, contextlib.ExitStack() as stack:
        port = server.bound_tcp_port
        a, b, _d = (stack.enter_context(tcp_client(port)) for _ in range(3))
        server.run_for(0.02)
        assert len(server.client_channels()) == 3  # every channel taken
        a_channel = next(ch for ch, addr in server.client_channels().items() if addr == a.getsockname())
        # A's last bytes, A's close and a new client C reach the server in one poll: C gets A's
        # channel, and the FCU never sees what A left behind.
        a.sendall(b"left behind")
        a.close()
        c = stack.enter_context(tcp_client(port))
        server.run_for(0.02)
        assert server.stats.tcp_refused == 0
        assert server.client_channels()[a_channel] == c.getsockname()
        c.sendall(b"fresh")
        assert pump_until_received(server, c, 7) == b"%d>fresh" % a_channel
        server.run_for(0.02)
        c.setblocking(False)
        with pytest.raises(BlockingIOError):
            c.recv(1)  # nothing more
        b.sendall(b"still here")
        assert pump_until_received(server, b, 12)[2:] == b"still here"


def test_bytes_written_while_nobody_listens_are_not_delivered_later():
    with echo_server(beacon_every=40) as server:  # a beacon every 0.1 s on every channel
        server.run_for(1.0)
        assert server.stats.unrouted >= 10 * 2 * (LINK_CHANNELS - 1)  # 10 beacons on each TCP channel went nowhere
        with tcp_client(server.bound_tcp_port) as c:
            got = pump_until_received(server, c, 2, sim_timeout_s=0.2)
            assert got == b"1!"  # one fresh beacon, no backlog of ten
            c.settimeout(0.0)
            with pytest.raises(BlockingIOError):
                c.recv(1)


def test_a_client_that_does_not_read_never_blocks_the_loop():
    with echo_server(speedup=1.0) as server:
        lazy = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        lazy.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # before connecting: a small window
        try:
            lazy.settimeout(IO_TIMEOUT_S)
            lazy.connect((LOOPBACK, server.bound_tcp_port))
            lazy.setblocking(False)
            payload = b"x" * 65536
            with serving_in_thread(server):
                deadline = time.monotonic() + 10.0
                while server.stats.tcp_tx_dropped[1] == 0 and time.monotonic() < deadline:
                    with contextlib.suppress(BlockingIOError):
                        lazy.send(payload)  # echoed back at a client that reads nothing
                    time.sleep(0.001)
                ticks = server.stats.ticks
                time.sleep(0.2)
                assert server.stats.ticks > ticks + 10  # the loop goes on while the client is full
        finally:
            lazy.close()
    assert server.stats.tcp_tx_dropped[1] > 0  # the buffer is capped, the excess dropped and counted


def test_a_client_that_sends_faster_than_the_fcu_reads_is_paused_not_dropped():
    n_bytes = 3 << 20  # the stand-in reads 64 KiB a tick: 48 ticks of work, three times RX_LIMIT
    with echo_server(speedup=1.0) as server, tcp_client(server.bound_tcp_port) as c, serving_in_thread(server):
        sender = threading.Thread(target=c.sendall, args=(b"a" * n_bytes,), daemon=True)
        sender.start()
        echoed = 0
        deadline = time.monotonic() + 10.0
        while echoed < n_bytes and time.monotonic() < deadline:
            chunk = c.recv(1 << 16)
            assert chunk, "the server closed the connection"
            echoed += chunk.count(b"a")
        sender.join(IO_TIMEOUT_S)
        assert not sender.is_alive()
    assert echoed == n_bytes  # every byte reached the FCU and came back, none lost
    assert server.stats.rx_pauses >= 1 and server.stats.tcp_tx_dropped[1] == 0


def recv_exactly(sock: socket.socket, n_bytes: int) -> bytes:
    got = b""
    while len(got) < n_bytes:
        chunk = sock.recv(n_bytes - len(got))
        assert chunk, "the server closed the connection"
        got += chunk
    return got


def test_a_request_is_answered_in_the_tick_after_it_arrives():
    """Bytes the FCU writes in tick k are on the socket before the loop waits; bytes that arrive
    meanwhile are fed before tick k + 1. The client here answers from inside the loop (after each
    tick), so the count is exact, whatever the machine's load: one tick per round trip."""
    n_trips = 700
    with echo_server(speedup=0.0) as server, tcp_client(server.bound_tcp_port) as c:
        server.run_for(0.01)
        c.setblocking(False)
        state = {"i": 0, "got": b""}

        def answered() -> bool:
            with contextlib.suppress(BlockingIOError):
                state["got"] += c.recv(64)
            if state["got"]:
                assert state["got"] == b"1>%04d" % state["i"], state
                state["got"] = b""
                state["i"] += 1
                if state["i"] == n_trips:
                    return True
                c.send(b"%04d" % state["i"])
            return False

        c.send(b"0000")
        ticks0 = server.stats.ticks
        assert server.run_until(answered, 10.0), state
        assert server.stats.ticks - ticks0 == n_trips


def _round_trips_at_real_time(n_trips: int) -> tuple[float, int]:
    """(wall s, FCU ticks) for ``n_trips`` echo round trips by a client thread, the server paced at 1x."""
    with echo_server(speedup=1.0) as server, tcp_client(server.bound_tcp_port) as c:
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with serving_in_thread(server):
            c.sendall(b"go")  # wait for the first echo: the client is connected and served
            assert recv_exactly(c, 4) == b"1>go"
            ticks0 = server.stats.ticks
            t0 = time.perf_counter()
            for i in range(n_trips):
                msg = b"%04d" % i
                c.sendall(msg)
                assert recv_exactly(c, 6) == b"1>" + msg
            return time.perf_counter() - t0, server.stats.ticks - ticks0


def test_700_round_trips_take_at_most_2_s_at_real_time():
    """The mission-upload target (one round trip per item) against the wall clock, best of three
    attempts: a busy machine can deschedule the client past a 2.5 ms tick now and then. On a
    machine with more runnable processes than cores the wall-clock target is not this code's to
    meet (the exact tick count is checked, load-free, by the test above): skipped, with the figures."""
    attempts = []
    for _ in range(3):
        wall, ticks = _round_trips_at_real_time(700)
        attempts.append((round(wall, 3), ticks))
        if wall <= 2.0 and ticks <= 1.25 * 700:
            return
    load = os.getloadavg()[0]
    message = f"700 round trips at 1x, (wall s, ticks) per attempt: {attempts}"
    if load > (os.cpu_count() or 1):
        pytest.skip(f"machine overloaded (load average {load:.1f} on {os.cpu_count()} cores): {message}")
    pytest.fail(message)


# ---------------------------------------------------------------------- UDP
def test_udp_out_reaches_a_listener_and_its_replies_come_back():
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        gcs.bind((LOOPBACK, 0))
        stranger.bind((LOOPBACK, 0))
        gcs.settimeout(IO_TIMEOUT_S)
        with echo_server(udp_out=gcs.getsockname(), tcp=None, beacon_every=40) as server:
            assert server.bound_tcp_port is None
            server.run_for(0.15)  # the first beacon: the FCU's bytes reach the GCS unasked
            data, src = gcs.recvfrom(2048)
            assert data == b"0!" and src == server.udp_local_address and src[0] == LOOPBACK
            gcs.sendto(b"ping", src)
            stranger.sendto(b"evil", src)  # not from the udp-out address: ignored
            got: list[bytes] = []
            gcs.setblocking(False)

            def echoed() -> bool:
                with contextlib.suppress(BlockingIOError):
                    while True:
                        got.append(gcs.recvfrom(2048)[0])
                return b"0>ping" in got

            assert server.run_until(echoed, 0.5), got
            assert not any(b"evil" in d for d in got)
            assert server.stats.udp_rx_ignored == 1
    finally:
        gcs.close()
        stranger.close()


def test_datagrams_are_cut_at_mavlink_frame_ends():
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    class Sink:
        def __init__(self) -> None:
            self.frames: list[bytes] = []

        def write(self, data: bytes) -> None:
            self.frames.append(bytes(data))

    sink = Sink()
    mav = mavlink.MAVLink(sink, srcSystem=1, srcComponent=1)
    for i in range(40):
        mav.statustext_send(mavlink.MAV_SEVERITY_INFO, b"message %d with some padding text" % i)
        mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
    stream = b"".join(sink.frames)
    datagrams = split_datagrams(stream, 1400)
    assert b"".join(datagrams) == stream and len(datagrams) > 1
    assert all(len(d) <= 1400 for d in datagrams)
    ends = set()
    pos = 0
    for f in sink.frames:
        pos += len(f)
        ends.add(pos)
    pos = 0
    for d in datagrams:
        pos += len(d)
        assert pos in ends  # every cut falls between two frames
    junk = bytes(range(256)) * 20
    assert b"".join(split_datagrams(junk, 1400)) == junk  # not MAVLink: cut anyway, nothing lost


# ---------------------------------------------------------------------- pacing
@pytest.mark.parametrize("speedup", [1.0, 2.0])
def test_speedup_paces_simulated_time_against_the_wall_clock(speedup):
    with echo_server(speedup=speedup, tcp=None) as server:
        server.run_for(0.05)  # first-call costs out of the way
        t0 = time.perf_counter()
        sim0 = server.sim.t_us
        server.run_for(1.0)
        wall = time.perf_counter() - t0
        ratio = (server.sim.t_us - sim0) * 1e-6 / wall
    assert 0.8 * speedup <= ratio <= 1.05 * speedup, f"{ratio:.3f}x simulated per wall second at {speedup}x"


def test_speedup_zero_runs_as_fast_as_it_can():
    with echo_server(speedup=0.0, tcp=None) as server:
        t0 = time.perf_counter()
        server.run_for(1.0)
        wall = time.perf_counter() - t0
    assert wall < 0.5, f"1 s of simulated time took {wall:.2f} s of wall time at speed-up 0"


def test_stop_ends_serve_forever_from_another_thread():
    with echo_server(speedup=1.0, tcp=None) as server:
        with serving_in_thread(server):
            time.sleep(0.2)
        assert 0.1 <= server.sim.t_us * 1e-6 <= 1.0
        server.stop()  # a stop before a run ends that run at once
        t = server.sim.t_us
        server.run_for(1.0)
        assert server.sim.t_us == t


# ---------------------------------------------------------------------- the command
def free_port() -> int:
    """A TCP port on 127.0.0.1 nobody listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def _reader(stream, lines: queue.Queue) -> None:
    for line in stream:
        lines.put(line)
    lines.put(None)


def _wait_for_line(lines: queue.Queue, prefix: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        assert left > 0, f"no line starting {prefix!r} within {timeout_s} s"
        line = lines.get(timeout=left)
        assert line is not None, f"the process ended before printing {prefix!r}"
        if line.startswith(prefix):
            return line


@pytest.mark.parametrize(("sig", "vehicle"), [(signal.SIGTERM, "arm"), (signal.SIGINT, "rigid")])
def test_quadarm_sitl_serves_tcp_and_stops_cleanly_on_a_signal(tmp_path, sig, vehicle):
    port = free_port()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind((LOOPBACK, 0))
    storage = tmp_path / "storage"
    storage.mkdir()
    (storage / STORAGE_NAME).write_text("WPNAV_SPEED,321\n")  # a value set in an earlier session
    cmd = [sys.executable, "-m", "gcs_tools.cli", "sitl", "--tcp", f"{LOOPBACK}:{port}",
           "--udp-out", "{}:{}".format(*gcs.getsockname()), "--storage", str(storage), "--vehicle", vehicle]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=_reader, args=(proc.stdout, lines), daemon=True).start()
    try:
        start = _wait_for_line(lines, "quadarm sitl: MAVLink on", 60.0)
        assert f"TCP {LOOPBACK}:{port}" in start and f"vehicle {vehicle}" in start
        assert "home 47.3977240,8.5455675,488 m AMSL heading 90 deg" in start and "speed-up 1x" in start
        with socket.create_connection((LOOPBACK, port), timeout=IO_TIMEOUT_S) as c:
            c.settimeout(0.5)
            with contextlib.suppress(TimeoutError):
                assert c.recv(1) != b""  # connected and not closed (the FCU may have nothing to say yet)
            proc.send_signal(sig)
            rc = proc.wait(timeout=30)
        stderr = proc.stderr.read()
        assert rc == 0, stderr
        assert "TCP client 127.0.0.1" in stderr and "on channel 1" in stderr
        _wait_for_line(lines, "quadarm sitl: stopped", 5.0)
        params = (storage / STORAGE_NAME).read_text()
        assert "WPNAV_SPEED,321" in params.replace(".0\n", "\n") and len(params.splitlines()) > 50
        assert not any(p.name.startswith(".") for p in storage.iterdir())  # no temporary file left behind
        assert not (tmp_path / "quadarm-sitl").exists()  # --storage was used, not the default
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()
        gcs.close()


@pytest.mark.parametrize(("home", "says"), [("47.39,8.54,488", "4 numbers"), ("a,b,c,d", "must all be numbers"),
                                            ("95,8.54,488,90", "latitude 95 is outside [-90, 90]"),
                                            ("47,190,488,90", "longitude 190 is outside [-180, 180]")])
def test_a_bad_home_is_a_usage_error_that_says_what_to_fix(capsys, home, says):
    with pytest.raises(SystemExit) as exit_info:
        main(["sitl", f"--home={home}"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--home" in err and says in err, err


@pytest.mark.parametrize(("args", "says"), [(["--tcp", "5760"], "HOST:PORT"), (["--udp-out", "h:99999"], "0-65535"),
                                            (["--speedup", "-1"], ">= 0"), (["--vehicle", "boat"], "invalid choice")])
def test_other_bad_arguments_are_usage_errors(capsys, args, says):
    with pytest.raises(SystemExit) as exit_info:
        main(["sitl", *args])
    assert exit_info.value.code == 2
    assert says in capsys.readouterr().err


def test_a_port_in_use_is_a_usage_error_that_says_what_to_fix(tmp_path, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind((LOOPBACK, 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        rc = main(["sitl", "--tcp", f"{LOOPBACK}:{port}", "--udp-out", f"{LOOPBACK}:9", "--vehicle", "rigid",
                   "--storage", str(tmp_path / "st")])
    assert rc == 2
    assert f"{LOOPBACK}:{port} is in use; pick another with --tcp" in capsys.readouterr().err


# ---------------------------------------------------------------------- the real FCU
def test_the_fcu_sends_heartbeat_over_tcp():
    from pymavlink import mavutil

    sim = Simulation(SimConfig(seed=1))
    try:
        with SitlServer(sim, tcp=(LOOPBACK, 0), udp_out=None, speedup=1.0) as server:
            with serving_in_thread(server):
                conn = mavutil.mavlink_connection(f"tcp:{LOOPBACK}:{server.bound_tcp_port}", source_system=255)
                try:
                    hb = conn.wait_heartbeat(timeout=5)
                finally:
                    conn.close()
            assert hb is not None and hb.get_srcSystem() == 1
    finally:
        sim.close()
