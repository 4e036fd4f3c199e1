"""MAVSDK against ``quadarm sitl``: health, parameters, a MissionRaw flight, and the gripper.

The client is the ``mavsdk`` 4.x package, which embeds the MAVSDK C++ core
(``mavsdk/lib/libcmavsdk.so``) and calls it through ctypes; its synchronous API is used
here (every call blocks until the C++ side answers or times out). It connects as a TCP
client (``tcpout://127.0.0.1:PORT``; MAVSDK 2+ spells a TCP client so) to ``quadarm sitl``
run as a subprocess: the articulated-arm vehicle, as fast as the CPU allows, storage in
a temporary folder, the TCP port chosen by the kernel and read back from the start line.

A pymavlink connection on another TCP channel watches what the vehicle says (modes,
PARAM_VALUE.param_count, SYSTEM_TIME, STATUSTEXT), so the checks do not rest on MAVSDK's
word alone. The gripper calls run in a child process: with the vehicle as it is, MAVSDK's
Gripper plugin crashes its process when the final COMMAND_ACK follows IN_PROGRESS (see
:func:`test_gripper_grab_and_release_succeed_once_the_gripper_confirms`), and that must not take pytest down.

Run as a script (``python test_mavsdk.py gripper PORT``) the module is that child.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")  # pymavlink speaks MAVLink 2 from the first byte

from pymavlink import mavutil, mavwp

try:
    from mavsdk import ComponentType, Configuration, Mavsdk
except ImportError as err:
    pytest.skip(f"mavsdk is not installed ({err}); pip install -e '.[test]'", allow_module_level=True)
except Exception as err:  # mavsdk.exceptions.LibraryNotFoundError: libcmavsdk.so would not load here
    if type(err).__name__ != "LibraryNotFoundError":
        raise
    pytest.skip(f"mavsdk's C++ core cannot be loaded on this machine: {err}", allow_module_level=True)
from mavsdk.plugins.action import Action
from mavsdk.plugins.gripper import Gripper, GripperError
from mavsdk.plugins.mission_raw import MissionRaw
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import LandedState, Telemetry

pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "delivery_path1.waypoints"
LOOPBACK = "127.0.0.1"
START_TIMEOUT_S = 60.0  # wall: the simulator's start (PyBullet, URDFs) on a busy 2-core machine
CONNECT_TIMEOUT_S = 20.0  # wall: MAVSDK's first_autopilot
HEALTH_TIMEOUT_S = 20.0  # wall: from connection to "armable" (the estimator aligns in about 1 s simulated)
HOME_GRACE_S = 5.0  # wall (about 15 s simulated here): how long after "armable" home may still be missing
FLIGHT_TIMEOUT_S = 150.0  # wall: take-off to disarmed (about 12 s here, 35 s simulated)
CHILD_TIMEOUT_S = 60.0  # wall: the gripper child process, start to end
GUIDED, AUTO, BRAKE = 4, 3, 17  # ArduCopter mode numbers
GRIP_ACT_TIME_S = 1.5  # simulated s: the gripper's confirmation time in the gripper test (timer feedback)
GRIP_TIME_SLACK_S = 0.5  # simulated s: SYSTEM_TIME's spacing, start and end of a call each
NAV_COMMANDS = (16, 21, 22)  # NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF


# ---------------------------------------------------------------------- the vehicle
def _pump(stream, lines: list[str], arrived: queue.Queue) -> None:
    for line in stream:
        lines.append(line)
        arrived.put(line)
    arrived.put(None)


@dataclass
class Sitl:
    """A ``quadarm sitl`` subprocess; ``port`` is its TCP port, ``lines`` everything it printed."""

    proc: subprocess.Popen
    port: int
    lines: list[str]


@contextlib.contextmanager
def sitl_process(workdir: Path, vehicle: str = "arm", speedup: float = 0.0) -> Iterator[Sitl]:
    """Start ``quadarm sitl`` (TCP on an ephemeral loopback port, UDP out to a sink of ours) and stop it on exit."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # where channel 0's datagrams go (never read)
    sink.bind((LOOPBACK, 0))
    cmd = [sys.executable, "-m", "gcs_tools.cli", "sitl", "--tcp", f"{LOOPBACK}:0",
           "--udp-out", "{}:{}".format(*sink.getsockname()), "--storage", str(workdir / "storage"),
           "--vehicle", vehicle, "--speedup", str(speedup)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH"))))}
    proc = subprocess.Popen(cmd, cwd=workdir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    lines: list[str] = []
    arrived: queue.Queue = queue.Queue()
    threading.Thread(target=_pump, args=(proc.stdout, lines, arrived), daemon=True).start()
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        port = None
        while port is None:
            try:
                line = arrived.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                line = None
            if line is None:
                raise RuntimeError(f"quadarm sitl did not start within {START_TIMEOUT_S:g} s:\n{''.join(lines)}")
            m = re.search(r"MAVLink on TCP [\d.]+:(\d+)", line)
            if m:
                port = int(m.group(1))
        yield Sitl(proc, port, lines)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # the clean stop: sockets closed, parameters saved
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        proc.stdout.close()
        sink.close()


@pytest.fixture
def vehicle(tmp_path) -> Iterator[Sitl]:
    """A fresh vehicle for each test (about 1 s to start): on the ground, disarmed, package held, GUIDED."""
    with sitl_process(tmp_path) as sitl:
        yield sitl


# ---------------------------------------------------------------------- the watcher
@dataclass
class Watch:
    """What a pymavlink connection on its own TCP channel saw of the vehicle (filled by a thread)."""

    armed: bool | None = None
    mode: int | None = None
    modes: list[int] = field(default_factory=list)  # every mode seen, in order, repeats folded
    param_count: int | None = None
    boot_ms: int | None = None  # SYSTEM_TIME.time_boot_ms, the newest
    reached: list[int] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


class Watcher:
    """A second ground station (pymavlink, system id 254) that listens, and asks for PARAM_VALUE."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"tcp:{LOOPBACK}:{port}", source_system=254, source_component=1,
                                               retries=10)
        self.seen = Watch()
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-watch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        seen = self.seen
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except OSError as err:
                seen.errors.append(str(err))
                return
            if msg is None:
                continue
            kind = msg.get_type()
            with self.lock:
                if kind == "HEARTBEAT" and (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1):
                    seen.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    seen.mode = msg.custom_mode
                    if not seen.modes or seen.modes[-1] != msg.custom_mode:
                        seen.modes.append(msg.custom_mode)
                elif kind == "PARAM_VALUE":
                    seen.param_count = msg.param_count
                elif kind == "SYSTEM_TIME":
                    seen.boot_ms = msg.time_boot_ms
                elif kind == "MISSION_ITEM_REACHED":
                    seen.reached.append(msg.seq)
                elif kind == "STATUSTEXT":
                    seen.texts.append(msg.text)

    def wait(self, what: str, done: Callable[[Watch], bool], timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            with self.lock:
                if done(self.seen):
                    return
                errors = list(self.seen.errors)
            if errors or time.monotonic() > deadline:
                raise RuntimeError(f"{what}: not seen within {timeout_s:g} s {errors or ''}")
            time.sleep(0.05)

    def param_count(self) -> int:
        """PARAM_VALUE.param_count, as the vehicle answers a PARAM_REQUEST_READ of index 0."""
        self.conn.mav.param_request_read_send(1, 1, b"", 0)
        self.wait("PARAM_VALUE", lambda s: s.param_count is not None)
        return self.seen.param_count

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.conn.close()


@contextlib.contextmanager
def watching(port: int) -> Iterator[Watcher]:
    w = Watcher(port)
    try:
        w.wait("the vehicle's HEARTBEAT", lambda s: s.mode is not None)
        yield w
    finally:
        w.close()


# ---------------------------------------------------------------------- the client
@contextlib.contextmanager
def mavsdk_system(port: int) -> Iterator[object]:
    """A MAVSDK ground station connected over TCP; yields the vehicle's System (MAVSDK destroyed on exit)."""
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection_with_handle(f"tcpout://{LOOPBACK}:{port}")
        system = sdk.first_autopilot(CONNECT_TIMEOUT_S)
        if system is None:
            raise RuntimeError(f"MAVSDK found no autopilot on tcpout://{LOOPBACK}:{port} in {CONNECT_TIMEOUT_S:g} s")
        yield system
    finally:
        sdk.destroy()


def wait_for(what: str, check: Callable[[], bool], timeout_s: float, period_s: float = 0.1) -> bool:
    """Poll ``check`` until true (True) or ``timeout_s`` of wall time has passed (False)."""
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            return False
        time.sleep(period_s)
    return True


def _mission_file() -> list:
    loader = mavwp.MAVWPLoader()
    loader.load(str(MISSION))
    return [loader.wp(i) for i in range(loader.count())]


def _item_fields(it) -> tuple:
    """A MissionRaw item without seq and current (the vehicle sets those)."""
    return (it.frame, it.command, it.autocontinue, it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
            it.mission_type)


# ---------------------------------------------------------------------- health and parameters
def _armable_health(system):
    telemetry = Telemetry(system)
    if not wait_for("armable", lambda: telemetry.health().is_armable, HEALTH_TIMEOUT_S):
        pytest.fail(f"MAVSDK did not report the vehicle armable within {HEALTH_TIMEOUT_S:g} s: {telemetry.health()}")
    return telemetry


def test_health_reports_the_estimate_and_the_vehicle_armable(vehicle):
    with mavsdk_system(vehicle.port) as system:
        health = _armable_health(system).health()
    assert health.is_global_position_ok and health.is_local_position_ok
    assert health.is_gyrometer_calibration_ok and health.is_accelerometer_calibration_ok
    assert health.is_magnetometer_calibration_ok


def test_health_is_all_ok_before_arming(vehicle):
    with mavsdk_system(vehicle.port) as system:
        telemetry = _armable_health(system)
        all_ok = wait_for("health all ok", telemetry.health_all_ok, HOME_GRACE_S)
        health = telemetry.health()
    assert all_ok, f"MAVSDK health after {HOME_GRACE_S:g} s more: {health}"


def test_get_all_params_returns_every_parameter(vehicle):
    with mavsdk_system(vehicle.port) as system, watching(vehicle.port) as watch:
        params = Param(system).get_all_params()
        count = watch.param_count()
    names = [p.name for p in (*params.int_params, *params.float_params, *params.custom_params)]
    assert len(names) == count, "get_all_params() differs from PARAM_VALUE.param_count"
    assert len(set(names)) == len(names)
    floats = {p.name: p.value for p in params.float_params}
    ints = {p.name: p.value for p in params.int_params}
    assert floats["WPNAV_SPEED"] == 500.0  # REAL32 parameters come back as floats, with their value
    assert ints["AHRS_EKF_TYPE"] == 3  # integer parameters as integers (C-cast encoding understood)


# ---------------------------------------------------------------------- a mission flight
def test_mission_raw_flight_from_a_mission_planner_file(vehicle):
    want = _mission_file()
    with mavsdk_system(vehicle.port) as system, watching(vehicle.port) as watch:
        telemetry, action, mission = Telemetry(system), Action(system), MissionRaw(system)
        imported = mission.import_mission_planner_mission(str(MISSION)).mission_items
        # MAVSDK's importer puts a copy of the first row in front as ArduPilot's home item, although the
        # file's first row already is home; the copy would make the file's home row a waypoint to fly.
        if len(imported) == len(want) + 1:
            imported = imported[:1] + imported[2:]
        for seq, item in enumerate(imported):
            item.seq = seq
        assert len(imported) == len(want) and imported[0].command == want[0].command
        assert [(i.command, i.frame, i.x, i.y, i.autocontinue) for i in imported[1:]] == [
            (w.command, w.frame, round(w.x * 1e7), round(w.y * 1e7), w.autocontinue) for w in want[1:]]

        mission.upload_mission(imported)  # raises MissionRawError unless the vehicle accepted it
        downloaded = mission.download_mission()
        assert len(downloaded) == len(imported)
        assert downloaded[0].command == 16  # home, filled in by the vehicle
        assert [_item_fields(d) for d in downloaded[1:]] == [_item_fields(i) for i in imported[1:]]

        _armable_health(system)
        assert (watch.seen.mode, watch.seen.armed) == (GUIDED, False)  # the mode the vehicle boots in
        action.arm()  # raises ActionError unless accepted; MAVSDK picks no mode of its own first
        action.takeoff()  # GUIDED and NAV_TAKEOFF to MAVSDK's take-off altitude
        mission.start_mission()  # AUTO
        state = {}

        def ended() -> bool:
            progress = mission.mission_progress()
            state.update(current=progress.current, total=progress.total, finished=mission.is_mission_finished(),
                         armed=telemetry.armed(), landed=telemetry.landed_state())
            return state["finished"] and not state["armed"] and state["landed"] == LandedState.ON_GROUND

        if not wait_for("mission end", ended, FLIGHT_TIMEOUT_S, period_s=0.2):
            pytest.fail(f"the mission did not end landed and disarmed within {FLIGHT_TIMEOUT_S:g} s: {state}; "
                        f"vehicle said: {watch.seen.texts[-10:]}")
        reached, modes = list(watch.seen.reached), list(watch.seen.modes)

        # Landed in AUTO: MAVSDK's arm now asks for Hold first (BRAKE on ArduPilot), then arms there.
        action.arm()
        watch.wait("armed in BRAKE", lambda s: s.armed and s.mode == BRAKE)
        action.disarm()
        watch.wait("disarmed", lambda s: s.armed is False)
    assert state["current"] == state["total"] == len(imported)
    assert state["finished"] and state["landed"] == LandedState.ON_GROUND and not state["armed"]
    nav_seqs = {i.seq for i in imported[1:] if i.command in NAV_COMMANDS}
    assert nav_seqs <= set(reached) and reached[-1] == imported[-1].seq
    assert modes[0] == GUIDED and modes[-1] == AUTO, modes


# ---------------------------------------------------------------------- the gripper
def test_gripper_grab_and_release_succeed_once_the_gripper_confirms(vehicle):
    cmd = [sys.executable, str(Path(__file__).resolve()), "gripper", str(vehicle.port)]
    try:
        child = subprocess.run(cmd, capture_output=True, text=True, timeout=CHILD_TIMEOUT_S, cwd=ROOT)
        out, err, rc = child.stdout, child.stderr, child.returncode
    except subprocess.TimeoutExpired as hung:  # killed; judged on what it printed, as a crash is
        out, err, rc = (_text(hung.stdout), _text(hung.stderr) + f"\n(killed after {CHILD_TIMEOUT_S:g} s)", None)
    lines = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    if not lines or lines[0].get("step") != "ready":
        pytest.fail(f"the gripper client did not get going (exit {rc}):\n{out}\n{err[-3000:]}")
    calls = [c for c in lines if "result" in c]
    confirmed = {c["step"]: c["confirmed_text"] for c in lines if "confirmed_text" in c}
    assert [(c["step"], c["result"]) for c in calls] == [("release", "SUCCESS"), ("grab", "SUCCESS")], calls
    for c in calls:  # returned only once the gripper had confirmed, GRIP_ACT_TIME after the command
        assert c["vehicle_s"] >= GRIP_ACT_TIME_S - GRIP_TIME_SLACK_S, c
    assert confirmed == {"release": True, "grab": True}  # and the vehicle said so (STATUSTEXT)
    assert rc == 0, f"the MAVSDK client died (exit {rc}):\n{err[-3000:]}"


def _text(data: bytes | str | None) -> str:
    """TimeoutExpired's output: bytes even with text=True (CPython), or None."""
    if isinstance(data, bytes):
        return data.decode("utf-8", "replace")
    return data or ""


def _gripper_client(port: int) -> int:
    """The child of the gripper test: MAVSDK release, then grab, one JSON line each on stdout."""

    def say(**what) -> None:
        print(json.dumps(what), flush=True)

    with mavsdk_system(port) as system, watching(port) as watch:
        watch.wait("SYSTEM_TIME", lambda s: s.boot_ms is not None)
        param = Param(system)
        # Timer confirmation (GRIP_FB_TYPE 0), so that each move takes a known GRIP_ACT_TIME of vehicle time.
        param.set_param_int("GRIP_FB_TYPE", 0)
        param.set_param_float("GRIP_ACT_TIME", GRIP_ACT_TIME_S)
        # MAVSDK 4.1's Gripper cannot take COMMAND_ACK IN_PROGRESS (it returns UNKNOWN, then crashes on the
        # final ACK): the vehicle's GRIP_ACK 0 sends only the final result, once the gripper confirms.
        param.set_param_int("GRIP_ACK", 0)
        gripper = Gripper(system)
        say(step="ready")
        for name, call, text in (("release", gripper.release, "Gripper Released"),
                                 ("grab", gripper.grab, "Gripper Grabbed")):
            with watch.lock:
                t0_ms, n_texts = watch.seen.boot_ms, len(watch.seen.texts)
            try:
                result = call(0).name
            except GripperError as err:
                result = err.result.name
            with watch.lock:
                t1_ms = watch.seen.boot_ms
            say(step=name, result=result, vehicle_s=(t1_ms - t0_ms) / 1000.0)
            confirmed = wait_for(text, lambda t=text, n=n_texts: t in watch.seen.texts[n:], 2.0)
            say(step=name, confirmed_text=confirmed)
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "gripper":
        sys.exit(_gripper_client(int(sys.argv[2])))
    sys.exit(f"usage: {Path(__file__).name} gripper PORT")
