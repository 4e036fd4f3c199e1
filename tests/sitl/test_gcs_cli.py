"""The ``quadarm`` ground-station commands end to end against ``quadarm sitl``, and every error path.

The vehicle is a real ``quadarm sitl`` process (``--speedup 0``, as fast as it runs; a
slow one for the refused arm, whose estimator must still be converging), on loopback TCP
with ephemeral ports, and UDP for ``watch``. The commands run in this process through
``gcs_tools.cli.main`` (what the ``quadarm`` script calls), so the test sees their exit
code, stdout and stderr. Every wait is bounded: the commands' own ``--timeout``, and the
wall-clock limits below. One vehicle process runs at a time (this machine has 2 cores):
each class has its own, stopped when the class is done.
"""

from __future__ import annotations

import contextlib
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
from pymavlink import mavutil

from gcs_tools.cli import main
from gcs_tools.vehicle import Vehicle
from quadarm_common.missionfile import load_for_upload, read_mission_file

pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[2]
LOOPBACK = "127.0.0.1"
START_WALL_S = 60.0  # the process imports PyBullet and builds the world before its start line
STOP_WALL_S = 15.0
HOME = (47.3977240337, 8.5455674582, 488.0)  # quadarm sitl's default home (missions/delivery_path1.waypoints)
SMALL_MISSION = [  # take off to 3 m, 4 m north, land there
    (22, 3, 0, 0, 0, 0, 0.0, 0.0, 3.0),
    (16, 3, 0, 0, 0, 0, 47.39776, 8.5455674582, 3.0),
    (21, 3, 0, 0, 0, 0, 0.0, 0.0, 0.0),
]


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def write_wpl(path: Path, rows, home=HOME) -> Path:
    """A QGC WPL 110 file: home, then (command, frame, p1..p4, lat, lon, alt) rows."""
    lines = ["QGC WPL 110", "\t".join(map(str, [0, 1, 0, 16, 0, 0, 0, 0, *home, 1]))]
    lines += ["\t".join(map(str, [k, 0, frame, cmd, *rest, 1])) for k, (cmd, frame, *rest) in enumerate(rows, 1)]
    path.write_text("\n".join(lines) + "\n")
    return path


