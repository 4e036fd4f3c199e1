"""Arm benchmark: kinematics, dynamics, joint control, coupling feed-forward, pick-up.

    python bench/arm.py --json [--estimator eskf|truth]

- ik_roundtrip_max_m: FK(IK(p)) − p over 10,000 random reachable targets, both elbows.
- dyn_vs_pybullet_max_rel: the FCU's Lagrangian model against PyBullet's inverse
  dynamics of the same links (with the package), worst relative difference.
- joint_final_err_deg: the example reach flown on the hovering vehicle (PyBullet arm
  driven only by PWM): the settled error of the worst joint (its mean over the second
  that starts 1 s after arriving), on the simulator's true joint angles; joint_jitter_deg
  is the worst instantaneous error in that second (encoder quantisation and noise).
- hover_excursion_m / hover_tilt_deg: the arm swings from stowed to the example reach
  holding the package while the vehicle hovers; worst distance from the hover point and
  worst tilt over the swing and 6 s after, with and without the coupling feed-forward.
- pickup_ok: hover over the package, reach down (to 3 cm above its centre), grab,
  confirm, stow, climb 1 m: the package must come along.

The example reach: the paper's worked example (0.9, −0.38, 0) m with θ1 = 0 is not
self-consistent, so the benchmark reaches to (0.35, 0, 0.70) m in the arm frame A
(x forward, z down from the mount), which puts the package 0.45 m below the landing
gear. Prints a JSON object as the last line and updates docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.arm_pure import dynamics_vs_pybullet, ik_round_trip
from bench.common import machine_note, print_json, update_doc_section
from fcu.arm.servo_manager import ArmMode
from fcu.geometry import tilt_angle
from fcu.trajectory import Waypoint
from sitl.arm_sim import HELD_PACKAGE, PackageConfig
from sitl.physics import PhysicsConfig
from sitl.runner import SimConfig, Simulation
from sitl.scenarios import configure_estimator

EXAMPLE_REACH_A_M = (0.35, 0.0, 0.70)
HOVER_ALT_M = 3.0
MOUNT_BELOW_ORIGIN_M = 0.10  # ARM_MNT_Z
PACKAGE_HALF_M = 0.04
# The grasp centre is aimed this far above the package's centre: the height estimate is
# good to a few cm (RTK), and the palm must not press on the package's top; the jaws
# still close on the upper half of its side faces.
PICKUP_CLEARANCE_M = 0.03


def _hover(sim: Simulation, estimator: str, alt_m: float, grab_at_boot: bool) -> None:
    c = sim.fcu
    configure_estimator(sim, estimator, "rtk")
    if grab_at_boot:
        c.grip(True)  # the package is in the gripper at power-on; the jaw switch confirms it
    sim.run_until(lambda: c.health().arm_ready and c.arm_out is not None and c.arm_out.status.stowed, 30.0)
    c.arm()
    c.takeoff(alt_m)
    sim.run_until(lambda: c.flying and c.guided.done(sim.t_us), 60.0)
    sim.run_for(3.0)


def _wait_arm(sim: Simulation, mode: ArmMode, timeout_s: float) -> None:
    c = sim.fcu
    sim.run_until(lambda: c.arm_out is not None and c.arm_out.status.mode is mode, timeout_s)


def swing(estimator: str, feed_forward: bool, seed: int, move: bool = True) -> dict:
    """Reach from stowed to the example pose holding the package; excursion, tilt, joint error.

    With ``move`` False the arm stays stowed for the same time: the excursion floor that
    the estimator and the hover controller give on their own.
    """
    sim = Simulation(SimConfig(physics=PhysicsConfig(arm=True), seed=seed, package=HELD_PACKAGE))
    try:
        c = sim.fcu
        _hover(sim, estimator, HOVER_ALT_M, grab_at_boot=True)
        p0 = c.ref.pos_ned_m
        c.payload.feedforward_enabled = feed_forward
        worst = [0.0, 0.0]

        def watch(s: Simulation) -> None:
            tr = s.physics.truth()
            worst[0] = max(worst[0], math.dist(tr.pos_ned_m, p0))
            worst[1] = max(worst[1], math.degrees(tilt_angle(tr.att_q)))

        sim.observers.append(watch)
        if not move:
            sim.run_for(12.0)
            return {"excursion_m": worst[0], "tilt_deg": worst[1]}
        c.manip_reach(EXAMPLE_REACH_A_M)
        _wait_arm(sim, ArmMode.MOVING, 1.0)
        _wait_arm(sim, ArmMode.HOLDING, 20.0)
        sim.run_for(1.0)
        errs: list[list[float]] = []

        def joints(s: Simulation) -> None:
            q_true = s.arm_sim.actuators.read()[0]
            errs.append([math.degrees(a - b) for a, b in zip(q_true, c.arm_out.status.q_ref_rad, strict=True)])

        sim.observers.append(joints)
        sim.run_for(1.0)
        sim.observers.remove(joints)
        # Final error: the settled offset (mean over the last second of the hold, worst joint);
        # jitter: the worst instantaneous error, set by the 12-bit encoders' quantisation and noise.
        n = len(errs)
        joint_err = max(abs(sum(e[i] for e in errs) / n) for i in range(4))
        jitter = max(abs(v) for e in errs for v in e)
        sim.run_for(4.0)
        held = sim.arm_sim.holding
        return {"excursion_m": worst[0], "tilt_deg": worst[1], "joint_err_deg": joint_err, "jitter_deg": jitter,
                "held": held}
    finally:
        sim.close()


def pickup(estimator: str, seed: int, preset: int | None = None) -> dict:
    """Hover low over the package, reach, grab, stow, climb: is the package carried?

    ``preset``: the simulator's SIM_PRESET (None: its default, realistic). On realistic sensors the RTK
    fix's error (2-3 cm) can exceed the gripper's alignment margin over the package.
    """
    # Hover so that the example reach puts the grasp centre at the package's centre.
    body_height = EXAMPLE_REACH_A_M[2] + MOUNT_BELOW_ORIGIN_M + PACKAGE_HALF_M
    # The vehicle faces east at start (PyBullet yaw 0): arm frame x is east.
    pkg = PackageConfig.on_ground(EXAMPLE_REACH_A_M[0], 0.0)
    sim = Simulation(SimConfig(physics=PhysicsConfig(arm=True), seed=seed, package=pkg))
    try:
        c = sim.fcu
        if preset is not None:
            c.params.set("SIM_PRESET", preset)
        _hover(sim, estimator, body_height - sim.physics.rest_height_m, grab_at_boot=False)
        c.grip(False)
        sim.run_for(1.5)
        x, y, z = EXAMPLE_REACH_A_M
        miss = math.dist(sim.physics.truth().pos_ned_m[:2], c.ref.pos_ned_m[:2])
        c.manip_reach((x, y, z - PICKUP_CLEARANCE_M))
        _wait_arm(sim, ArmMode.MOVING, 1.0)
        if not sim.run_until(lambda: c.arm_out.status.mode in (ArmMode.HOLDING, ArmMode.FAULT), 20.0,
                             raise_on_timeout=False) or c.arm_out.status.mode == ArmMode.FAULT:
            return {"pickup_ok": False, "package_height_m": sim.arm_sim.package_pos_enu()[2],
                    "grasps": sim.arm_sim.grasp_count, "miss_m": miss, "arm_fault": c.arm_out.status.fault.name}
        sim.run_for(1.0)
        c.grip(True)
        sim.run_until(lambda: c.payload_kg > 0.0, 5.0, raise_on_timeout=False)
        grabbed = sim.arm_sim.holding
        c.manip_stow()
        _wait_arm(sim, ArmMode.IDLE, 20.0)
        p = c.ref.pos_ned_m
        c.fly_waypoints([Waypoint((p[0], p[1], p[2] - 1.0), c.ref.yaw_rad)], 0.5)
        sim.run_until(lambda: c.guided.done(sim.t_us), 30.0)
        sim.run_for(2.0)
        pkg_z = sim.arm_sim.package_pos_enu()[2]
        ok = grabbed and sim.arm_sim.holding and pkg_z > 0.8 and c.payload_kg > 0.0
        return {"pickup_ok": ok, "package_height_m": pkg_z, "grasps": sim.arm_sim.grasp_count, "miss_m": miss}
    finally:
        sim.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--estimator", default="eskf", choices=("eskf", "truth"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-doc", action="store_true")
    args = ap.parse_args(argv)
    ik = ik_round_trip(10_000)
    dyn = dynamics_vs_pybullet()
    with_ff = swing(args.estimator, True, args.seed)
    without = swing(args.estimator, False, args.seed)
    still = swing(args.estimator, True, args.seed, move=False)
    pick = pickup(args.estimator, args.seed)  # realistic sensors (the default)
    pick_ideal = pickup(args.estimator, args.seed, preset=0)
    result = {
        "ik_roundtrip_max_m": ik,
        "ik_targets": 10_000,
        "dyn_vs_pybullet_max_rel": dyn,
        "joint_final_err_deg": round(with_ff["joint_err_deg"], 3),
        "joint_jitter_deg": round(with_ff["jitter_deg"], 3),
        "hover_excursion_m": {"ff": round(with_ff["excursion_m"], 4), "no_ff": round(without["excursion_m"], 4)},
        "hover_tilt_deg": {"ff": round(with_ff["tilt_deg"], 3), "no_ff": round(without["tilt_deg"], 3)},
        "hover_floor": {"excursion_m": round(still["excursion_m"], 4), "tilt_deg": round(still["tilt_deg"], 3)},
        "package_held_through_swing": with_ff["held"] and without["held"],
        "pickup_ok": pick["pickup_ok"],
        "pickup_package_height_m": round(pick["package_height_m"], 3),
        "pickup_miss_m": round(pick["miss_m"], 4),
        "pickup_ideal_ok": pick_ideal["pickup_ok"],
        "pickup_ideal_miss_m": round(pick_ideal["miss_m"], 4),
        "estimator": args.estimator,
        "seed": args.seed,
    }
    if not args.no_doc:
        r = result
        update_doc_section(f"arm:{args.estimator}", "\n".join([
            f"## Arm (estimator: {args.estimator})",
            "",
            f"`python bench/arm.py --estimator {args.estimator} --json` (seed {args.seed}; {machine_note()})",
            "",
            "| figure | value | target |",
            "|---|---|---|",
            f"| IK round trip, worst of {r['ik_targets']} targets × 2 elbows | {r['ik_roundtrip_max_m']:.2e} m "
            "| ≤ 1e-9 m |",
            f"| model vs PyBullet inverse dynamics, worst relative | {r['dyn_vs_pybullet_max_rel']:.2e} | ≤ 1e-6 |",
            f"| final joint error after the example reach (settled, mean over 1 s) | {r['joint_final_err_deg']:.3f}° "
            "| ≤ 0.2° (paper: 3°) |",
            f"| joint jitter at hold (worst instantaneous, 12-bit encoders) | {r['joint_jitter_deg']:.3f}° | |",
            f"| hover excursion during the swing, with / without feed-forward | {r['hover_excursion_m']['ff']:.4f} / "
            f"{r['hover_excursion_m']['no_ff']:.4f} m | ≤ 0.05 m with |",
            f"| hover tilt during the swing, with / without feed-forward | {r['hover_tilt_deg']['ff']:.3f} / "
            f"{r['hover_tilt_deg']['no_ff']:.3f}° | ≤ 1° with |",
            f"| the same hover with the arm still (the estimator's and controller's floor) | "
            f"{r['hover_floor']['excursion_m']:.4f} m, {r['hover_floor']['tilt_deg']:.3f}° | |",
            f"| pick-up of the package from the ground while hovering, realistic sensors | "
            f"{'ok' if r['pickup_ok'] else 'FAILED'} (package at {r['pickup_package_height_m']:.2f} m after the "
            f"climb; the vehicle {r['pickup_miss_m'] * 100:.1f} cm off its point as the arm reaches) | ok |",
            f"| the same on the ideal preset (best case) | {'ok' if r['pickup_ideal_ok'] else 'FAILED'} "
            f"({r['pickup_ideal_miss_m'] * 100:.1f} cm off) | ok |",
        ]))
    print_json(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
