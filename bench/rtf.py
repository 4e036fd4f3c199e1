"""Real-time factor of the full stack: physics 1 kHz, FCU 400 Hz, sensors on, one process.

    python bench/rtf.py --json [--seconds 60] [--estimator eskf|truth] [--vehicle rigid|arm]

Flies take-off, a square of waypoints and a landing for at least --seconds of
simulated time. A first, plain run gives the real-time factor; a second run with
timers around the FCU tick, the physics step and the sensors gives the breakdown,
and the FCU's own scheduler table gives the per-task cost. Prints a JSON object as
the last stdout line and updates docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import machine_note, print_json, update_doc_section
from fcu.trajectory import Waypoint
from sitl.arm_sim import HELD_PACKAGE
from sitl.physics import PhysicsConfig
from sitl.runner import SimConfig, Simulation
from sitl.scenarios import configure_estimator


def _sim(seed: int, estimator: str, vehicle: str) -> Simulation:
    arm = vehicle == "arm"
    sim = Simulation(SimConfig(physics=PhysicsConfig(arm=arm), sensors=True, seed=seed,
                               package=HELD_PACKAGE if arm else None))
    configure_estimator(sim, estimator, "rtk")
    if arm:
        sim.fcu.grip(True)
    return sim


def _mission(sim: Simulation, seconds: float) -> None:
    c = sim.fcu
    sim.run_until(lambda: c.health().arm_ready and (not c.arm_params.enable or (
        c.arm_out is not None and c.arm_out.status.stowed)), 30.0)
    c.arm()
    c.takeoff(5.0)
    sim.run_until(lambda: c.flying and c.guided.done(sim.t_us), 30.0)
    z = c.ref.pos_ned_m[2]
    square = [Waypoint((10.0, 0.0, z)), Waypoint((10.0, 10.0, z)), Waypoint((0.0, 10.0, z)), Waypoint((0.0, 0.0, z))]
    t_land = seconds - 8.0
    while sim.t_us * 1e-6 < t_land:
        c.fly_waypoints(square, 2.0)
        sim.run_until(lambda: c.guided.done(sim.t_us) or sim.t_us * 1e-6 >= t_land, 120.0)
    c.land()
    sim.run_until(lambda: not c.armed, 60.0, raise_on_timeout=False)
    if sim.t_us * 1e-6 < seconds:
        sim.run_for(seconds - sim.t_us * 1e-6)


def plain_run(seconds: float, seed: int, estimator: str, vehicle: str) -> tuple[float, float, float]:
    """(wall-clock RTF, CPU-time RTF, simulated s) of one uninstrumented flight."""
    sim = _sim(seed, estimator, vehicle)
    t0, c0 = time.perf_counter(), time.process_time()
    _mission(sim, seconds)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim_s = sim.t_us * 1e-6
    sim.close()
    return sim_s / wall, sim_s / cpu, sim_s


def timed_run(seconds: float, seed: int, estimator: str, vehicle: str) -> dict:
    sim = _sim(seed, estimator, vehicle)
    ph, fcu, suite = sim.physics, sim.fcu, sim.suite
    clock = time.perf_counter_ns
    acc = {"fcu": 0, "physics": 0, "sensors": 0}
    n = {"fcu": 0, "physics": 0}
    tick, step, sstep = fcu.tick, ph.step, suite.step

    def timed_tick() -> None:
        t = clock()
        tick()
        acc["fcu"] += clock() - t
        n["fcu"] += 1

    def timed_step() -> None:
        t = clock()
        step()
        acc["physics"] += clock() - t
        n["physics"] += 1

    def timed_sensors(truth) -> None:
        t = clock()
        sstep(truth)
        acc["sensors"] += clock() - t

    fcu.tick, ph.step, suite.step = timed_tick, timed_step, timed_sensors
    _mission(sim, seconds)
    table = fcu.scheduler.table_text()
    stats = {k: round(v.mean_us, 2) for k, v in fcu.scheduler.stats().items()}
    sim.close()
    return {
        "us_per_fcu_tick": round(acc["fcu"] / 1e3 / max(1, n["fcu"]), 2),
        "us_per_physics_step": round(acc["physics"] / 1e3 / max(1, n["physics"]), 2),
        "us_sensors_per_physics_step": round(acc["sensors"] / 1e3 / max(1, n["physics"]), 2),
        "task_mean_us": stats,
        "table": table,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds (≥ 60 for the record)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=5, help="plain runs to take the median of")
    ap.add_argument("--estimator", default="eskf", choices=("eskf", "truth"))
    ap.add_argument("--vehicle", default="rigid", choices=("rigid", "arm"),
                    help="rigid: arm and package as one block (the flying core); arm: the articulated arm")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-doc", action="store_true")
    args = ap.parse_args(argv)
    # The machine is a shared VM whose speed wanders by ±15 % between runs: report the
    # median of several plain runs, and the spread.
    runs = [plain_run(args.seconds, args.seed, args.estimator, args.vehicle) for _ in range(args.repeat)]
    rtfs = sorted(r for r, _, _ in runs)
    rtf, sim_s = statistics.median(rtfs), runs[0][2]
    rtf_cpu = statistics.median(c for _, c, _ in runs)
    detail = timed_run(args.seconds, args.seed, args.estimator, args.vehicle)
    table = detail.pop("table")
    result = {"rtf": round(rtf, 2), "rtf_min": round(rtfs[0], 2), "rtf_max": round(rtfs[-1], 2),
              "rtf_cpu": round(rtf_cpu, 2),
              "runs": args.repeat, "physics_hz": 1000, "fcu_hz": 400, "sim_s": round(sim_s, 1),
              "estimator": args.estimator, "vehicle": args.vehicle, **detail}
    if not args.no_doc:
        update_doc_section(f"rtf:{args.vehicle}:{args.estimator}", "\n".join([
            f"## Real-time factor: {args.vehicle} vehicle, {args.estimator} estimator (full stack, one process)",
            "",
            f"`python bench/rtf.py --vehicle {args.vehicle} --estimator {args.estimator} --json` ({machine_note()}): "
            f"**{result['rtf']}× real time** (median of {result['runs']} runs, "
            f"{result['rtf_min']}–{result['rtf_max']}; {result['rtf_cpu']}× per second of process CPU time) "
            f"over {result['sim_s']} s of simulated flight each (physics 1 kHz, FCU 400 Hz, IMU/GNSS/baro/mag/battery "
            "on): take-off, a 10 m square at 2 m/s, landing.",
            "",
            f"- FCU tick: {result['us_per_fcu_tick']} µs; physics step (PyBullet + rotors + drag): "
            f"{result['us_per_physics_step']} µs; sensors: {result['us_sensors_per_physics_step']} µs per "
            "physics step (timed run, timers included).",
            "",
            "Per-task cost from the FCU's scheduler table (timed run):",
            "",
            table,
        ]))
    if args.json:
        print(table)
        print_json(result)
    else:
        print(table)
        print(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
