"""``quadarm sitl`` as a process, flown end to end by a pymavlink script over TCP.

The vehicle runs on its own (``--speedup 0``: as fast as it can), so the script reads its
clock: every deadline here is in the vehicle's simulated time (``time_boot_ms`` of the
messages it streams); wall-clock limits only guard against a hang.
"""

from __future__ import annotations

import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.geo import GeoPoint, ned_to_geo
from fcu.mission.store import STORAGE_NAME as MISSION_STORAGE_NAME
from fcu.params import STORAGE_NAME

pytestmark = pytest.mark.sitl

MAV = mavlink
ROOT = Path(__file__).resolve().parents[2]
LOOPBACK = "127.0.0.1"
START_WALL_S = 60.0  # the process imports PyBullet and builds the world before its start line
WALL_LIMIT_S = 120.0  # the whole flight, a hang guard
GUIDED, AUTO = 4, 3
DEG_E7 = 10_000_000


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def _lines(stream, out: queue.Queue) -> None:
    for line in stream:
        out.put(line)
    out.put(None)


class Script:
    """A pymavlink ground-station script: blocking reads, deadlines on the vehicle's clock."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"tcp:{LOOPBACK}:{port}", source_system=255, source_component=190)
        self.vehicle_ms = 0  # the newest time_boot_ms heard
        self.texts: list[str] = []
        self.wall_end = time.monotonic() + WALL_LIMIT_S

    def recv(self):
        m = self.conn.recv_match(blocking=True, timeout=0.5)
        assert time.monotonic() < self.wall_end, "wall-clock guard hit"
        if m is None or m.get_type() == "BAD_DATA":
            return None
        t = getattr(m, "time_boot_ms", None)
        if isinstance(t, int):
            self.vehicle_ms = max(self.vehicle_ms, t)
        if m.get_type() == "STATUSTEXT":
            self.texts.append(m.text)
        return m

    def wait(self, msg_type: str, pred: Callable[[object], bool] = lambda m: True, sim_s: float = 5.0):
        end_ms = self.vehicle_ms + sim_s * 1000.0
        while self.vehicle_ms <= end_ms:
            m = self.recv()
            if m is not None and m.get_type() == msg_type and pred(m):
                return m
        raise AssertionError(f"no {msg_type} as wanted within {sim_s} s of the vehicle's time; texts {self.texts[-5:]}")

    def command(self, cmd: int, *params: float) -> int:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd and m.result != MAV.MAV_RESULT_IN_PROGRESS)
        return ack.result

    def upload(self, items: list[tuple]) -> int:
        """(frame, command, p1, p2, p3, p4, lat_e7, lon_e7, alt) per item, home first; the MISSION_ACK type."""
        self.conn.mav.mission_count_send(1, 1, len(items), MAV.MAV_MISSION_TYPE_MISSION)
        while True:
            m = self._next_of(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
            if m.get_type() == "MISSION_ACK":
                return m.type
            frame, command, p1, p2, p3, p4, x, y, z = items[m.seq]
            self.conn.mav.mission_item_int_send(1, 1, m.seq, frame, command, 0, 1, p1, p2, p3, p4, x, y, z,
                                                MAV.MAV_MISSION_TYPE_MISSION)

    def _next_of(self, types: tuple[str, ...], sim_s: float = 5.0):
        end_ms = self.vehicle_ms + sim_s * 1000.0
        while self.vehicle_ms <= end_ms:
            m = self.recv()
            if m is not None and m.get_type() in types:
                return m
        raise AssertionError(f"none of {types} within {sim_s} s of the vehicle's time")

    def close(self) -> None:
        self.conn.close()


def test_quadarm_sitl_process_flies_a_mission_and_stops_on_sigterm(tmp_path):
    tcp_port = free_tcp_port()
    gcs_udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the UDP-out listener (not read here)
    gcs_udp.bind((LOOPBACK, 0))
    storage = tmp_path / "storage"
    cmd = [sys.executable, "-m", "gcs_tools.cli", "sitl", "--speedup", "0", "--tcp", f"{LOOPBACK}:{tcp_port}",
           "--udp-out", "{}:{}".format(*gcs_udp.getsockname()), "--storage", str(storage), "--vehicle", "rigid"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True).start()
    script = None
    try:
        deadline = time.monotonic() + START_WALL_S
        while True:
            line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            assert line is not None, f"quadarm sitl ended early: {proc.stderr.read()}"
            if line.startswith("quadarm sitl: MAVLink on"):
                break
        assert f"TCP {LOOPBACK}:{tcp_port}" in line and "as fast as possible" in line, line

        script = Script(tcp_port)
        hb = script.wait("HEARTBEAT", sim_s=1e9)  # the first one: no vehicle time known yet
        assert hb.type == MAV.MAV_TYPE_QUADROTOR and hb.autopilot == MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
        script.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & MAV.MAV_SYS_STATUS_PREARM_CHECK,
                    sim_s=40.0)
        here = script.wait("GLOBAL_POSITION_INT")
        home = GeoPoint(here.lat / DEG_E7, here.lon / DEG_E7, here.alt / 1000.0)

        def at(north_m: float, east_m: float) -> tuple[int, int]:
            p = ned_to_geo(home, (north_m, east_m, 0.0))
            return round(p.lat_deg * DEG_E7), round(p.lon_deg * DEG_E7)

        rel = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        items = [(MAV.MAV_FRAME_GLOBAL, MAV.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, *at(0, 0), home.alt_amsl_m),
                 (rel, MAV.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, *at(3.0, 0.0), 3.0),
                 (rel, MAV.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, *at(3.0, 3.0), 3.0),
                 (rel, MAV.MAV_CMD_NAV_LAND, 0, 0, 0, 0, *at(3.0, 3.0), 0.0)]
        assert script.upload(items) == MAV.MAV_MISSION_ACCEPTED
        custom = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert script.command(MAV.MAV_CMD_DO_SET_MODE, custom, GUIDED) == MAV.MAV_RESULT_ACCEPTED
        assert script.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
        assert script.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == MAV.MAV_RESULT_ACCEPTED
        script.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 2900, sim_s=20.0)
        assert script.command(MAV.MAV_CMD_DO_SET_MODE, custom, AUTO) == MAV.MAV_RESULT_ACCEPTED
        script.wait("MISSION_CURRENT", lambda m: m.mission_state == MAV.MISSION_STATE_COMPLETE, sim_s=60.0)
        script.wait("HEARTBEAT", lambda m: not m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, sim_s=10.0)
        end = script.wait("GLOBAL_POSITION_INT")
        lat, lon = at(3.0, 3.0)
        north = (end.lat - lat) / DEG_E7 * math.radians(1.0) * 6_371_000.0
        east = (end.lon - lon) / DEG_E7 * math.radians(1.0) * 6_371_000.0 * math.cos(math.radians(home.lat_deg))
        assert math.hypot(north, east) < 0.5 and end.relative_alt < 300, (north, east, end.relative_alt)
        assert "Mission: complete" in script.texts, script.texts

        saved = storage / STORAGE_NAME
        assert not saved.exists()  # nothing set a parameter: only the shutdown writes them
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=30)
        stderr = proc.stderr.read()
        assert rc == 0, stderr
        rest = []
        while (line := lines.get(timeout=5.0)) is not None:
            rest.append(line)
        assert any(line.startswith("quadarm sitl: stopped at") for line in rest), rest
        params = saved.read_text()
        assert len(params.splitlines()) > 50 and "WPNAV_SPEED," in params
        assert (storage / MISSION_STORAGE_NAME).stat().st_size > 0  # the uploaded mission was kept too
    finally:
        if script is not None:
            script.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()
        gcs_udp.close()
