"""MAVProxy against ``quadarm sitl``: a scripted console session flies the delivery mission.

``quadarm sitl`` runs as a subprocess (the articulated-arm vehicle, as fast as the CPU
allows, its storage in a temporary folder, the TCP port chosen by the kernel and read
back from the start line). MAVProxy 1.8 runs as a second subprocess, its console driven
through a pseudo-terminal by pexpect, exactly as a person would type into it:

    wp load missions/delivery_path1.waypoints, wp list, param show WPNAV_SPEED,
    param set WPNAV_SPEED 400, mode guided, arm throttle, takeoff 3, mode auto

and then waits for MAVProxy to print DISARMED. A pymavlink connection on a second TCP
channel watches the vehicle meanwhile (altitude, mission items reached, the gripper
servo) and reads parameters back, so the checks do not rest on MAVProxy's word alone.

The session runs once per module (about 20 s of wall time); each test checks one part of
it. Every wait is bounded in wall-clock time: the vehicle's own deadlines are in
simulated time, but here the question is whether a real client gets through at all.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")  # pymavlink speaks MAVLink 2 from the first byte

from pymavlink import mavutil, mavwp

pexpect = pytest.importorskip("pexpect", reason="pexpect is not installed (pip install -e '.[test]')")

pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "delivery_path1.waypoints"
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")  # installed by the MAVProxy package beside python
LOOPBACK = "127.0.0.1"
START_TIMEOUT_S = 60.0  # wall: the simulator's start (PyBullet, URDFs) on a busy 2-core machine
STEP_TIMEOUT_S = 30.0  # wall: one console command and its answer
FLIGHT_TIMEOUT_S = 150.0  # wall: the mission from "mode auto" to DISARMED (about 10 s here, 35 s simulated)
TAKEOFF_ALT_M = 3.0
WPNAV_SPEED_SET = 400.0  # cm/s
GRIP_RELEASE_PWM = 1100  # GRIP_RELEASE's default: the gripper servo's pulse once DO_GRIPPER released
GRIPPER_SERVO = 9  # output the gripper servo is on (fcu.hal.SERVO_GRIPPER)
# What the session uses, and fence (a default module, which reads SYS_STATUS); nothing that opens a window. Not
# ftp: MAVProxy would first try to fetch the parameters by MAVFTP, which the vehicle does not serve, and wait for
# its FTP time-out before falling back to the parameter protocol.
MODULES = "wp,param,arm,mode,cmdlong,fence"


# ---------------------------------------------------------------------- the vehicle
@dataclass
class Sitl:
    """A ``quadarm sitl`` subprocess; ``port`` is its TCP port, ``lines`` everything it printed."""

    proc: subprocess.Popen
    port: int
    lines: list[str]


def _pump(stream, lines: list[str], arrived: queue.Queue) -> None:
    for line in stream:
        lines.append(line)
        arrived.put(line)
    arrived.put(None)


@contextlib.contextmanager
def sitl_process(workdir: Path, vehicle: str = "arm", speedup: float = 0.0) -> Iterator[Sitl]:
    """Start ``quadarm sitl`` (TCP on an ephemeral loopback port, UDP out to a sink of ours) and stop it on exit."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # where channel 0's datagrams go (never read)
    sink.bind((LOOPBACK, 0))
    storage = workdir / "storage"
    cmd = [sys.executable, "-m", "gcs_tools.cli", "sitl", "--tcp", f"{LOOPBACK}:0",
           "--udp-out", "{}:{}".format(*sink.getsockname()), "--storage", str(storage), "--vehicle", vehicle,
           "--speedup", str(speedup)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH"))))}
    proc = subprocess.Popen(cmd, cwd=workdir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    lines: list[str] = []
    arrived: queue.Queue = queue.Queue()
    threading.Thread(target=_pump, args=(proc.stdout, lines, arrived), daemon=True).start()
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        port = None
        while port is None:
            left = deadline - time.monotonic()
            try:
                line = arrived.get(timeout=max(left, 0.0))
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


# ---------------------------------------------------------------------- the watcher
@dataclass
class Watch:
    """What a pymavlink connection on its own TCP channel saw of the vehicle (filled by a thread)."""

    armed: bool | None = None
    mode: int | None = None
    max_rel_alt_m: float = -math.inf
    reached: list[int] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    param_count: int | None = None
    servo_pwm: dict[int, int] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)


class Watcher:
    """A second ground station (pymavlink, system id 254) that only listens and reads parameters."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"tcp:{LOOPBACK}:{port}", source_system=254, source_component=1,
                                               retries=10)
        self.seen = Watch()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-watch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        seen = self.seen
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except OSError as err:  # the vehicle went away: the waits below time out and say so
                seen.errors.append(str(err))
                return
            if msg is None:
                continue
            kind = msg.get_type()
            with self._lock:
                if kind == "HEARTBEAT" and (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1):
                    seen.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    seen.mode = msg.custom_mode
                elif kind == "GLOBAL_POSITION_INT":
                    seen.max_rel_alt_m = max(seen.max_rel_alt_m, msg.relative_alt / 1000.0)
                elif kind == "MISSION_ITEM_REACHED":
                    seen.reached.append(msg.seq)
                elif kind == "STATUSTEXT":
                    seen.texts.append(msg.text)
                elif kind == "PARAM_VALUE":
                    seen.params[msg.param_id] = msg.param_value
                    seen.param_count = msg.param_count
                elif kind == "SERVO_OUTPUT_RAW":
                    seen.servo_pwm = {i: getattr(msg, f"servo{i}_raw", 0) for i in range(1, 17)}

    def wait(self, what: str, done, timeout_s: float = STEP_TIMEOUT_S) -> None:
        """Wait until ``done(seen)`` holds; AssertionError saying ``what`` did not happen otherwise."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if done(self.seen):
                    return
                errors = list(self.seen.errors)
            assert not errors, f"the watcher lost the vehicle waiting for {what}: {errors}"
            assert time.monotonic() < deadline, f"{what}: not seen within {timeout_s:g} s"
            time.sleep(0.05)

    def read_param(self, name: str, timeout_s: float = STEP_TIMEOUT_S) -> float:
        """The vehicle's value of ``name`` (PARAM_REQUEST_READ by name, answered by PARAM_VALUE)."""
        with self._lock:
            self.seen.params.pop(name, None)
        self.conn.mav.param_request_read_send(1, 1, name.encode("ascii"), -1)
        self.wait(f"PARAM_VALUE {name}", lambda s: name in s.params, timeout_s)
        return self.seen.params[name]

    def wait_param(self, name: str, value: float, timeout_s: float = STEP_TIMEOUT_S) -> float:
        """Read ``name`` from the vehicle until it is ``value`` (returned) or ``timeout_s`` passes (the last read)."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = self.read_param(name)
            if got == value or time.monotonic() > deadline:
                return got
            time.sleep(0.2)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.conn.close()


# ---------------------------------------------------------------------- the console session
class StepError(Exception):
    """A console command did not get the answer expected within its time-out."""


@dataclass
class Step:
    command: str
    answers: list[tuple[str, ...]]  # the groups of each pattern matched, in order
    text: str = ""  # what MAVProxy printed from the command to the last match


@dataclass
class Session:
    """The recorded MAVProxy session: each step that ran, and where it stopped if it did."""

    steps: dict[str, Step] = field(default_factory=dict)
    failure: str = ""
    transcript: str = ""
    startup_param_count: int | None = None
    vehicle_param_count: int | None = None
    wpnav_speed_on_vehicle: float | None = None
    watch: Watch | None = None
    sitl_log: str = ""

    def step(self, name: str) -> Step:
        """The step ``name``; fails the test (with the end of the console) if the session did not get there."""
        if name not in self.steps:
            pytest.fail(f"the MAVProxy session stopped before {name!r}: {self.failure}\n"
                        f"--- console (last 3000 characters) ---\n{self.transcript[-3000:]}\n"
                        f"--- quadarm sitl ---\n{self.sitl_log[-2000:]}")
        return self.steps[name]


class Console:
    """MAVProxy's console through pexpect; every wait bounded."""

    def __init__(self, child) -> None:
        self.child = child
        self.consumed: list[str] = []

    def expect(self, pattern: str, timeout_s: float = STEP_TIMEOUT_S) -> tuple[str, ...]:
        try:
            self.child.expect(pattern, timeout=timeout_s)
        except pexpect.TIMEOUT:
            raise StepError(f"no {pattern!r} within {timeout_s:g} s") from None
        except pexpect.EOF:
            raise StepError(f"MAVProxy exited while waiting for {pattern!r}") from None
        self.consumed += [self.child.before, self.child.after]
        return self.child.match.groups()

    def run(self, session: Session, name: str, command: str, *patterns: str,
            timeout_s: float = STEP_TIMEOUT_S) -> Step:
        self.consumed = []
        self.child.sendline(command)
        answers = [self.expect(p, timeout_s) for p in patterns]
        step = Step(command, answers, "".join(self.consumed))
        session.steps[name] = step
        return step


def _fly(console: Console, watcher: Watcher, session: Session) -> None:
    """The scripted session, step by step; raises StepError (or AssertionError from a watcher wait) where it stops."""
    (count,) = console.expect(r"Received (\d+) parameters", START_TIMEOUT_S)
    session.startup_param_count = int(count)
    watcher.read_param("WPNAV_SPEED")  # also gives the vehicle's param_count
    session.vehicle_param_count = watcher.seen.param_count

    console.run(session, "wp load", f"wp load {MISSION}", r"Sent all (\d+) waypoints",
                r"Got MISSION_ACK: TYPE_MISSION: (\w+)")
    console.run(session, "wp list", "wp list", r"Requesting (\d+) waypoints", r"Saved (\d+) waypoints to")
    console.run(session, "param show before", "param show WPNAV_SPEED", r"WPNAV_SPEED\s+([-\d.]+)")
    console.child.sendline(f"param set WPNAV_SPEED {WPNAV_SPEED_SET:g}")
    session.wpnav_speed_on_vehicle = watcher.wait_param("WPNAV_SPEED", WPNAV_SPEED_SET)
    session.steps["param set"] = Step(f"param set WPNAV_SPEED {WPNAV_SPEED_SET:g}", [])
    console.run(session, "param show after", "param show WPNAV_SPEED", r"WPNAV_SPEED\s+([-\d.]+)")

    console.run(session, "mode guided", "mode guided", r"Got COMMAND_ACK: DO_SET_MODE: (\w+)")
    console.run(session, "arm throttle", "arm throttle", r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: (\w+)",
                r"\b(ARMED)\b")
    # At once: DISARM_DELAY (10 s simulated, ~3 s of wall time here) disarms a vehicle left on the ground.
    console.run(session, "takeoff", f"takeoff {TAKEOFF_ALT_M:g}", r"Got COMMAND_ACK: NAV_TAKEOFF: (\w+)")
    watcher.wait(f"the climb to {TAKEOFF_ALT_M:g} m", lambda s: s.max_rel_alt_m >= TAKEOFF_ALT_M - 0.3)
    session.steps["climbed"] = Step("(watcher)", [(f"{watcher.seen.max_rel_alt_m:.2f}",)])
    console.run(session, "mode auto", "mode auto", r"Got COMMAND_ACK: DO_SET_MODE: (\w+)", r"\bMode (AUTO)\b")
    console.run(session, "disarmed", "", r"\b(DISARMED)\b", timeout_s=FLIGHT_TIMEOUT_S)
    watcher.wait("the disarmed HEARTBEAT", lambda s: s.armed is False)


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Iterator[Session]:
    """Run the whole MAVProxy session once; the tests below each check a part of it."""
    if not MAVPROXY.exists():
        pytest.skip(f"{MAVPROXY} is missing: MAVProxy is not installed in this environment (pip install -e '.[test]')")
    work = tmp_path_factory.mktemp("mavproxy")
    state = work / "mavproxy-state"
    state.mkdir()
    rec = Session()
    with sitl_process(work, vehicle="arm", speedup=0.0) as sitl:
        watcher = Watcher(sitl.port)
        # HOME: MAVProxy reads ~/.mavinit.scr and writes its settings under it; keep both in the test's folder.
        env = {**os.environ, "HOME": str(work), "TERM": "dumb"}
        args = [str(MAVPROXY), f"--master=tcp:{LOOPBACK}:{sitl.port}", "--source-system=255",
                f"--state-basedir={state}", f"--default-modules={MODULES}"]
        child = pexpect.spawn(sys.executable, args, cwd=str(work), env=env, encoding="utf-8",
                              codec_errors="replace", timeout=STEP_TIMEOUT_S, dimensions=(50, 200))
        log = _Tee()
        child.logfile_read = log
        try:
            _fly(Console(child), watcher, rec)
        except (StepError, AssertionError) as err:
            rec.failure = str(err)
        finally:
            rec.watch = watcher.seen
            with contextlib.suppress(OSError, pexpect.ExceptionPexpect):
                child.sendline("exit")
                child.expect(pexpect.EOF, timeout=5)
            child.close(force=True)
            watcher.close()
            rec.transcript = log.text()
            rec.sitl_log = "".join(sitl.lines)
    yield rec


class _Tee:
    """pexpect's logfile: keeps what MAVProxy printed."""

    def __init__(self) -> None:
        self._parts: list[str] = []

    def write(self, text: str) -> None:
        self._parts.append(text)

    def flush(self) -> None:
        pass

    def text(self) -> str:
        return "".join(self._parts)


# ---------------------------------------------------------------------- the checks
def _load(path: Path) -> list:
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    return [loader.wp(i) for i in range(loader.count())]


def test_mavproxy_fetches_every_parameter_at_start(session):
    session.step("wp load")  # the session got past start-up
    assert session.startup_param_count == session.vehicle_param_count, \
        "MAVProxy's 'Received N parameters' differs from PARAM_VALUE.param_count"
    assert session.startup_param_count > 100


def test_wp_load_uploads_the_delivery_mission(session):
    sent, ack = session.step("wp load").answers
    assert int(sent[0]) == len(_load(MISSION))
    assert ack == ("ACCEPTED",)


# One item as ``wp list`` prints it (MAVProxy's wp module): command frame lat lon alt p1=.. p2=.. p3=.. p4=.. cur= auto=
WP_LINE = re.compile(r"^(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=(\S+) p2=(\S+) p3=(\S+) p4=(\S+) "
                     r"cur=\d+ auto=(\d+)\s*$", re.MULTILINE)


def test_wp_list_returns_the_vehicles_items_as_loaded(session):
    step = session.step("wp list")
    (requested,), (saved,) = step.answers
    want = _load(MISSION)
    assert int(requested) == int(saved) == len(want)
    got = [tuple(float(v) for v in m.groups()) for m in WP_LINE.finditer(step.text)]
    assert len(got) == len(want), step.text
    assert got[0][0] == want[0].command  # item 0 is home, which the vehicle fills in itself
    for (cmd, frame, lat, lon, alt, p1, p2, p3, p4, auto), w in zip(got[1:], want[1:], strict=True):
        assert (cmd, frame, auto) == (w.command, w.frame, w.autocontinue), w.seq
        assert (p1, p2, p3, p4) == pytest.approx((w.param1, w.param2, w.param3, w.param4)), w.seq
        # MAVProxy truncates degrees to 1e-7 on upload (int(x * 1e7)); the vehicle returns what it got.
        assert lat == pytest.approx(w.x, abs=1.1e-7) and lon == pytest.approx(w.y, abs=1.1e-7), w.seq
        assert alt == pytest.approx(w.z, abs=1e-4), w.seq


def test_param_show_and_param_set(session):
    (before,) = session.step("param show before").answers[0]
    assert float(before) == 500.0  # WPNAV_SPEED's default
    session.step("param set")
    assert session.wpnav_speed_on_vehicle == WPNAV_SPEED_SET  # read back from the vehicle by the watcher
    (after,) = session.step("param show after").answers[0]
    assert float(after) == WPNAV_SPEED_SET


def test_mode_guided_arm_throttle_and_takeoff_are_accepted(session):
    assert session.step("mode guided").answers == [("ACCEPTED",)]
    assert session.step("arm throttle").answers == [("ACCEPTED",), ("ARMED",)]
    assert session.step("takeoff").answers == [("ACCEPTED",)]
    (alt,) = session.step("climbed").answers[0]
    assert float(alt) >= TAKEOFF_ALT_M - 0.3


def test_mode_auto_flies_the_mission_until_disarmed(session):
    assert session.step("mode auto").answers == [("ACCEPTED",), ("AUTO",)]
    assert session.step("disarmed").answers == [("DISARMED",)]
    watch = session.watch
    items = _load(MISSION)
    nav_seqs = [w.seq for w in items[1:] if w.command in (16, 21, 22)]  # WAYPOINT, LAND, TAKEOFF
    assert watch.reached[-1] == items[-1].seq  # the final NAV_LAND was reached, last
    assert set(nav_seqs) <= set(watch.reached)
    assert watch.armed is False
    # The mission's DO_GRIPPER released the package: the gripper servo rests at GRIP_RELEASE.
    assert watch.servo_pwm.get(GRIPPER_SERVO) == GRIP_RELEASE_PWM
    # MAVProxy saw every waypoint become current, up to the last.
    shown = [int(n) for n in re.findall(r"\bwaypoint (\d+)", session.transcript)]
    assert shown and max(shown) == items[-1].seq


def test_mavproxy_does_not_report_arming_checks_disabled(session):
    session.step("arm throttle")
    assert "Arming checks disabled" not in session.transcript


def test_mavproxy_reports_no_fence_breach(session):
    session.step("wp load")
    assert "fence breach" not in session.transcript
