"""Campaign throughput: the same 16-run campaign on the local backend with 1 and 2 workers and on a local Ray
cluster with 2 CPUs.

    python bench/campaign.py --json [--runs 16] [--no-doc]

The campaign is the delivery mission (missions/delivery.waypoints, the arm picking the package up) over
seeds 1..8 × wind 0 and 3 m/s from the east, ESKF on RTK GNSS: real SITL flights, one fresh process each.
Reports runs per minute for each, the scaling efficiency of 2 local workers (throughput ratio / 2), and
Ray's overhead per run: (Ray's wall time − local_2's wall time) × 2 CPUs / runs, in worker-seconds per run.
The Ray cluster's start is timed separately (``ray_start_s``) and not counted in its throughput, and so is
the warm-up of its workers (``ray_warmup_s``: a 2-run synthetic campaign first, so that each worker has
imported the simulator and started its fork server, as the workers of a cluster kept between campaigns
have): one-time costs of a cluster, not of a run. The three result sets are compared (wall-time columns
aside): ``identical`` says whether they match.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import ROOT, machine_note, print_json, update_doc_section
from gcs_tools.campaign import DB_NAME, ResultsDb, load_spec, run_campaign

VOLATILE = ("wall_s", "finished_at")


def _spec_text(runs: int) -> str:
    seeds = list(range(1, runs // 2 + 1))
    return (f'[campaign]\nname = "bench"\nmission = "{ROOT / "missions" / "delivery.waypoints"}"\n'
            f"package = [5.35, 3.0]\nrun_timeout_s = 300\n[base]\nwind_from_deg = 90\n"
            f"[axes]\nseed = {seeds}\nwind_speed_m_s = [0.0, 3.0]\n")


def _rows(out: Path) -> list[dict]:
    db = ResultsDb(out / DB_NAME)
    try:
        return [{k: v for k, v in r.items() if k not in VOLATILE} for r in db.rows()]
    finally:
        db.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=16, help="runs in the campaign (even; default 16)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-doc", action="store_true")
    args = ap.parse_args(argv)
    import ray

    with tempfile.TemporaryDirectory() as tmp:
        spec_path = Path(tmp) / "bench.toml"
        spec_path.write_text(_spec_text(args.runs))
        spec = load_spec(spec_path)
        walls: dict[str, float] = {}
        failed: dict[str, int] = {}
        for name, backend, workers in (("local_1", "local", 1), ("local_2", "local", 2)):
            s = run_campaign(spec, Path(tmp) / name, backend, workers, show_progress=False)
            walls[name], failed[name] = s["wall_s"], s["failed"]
        t0 = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        ray_start_s = time.perf_counter() - t0
        try:
            warm_path = Path(tmp) / "warm.toml"
            warm_path.write_text(f'[campaign]\nname = "warm"\nmission = "{ROOT / "missions" / "delivery.waypoints"}"\n'
                                 'flight = "synthetic"\n[axes]\nseed = [1, 2]\n')
            t0 = time.perf_counter()
            run_campaign(load_spec(warm_path), Path(tmp) / "warm", "ray", 2, show_progress=False)
            ray_warmup_s = time.perf_counter() - t0
            s = run_campaign(spec, Path(tmp) / "ray_2", "ray", 2, show_progress=False)
        finally:
            ray.shutdown()
        walls["ray_2"], failed["ray_2"] = s["wall_s"], s["failed"]
        rows = {name: _rows(Path(tmp) / name) for name in walls}
        delivered = sum(bool(r["delivered"]) for r in rows["local_2"])
    n = len(spec.runs)
    rpm = {k: round(n / w * 60.0, 2) for k, w in walls.items()}
    result = {
        "runs": n, "runs_per_min": rpm,
        "scaling_2": round(rpm["local_2"] / rpm["local_1"], 3),
        "scaling_efficiency_2": round(rpm["local_2"] / rpm["local_1"] / 2, 3),
        "ray_vs_local_2": round(rpm["ray_2"] / rpm["local_2"], 3),
        "ray_overhead_s_per_run": round((walls["ray_2"] - walls["local_2"]) * 2 / n, 3),
        "ray_start_s": round(ray_start_s, 2), "ray_warmup_s": round(ray_warmup_s, 2), "wall_s": walls, "failed": failed,
        "delivered_of_runs": f"{delivered}/{n}",
        "identical": rows["local_1"] == rows["local_2"] == rows["ray_2"],
        "cores": os.cpu_count(),
    }
    if not args.no_doc:
        update_doc_section("campaign", "\n".join([
            "## Campaign throughput: local process pool and Ray",
            "",
            f"`python bench/campaign.py --json` ({machine_note()}): {n} real SITL delivery flights "
            "(missions/delivery.waypoints, arm picking the package up, ESKF on RTK; seeds × wind 0 and 3 m/s), "
            "one fresh process per run.",
            "",
            "| backend | wall s | runs/min |",
            "|---|---|---|",
            *(f"| {k} | {walls[k]} | {rpm[k]} |" for k in walls),
            "",
            f"- 2 local workers: {result['scaling_2']}× one worker (efficiency {result['scaling_efficiency_2']}; "
            f"target ≥ 1.8×: {'met' if result['scaling_2'] >= 1.8 else 'not met'}).",
            f"- Ray with 2 CPUs: {result['ray_vs_local_2']}× local_2's throughput (target ≥ 0.9: "
            f"{'met' if result['ray_vs_local_2'] >= 0.9 else 'not met'}); overhead "
            f"{result['ray_overhead_s_per_run']} worker-s per run; starting the local cluster took "
            f"{result['ray_start_s']} s and warming its workers {result['ray_warmup_s']} s (neither counted above: "
            "a cluster's one-time costs).",
            f"- Results identical on all three: {result['identical']}; delivered {result['delivered_of_runs']}.",
        ]))
    print(f"scaling_2 {result['scaling_2']} (target >= 1.8: {'met' if result['scaling_2'] >= 1.8 else 'NOT met'})")
    print(f"ray_vs_local_2 {result['ray_vs_local_2']} (target >= 0.9: "
          f"{'met' if result['ray_vs_local_2'] >= 0.9 else 'NOT met'})")
    print(f"identical {result['identical']} (target True: {'met' if result['identical'] else 'NOT met'})")
    print_json(result) if args.json else print(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
