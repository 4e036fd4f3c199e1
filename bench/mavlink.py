"""The MAVLink link as a ground station meets it: mission transfer times, stream rates, and what the link costs.

    python bench/mavlink.py --json [--sizes 10,100,700] [--rtf-seconds 40]

1. Mission upload and download of 10, 100 and 700 waypoints over TCP and over UDP loopback, against
   ``quadarm sitl`` run as its own process (as a ground station meets it), paced at 1× real time and
   again as fast as it goes (``--speedup 0``). The time is from MISSION_COUNT to the vehicle's MISSION_ACK
   (upload) and from MISSION_REQUEST_LIST to the last item (download), wall clock. The client here is a
   plain pymavlink loop that answers each request at once. Target: one main-loop tick (2.5 ms) per item
   at most, 700 items up in ≤ 2.0 s at 1× (ArduPilot SITL: 650 in 3.6 s).
2. Stream rates achieved against requested, at 1×: REQUEST_DATA_STREAM (all groups at 10 Hz) and
   SET_MESSAGE_INTERVAL (ATTITUDE at 50 Hz), counted over simulated time (SYSTEM_TIME.time_boot_ms).
3. In one process, without sockets: the link's CPU cost per simulated second (the gcs_* scheduler rows)
   with a ground station connected and every stream at its default rate (SRn_* 4 Hz, as MAVProxy asks),
   and the real-time factor of the same flight with and without that ground station (target: within 10 %).

Prints a JSON object as the last stdout line and updates docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil speaks MAVLink 2 only when asked
from pymavlink import mavutil

from bench.common import machine_note, print_json, update_doc_section
from gcs_tools.delivery import DeliveryOptions, free_port, vehicle_process

MAV = mavutil.mavlink
HOME = (47.3977240337, 8.5455674582)
TICK_S = 0.0025
TARGET_700_S = 2.0
TARGET_RTF_LOSS = 0.10


@contextlib.contextmanager
def _vehicle(speedup: float, tcp_port: int, udp_port: int, storage: str):
    """``quadarm sitl`` as its own process (rigid vehicle), stopped with SIGTERM at the end."""
    opts = DeliveryOptions(vehicle="rigid", speedup=speedup)
    with vehicle_process(opts, "none", Path(storage) / "record", Path(storage) / "params", tcp_port, udp_port) as p:
        yield p


def _connect(transport: str, tcp_port: int, udp_port: int):
    url = f"tcp:127.0.0.1:{tcp_port}" if transport == "tcp" else f"udpin:127.0.0.1:{udp_port}"
    for _ in range(50):
        try:
            m = mavutil.mavlink_connection(url, source_system=255, source_component=190, autoreconnect=False)
            break
        except OSError:
            time.sleep(0.1)
    else:
        raise RuntimeError(f"cannot connect to {url}")
    if m.wait_heartbeat(timeout=20) is None:
        raise RuntimeError(f"no HEARTBEAT on {url}")
    return m


def _items(n: int) -> list:
    """``n`` waypoints on a 1 m grid about home (item 0 is home)."""
    out = []
    for seq in range(n):
        lat = round((HOME[0] + (seq % 30) * 1e-5) * 1e7)
        lon = round((HOME[1] + (seq // 30) * 1e-5) * 1e7)
        out.append(MAV.MAVLink_mission_item_int_message(
            1, 1, seq, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, lat, lon,
            10.0, MAV.MAV_MISSION_TYPE_MISSION))
    return out


def _upload(m, items: list, timeout_s: float = 60.0) -> float:
    """Wall seconds from MISSION_COUNT to MISSION_ACK ACCEPTED."""
    t0 = time.perf_counter()
    m.mav.mission_count_send(1, 1, len(items), MAV.MAV_MISSION_TYPE_MISSION)
    while time.perf_counter() - t0 < timeout_s:
        msg = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True,
                           timeout=1.0)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ACK":
            if msg.type != MAV.MAV_MISSION_ACCEPTED:
                raise RuntimeError(f"upload refused: {msg.type}")
            return time.perf_counter() - t0
        m.mav.send(items[msg.seq])
    raise RuntimeError("upload timed out")


def _download(m, n: int, timeout_s: float = 60.0) -> float:
    """Wall seconds from MISSION_REQUEST_LIST to the last item (then the GCS's MISSION_ACK)."""
    t0 = time.perf_counter()
    m.mav.mission_request_list_send(1, 1, MAV.MAV_MISSION_TYPE_MISSION)
    count = None
    got = 0
    while time.perf_counter() - t0 < timeout_s:
        msg = m.recv_match(type=["MISSION_COUNT", "MISSION_ITEM_INT"], blocking=True, timeout=1.0)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_COUNT":
            count = msg.count
            if count != n:
                raise RuntimeError(f"vehicle has {count} items, expected {n}")
            m.mav.mission_request_int_send(1, 1, 0, MAV.MAV_MISSION_TYPE_MISSION)
        elif count is not None and msg.seq == got:
            got += 1
            if got == count:
                dt = time.perf_counter() - t0
                m.mav.mission_ack_send(1, 1, MAV.MAV_MISSION_ACCEPTED, MAV.MAV_MISSION_TYPE_MISSION)
                return dt
            m.mav.mission_request_int_send(1, 1, got, MAV.MAV_MISSION_TYPE_MISSION)
    raise RuntimeError("download timed out")


def transfer_times(sizes: list[int]) -> dict:
    """Upload / download seconds per size, per transport, at 1× and as fast as possible."""
    out: dict = {}
    for speedup, key in ((1.0, ""), (0.0, "_fast")):
        for transport in ("tcp", "udp"):
            tcp_port, udp_port = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_DGRAM)
            with tempfile.TemporaryDirectory() as storage, _vehicle(speedup, tcp_port, udp_port, storage):
                m = _connect(transport, tcp_port, udp_port)
                try:
                    for n in sizes:
                        up = _upload(m, _items(n))
                        down = _download(m, n)
                        # TCP under the keys ("upload_s", "upload_s_fast", ...), UDP beside them ("_udp")
                        tr = "" if transport == "tcp" else "_udp"
                        out.setdefault(f"upload_s{key}{tr}", {})[str(n)] = round(up, 3)
                        out.setdefault(f"download_s{key}{tr}", {})[str(n)] = round(down, 3)
                finally:
                    m.close()
    return out


