"""Faults and the failsafes that answer them: each fault injected in a scripted flight, and what the vehicle did.

    python bench/faults.py --json [--no-doc]

The flight: the SITL vehicle (rigid build with the package, the ESKF on RTK GNSS, GNSS as the height
source, the SITL's defaults file: the 12S battery thresholds) takes off to 10 m in GUIDED and flies
east at 4 m/s towards a point 60 m away; 4 s into the leg the fault is injected through the vehicle's
parameters (the SIM_* fault injection, as a ground station sets it). The flight then goes on: a
failsafe takes the vehicle where it takes it; where none answers (a weak motor, wind) the script
commands LAND at the end of the leg, as the mission's end would. Per fault:

- ``reaction_s``: simulated time from the injection to the failsafe's mode change (None: no change);
- ``action``: the mode the vehicle was put in (or "none");
- ``max_excursion_m``: the largest horizontal distance of the true vehicle from the nominal path (the
  leg, then the way home for RTL) after the injection; for the fence, the overshoot beyond it;
- ``position_jump_m`` (GNSS glitch): the largest jump of the estimated position in one 10 Hz step;
- ``landed``: disarmed on the ground within the time limit;
- ``lost``: a parameter or the mission changed or failed to read back from storage.

The ground-station loss is simulated in-process: the heartbeat the vehicle would hear from SYSID_MYGCS
is fed every second until the fault, then stops (tests/sitl/test_failsafes.py does the same over a real
TCP socket).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import machine_note, print_json, update_doc_section
from fcu.copter import Copter
from fcu.mission import items as mi
from fcu.trajectory import Waypoint
from sitl.faults import FaultEvent
from sitl.runner import SimConfig, Simulation
from sitl.scenarios import configure_estimator
from sitl.server import sitl_defaults

LEG_M = 60.0
SPEED = 4.0
ALT = 10.0
INJECT_AFTER_S = 4.0
LIMIT_S = 150.0
FENCE_RADIUS = 30.0
TARGETS = {"landed": True, "gnss_glitch_jump_m": 5.0, "fence_overshoot_m": 10.0, "gcs_reaction_s": 3.0 + 1.0}

# name -> set-up parameters, events (s after the injection, parameter or "gust", value), whether the GCS falls silent
FAULTS: dict[str, dict] = {
    "gcs_loss": {"setup": {"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 3}, "events": [], "gcs_stops": True},
    "battery_low": {"setup": {"BATT_LOW_TIMER": 3}, "events": [(0.0, "SIM_BATT_VOLTAGE", 44.0)]},
    "battery_critical": {"setup": {"BATT_LOW_TIMER": 3}, "events": [(0.0, "SIM_BATT_VOLTAGE", 41.5)]},
    "gnss_loss": {"setup": {}, "events": [(0.0, "SIM_GPS1_ENABLE", 0)]},
    "gnss_glitch_20m": {"setup": {}, "events": [(0.0, "SIM_GPS_GLTCH_N", 20.0)]},
    "fence_breach": {"setup": {"FENCE_ENABLE": 1, "FENCE_RADIUS": FENCE_RADIUS}, "events": []},
    "motor_70pct": {"setup": {}, "events": [(0.0, "SIM_ENGINE_FAIL", 1), (0.0, "SIM_ENGINE_MUL", 0.7)]},
    "wind_8_gusts": {"setup": {}, "events": [(0.0, "SIM_WIND_DIR", 0.0), (0.0, "SIM_WIND_SPD", 8.0),
                                             (6.0, "gust", (6.0, 4.0, 0.0))]},
}


def _seg_dist(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    ll = dx * dx + dy * dy
    s = 0.0 if ll == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / ll))
    return math.hypot(p[0] - a[0] - s * dx, p[1] - a[1] - s * dy)


def fly(name: str, spec: dict, seed: int = 1) -> dict:
    sim = Simulation(SimConfig(seed=seed), copter_factory=lambda hal: Copter(hal, defaults=sitl_defaults(hal, "rtk")))
    c = sim.fcu
    try:
        configure_estimator(sim, "eskf", "rtk")
        for k, v in spec["setup"].items():
            c.params.set(k, v)
        mission = [mi.MissionItem(0, mi.FRAME_GLOBAL, mi.NAV_WAYPOINT, x=473977240, y=85455674, z=488.0),
                   mi.MissionItem(1, mi.FRAME_GLOBAL_RELATIVE_ALT, mi.NAV_TAKEOFF, z=ALT)]
        c.mission.replace(mission)
        params_before = c.params.dumps()
        hb = {"on": True}

        def heartbeat(s: Simulation) -> None:
            if hb["on"]:
                c.gcs.gcs_heartbeat_us = s.t_us  # what a HEARTBEAT from SYSID_MYGCS sets (fcu/gcs.py)

        sim.observers.append(heartbeat)
        sim.run_until(lambda: c.prearm_check()[0], 60.0)
        c.arm()
        c.takeoff(ALT)
        sim.run_until(lambda: c.flying and c.guided.done(sim.t_us), 40.0)
        start = sim.physics.truth().pos_ned_m
        end = (start[0], start[1] + LEG_M)
        c.fly_waypoints([Waypoint((end[0], end[1], start[2]))], SPEED)
        sim.run_for(INJECT_AFTER_S)
        t0 = sim.t_us
        mode0 = c.modes.number
        sim.add_faults([FaultEvent(t0 * 1e-6 + dt, p, v) for dt, p, v in spec["events"]])
        if spec.get("gcs_stops"):
            hb["on"] = False
        home = c.home_ned_m
        state = {"mode_us": None, "mode": None, "exc": 0.0, "jump": 0.0, "last_est": None, "far": 0.0,
                 "turn": None}

        def watch(s: Simulation) -> None:
            p = s.physics.truth().pos_ned_m
            if state["mode_us"] is None and c.modes.number != mode0 and not state.get("scripted"):
                state["mode_us"], state["mode"], state["turn"] = s.t_us, c.mode.name, (p[0], p[1])
            d = _seg_dist((p[0], p[1]), (start[0], start[1]), end)
            if state["turn"] is not None:  # after the failsafe, its way (to home, or straight down) is nominal too
                d = min(d, _seg_dist((p[0], p[1]), state["turn"], (home[0], home[1]) if c.modes.number == 6
                                     else state["turn"]))
            state["exc"] = max(state["exc"], d)
            state["far"] = max(state["far"], math.hypot(p[0] - home[0], p[1] - home[1]))
            if s.t_us % 100_000 < 2500:
                e = c.est.pos_ned_m
                if state["last_est"] is not None:
                    state["jump"] = max(state["jump"], math.dist(e[:2], state["last_est"][:2]) - SPEED * 0.1)
                state["last_est"] = e

        sim.observers.append(watch)
        # On with the leg; where no failsafe answers, LAND at its end (the mission's end).
        sim.run_until(lambda: not c.armed or (c.modes.number == mode0 and c.guided.done(sim.t_us)), LIMIT_S)
        if c.armed and c.modes.number == mode0:
            state["scripted"] = True  # no failsafe answered: the mission's end lands it
            c.set_mode(9)
        landed = sim.run_until(lambda: not c.armed, LIMIT_S, raise_on_timeout=False)
        truth = sim.physics.truth()
        landed = landed and truth.pos_ned_m[2] > -sim.physics.rest_height_m - 0.3
        # Lost anything? Every parameter but the ones the fault set reads back as it was; the mission too.
        changed = {p for _, p, _ in spec["events"]} | {"SIM_WIND_DIR"}
        before = dict(line.split(",", 1) for line in params_before.splitlines())
        after = dict(line.split(",", 1) for line in c.params.dumps().splitlines())
        lost = any(before[k] != after.get(k) for k in before if k not in changed) or len(c.mission.items) != 2
        lost = lost or bool(c.params.load(sim.hal))  # what was saved reads back cleanly
        out = {
            "reaction_s": None if state["mode_us"] is None else round((state["mode_us"] - t0) * 1e-6, 2),
            "action": state["mode"] or "none",
            "max_excursion_m": round(state["exc"], 2),
            "landed": bool(landed),
            "lost": bool(lost),
            "texts": [t for _, t in c.statustext if "ailsafe" in t or "Fence" in t or "EKF" in t][:4],
        }
        if name == "fence_breach":
            out["fence_overshoot_m"] = round(max(0.0, state["far"] - FENCE_RADIUS), 2)
        if name.startswith("gnss_glitch"):
            out["position_jump_m"] = round(max(0.0, state["jump"]), 2)
        return out
    finally:
        sim.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-doc", action="store_true")
    ap.add_argument("--only", default=None, help="one fault by name")
    args = ap.parse_args(argv)
    names = [args.only] if args.only else list(FAULTS)
    results = {n: fly(n, FAULTS[n]) for n in names}
    for n, r in results.items():
        print(f"{n:18s} reaction {r['reaction_s']!s:>6} s  action {r['action']:9s} "
              f"excursion {r['max_excursion_m']:6.2f} m"
              f"  landed {r['landed']!s:5s} (target True: {'met' if r['landed'] else 'NOT met'})  lost {r['lost']}"
              + (f"  jump {r['position_jump_m']} m (target <= 5: {'met' if r['position_jump_m'] <= 5 else 'NOT met'})"
                 if "position_jump_m" in r else "")
              + (f"  overshoot {r['fence_overshoot_m']} m (target <= 10: "
                 f"{'met' if r['fence_overshoot_m'] <= 10 else 'NOT met'})" if "fence_overshoot_m" in r else "")
              + (f"  (target <= 4 s: {'met' if r['reaction_s'] is not None and r['reaction_s'] <= 4 else 'NOT met'})"
                 if n == "gcs_loss" else ""))
    if not args.no_doc and not args.only:
        rows = [f"| {n} | {r['reaction_s']} | {r['action']} | {r['max_excursion_m']} | {r['landed']} | {r['lost']} | "
                f"{'; '.join(r['texts'])} |" for n, r in results.items()]
        extra = []
        if "gnss_glitch_20m" in results:
            g = results["gnss_glitch_20m"]
            extra.append(f"- GNSS glitch of 20 m: the estimate's largest jump {g['position_jump_m']} m (target ≤ 5 m: "
                         f"{'met' if g['position_jump_m'] <= 5 else 'not met'}); the vehicle's own excursion "
                         f"{g['max_excursion_m']} m.")
        if "fence_breach" in results:
            f = results["fence_breach"]
            extra.append(f"- Fence ({FENCE_RADIUS:g} m circle): overshoot {f['fence_overshoot_m']} m (target ≤ 10 m: "
                         f"{'met' if f['fence_overshoot_m'] <= 10 else 'not met'}).")
        if "gcs_loss" in results:
            r = results["gcs_loss"]["reaction_s"]
            extra.append(f"- GCS loss (FS_GCS_TIMEOUT 3 s): reaction {r} s after the last heartbeat (target ≤ "
                         f"timeout + 1 s: {'met' if r is not None and r <= 4 else 'not met'}).")
        extra.append("- Landed and disarmed, nothing lost: "
                     f"{sum(r['landed'] and not r['lost'] for r in results.values())} of {len(results)} faults.")
        update_doc_section("faults", "\n".join([
            "## Faults and failsafes",
            "",
            f"`python bench/faults.py --json` ({machine_note()}): the rigid build with the package, ESKF on RTK "
            "(the estimator in the loop; the FCU's model from the frame's defaults), the realistic sensor preset, "
            f"GUIDED east at {SPEED:g} m/s and {ALT:g} m; the fault {INJECT_AFTER_S:g} s into the leg; LAND at the "
            "leg's end where no failsafe answers. Every fault should end landed and disarmed with nothing lost.",
            "",
            "| fault | reaction s | action | max excursion m | landed | lost | what it said |",
            "|---|---|---|---|---|---|---|",
            *rows,
            "",
            *extra,
        ]))
    print_json({"faults": {n: {k: v for k, v in r.items() if k != "texts"} for n, r in results.items()}}) \
        if args.json else None
    return 0


if __name__ == "__main__":
    sys.exit(main())
