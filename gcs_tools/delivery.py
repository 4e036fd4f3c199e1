"""``quadarm delivery``: the main job. A delivery mission flown through a real MAVLink socket, and its report.

1. Start the SITL vehicle as its own process: ``quadarm sitl`` (headless, as fast as it goes,
   loopback ports picked free), the package where the mission expects it, the flight's truth
   recorded (``sitl/record.py``).
2. Fly the mission with the ground-station tools, as a script flies any ArduCopter
   (:func:`gcs_tools.flight.fly`: upload, GUIDED, arm, take-off, AUTO, follow to the landing),
   keeping a tlog of every message (pymavlink's format; ``mavlogdump.py`` reads it).
3. Stop the vehicle, read its record, and judge: the package is delivered when its body rests on
   the ground, out of the gripper, within 0.5 m of the drop point (``gcs_tools/flightreport.py``).
   Write ``out/``: ``flight.tlog``, ``fcu_log.csv``, ``truth.csv``, ``summary.json``,
   ``summary.md`` and the plots.

Exit code 0 only when the package was delivered and the vehicle landed and disarmed; a build
without a package (``--rigid``, ``--no-payload``) never reports a delivery.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fcu.geo import GeoPoint
from gcs_tools import flightreport
from gcs_tools.flight import fly
from gcs_tools.mission import MissionError, load_plan
from gcs_tools.vehicle import Vehicle

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_MISSION = ROOT / "missions" / "delivery.waypoints"
# Where each shipped mission expects the package: "held" in the gripper from the start, or N,E (m from
# home) on the ground, where the mission's reach finds it (see missions/README.md).
PACKAGE_FOR_MISSION = {"delivery.waypoints": "3.0,5.35", "delivery.plan": "3.0,5.35",
                       "delivery_path1.waypoints": "held", "payload_place.waypoints": "held"}
START_TIMEOUT_S = 30.0  # the vehicle process prints its start line within this, s
FLIGHT_TIMEOUT_S = 240.0  # wall clock for the whole flight, s
STOP_TIMEOUT_S = 20.0  # the vehicle writes its record and exits within this after SIGTERM, s


class DeliveryError(RuntimeError):
    """The main job could not run (the vehicle did not start, a file could not be written)."""


@dataclass(frozen=True, slots=True)
class DeliveryOptions:
    mission: Path = DEFAULT_MISSION
    out: Path = Path("out/delivery")
    vehicle: str = "arm"  # arm | rigid | bare
    package: str | None = None  # None: as the mission expects (PACKAGE_FOR_MISSION), else held | none | N,E
    seed: int = 1
    speedup: float = 0.0
    gui: bool = False


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def vehicle_process(opts: DeliveryOptions, package: str, record: Path, storage: Path, tcp: int, udp: int):
    cmd = [sys.executable, "-m", "gcs_tools.cli", "sitl", "--speedup", f"{opts.speedup:g}", "--vehicle",
           opts.vehicle, "--package", package, "--record", str(record), "--storage", str(storage),
           "--tcp", f"127.0.0.1:{tcp}", "--udp-out", f"127.0.0.1:{udp}", "--seed", str(opts.seed)]
    if opts.gui:
        cmd.append("--gui")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if "quadarm sitl:" not in line:
            proc.kill()
            err = proc.stderr.read() if proc.stderr else ""
            raise DeliveryError(f"the SITL vehicle did not start: {(line + err).strip()[-400:]}")
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _tlog_events(tlog: Path) -> tuple[list[tuple[float, str]], int]:
    """STATUSTEXTs with the vehicle's time (s, from the last time_boot_ms before each), and the message count.

    Reading the tlog back with pymavlink is also the check that it is one."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    t_s = 0.0
    events: list[tuple[float, str]] = []
    count = 0
    while True:
        m = log.recv_match()
        if m is None:
            break
        count += 1
        if m.get_srcSystem() == 255:
            continue  # our own heartbeats and requests
        boot = getattr(m, "time_boot_ms", None)
        if isinstance(boot, int):
            t_s = boot * 1e-3
        if m.get_type() == "STATUSTEXT":
            events.append((round(t_s, 2), m.text))
    log.close()
    return events, count