def stream_rates(seconds: float = 8.0) -> dict:
    """Achieved rates (per simulated second) against requested, at 1× over TCP."""
    tcp_port, udp_port = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_DGRAM)
    res: dict = {}
    with tempfile.TemporaryDirectory() as storage, _vehicle(1.0, tcp_port, udp_port, storage):
        m = _connect("tcp", tcp_port, udp_port)
        try:
            for label, setup, wanted in (
                ("REQUEST_DATA_STREAM all 10 Hz",
                 lambda: m.mav.request_data_stream_send(1, 1, MAV.MAV_DATA_STREAM_ALL, 10, 1),
                 {"ATTITUDE": 10, "GLOBAL_POSITION_INT": 10, "SYS_STATUS": 10, "VFR_HUD": 10, "SERVO_OUTPUT_RAW": 10,
                  "HEARTBEAT": 1}),
                ("SET_MESSAGE_INTERVAL ATTITUDE 50 Hz",
                 lambda: m.mav.command_long_send(1, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                 MAV.MAVLINK_MSG_ID_ATTITUDE, 20_000, 0, 0, 0, 0, 0),
                 {"ATTITUDE": 50}),
            ):
                setup()
                time.sleep(1.0)  # let the new rates settle
                counts = dict.fromkeys(wanted, 0)
                t_first = t_last = None
                end = time.perf_counter() + seconds
                while time.perf_counter() < end:
                    msg = m.recv_match(blocking=True, timeout=0.5)
                    if msg is None:
                        continue
                    mtype = msg.get_type()
                    if mtype == "SYSTEM_TIME":
                        t_first = msg.time_boot_ms if t_first is None else t_first
                        t_last = msg.time_boot_ms
                    if mtype in counts:
                        counts[mtype] += 1
                span_s = ((t_last or 0) - (t_first or 0)) * 1e-3 or seconds
                res[label] = {k: {"requested_hz": v, "achieved_hz": round(counts[k] / span_s, 2)}
                              for k, v in wanted.items()}
        finally:
            m.close()
    return res


def _inprocess_flight(seconds: float, gcs: bool) -> tuple[float, dict]:
    """(wall-clock RTF, link cost µs per simulated s) of bench/rtf.py's flight; with ``gcs`` a ground station
    is connected on channel 1 (telemetry at the default rates, its bytes taken every tick)."""
    from bench.rtf import _mission, _sim

    sim = _sim(1, "eskf", "rigid")
    if gcs:
        sim.hal.set_link_connected(1, True)
        drain = sim.hal.link_take
        sim.observers.append(lambda s: drain(1))
    t0 = time.perf_counter()
    _mission(sim, seconds)
    wall = time.perf_counter() - t0
    sim_s = sim.t_us * 1e-6
    st = sim.fcu.scheduler.stats()
    cost = {name: round(st[name].total_ns * 1e-3 / sim_s, 1) for name in ("gcs_receive", "gcs_update", "gcs_send")}
    sim.close()
    return sim_s / wall, cost


