"""Load on the MAVLink links: eight ground stations at once while a mission flies, and a flood on one link.

The vehicle is the rigid SITL behind a real :class:`~sitl.server.SitlServer` on loopback, stepped by the
test's thread (:class:`tests.sitl.mavclient.Bench`), so every deadline and every rate here is in simulated
time and the results do not depend on how busy the machine is. The loop's rate against the wall clock is
measured by ``bench/link_stress.py``, not here; the last test checks only how the server counts it.

The SITL has four links (UDP channel 0, TCP channels 1-3), so eight ground stations share them two by
two, as they would behind a MAVLink router (mavlink-router, MAVProxy's ``--out``): the stations and the
floods are :mod:`gcs_tools.loadgen`'s (a :class:`~gcs_tools.loadgen.Station` has its own system id and
encoder, writes into its link's socket, sees everything the vehicle sends on that link and takes as its
own only what is addressed to it). Each station's script is resumed after every FCU tick, so its answers
reach the vehicle before the next tick, as a ground station on the same machine does.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from fcu.mavlink.link import PRIO_CRITICAL, PRIO_NAV, PRIO_OTHER, RX_MSGS_PER_TICK, RX_QUEUE_MAX
from gcs_tools.loadgen import (
    QUAT_INTERVAL_US,
    STATION_PARAMS,
    STREAM_HZ,
    Flooder,
    Port,
    Rx,
    Station,
    check_download,
    final_script,
    float32,
    flood_frames,
    item_tuple,
    last_param_sets,
    load_script,
    pilot_script,
    route_items,
)
from sitl.runner import DEFAULT_HOME
from sitl.server import SitlOptions, SitlServer, build_simulation, load_report
from tests.sitl.mavclient import MAV, Bench, Gcs

pytestmark = pytest.mark.sitl

TICK_US = 2500
ARMED_FLAG = MAV.MAV_MODE_FLAG_SAFETY_ARMED
AUTO = 3
HOME = (DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg, DEFAULT_HOME.alt_amsl_m)
RATE_TOL = 0.05  # achieved stream rates within 5 % of the requested (or one message), in simulated time
FLOOD_RATE = 2000.0  # messages per simulated second: 5 a tick


def rigid(storage: Path) -> SitlOptions:
    return SitlOptions(vehicle="rigid", storage=storage, speedup=0.0)


def port_of(bench: Bench, gcs: Gcs, channel: int) -> Port:
    """A load-generator port over a bench client: the bench reads the socket after every tick, the port
    hands each message (stamped with the simulated time it arrived at) to its stations."""
    port = Port(gcs.conn, channel, lambda: bench.sim.t_us)
    gcs.handlers.append(lambda _gcs, rx: port.deliver(Rx(rx.t_us, rx.msg)))
    return port


def make_ports(bench: Bench) -> list[Port]:
    """The UDP client on channel 0 and three TCP clients on channels 1-3."""
    assert bench.udp_client is not None
    ports = [port_of(bench, bench.udp_client, 0)]
    for k in (1, 2, 3):
        ports.append(port_of(bench, bench.tcp(f"tcp{k}", source_system=200 + k), k))
    assert sorted(bench.server.client_channels()) == [1, 2, 3]
    return ports


def run_stations(bench: Bench, stations: list[Station], seconds: float, until: Callable[[], bool] | None = None,
                 every_tick: Callable[[], None] | None = None) -> bool:
    """Run the vehicle ``seconds`` of simulated time (or until ``until()``), every station stepped after each tick."""

    def tick() -> bool:
        for s in stations:
            s.step()
        if every_tick is not None:
            every_tick()
        return until is not None and until()

    return bench.run_until(tick, seconds)


def scheduler_counts(bench: Bench) -> dict[str, tuple[int, int]]:
    """(runs, errors) per scheduler task."""
    return {name: (st.runs, st.errors) for name, st in bench.fcu.scheduler.stats().items()}


def assert_rate(port: Port, mtype: str, hz: float, t0_us: int, t1_us: int, rel: float = RATE_TOL) -> None:
    """``mtype`` arrived on ``port`` at ``hz`` in [t0, t1) of simulated time: within ``rel`` or one message."""
    n = port.count(mtype, t0_us, t1_us)
    expected = hz * (t1_us - t0_us) * 1e-6
    assert abs(n - expected) <= max(1.0, rel * expected), (port.channel, mtype, n, expected)


def assert_heartbeats(ports: list[Port], t0_us: int, t1_us: int) -> None:
    """On every link, the vehicle's HEARTBEAT came once a simulated second through [t0, t1]: no gap longer
    than 1 s (and a tick), one at or before t0 and one in the last second."""
    slack = 1_000_000 + 2 * TICK_US
    for p in ports:
        beats = [rx.t_us for rx in p.inbox if rx.type == "HEARTBEAT" and rx.msg.get_srcSystem() == 1
                 and t0_us - slack <= rx.t_us <= t1_us]
        assert beats and beats[0] <= t0_us and beats[-1] >= t1_us - slack, (p.channel, beats[:2], beats[-2:])
        assert max(b - a for a, b in itertools.pairwise(beats)) <= slack, p.channel


# ====================================================================== 1. eight ground stations
def test_eight_ground_stations_over_tcp_and_udp_while_a_mission_flies(tmp_path):
    bench = Bench(rigid(tmp_path / "storage"), udp=True)
    try:
        ports = make_ports(bench)
        stations = [Station(ports[k // 2], 201 + k, f"gcs{201 + k}@ch{k // 2}") for k in range(8)]
        state: dict = {"stop": False, "restarts": 0}
        pilot, loaders = stations[0], stations[1:]
        pilot.run(pilot_script(pilot, HOME, state))
        for k, st in enumerate(loaders, start=1):
            st.run(load_script(st, k, HOME, state))
        assert run_stations(bench, stations, 30.0, until=lambda: "flying_us" in state), pilot.failures
        t_load0 = bench.sim.t_us
        sched0 = scheduler_counts(bench)
        overruns0 = bench.fcu.scheduler.loop_overruns
        run_stations(bench, stations, 16.0)
        state["stop"] = True
        assert run_stations(bench, stations, 10.0, until=lambda: all(s.done for s in loaders))
        t_load1 = bench.sim.t_us
        sched1 = scheduler_counts(bench)
        overruns = bench.fcu.scheduler.loop_overruns - overruns0
        fcu = bench.fcu

        # ---- the flight went on: armed, in AUTO, in the air; every mission replaced in flight started again
        hb = [rx.msg for rx in ports[0].inbox if rx.type == "HEARTBEAT" and rx.msg.get_srcSystem() == 1
              and rx.t_us >= t_load0]
        assert hb and all(m.custom_mode == AUTO and m.base_mode & ARMED_FLAG for m in hb)
        assert fcu.flying
        in_flight = [u for s in loaders for u in s.uploads if u.result == MAV.MAV_MISSION_ACCEPTED]
        assert len(in_flight) == 2 * len(loaders)
        assert state["restarts"] == len(in_flight)
        for s in stations:
            assert not s.failures, s.failures

        # ---- contention: uploads serialised, the others told DENIED and retried until accepted
        assert sum(u.denied for s in stations for u in s.uploads) >= 1
        accepted = {u.tag: u for s in stations for u in s.uploads if u.result == MAV.MAV_MISSION_ACCEPTED}
        assert len(accepted) == 1 + len(in_flight)  # the route, and the in-flight ones, each its own tag

        # ---- every download held accepted missions only, item for item
        route = route_items(0.0, HOME)
        downloads = [(s.name, items) for s in stations for _, items in s.downloads]
        assert len(downloads) >= 40
        for who, items in downloads:
            assert check_download(items, accepted, route) is None, (who, check_download(items, accepted, route))

        # ---- quiet: every station downloads the last accepted mission and reads back every station's set
        last = max(accepted.values(), key=lambda u: u.ack_us)
        names = [name for name, _ in STATION_PARAMS]
        results: dict = {}
        for s in stations:
            s.run(final_script(s, results, names))
        assert run_stations(bench, stations, 10.0, until=lambda: all(s.done for s in stations))
        stored = [item_tuple(it) for it in fcu.mission.items]
        assert stored[1:] == [item_tuple(m) for m in last.items[1:]]
        last_set = last_param_sets(stations)
        assert len(last_set) == len(loaders)  # one parameter per load station
        for sysid, res in results.items():
            assert [item_tuple(m) for m in res["mission"][1:]] == stored[1:], sysid
            for name, (value, _) in last_set.items():
                got = res["params"][name]
                assert got is not None and float32(got) == float32(value), (sysid, name, got, value)
                assert float32(fcu.params.get(name)) == float32(value)

        # ---- every station got its own answers, and no link got another link's
        for p in ports:
            assert not p.foreign, [(rx.type, rx.msg.target_system) for rx in p.foreign[:5]]
        for s in stations:
            for cmd in s.commands_sent:
                assert sum(n for (c, _), n in s.acks.items() if c == cmd) >= 1, (s.name, cmd)
            assert all(u.ack_us is not None for u in s.uploads)
            assert s.not_ours > 0  # it saw its link mate's answers and left them alone
        for s in loaders:
            assert len(s.params_seen) == s.param_count == len(fcu.params)
            assert all(math.isfinite(v) for v in s.params_seen.values())

        # ---- the loop kept its rate in simulated time: every 400 Hz row ran every tick, no task failed
        ticks = (t_load1 - t_load0) // TICK_US
        for name in ("gcs_receive", "read_sensors", "rate_ctrl", "motors_output", "gcs_send"):
            assert abs(sched1[name][0] - sched0[name][0] - ticks) <= 1, name
        assert all(errors == 0 for _, errors in scheduler_counts(bench).values())
        print(f"\n8 GCS: {ticks} ticks, {overruns} over 2.5 ms of wall time (the machine's; see bench/link_stress.py)")

        # ---- every link kept its streams, and nothing critical or of position and attitude was dropped
        w0, w1 = t_load0 + 1_000_000, t_load1
        assert_heartbeats(ports, w0, w1)
        for p in ports:
            for mtype, hz in (("ATTITUDE", STREAM_HZ), ("GLOBAL_POSITION_INT", STREAM_HZ),
                              ("ATTITUDE_QUATERNION", 1e6 / QUAT_INTERVAL_US)):
                assert_rate(p, mtype, hz, w0, w1)
        load = fcu.gcs.link.load_counters()
        assert load["tx_dropped"][PRIO_CRITICAL] == 0 and load["tx_dropped"][PRIO_NAV] == 0, load["tx_dropped"]
        assert sum(load["rx_dropped"]) == 0
        assert all(ch.stats.handler_errors == 0 for ch in fcu.gcs.link.channels)
    finally:
        bench.close()


# ====================================================================== 2. a flood on one link
def test_a_flood_on_one_link_is_bounded_degrades_by_priority_and_spares_the_other_links(tmp_path):
    bench = Bench(rigid(tmp_path / "storage"), udp=True)
    try:
        ports = make_ports(bench)
        # a ground station on every link, and on the flooded link (1) a second, legitimate one beside the flood
        stations = [Station(ports[k], 210 + k, f"gcs{210 + k}@ch{k}") for k in range(4)]
        mate = Station(ports[1], 220, "mate@ch1")
        everyone = [*stations, mate]
        for st in stations:
            st.run(st.request_streams(first=True))
        fcu = bench.fcu
        assert run_stations(bench, everyone, 10.0, until=lambda: fcu.prearm_check(fcu.estimator.health())[0])
        run_stations(bench, everyone, 1.0)
        link = fcu.gcs.link
        flooded = link.channels[1]
        clock = ports[1].clock_us

        def flooder(seed: int, kinds: tuple[str, ...], rate: float) -> Flooder:
            return Flooder(ports[1].write, flood_frames(66, seed, 400, kinds), rate, clock)

        # ---- 1. 2,000 messages per simulated second of four kinds for 5 s, the link mate working beside them
        mixed = flooder(1, ("param", "command", "mission", "garbage"), FLOOD_RATE)
        mixed.start()
        t0, rx0, bad0 = bench.sim.t_us, flooded.stats.rx_msgs, flooded.stats.rx_bad
        mate.run(_mate_script(mate))
        run_stations(bench, everyone, 5.0, every_tick=mixed)
        mixed.on = False
        t1 = bench.sim.t_us
        assert mixed.sent == pytest.approx(FLOOD_RATE * (t1 - t0) * 1e-6, rel=0.01)
        assert flooded.stats.rx_msgs - rx0 >= 0.5 * mixed.sent  # of the valid 3/4, what garbage did not swallow
        assert flooded.stats.rx_bad > bad0
        assert flooded.stats.rx_dropped == 0  # 5 a tick is within the input budget: nothing lost
        assert mate.done and not mate.failures, mate.failures
        _links_kept_their_rates(ports, t0 + 500_000, t1)

        # ---- 2. replies beyond the link's output budget: 2,000 PARAM_REQUEST_READ a second (74 kB/s of
        # PARAM_VALUE against 64 kB/s): "other" is dropped, position, attitude and heartbeat keep their rates
        drop0 = list(flooded.stats.tx_dropped)
        others0 = [list(ch.stats.tx_dropped) for ch in link.channels]
        reads = flooder(2, ("param",), FLOOD_RATE)
        reads.start()
        t0 = bench.sim.t_us
        run_stations(bench, everyone, 5.0, every_tick=reads)
        reads.on = False
        t1 = bench.sim.t_us
        dropped = [a - b for a, b in zip(flooded.stats.tx_dropped, drop0, strict=True)]
        assert dropped[PRIO_OTHER] > 0 and dropped[PRIO_NAV] == 0 and dropped[PRIO_CRITICAL] == 0, dropped
        assert "ATTITUDE" not in flooded.stats.tx_dropped_types and "HEARTBEAT" not in flooded.stats.tx_dropped_types
        for k, ch in enumerate(link.channels):
            if k != 1:
                assert ch.stats.tx_dropped == others0[k], k  # the other links lost nothing
        _links_kept_their_rates(ports, t0 + 500_000, t1)
        print(f"\nflood, replies over budget: dropped by priority {dropped} ({dict(flooded.stats.tx_dropped_types)})")

        # ---- 3. far beyond the input budget: 16,000 messages a second for 1 s. At most RX_MSGS_PER_TICK are
        # handled a tick, the queue stays bounded, the excess is dropped and counted, the link still answers
        burst = flooder(3, ("param", "command", "mission"), 8 * FLOOD_RATE)
        per_tick: list[int] = []
        last = {"rx": flooded.stats.rx_msgs}

        def measure() -> None:
            burst()
            per_tick.append(flooded.stats.rx_msgs - last["rx"])
            last["rx"] = flooded.stats.rx_msgs

        burst.start()
        t0, drop_in0 = bench.sim.t_us, flooded.stats.rx_dropped
        run_stations(bench, everyone, 1.0, every_tick=measure)
        burst.on = False
        t1 = bench.sim.t_us
        assert max(per_tick) <= RX_MSGS_PER_TICK
        assert flooded.stats.rx_queue_peak <= RX_QUEUE_MAX
        assert flooded.stats.rx_dropped - drop_in0 >= 0.5 * burst.sent
        assert run_stations(bench, everyone, 1.0, until=lambda: not flooded.rx_queue)  # the backlog drains
        mate.run(_one_command(mate))
        assert run_stations(bench, everyone, 1.0, until=lambda: mate.done)
        assert not mate.failures and mate.acks[(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAV_RESULT_ACCEPTED)] >= 1
        _links_kept_their_rates(ports, t0, t1, flooded_channel=1)
        t2 = bench.sim.t_us
        run_stations(bench, everyone, 0.5)  # its replies' backlog gone, the link's own streams come back
        sys_status = [rx.msg for rx in ports[1].inbox if rx.type == "SYS_STATUS" and rx.t_us > t2]
        assert sys_status and sys_status[-1].drop_rate_comm > 0  # the drops are reported on the link

        # ---- the loop: every row ran, nothing raised, no handler failed
        assert all(errors == 0 for _, errors in scheduler_counts(bench).values())
        assert all(ch.stats.handler_errors == 0 for ch in link.channels)
        print(f"flood: input dropped {flooded.stats.rx_dropped}, queue peak {flooded.stats.rx_queue_peak}, "
              f"{fcu.scheduler.loop_overruns} ticks over 2.5 ms of wall time in {fcu.scheduler.tick_count}")
    finally:
        bench.close()


def _mate_script(st: Station) -> Iterator[None]:
    yield from st.set_param("RTL_ALT", 1700)
    yield from st.download()


def _one_command(st: Station) -> Iterator[None]:
    result = yield from st.command(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    if result != MAV.MAV_RESULT_ACCEPTED:
        st.failures.append(f"REQUEST_MESSAGE -> {result}")


def _links_kept_their_rates(ports: list[Port], t0_us: int, t1_us: int, flooded_channel: int | None = None) -> None:
    """HEARTBEAT once a second and ATTITUDE / GLOBAL_POSITION_INT at the requested 10 Hz on every link, in
    simulated time (on ``flooded_channel`` only the heartbeat is required)."""
    assert_heartbeats(ports, t0_us, t1_us)
    for p in ports:
        if p.channel == flooded_channel:
            continue
        for mtype in ("ATTITUDE", "GLOBAL_POSITION_INT"):
            assert_rate(p, mtype, STREAM_HZ, t0_us, t1_us)


# ====================================================================== 3. the server's measurement
def test_the_server_measures_the_loop_rate_while_paced_and_reports_the_links(tmp_path):
    sim = build_simulation(SitlOptions(vehicle="rigid", storage=tmp_path / "storage", speedup=1.0))
    try:
        with SitlServer(sim, tcp=None, udp_out=("127.0.0.1", 9), speedup=0.0) as server:
            server.run_for(0.1)  # not paced: not counted
            assert server.stats.loop_rate_ratio() is None
            sim.control.speedup = 1.0
            server.run_for(0.25)
            st = server.stats
            assert st.paced_ticks == 100 and st.paced_sim_s == pytest.approx(0.25)
            ratio = st.loop_rate_ratio()
            assert ratio is not None and 0.0 < ratio <= 1.01  # pacing never runs ahead of the wall clock
            lines = load_report(server)
            assert lines[0].startswith("loop ") and "% of 400 Hz" in lines[0] and "ticks overran" in lines[0]
            assert any(line.startswith("link 0: in 0 msgs, 0 dropped") and "(critical/position_attitude/other)" in line
                       for line in lines[1:])  # the UDP output: heartbeats and streams sent, nothing in
    finally:
        sim.close()