def run(opts: DeliveryOptions, progress: Callable[[str], None]) -> tuple[dict, int]:
    """Fly and judge; returns (summary, exit code)."""
    plan = load_plan(opts.mission)
    if plan.takeoff is None:
        raise MissionError(f"{opts.mission.name}: the first navigation item must be NAV_TAKEOFF (22): the vehicle "
                           "starts on the ground, and AUTO flies from there only through a take-off")
    package = opts.package or PACKAGE_FOR_MISSION.get(opts.mission.name, "held")
    if opts.vehicle != "arm":
        package = "none"
    out = opts.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="quadarm-delivery-") as tmp:
        record = Path(tmp) / "record"
        tcp, udp = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_DGRAM)
        tlog = out / "flight.tlog"
        flight_error = None
        report = None
        with vehicle_process(opts, package, record, Path(tmp) / "storage", tcp, udp) as proc:
            progress(f"vehicle up (pid {proc.pid}), TCP 127.0.0.1:{tcp}; flying {opts.mission.name}")
            vehicle = Vehicle.connect(f"tcp:127.0.0.1:{tcp}", timeout_s=20.0, tlog=tlog)
            try:
                report = fly(vehicle, plan, progress, FLIGHT_TIMEOUT_S)
            except (RuntimeError, TimeoutError, ValueError, LookupError, ConnectionError) as err:
                flight_error = f"{type(err).__name__}: {err}"
                progress(f"flight failed: {err}")
            finally:
                vehicle.close()
        if not (record / "sim.json").exists():
            raise DeliveryError("the SITL vehicle wrote no record (did it stop cleanly?)")
        sim = json.loads((record / "sim.json").read_text())
        for name in ("truth.csv", "fcu_log.csv"):
            shutil.copyfile(record / name, out / name)
    track = flightreport.Track.read(out / "truth.csv")
    origin = GeoPoint(*sim["origin"])
    home = (track["n_m"][0], track["e_m"][0], track["d_m"][0])
    legs, drop = flightreport.mission_path(plan.items, origin, home)
    verdict = flightreport.verdict(sim, drop, (0.0, 0.0))
    events, n_msgs = _tlog_events(tlog)
    grip_events = [(t, text) for t, text in events if text.startswith("Gripper") or "MANIP" in text]
    images = flightreport.plots(track, legs, grip_events, out)
    airborne = [t for t, d in zip(track["t_s"], track["d_m"], strict=True) if d < home[2] - flightreport.AIRBORNE_M]
    summary = {
        "mission": str(opts.mission), "vehicle": sim["vehicle"], "package_start": package,
        "verdict": verdict, "delivered": verdict["delivered"],
        "landed_and_disarmed": bool(report and report.landed), "flight_error": flight_error,
        "flight_time_s": round(airborne[-1] - airborne[0], 2) if airborne else 0.0,
        "sim_time_s": sim["sim_time_s"], "wall_s": round(time.monotonic() - t0, 1),
        "energy_wh": (sim.get("battery") or {}).get("energy_wh"),
        "consumed_mah": (sim.get("battery") or {}).get("consumed_mah"),
        "tracking": flightreport.tracking(track, legs, home[2]),
        "reached": list(report.reached) if report else [],
        "tlog_messages": n_msgs, "statustext": events,
    }
    flightreport.write(out, summary, images)
    ok = summary["delivered"] and summary["landed_and_disarmed"] and flight_error is None
    return summary, 0 if ok else 1


def main_line(summary: dict) -> str:
    v = summary["verdict"]
    tr = summary.get("tracking", {})
    rms = tr.get("rms_3d_m", math.nan)
    return (f"{'DELIVERED' if v['delivered'] else 'NOT DELIVERED'}: {v['reason']}; "
            f"flight {summary['flight_time_s']} s, {summary['energy_wh']} Wh, tracking RMS {rms} m")