def link_cost(seconds: float, runs: int) -> dict:
    with_gcs, without, costs = [], [], []
    for _ in range(runs):  # interleaved, so that a drift of the machine's speed hits both alike
        r, _c = _inprocess_flight(seconds, False)
        without.append(r)
        r, c = _inprocess_flight(seconds, True)
        with_gcs.append(r)
        costs.append(c)
    med_with, med_without = statistics.median(with_gcs), statistics.median(without)
    cost = {k: statistics.median(c[k] for c in costs) for k in costs[0]}
    return {"rtf_with_gcs": round(med_with, 2), "rtf_without_gcs": round(med_without, 2),
            "rtf_loss": round(1.0 - med_with / med_without, 3), "rtf_runs": runs,
            "link_cost_us_per_sim_s": cost, "link_cost_total_us_per_sim_s": round(sum(cost.values()), 1)}


def _table(res: dict, sizes: list[int]) -> str:
    rows = ["| transfer | transport | " + " | ".join(f"{n} items" for n in sizes) + " | per item (largest) |",
            "|---|---|" + "---|" * len(sizes) + "---|"]
    for key, label in (("upload_s", "upload at 1×"), ("download_s", "download at 1×"),
                       ("upload_s_fast", "upload, fastest"), ("download_s_fast", "download, fastest")):
        for tr in ("tcp", "udp"):
            vals = res[key if tr == "tcp" else f"{key}_udp"]
            per = vals[str(sizes[-1])] / sizes[-1] * 1000
            rows.append(f"| {label} | {tr.upper()} | " + " | ".join(f"{vals[str(n)]:.3f} s" for n in sizes)
                        + f" | {per:.2f} ms |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--sizes", default="10,100,700")
    ap.add_argument("--rtf-seconds", type=float, default=40.0)
    ap.add_argument("--rtf-runs", type=int, default=3)
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    res = transfer_times(sizes)
    res["streams"] = stream_rates()
    res.update(link_cost(args.rtf_seconds, args.rtf_runs))
    big = str(max(sizes))
    up_700 = max(res["upload_s"][big], res["upload_s_udp"][big])
    per_item_ticks = up_700 / int(big) / TICK_S
    res["targets"] = {
        f"upload {big} items at 1x <= {TARGET_700_S} s": {"figure": up_700, "met": up_700 <= TARGET_700_S},
        # The whole transfer over the items: one MISSION_COUNT / first-request exchange and the final ACK ride on it.
        "upload per item <= 1 tick at 1x": {"figure_ticks": round(per_item_ticks, 3), "met": per_item_ticks <= 1.0},
        "RTF loss with the link streaming <= 10 %": {"figure": res["rtf_loss"], "met": res["rtf_loss"] <= 0.10},
    }
    res["load_average"] = [round(v, 2) for v in os.getloadavg()]
    res["machine"] = machine_note()
    streams = "\n".join(f"| {label} | {k} | {v['requested_hz']} | {v['achieved_hz']} |"
                        for label, msgs in res["streams"].items() for k, v in msgs.items())
    targets = "\n".join(f"| {k} | {next(iter(v.values()))} | {'met' if v['met'] else '**missed**'} |"
                        for k, v in res["targets"].items())
    md = f"""## MAVLink link: mission transfer, streams, cost

`python bench/mavlink.py --json` ({res['machine']}; load average {res['load_average'][0]} at the end). The vehicle is
`quadarm sitl --vehicle rigid` in its own process; the client a pymavlink loop answering each request at once.

{_table(res, sizes)}

| target | figure | |
|---|---|---|
{targets}

ArduPilot's SITL, measured on this machine by the issue's author: 650 items up in 3.6 s at 1×.

| streams at 1× | message | requested Hz | achieved Hz (per simulated s) |
|---|---|---|---|
{streams}

Link cost in one process, a ground station connected on one channel with every stream at its default rate
(SRn_* 4 Hz), ESKF, rigid vehicle, {args.rtf_seconds:g} s flights, median of {args.rtf_runs}:
{res['link_cost_total_us_per_sim_s']} µs of CPU per simulated second ({res['link_cost_us_per_sim_s']}); real-time
factor {res['rtf_with_gcs']} with it against {res['rtf_without_gcs']} without (loss {res['rtf_loss'] * 100:.1f} %).
"""
    update_doc_section("mavlink", md)
    print_json(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
