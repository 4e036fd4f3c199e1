"""Link security and robustness: fuzzing, eight ground stations, a flood, kills during writes, signing.

    python bench/link_stress.py --json [--gcs-seconds 20] [--flood-seconds 15] [--fuzz-seconds 10]
                                       [--kill-runs 20] [--no-doc]

1. **Fuzz** (``sitl.fuzz.fuzz_vehicle``, seed 1, every mode): hostile frames per wall-clock second and the
   handler exceptions they caused (target 0).
2. **Eight ground stations** against ``quadarm sitl --vehicle rigid`` in its own process at 1× real time:
   two on each of its four links (UDP channel 0, TCP 1-3; as behind a MAVLink router), each with its own
   system id, requesting streams (REQUEST_DATA_STREAM or SET_MESSAGE_INTERVAL), reading the whole
   parameter list, setting a parameter of its own, uploading (twice) and downloading the mission, while
   the first flies the route in AUTO (``gcs_tools/loadgen.py``'s scenario). Afterwards every station
   downloads the mission and reads every set parameter back. The loop's rate is the server's
   measurement (``quadarm sitl``'s stop lines: FCU ticks per wall-clock second, target ≥ 99 % of 400 Hz).
3. **A flood** of 2,000 messages per wall-clock second on TCP channel 1 (PARAM_REQUEST_READ,
   COMMAND_LONG, MISSION_REQUEST_LIST and 30-byte garbage, in turn), a ground station on each link
   streaming at 10 Hz; then, in a second run, 2,000 PARAM_REQUEST_READ a second, whose replies exceed
   the link's output budget (``fcu/mavlink/link.py``): what was sent and dropped per priority, the
   other links' rates (vehicle time), the loop's rate (target ≥ 99 %).
4. **Kill test** (``sitl.killtest.kill_test``): SIGKILLs of ``quadarm sitl`` during parameter and
   mission writes; runs and corrupted blobs (target 0).
5. **Signing**: SETUP_SIGNING on an in-process SITL, then N unsigned COMMAND_LONGs (arm, mode, message
   requests, intervals); accepted = COMMAND_ACKs to them (and any change of state), refused = the
   vehicle's NAMED_VALUE_INT SGN_UNSIGN (target: 0 accepted, N refused); one signed command as control.

``sitl.fuzz`` and ``sitl.killtest`` are imported when their section runs; a section that fails says so as
``{"error": ...}`` and the others go on. Prints each figure beside its target, writes the section
``link_stress`` of docs/benchmarks.md (not with ``--no-doc``), and a JSON object as the last line.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil speaks MAVLink 2 only when asked

from bench.common import ROOT, machine_note, print_json, update_doc_section
from gcs_tools.delivery import free_port
from gcs_tools.loadgen import (
    MAV,
    STATION_PARAMS,
    Flooder,
    Port,
    Station,
    check_download,
    final_script,
    float32,
    flood_frames,
    item_tuple,
    last_param_sets,
    load_script,
    mavutil,
    pilot_script,
    route_items,
)

HOME = (47.3977240337, 8.5455674582, 488.0)  # the SITL's default home: lat, lon (deg), ground (m AMSL)
TARGET_RATIO = 0.99
FLOOD_RATE = 2000.0  # messages per wall-clock second
PRIORITY_NAMES = ("critical", "position_attitude", "other")
START_TIMEOUT_S = 60.0
LOOP_RE = re.compile(r"loop ([\d.]+) Hz = ([\d.]+) % of (\d+) Hz over ([\d.]+) s paced; (\d+) late ticks, "
                     r"(\d+) re-anchored; (\d+) of (\d+) ticks overran \(task overruns: (.*)\)")
LINK_RE = re.compile(r"link (\d+): in (\d+) msgs, (\d+) dropped, (\d+) bad; out sent (\d+)/(\d+)/(\d+), "
                     r"dropped (\d+)/(\d+)/(\d+)")


def wall_us() -> int:
    return time.monotonic_ns() // 1000


# ---------------------------------------------------------------------- quadarm sitl as its own process
class Sitl:
    """``quadarm sitl --vehicle rigid`` at 1× on free loopback ports; its stdout lines kept; stopped by SIGTERM."""

    def __init__(self, storage: Path) -> None:
        self.tcp_port = free_port(socket.SOCK_STREAM)
        self.udp_port = free_port(socket.SOCK_DGRAM)
        self.storage = storage
        self.lines: list[str] = []
        self._q: queue.Queue = queue.Queue()
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        cmd = [sys.executable, "-m", "gcs_tools.cli", "sitl", "--speedup", "1", "--vehicle", "rigid",
               "--tcp", f"127.0.0.1:{self.tcp_port}", "--udp-out", f"127.0.0.1:{self.udp_port}",
               "--storage", str(self.storage), "--seed", "1"]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        threading.Thread(target=self._read, daemon=True).start()
        end = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < end:
            try:
                line = self._q.get(timeout=0.5)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if line is None:
                break
            if line.startswith("quadarm sitl: MAVLink on"):
                return
        raise RuntimeError(f"quadarm sitl did not start: {self.lines[-3:]}")

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            self._q.put(line)
        self._q.put(None)

    def stop(self) -> dict:
        """SIGTERM, wait, and the load figures of its stop lines (see :func:`sitl.server.load_report`)."""
        assert self.proc is not None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        time.sleep(0.2)  # the reader thread takes the last lines
        return parse_stop_lines(self.lines)


def parse_stop_lines(lines: list[str]) -> dict:
    out: dict = {"links": {}}
    for line in lines:
        if (m := LOOP_RE.search(line)) is not None:
            out.update(loop_rate_hz=float(m[1]), loop_rate_ratio=round(float(m[2]) / 100.0, 4),
                       paced_wall_s=float(m[4]), late_ticks=int(m[5]), reanchors=int(m[6]), overran_ticks=int(m[7]),
                       ticks=int(m[8]), task_overruns=m[9])
        elif (m := LINK_RE.search(line)) is not None:
            n = [int(g) for g in m.groups()]
            out["links"][n[0]] = {"rx_msgs": n[1], "rx_dropped": n[2], "rx_bad": n[3], "tx_sent": n[4:7],
                                  "tx_dropped": n[7:10]}
    if "loop_rate_ratio" not in out:
        raise RuntimeError(f"no loop figures in quadarm sitl's output: {lines[-4:]}")
    return out


def by_priority(links: dict, channels: list[int] | None = None) -> dict:
    """{priority name: {"sent", "dropped"}} summed over ``channels`` (default: every link), and input dropped."""
    chosen = [c for k, c in links.items() if channels is None or k in channels]
    out: dict = {name: {"sent": sum(c["tx_sent"][p] for c in chosen),
                        "dropped": sum(c["tx_dropped"][p] for c in chosen)} for p, name in enumerate(PRIORITY_NAMES)}
    out["input_dropped"] = sum(c["rx_dropped"] for c in chosen)
    return out


def connect(sitl: Sitl, udp_conn) -> list[Port]:
    """Ports on the UDP link (channel 0; ``udp_conn`` bound before the SITL started) and three TCP clients (1-3)."""
    ports = [Port(udp_conn, 0, wall_us)]
    for k in (1, 2, 3):
        for _ in range(50):
            try:
                conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sitl.tcp_port}", source_system=200 + k,
                                                  source_component=190, autoreconnect=False)
                break
            except OSError:
                time.sleep(0.1)
        else:
            raise RuntimeError("cannot connect over TCP")
        ports.append(Port(conn, k, wall_us))
        time.sleep(0.05)  # accepted in order: channel k
    return ports


def drive(ports: list[Port], stations: list[Station], seconds: float, until: Callable[[], bool] | None = None,
          every: Callable[[], None] | None = None) -> bool:
    """Read every port, step every station (and ``every``), about every 0.5 ms, for ``seconds`` of wall time
    or until ``until()``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for p in ports:
            p.poll()
        for s in stations:
            s.step()
        if every is not None:
            every()
        if until is not None and until():
            return True
        time.sleep(0.0005)
    return False