@contextlib.contextmanager
def sitl_process(tmp: Path, vehicle: str, speedup: float = 0.0) -> Iterator[dict]:
    """``quadarm sitl`` in a subprocess; yields {"tcp": endpoint, "udp_port": the UDP out port}."""
    port, udp_port = free_port(), free_port(socket.SOCK_DGRAM)
    cmd = [sys.executable, "-m", "gcs_tools.cli", "sitl", "--vehicle", vehicle, "--speedup", f"{speedup:g}",
           "--tcp", f"{LOOPBACK}:{port}", "--udp-out", f"{LOOPBACK}:{udp_port}", "--storage", str(tmp / "storage")]
    proc = subprocess.Popen(cmd, cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout] and None, daemon=True).start()
    try:
        deadline = time.monotonic() + START_WALL_S
        while True:
            line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            if "MAVLink on" in line:
                break
            assert proc.poll() is None, "quadarm sitl ended before its start line"
        yield {"tcp": f"tcp:{LOOPBACK}:{port}", "udp_port": udp_port}
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(STOP_WALL_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(STOP_WALL_S)
        proc.stdout.close()


def quadarm(capsys, *args: str) -> tuple[int, str, str]:
    """Run ``quadarm ARGS`` in this process: (exit code, stdout, stderr)."""
    capsys.readouterr()
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def wait_for(endpoint: str, what: str, cond, timeout_s: float = 60.0) -> None:
    """Watch the vehicle (our own connection) until ``cond(vehicle)`` holds."""
    with Vehicle.connect(endpoint, 10.0) as v:
        deadline = time.monotonic() + timeout_s
        while not cond(v):
            assert time.monotonic() < deadline, f"{what} not within {timeout_s} s: {v.status().line()}"
            v.recv(0.5)


# ---------------------------------------------------------------------- no vehicle
def test_no_vehicle_on_the_port_times_out_fast_with_the_reason(capsys):
    port = free_port()
    t0 = time.monotonic()
    rc, _, err = quadarm(capsys, "arm", "--connect", f"tcp:{LOOPBACK}:{port}", "--timeout", "1")
    assert rc == 1 and time.monotonic() - t0 < 3.0
    assert f"no HEARTBEAT from tcp:{LOOPBACK}:{port} within 1 s: cannot connect" in err
    assert "is `quadarm sitl` running?" in err


def test_a_port_that_answers_no_mavlink_and_a_silent_udp_port_time_out(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as silent:
        silent.bind((LOOPBACK, 0))
        silent.listen(1)
        port = silent.getsockname()[1]
        t0 = time.monotonic()
        rc, _, err = quadarm(capsys, "params", "get", "WPNAV_SPEED", "--connect", f"tcp:{LOOPBACK}:{port}",
                             "--timeout", "1")
        assert rc == 1 and time.monotonic() - t0 < 3.0, err
        assert f"no HEARTBEAT from tcp:{LOOPBACK}:{port} within 1 s: is `quadarm sitl` running" in err
    udp = free_port(socket.SOCK_DGRAM)
    rc, _, err = quadarm(capsys, "watch", "--count", "1", "--connect", f"udpin:{LOOPBACK}:{udp}", "--timeout", "1")
    assert rc == 1 and f"no HEARTBEAT from udpin:{LOOPBACK}:{udp} within 1 s" in err
    rc, _, err = quadarm(capsys, "arm", "--connect", "tcp:nohost", "--timeout", "1")
    assert rc == 1 and "cannot open tcp:nohost" in err and "check --connect" in err


def test_bad_input_is_exit_2_before_any_connection(capsys, tmp_path):
    dead = f"tcp:{LOOPBACK}:{free_port()}"  # nothing listens: a connection attempt would be exit 1
    bad = write_wpl(tmp_path / "bad.waypoints", [SMALL_MISSION[0], (16, 3, -4, 0, 0, 0, 47.39776, 8.54557, 3.0)])
    for cmd in ("upload", "fly"):
        rc, _, err = quadarm(capsys, cmd, str(bad), "--connect", dead)
        assert rc == 2, err
        assert "bad.waypoints line 4: item 2 (NAV_WAYPOINT): param1: hold time -4 not 0..3600 s" in err
    parm = tmp_path / "bad.parm"
    parm.write_text("WPNAV_SPEED,321\nANGLE_MAX,fast\n")
    rc, _, err = quadarm(capsys, "params", "load", str(parm), "--connect", dead)
    assert rc == 2 and "bad.parm line 2: the value 'fast' of ANGLE_MAX is not a number" in err
    rc, _, err = quadarm(capsys, "mode", "cruise", "--connect", dead)
    assert rc == 2 and "unknown mode 'cruise'" in err and "GUIDED" in err
    with pytest.raises(SystemExit) as usage:
        main(["params", "set", "WPNAV_SPEED", "fast"])
    assert usage.value.code == 2


def test_arming_before_the_estimator_is_ready_is_refused_with_the_reason(capsys, tmp_path):
    # At 0.25x the estimator converges 8 s of wall time after the start (2 s simulated). Once the
    # vehicle has run 0.3 s, the command goes with the next HEARTBEAT on its channel (1 s simulated
    # later at most): 2.8 s of wall time to spare.
    with sitl_process(tmp_path, "rigid", speedup=0.25) as sitl:
        wait_for(sitl["tcp"], "0.3 s of flight software time",
                 lambda v: "SYSTEM_TIME" in v.last and v.last["SYSTEM_TIME"].time_boot_ms >= 300, 20.0)
        rc, _, err = quadarm(capsys, "arm", "--connect", sitl["tcp"])
    assert rc == 1, err
    assert "COMMAND_ACK for MAV_CMD_COMPONENT_ARM_DISARM: FAILED (PreArm: estimator not ready: " in err


# ---------------------------------------------------------------------- the rigid vehicle
@pytest.fixture(scope="class")
def rigid(tmp_path_factory) -> Iterator[dict]:
    with sitl_process(tmp_path_factory.mktemp("rigid"), "rigid") as sitl:
        yield sitl


@pytest.mark.usefixtures("rigid")
class TestRigidVehicle:
    """One rigid-arm vehicle for every test of the class, in this order (the parameters and the
    mission carry over from one test to the next, and the flights come last)."""

    def test_params_get_set_and_refusals(self, capsys, rigid):
        ep = rigid["tcp"]
        rc, out, _ = quadarm(capsys, "params", "get", "WPNAV_SPEED", "GRIP_ENABLE", "--connect", ep)
        assert rc == 0 and out.split() == ["WPNAV_SPEED", "500", "GRIP_ENABLE", "0"]
        rc, out, _ = quadarm(capsys, "params", "set", "WPNAV_SPEED", "321", "--connect", ep)
        assert rc == 0 and out.split() == ["WPNAV_SPEED", "321", "(was", "500)"]
        rc, out, _ = quadarm(capsys, "params", "get", "WPNAV_SPEED", "--connect", ep)
        assert out.split() == ["WPNAV_SPEED", "321"]
        rc, _, err = quadarm(capsys, "params", "set", "WPNAV_SPEED", "99999", "--connect", ep)
        assert rc == 1
        assert "PARAM_SET WPNAV_SPEED 99999 refused (99999 not in 10..2000): the vehicle keeps 321" in err
        rc, _, err = quadarm(capsys, "params", "get", "NO_SUCH_PARAM", "--connect", ep)
        assert rc == 1 and "no parameter NO_SUCH_PARAM on the vehicle" in err

    def test_params_save_and_load(self, capsys, rigid, tmp_path):
        ep = rigid["tcp"]
        saved = tmp_path / "all.parm"
        rc, out, _ = quadarm(capsys, "params", "save", str(saved), "--connect", ep)
        lines = saved.read_text().splitlines()
        assert rc == 0 and f"{len(lines)} parameters written" in out and len(lines) > 100
        assert "WPNAV_SPEED,321" in lines and "GRIP_ENABLE,0" in lines and lines == sorted(lines)
        changes = tmp_path / "changes.parm"
        changes.write_text("# a few changes\nWPNAV_SPEED,456\nWPNAV_RADIUS 150\nANGLE_MAX,99999\nNO_SUCH_PARAM,1\n"
                           "GRIP_ENABLE,0\n")
        rc, out, err = quadarm(capsys, "params", "load", str(changes), "--connect", ep)
        assert rc == 1
        assert "changes.parm line 4: ANGLE_MAX 99999: refused (99999 not in 1000..8000); the vehicle keeps" in err
        assert "changes.parm line 5: NO_SUCH_PARAM 1: no such parameter on the vehicle" in err
        assert "5 parameters in" in out and "2 changed, 1 already so, 2 refused" in out
        rc, out, _ = quadarm(capsys, "params", "get", "WPNAV_SPEED", "WPNAV_RADIUS", "--connect", ep)
        assert out.split() == ["WPNAV_SPEED", "456", "WPNAV_RADIUS", "150"]
        rc, out, err = quadarm(capsys, "params", "load", str(saved), "--connect", ep)  # back as saved
        assert rc == 0 and "2 changed" in out and "0 refused" in out, err
        rc, out, _ = quadarm(capsys, "params", "get", "WPNAV_SPEED", "--connect", ep)
        assert out.split() == ["WPNAV_SPEED", "321"]

    def test_upload_download_and_clear(self, capsys, rigid, tmp_path):
        ep = rigid["tcp"]
        src = write_wpl(tmp_path / "small.waypoints", SMALL_MISSION)
        rc, out, _ = quadarm(capsys, "upload", str(src), "--connect", ep)
        assert rc == 0 and out.startswith("MISSION_ACK: MAV_MISSION_ACCEPTED (4 items")
        rc, out, _ = quadarm(capsys, "download", "--connect", ep)
        assert rc == 0 and out.startswith("QGC WPL 110\n")
        (tmp_path / "stdout.waypoints").write_text(out)
        sent = load_for_upload(src)
        for name in ("stdout.waypoints", "down.waypoints", "down.plan"):
            if name != "stdout.waypoints":
                rc, out, _ = quadarm(capsys, "download", str(tmp_path / name), "--connect", ep)
                assert rc == 0 and f"4 items (home included) written to {tmp_path / name}" in out
            back = load_for_upload(tmp_path / name)
            assert back[1:] == sent[1:], name  # bit for bit; item 0 is the vehicle's own home
            assert back[0].frame == 0 and abs(back[0].x - sent[0].x) < 1000  # home: where the vehicle is
        assert read_mission_file(tmp_path / "down.plan").items[2].where == "mission.items[1]"
        rc, out, _ = quadarm(capsys, "upload", str(tmp_path / "down.plan"), "--connect", ep)
        assert rc == 0 and "4 items of down.plan" in out
        rc, out, _ = quadarm(capsys, "mission", "clear", "--connect", ep)
        assert rc == 0 and out.strip() == "MISSION_ACK: MAV_MISSION_ACCEPTED (mission cleared)"
        rc, out, err = quadarm(capsys, "download", str(tmp_path / "empty.waypoints"), "--connect", ep)
        assert rc == 0 and out == "" and "holds no mission" in err and not (tmp_path / "empty.waypoints").exists()

    def test_the_vehicles_mission_refusals_are_reported(self, capsys, rigid, tmp_path):
        ep = rigid["tcp"]
        # Too long for the vehicle's store: the file is valid, only the vehicle can say no.
        big = write_wpl(tmp_path / "big.waypoints", [SMALL_MISSION[0]] + [SMALL_MISSION[1]] * 1023)
        rc, _, err = quadarm(capsys, "upload", str(big), "--connect", ep)
        assert rc == 1
        assert ("mission refused at MISSION_COUNT (1025 items): MAV_MISSION_NO_SPACE "
                "(Mission of 1025 items > capacity 1024)") in err
        # A bad item handed over unchecked (the hidden --no-check): the vehicle refuses it by item.
        bad = write_wpl(tmp_path / "bad.waypoints", [SMALL_MISSION[0], (16, 3, -4, 0, 0, 0, 47.39776, 8.54557, 3.0)])
        rc, _, err = quadarm(capsys, "upload", str(bad), "--no-check", "--connect", ep)
        assert rc == 1
        assert "mission refused at item 2: MAV_MISSION_INVALID_PARAM1 (Item 2: hold time -4 not 0..3600 s)" in err

    def test_modes(self, capsys, rigid):
        ep = rigid["tcp"]
        rc, out, _ = quadarm(capsys, "mode", "loiter", "--connect", ep)
        assert rc == 0 and "ACCEPTED (mode LOITER, 5)" in out
        rc, out, _ = quadarm(capsys, "mode", "4", "--connect", ep)
        assert rc == 0 and "ACCEPTED (mode GUIDED, 4)" in out
        rc, _, err = quadarm(capsys, "mode", "flip", "--connect", ep)  # ArduCopter has it, this vehicle not
        assert rc == 1 and "COMMAND_ACK for MAV_CMD_DO_SET_MODE: UNSUPPORTED (Mode 14 not available)" in err
        rc, _, err = quadarm(capsys, "mode", "FLYING_CIRCUS", "--connect", ep)
        assert rc == 2 and "unknown mode 'FLYING_CIRCUS'" in err

    def test_gripper_and_manipulator_are_denied_without_them(self, capsys, rigid):
        ep = rigid["tcp"]
        rc, _, err = quadarm(capsys, "gripper", "grab", "--connect", ep)
        assert rc == 1 and "COMMAND_ACK for MAV_CMD_DO_GRIPPER: DENIED (Gripper: disabled (GRIP_ENABLE 0))" in err
        rc, _, err = quadarm(capsys, "reach", "0.35", "0", "0.7", "--connect", ep)
        assert rc == 1 and "MAV_CMD_USER_1 (MANIP_REACH): DENIED (Arm: not fitted (ARM_ENABLE 0))" in err
        rc, _, err = quadarm(capsys, "stow", "--connect", ep)
        assert rc == 1 and "MAV_CMD_USER_2 (MANIP_STOW): DENIED (Arm: not fitted (ARM_ENABLE 0))" in err

    def test_watch_over_udp(self, capsys, rigid):
        t0 = time.monotonic()
        rc, out, err = quadarm(capsys, "watch", "--count", "3", "--connect", f"udpin:{LOOPBACK}:{rigid['udp_port']}")
        wall = time.monotonic() - t0
        lines = out.splitlines()
        assert rc == 0 and len(lines) == 4, (out, err)
        assert "MAVLink has no gripper-state message" in lines[0]
        for line in lines[1:]:
            assert line.startswith("GUIDED") and "disarmed" in line and "47.39772" in line and "8.54556" in line
            assert " V " in line and "gripper servo9 off" in line
        assert wall >= 0.9  # three lines at about 2 Hz

    def test_arm_takeoff_and_the_refusals_in_flight(self, capsys, rigid):
        ep = rigid["tcp"]
        wait_for(ep, "the pre-arm checks", lambda v: v.prearm_ok() is True)
        assert quadarm(capsys, "mode", "guided", "--connect", ep)[0] == 0
        rc, _, err = quadarm(capsys, "takeoff", "2", "--connect", ep)
        assert rc == 1 and "MAV_CMD_NAV_TAKEOFF: TEMPORARILY_REJECTED (take-off refused: not armed)" in err
        for cmd in ("arm", "disarm", "arm"):
            rc, out, err = quadarm(capsys, cmd, "--connect", ep)
            assert rc == 0 and out.strip() == "COMMAND_ACK for MAV_CMD_COMPONENT_ARM_DISARM: ACCEPTED", err
        rc, out, _ = quadarm(capsys, "takeoff", "2", "--connect", ep)
        assert rc == 0 and "MAV_CMD_NAV_TAKEOFF: ACCEPTED" in out
        wait_for(ep, "1.6 m up", lambda v: (v.alt_rel_m or 0.0) > 1.6)
        rc, _, err = quadarm(capsys, "disarm", "--connect", ep)
        assert rc == 1 and "ARM_DISARM: FAILED (Disarm refused: flying (use force))" in err
        rc, _, _ = quadarm(capsys, "mode", "land", "--connect", ep)
        assert rc == 0
        wait_for(ep, "landed and disarmed", lambda v: "HEARTBEAT" in v.last and not v.armed)

    def test_fly_a_mission_to_the_end(self, capsys, rigid, tmp_path):
        src = write_wpl(tmp_path / "small.waypoints", SMALL_MISSION)
        rc, out, err = quadarm(capsys, "fly", str(src), "--connect", rigid["tcp"], "--flight-time", "120")
        assert rc == 0, out + err
        for step in ("uploading 4 items", "MISSION_ACK: MAV_MISSION_ACCEPTED", "mode GUIDED", "armed",
                     "taking off to 3.00 m", "mode AUTO, mission started", "item 2/3: NAV_WAYPOINT",
                     "reached item 1 (NAV_TAKEOFF)", "reached item 2 (NAV_WAYPOINT)", "reached item 3 (NAV_LAND)",
                     "mission COMPLETE", "mission complete; landed and disarmed"):
            assert step in out, (step, out)
        assert "flight complete in" in out and "reached items [1, 2, 3]" in out

    def test_fly_fails_when_the_vehicle_leaves_auto(self, capsys, rigid, tmp_path):
        """As when a failsafe (or a pilot) takes over: here another ground station switches to LAND."""
        ep = rigid["tcp"]
        src = write_wpl(tmp_path / "small.waypoints", SMALL_MISSION)
        result: dict = {}
        fly = threading.Thread(target=lambda: result.update(rc=main(["fly", str(src), "--connect", ep,
                                                                     "--flight-time", "120"])), daemon=True)
        fly.start()
        try:
            with Vehicle.connect(ep) as v:  # as a second ground station, on its own channel
                deadline = time.monotonic() + 60.0
                while not ("MISSION_CURRENT" in v.last and v.last["MISSION_CURRENT"].seq == 2 and v.mode == 3):
                    assert time.monotonic() < deadline, v.status().line()
                    v.recv(0.5)
                v.set_mode("LAND")
        finally:
            fly.join(60.0)
        assert not fly.is_alive() and result["rc"] == 1
        err = capsys.readouterr().err
        assert "quadarm fly: the vehicle left AUTO for LAND at item 2" in err, err
        wait_for(ep, "landed and disarmed", lambda v: "HEARTBEAT" in v.last and not v.armed)

    def test_fly_times_out_with_where_the_vehicle_is(self, capsys, rigid, tmp_path):
        hold = [SMALL_MISSION[0], (16, 3, 600, 0, 0, 0, 47.39776, 8.5455674582, 3.0), SMALL_MISSION[2]]  # 10 min
        src = write_wpl(tmp_path / "hold.waypoints", hold)
        t0 = time.monotonic()
        rc, out, err = quadarm(capsys, "fly", str(src), "--connect", rigid["tcp"], "--flight-time", "3")
        assert rc == 1 and time.monotonic() - t0 < 6.0, out + err
        assert "quadarm fly: the flight did not finish within 3 s" in err and "at item" in err, err


# ---------------------------------------------------------------------- the arm vehicle
@pytest.fixture(scope="class")
def armv(tmp_path_factory) -> Iterator[dict]:
    with sitl_process(tmp_path_factory.mktemp("arm"), "arm") as sitl:
        yield sitl


@pytest.mark.usefixtures("armv")
class TestArmVehicle:
    """The articulated arm holding the package: gripper, reach and stow, each acknowledged when done."""

    def test_gripper_release_and_grab(self, capsys, armv):
        ep = armv["tcp"]
        for action, pwm in (("release", 1100), ("grab", 1900)):
            rc, out, err = quadarm(capsys, "gripper", action, "--connect", ep)
            assert rc == 0 and out.strip() == "COMMAND_ACK for MAV_CMD_DO_GRIPPER: ACCEPTED", err
            rc, out, _ = quadarm(capsys, "watch", "--count", "1", "--connect", ep)
            assert rc == 0 and f"gripper servo9 {pwm}us ({action})" in out, out
        with Vehicle.connect(ep) as v:  # the library: IN_PROGRESS first, ACCEPTED when the gripper confirms
            acks: list[int] = []
            v.listeners.append(lambda m: acks.append(m.result) if m.get_type() == "COMMAND_ACK" else None)
            assert v.gripper(False, final_timeout_s=30.0).ok
            assert v.gripper(True, final_timeout_s=30.0).ok
        assert acks == [5, 0, 5, 0], acks  # MAV_RESULT_IN_PROGRESS, MAV_RESULT_ACCEPTED

    def test_reach_on_the_ground_is_refused_after_in_progress(self, capsys, armv):
        rc, _, err = quadarm(capsys, "reach", "0.35", "0", "0.7", "--connect", armv["tcp"])
        assert rc == 1 and "MAV_CMD_USER_1 (MANIP_REACH): TEMPORARILY_REJECTED (Arm: " in err, err
        assert "not hovering" in err

    def test_reach_and_stow_in_hover(self, capsys, armv, tmp_path):
        ep = armv["tcp"]
        wait_for(ep, "the pre-arm checks", lambda v: v.prearm_ok() is True)
        for args in (("mode", "guided"), ("arm",), ("takeoff", "1.5")):
            rc, _, err = quadarm(capsys, *args, "--connect", ep)
            assert rc == 0, (args, err)
        wait_for(ep, "1.3 m up", lambda v: (v.alt_rel_m or 0.0) > 1.3)
        rc, out, err = quadarm(capsys, "reach", "0.35", "0", "0.7", "--elbow", "1", "--connect", ep)
        assert rc == 0 and out.strip() == "COMMAND_ACK for MAV_CMD_USER_1 (MANIP_REACH): ACCEPTED", err
        tlog = tmp_path / "stow.tlog"
        with Vehicle.connect(ep, tlog=tlog) as v:  # the library: the stow is answered IN_PROGRESS, then ACCEPTED
            acks: list[int] = []
            v.listeners.append(lambda m: acks.append(m.result) if m.get_type() == "COMMAND_ACK" else None)
            result = v.manip_stow(final_timeout_s=60.0)
        assert result.ok and acks[0] == 5 and acks[-1] == 0 and result.progress == 100
        log = mavutil.mavlink_connection(str(tlog))  # the tlog, as mavlogdump.py reads it
        logged = [m.result for m in iter(lambda: log.recv_match(type="COMMAND_ACK"), None)]
        log.close()
        assert logged == acks
        rc, out, _ = quadarm(capsys, "watch", "--count", "1", "--connect", ep)
        assert rc == 0 and "GUIDED" in out and "ARMED" in out and "gripper servo9 1900us (grab)" in out