def vehicle_rate_hz(port: Port, mtype: str, t0_us: int, t1_us: int) -> float | None:
    """``mtype`` per second of the vehicle's clock (its ``time_boot_ms``) among those that arrived in [t0, t1)."""
    stamps = [rx.msg.time_boot_ms for rx in port.inbox if rx.type == mtype and t0_us <= rx.t_us < t1_us]
    if len(stamps) < 2 or stamps[-1] <= stamps[0]:
        return None
    return round((len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-3), 2)


@contextlib.contextmanager
def sitl_and_ports() -> Iterator[tuple[Sitl, list[Port], dict]]:
    with tempfile.TemporaryDirectory() as d:
        sitl = Sitl(Path(d) / "storage")
        udp_conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sitl.udp_port}", source_system=200,
                                              source_component=190)
        conns = [udp_conn]
        result: dict = {}
        try:
            sitl.start()
            ports = connect(sitl, udp_conn)
            conns += [p.conn for p in ports[1:]]
            yield sitl, ports, result
        finally:
            if sitl.proc is not None:
                result["server"] = sitl.stop()
            for c in conns:
                with contextlib.suppress(Exception):
                    c.close()


# ---------------------------------------------------------------------- 2. eight ground stations
def gcs_8(seconds: float) -> dict:
    with sitl_and_ports() as (_sitl, ports, result):
        stations = [Station(ports[k // 2], 201 + k, f"gcs{201 + k}@ch{k // 2}") for k in range(8)]
        pilot, loaders = stations[0], stations[1:]
        state: dict = {"stop": False, "restarts": 0}
        pilot.run(pilot_script(pilot, HOME, state))
        for k, st in enumerate(loaders, start=1):
            st.run(load_script(st, k, HOME, state))
        if not drive(ports, stations, 60.0, until=lambda: "flying_us" in state):
            raise RuntimeError(f"the route never took off: {pilot.failures}")
        t0 = wall_us()
        drive(ports, stations, seconds)
        state["stop"] = True
        drive(ports, stations, 15.0, until=lambda: all(s.done for s in loaders))
        t1 = wall_us()
        accepted = {u.tag: u for s in stations for u in s.uploads if u.result == MAV.MAV_MISSION_ACCEPTED}
        route = route_items(0.0, HOME)
        downloads = [items for s in stations for _, items in s.downloads]
        bad = [why for items in downloads if (why := check_download(items, accepted, route)) is not None]
        results: dict = {}
        names = [name for name, _ in STATION_PARAMS]
        for s in stations:
            s.run(final_script(s, results, names))
        drive(ports, stations, 15.0, until=lambda: all(s.done for s in stations))
        last = max(accepted.values(), key=lambda u: u.ack_us or 0) if accepted else None
        want = [item_tuple(m) for m in last.items[1:]] if last is not None else []
        final_ok = sum(1 for r in results.values() if r["mission"] is not None
                       and [item_tuple(m) for m in r["mission"][1:]] == want)
        last_set = last_param_sets(stations)
        params_ok = sum(1 for r in results.values() for name, (value, _) in last_set.items()
                        if r["params"].get(name) is not None and float32(r["params"][name]) == float32(value))
        result.update(
            stations=len(stations), load_s=round((t1 - t0) * 1e-6, 1),
            uploads_accepted=len(accepted),
            uploads_denied_then_retried=sum(u.denied for s in stations for u in s.uploads),
            mission_restarts_in_flight=state["restarts"], downloads=len(downloads),
            downloads_intact=len(downloads) - len(bad),
            final_downloads_intact=f"{final_ok}/{len(results)}",
            params_set=sum(len(s.param_sets) for s in stations),
            params_read_back_intact=f"{params_ok}/{len(results) * len(last_set)}",
            param_lists_complete=sum(1 for s in loaders if s.param_count and len(s.params_seen) == s.param_count),
            answers_to_the_wrong_link=sum(len(p.foreign) for p in ports),
            failures=[f for s in stations for f in s.failures][:5],
            attitude_hz_per_link={p.channel: vehicle_rate_hz(p, "ATTITUDE", t0, t1) for p in ports},
        )
        result["intact"] = (not bad and final_ok == len(results) and params_ok == len(results) * len(last_set)
                            and not result["failures"])
    result["messages_by_priority"] = by_priority(result["server"]["links"])
    return result


# ---------------------------------------------------------------------- 3. the flood
def flood(seconds: float, kinds: tuple[str, ...]) -> dict:
    with sitl_and_ports() as (_sitl, ports, result):
        ports = ports[:3]  # UDP 0, TCP 1 (flooded), TCP 2
        stations = [Station(ports[k], 210 + k, f"gcs{210 + k}@ch{k}") for k in range(3)]
        for st in stations:
            st.run(st.request_streams(first=True))
        drive(ports, stations, 3.0)
        flooder = Flooder(ports[1].write, flood_frames(66, 1, 400, kinds), FLOOD_RATE, wall_us)
        flooder.start()
        t0 = wall_us()
        drive(ports, stations, seconds, every=flooder)
        flooder.on = False
        t1 = wall_us()
        drive(ports, stations, 1.0)
        result.update(kinds=list(kinds), flood_s=round((t1 - t0) * 1e-6, 2), flood_sent=flooder.sent,
                      flood_rate_per_s=round(flooder.sent / ((t1 - t0) * 1e-6), 1),
                      attitude_hz_per_link={p.channel: vehicle_rate_hz(p, "ATTITUDE", t0, t1) for p in ports},
                      heartbeat_hz_per_link={p.channel: round(p.count("HEARTBEAT", t0, t1) / ((t1 - t0) * 1e-6), 2)
                                             for p in ports})
    links = result["server"]["links"]
    result["messages_by_priority"] = by_priority(links, [1])
    result["other_links_dropped"] = by_priority(links, [k for k in links if k != 1])
    return result


# ---------------------------------------------------------------------- 5. signing
def signing_check(n: int) -> dict:
    from gcs_tools.signing import signing_timestamp_now
    from sitl.server import SitlOptions, SitlServer, build_simulation

    key = hashlib.sha256(b"bench/link_stress.py").digest()
    with tempfile.TemporaryDirectory() as d:
        sim = build_simulation(SitlOptions(vehicle="rigid", storage=Path(d), speedup=0.0))
        server = SitlServer(sim, tcp=("127.0.0.1", 0), udp_out=None, speedup=0.0)
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{server.bound_tcp_port}", source_system=255,
                                          source_component=190)
        inbox: list = []
        try:
            def pump(cond: Callable[[], bool], sim_s: float, every: Callable[[], None] | None = None) -> bool:
                def check() -> bool:
                    while (m := conn.recv_msg()) is not None:
                        inbox.append(m)
                    if every is not None:
                        every()
                    return cond()
                return server.run_until(check, sim_s)

            def seen(mtype: str, since: int, cond: Callable[[object], bool] = lambda m: True) -> list:
                return [m for m in inbox[since:] if m.get_type() == mtype and cond(m)]

            if not pump(lambda: bool(seen("HEARTBEAT", 0)), 5.0):
                raise RuntimeError("no HEARTBEAT")
            mark = len(inbox)
            conn.mav.setup_signing_send(1, 1, list(key), signing_timestamp_now())
            if not pump(lambda: bool(seen("STATUSTEXT", mark, lambda m: m.text.startswith("Signing: on"))), 2.0):
                raise RuntimeError(f"signing not set up: {[m.text for m in seen('STATUSTEXT', mark)]}")
            commands = [
                (MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1, 21196)),
                (MAV.MAV_CMD_DO_SET_MODE, (MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5)),
                (MAV.MAV_CMD_REQUEST_MESSAGE, (MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)),
                (MAV.MAV_CMD_SET_MESSAGE_INTERVAL, (MAV.MAVLINK_MSG_ID_ATTITUDE, 10_000)),
                (MAV.MAV_CMD_PREFLIGHT_STORAGE, (1, 0)),
            ]
            mark = len(inbox)
            sent = {"n": 0}

            def send_some() -> None:  # 4 a tick, within the link's input budget
                for _ in range(min(4, n - sent["n"])):
                    cmd, params = commands[sent["n"] % len(commands)]
                    p = [*params, *([0.0] * (7 - len(params)))]
                    conn.mav.command_long_send(1, 1, cmd, 0, *p)
                    sent["n"] += 1

            pump(lambda: sent["n"] >= n, 10.0, every=send_some)
            pump(lambda: False, 1.5)  # the counters go out once a second
            acks = seen("COMMAND_ACK", mark)
            armed = any(m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED for m in seen("HEARTBEAT", mark))
            mode_changed = any(m.custom_mode != 4 for m in seen("HEARTBEAT", mark))
            counters = seen("NAMED_VALUE_INT", mark, lambda m: m.name == "SGN_UNSIGN")
            refused = counters[-1].value if counters else None
            # the control: the same command, signed, is taken
            conn.setup_signing(key, sign_outgoing=True,
                               initial_timestamp=max(signing_timestamp_now(), conn.mav.signing.timestamp))
            mark2 = len(inbox)
            conn.mav.command_long_send(1, 1, MAV.MAV_CMD_REQUEST_MESSAGE, 0, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                       0, 0, 0, 0, 0, 0)
            pump(lambda: bool(seen("COMMAND_ACK", mark2)), 2.0)
            control = seen("COMMAND_ACK", mark2)
        finally:
            conn.close()
            server.close()
            sim.close()
    return {"unsigned_sent": n, "unsigned_accepted": len(acks) + int(armed) + int(mode_changed),
            "acks_to_unsigned": len(acks), "armed_by_unsigned": armed, "mode_changed_by_unsigned": mode_changed,
            "refused_counted_sgn_unsign": refused,
            "signed_control_accepted": bool(control and control[0].result == MAV.MAV_RESULT_ACCEPTED)}


# ---------------------------------------------------------------------- 1 and 4: the other modules
def fuzz_section(seconds: float) -> dict:
    try:
        from sitl.fuzz import fuzz_vehicle

        res = fuzz_vehicle(1, seconds, mode="all")
        return {"frames_per_s": res["frames_per_s"], "handler_exceptions": res["handler_exceptions"],
                **{k: res[k] for k in ("frames", "sim_s", "wall_s", "task_exceptions", "ok") if k in res},
                "violations": list(res.get("violations", []))[:5]}
    except Exception as err:  # a module being written, or its failure: reported, the rest goes on
        return {"error": f"{type(err).__name__}: {err}"}


def kill_section(runs: int) -> dict:
    try:
        from sitl.killtest import kill_test

        with tempfile.TemporaryDirectory() as d:
            res = kill_test(runs, 1, Path(d))
        return {k: v for k, v in res.items() if isinstance(v, int | float | str | bool)}
    except Exception as err:
        return {"error": f"{type(err).__name__}: {err}"}


def guarded(fn: Callable[[], dict]) -> dict:
    try:
        return fn()
    except Exception as err:
        traceback.print_exc()
        return {"error": f"{type(err).__name__}: {err}"}


# ---------------------------------------------------------------------- report
def targets(res: dict) -> dict:
    fz, kt, sg = res["fuzz"], res["kill_test"], res["signing"]
    ratio = res["loop_rate_ratio"]
    out = {
        "fuzz handler exceptions = 0": fz.get("handler_exceptions"),
        "loop rate, 8 ground stations >= 0.99 of 400 Hz": ratio["gcs_8"],
        "loop rate, flood of 2000 msg/s >= 0.99 of 400 Hz": ratio["flood"],
        "kill test corrupted blobs = 0": kt.get("corrupted"),
        "unsigned commands accepted with signing on = 0": sg.get("unsigned_accepted"),
        "missions and parameters intact, 8 ground stations": res["gcs_8"].get("intact"),
    }

    def met(name: str, v: object) -> bool:
        if v is None:
            return False
        if ">=" in name:
            return v >= TARGET_RATIO
        if "intact" in name:
            return v is True
        return v == 0

    return {k: {"figure": v, "met": met(k, v)} for k, v in out.items()}


def _prio_rows(res: dict) -> str:
    rows = []
    for label, key in (("8 ground stations, all links", "gcs_8"), ("flood, mixed (link 1)", "flood"),
                       ("flood, PARAM_REQUEST_READ (link 1)", "flood_replies")):
        m = res[key].get("messages_by_priority")
        if m is None:
            continue
        cells = " | ".join(f"{m[p]['sent']} / {m[p]['dropped']}" for p in PRIORITY_NAMES)
        rows.append(f"| {label} | {cells} | {m['input_dropped']} |")
    return "\n".join(rows)


def _text(section: dict, fmt: Callable[[dict], str]) -> str:
    """``fmt(section)``, or what went wrong when the section failed (an ``error`` entry)."""
    if "error" in section:
        return f"not measured ({section['error']})"
    try:
        return fmt(section)
    except (KeyError, TypeError, ValueError) as err:
        return f"{section} ({type(err).__name__} formatting it)"


def _per_link(rates: dict | None) -> str:
    return ", ".join(f"link {k} {v} Hz" for k, v in (rates or {}).items())


def _server(r: dict) -> str:
    s = r.get("server", {})
    return (f"{s.get('loop_rate_hz')} Hz, {s.get('loop_rate_ratio')} of 400 Hz ({s.get('late_ticks')} late ticks, "
            f"{s.get('reanchors')} re-anchored; {s.get('overran_ticks')} of {s.get('ticks')} ticks over 2.5 ms of "
            f"wall time; task overruns {s.get('task_overruns')})")


def markdown(res: dict, args: argparse.Namespace) -> str:
    tg = "\n".join(f"| {k} | {v['figure']} | {'met' if v['met'] else '**missed**'} |"
                   for k, v in res["targets"].items())
    fuzz = _text(res["fuzz"], lambda f: (
        f"{f['frames']} hostile frames in {f.get('wall_s')} s of wall time ({f['frames_per_s']} a second, harness "
        f"included), {f['handler_exceptions']} handler exceptions, {f.get('task_exceptions')} task exceptions; "
        f"the checks afterwards {'passed' if f.get('ok') else 'failed: ' + '; '.join(f.get('violations', []))}"))
    gcs = _text(res["gcs_8"], lambda g: (
        f"{g['load_s']} s of load while the route flies in AUTO: loop {_server(g)}. {g['uploads_accepted']} uploads "
        f"accepted ({g['uploads_denied_then_retried']} DENIED while another station was uploading, then retried), "
        f"{g['mission_restarts_in_flight']} restarts of the replaced mission; {g['downloads_intact']} of "
        f"{g['downloads']} downloads held accepted missions only; final downloads {g['final_downloads_intact']}, "
        f"parameters read back {g['params_read_back_intact']}, parameter lists complete {g['param_lists_complete']}"
        f"/7, answers on the wrong link {g['answers_to_the_wrong_link']}; ATTITUDE (10 Hz asked, vehicle time): "
        f"{_per_link(g['attitude_hz_per_link'])}"))
    flood_text = _text(res["flood"], lambda f: (
        f"{f['flood_sent']} frames in {f['flood_s']} s (PARAM_REQUEST_READ, COMMAND_LONG, MISSION_REQUEST_LIST, "
        f"30 bytes of garbage, in turn): loop {_server(f)}; ATTITUDE: {_per_link(f['attitude_hz_per_link'])}"))
    replies = _text(res["flood_replies"], lambda f: (
        f"{f['flood_sent']} PARAM_REQUEST_READ in {f['flood_s']} s, whose PARAM_VALUEs (74 kB/s) exceed the "
        f"link's 64 KiB/s: loop {_server(f)}; ATTITUDE: {_per_link(f['attitude_hz_per_link'])}"))
    kill = _text(res["kill_test"], lambda k: (
        f"{k['runs']} runs: {k['corrupted']} corrupted, {k.get('mixed')} mixed; {k.get('old')} found the old state, "
        f"{k.get('new')} the new, {k.get('between')} new parameters beside the old mission; {k.get('mid_write')} "
        f"killed inside a write; {k.get('boot_mismatch')} boot mismatches ({k.get('wall_s')} s)"))
    sign = _text(res["signing"], lambda g: (
        f"{g['unsigned_sent']} unsigned COMMAND_LONGs (arm, set mode, request message, message interval, "
        f"parameter write) with signing on: {g['acks_to_unsigned']} acknowledged, armed "
        f"{'yes' if g['armed_by_unsigned'] else 'no'}, mode changed "
        f"{'yes' if g['mode_changed_by_unsigned'] else 'no'}; "
        f"SGN_UNSIGN counted {g['refused_counted_sgn_unsign']} refused; the same command signed: "
        f"{'accepted' if g['signed_control_accepted'] else 'not accepted'}"))
    return f"""## Link stress: fuzzing, eight ground stations, a flood, kills, signing

`python bench/link_stress.py --json` ({res['machine']}; load average {res['load_average'][0]} at the end).
The loop's rate is `quadarm sitl`'s own measurement (FCU ticks per wall-clock second at 1×, from its stop
lines); the vehicle is `--vehicle rigid` in its own process, the ground stations are `gcs_tools/loadgen.py`'s
in this one.

| target | figure | |
|---|---|---|
{tg}

- Fuzz (`sitl.fuzz`, seed 1, every mode, {args.fuzz_seconds:g} simulated s each): {fuzz}.
- Eight ground stations, two per link (UDP 0, TCP 1-3): {gcs}.
- Flood of {FLOOD_RATE:g} msg/s on link 1: {flood_text}.
- Replies over the output budget: {replies}.
- Kill test (`sitl.killtest`): {kill}.
- Signing: {sign}.

Messages sent / dropped by the output budget, per priority (`fcu/mavlink/link.py`), and input dropped by the
receive queue (a flood from a loaded machine comes in bursts):

| run | critical | position, attitude | other | input dropped |
|---|---|---|---|---|
{_prio_rows(res)}
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-doc", action="store_true")
    ap.add_argument("--gcs-seconds", type=float, default=20.0, help="wall-clock seconds of the 8-station load")
    ap.add_argument("--flood-seconds", type=float, default=15.0, help="wall-clock seconds of each flood")
    ap.add_argument("--fuzz-seconds", type=float, default=10.0, help="simulated seconds of fuzzing per mode")
    ap.add_argument("--kill-runs", type=int, default=20)
    ap.add_argument("--signing-commands", type=int, default=200)
    args = ap.parse_args(argv)

    res: dict = {"fuzz": fuzz_section(args.fuzz_seconds)}
    print(f"fuzz: {res['fuzz']}", flush=True)
    res["gcs_8"] = guarded(lambda: gcs_8(args.gcs_seconds))
    print(f"8 ground stations: {res['gcs_8']}", flush=True)
    res["flood"] = guarded(lambda: flood(args.flood_seconds, ("param", "command", "mission", "garbage")))
    print(f"flood: {res['flood']}", flush=True)
    res["flood_replies"] = guarded(lambda: flood(args.flood_seconds, ("param",)))
    print(f"flood, replies over budget: {res['flood_replies']}", flush=True)
    res["kill_test"] = kill_section(args.kill_runs)
    print(f"kill test: {res['kill_test']}", flush=True)
    res["signing"] = guarded(lambda: signing_check(args.signing_commands))
    print(f"signing: {res['signing']}", flush=True)

    res["loop_rate_ratio"] = {"gcs_8": res["gcs_8"].get("server", {}).get("loop_rate_ratio"),
                              "flood": res["flood"].get("server", {}).get("loop_rate_ratio"),
                              "flood_replies": res["flood_replies"].get("server", {}).get("loop_rate_ratio")}
    res["messages_by_priority"] = {k: res[k].get("messages_by_priority") for k in ("gcs_8", "flood", "flood_replies")}
    res["targets"] = targets(res)
    res["load_average"] = [round(v, 2) for v in os.getloadavg()]
    res["machine"] = machine_note()
    for name, t in res["targets"].items():
        print(f"{name}: {t['figure']} ({'met' if t['met'] else 'NOT met'})")
    if not args.no_doc:
        update_doc_section("link_stress", markdown(res, args))
    if args.json:
        print_json(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
