"""The ``quadarm`` command.

    quadarm delivery [--mission FILE] [--out DIR] [--rigid | --no-payload] [--seed N] [--speedup X] [--gui]
        Fly a delivery mission file (QGC WPL 110 or .plan; default
        missions/delivery_path1.waypoints) in SITL, headless by default: the vehicle
        carries the package in its gripper and DO_GRIPPER releases it. Writes plots, the
        flight log and a short report to DIR. --rigid carries arm and package as one rigid
        block (the flying-core configuration); --no-payload flies the bare airframe.
    quadarm sitl [--speedup N] [--home LAT,LON,ALT_M,HEADING_DEG] [--vehicle arm|rigid] [--gui]
                 [--tcp HOST:PORT] [--udp-out HOST:PORT] [--storage DIR] [--seed N] [--gnss rtk|standard]
        Run the simulated vehicle as a MAVLink vehicle for a ground station, as ArduPilot's
        SITL does: TCP server on 127.0.0.1:5760 (3 clients), UDP out to 127.0.0.1:14550,
        paced at 1x real time (0: as fast as possible), parameters and mission kept in
        ./quadarm-sitl. SIGINT or SIGTERM stops it (parameters saved, exit code 0).
    quadarm paramdoc [--check]
        Regenerate (or check) docs/parameters.md.

Exit codes: 0 success, 1 the flight failed its checks, 2 bad usage.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _delivery(args: argparse.Namespace) -> int:
    from gcs_tools.files import atomic_write_text
    from gcs_tools.mission import MissionError, load_mission
    from gcs_tools.report import plot_tracking, write_summary
    from sitl.arm_sim import HELD_PACKAGE
    from sitl.physics import PhysicsConfig
    from sitl.runner import SimConfig, Simulation
    from sitl.scenarios import DeliveryConfig, fly_mission

    try:
        mission = load_mission(args.mission)
    except MissionError as err:
        print(f"quadarm: {err}", file=sys.stderr)
        return 2
    arm = not (args.rigid or args.no_payload)
    cfg = DeliveryConfig(((0.0, 0.0, 0.0),), payload=not args.no_payload, seed=args.seed, arm=arm)
    sim = Simulation(SimConfig(physics=PhysicsConfig(payload=cfg.payload, arm=arm, gui=args.gui), seed=args.seed,
                               speedup=args.speedup, package=HELD_PACKAGE if arm else None))
    try:
        rec, sim = fly_mission(mission, cfg, sim)
        package = None if sim.arm_sim is None else {
            "released": not sim.arm_sim.holding and sim.arm_sim.release_count > 0,
            "position_enu_m": [round(v, 3) for v in sim.arm_sim.package_pos_enu()]}
    except TimeoutError as err:
        print(f"quadarm: the flight did not complete: {err}", file=sys.stderr)
        return 1
    finally:
        sim.close()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    rms, mx = rec.rms(), rec.max_abs()
    result = {
        "mission": str(args.mission),
        "vehicle": "articulated arm + package" if arm else ("rigid arm + package" if cfg.payload else "bare"),
        "estimator": sim.fcu.estimator.name,
        "rms_m": {k: round(v, 5) for k, v in rms.items()},
        "max_m": {k: round(v, 5) for k, v in mx.items()},
        "events_s": [(round(t, 2), e) for t, e in rec.events],
        "landed_and_disarmed": not sim.fcu.armed,
        "package": package,
        "statustext": [t for _, t in sim.fcu.statustext],
    }
    images = plot_tracking(rec, out, f"{Path(args.mission).name} (SITL, truth against reference)", stem="delivery")
    atomic_write_text(out / "flight_log.csv", sim.fcu.log.to_text())
    report = write_summary(out, "quadarm delivery mission", result, images)
    print(json.dumps(result))
    print(f"report: {report}")
    delivered = result["package"] is None or not mission.actions or result["package"]["released"]
    return 0 if result["landed_and_disarmed"] and delivered else 1


def _arg_type(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse ``type=`` from a parser that raises ValueError: its message becomes the usage error."""

    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None

    convert.__name__ = parse.__name__
    return convert


def _add_sitl_parser(sub: Any) -> None:
    from sitl import server as srv

    tcp, udp = srv.DEFAULT_TCP, srv.DEFAULT_UDP_OUT
    s = sub.add_parser("sitl", help="run the simulated vehicle for a ground station (MAVLink over TCP and UDP)")
    s.add_argument("--speedup", type=_arg_type(srv.parse_speedup), default=1.0,
                   help="simulated seconds per wall-clock second (default 1; 0: as fast as possible)")
    s.add_argument("--home", type=_arg_type(srv.parse_home), default=None, metavar="LAT,LON,ALT_M,HEADING_DEG",
                   help="start point: latitude, longitude (deg), ground altitude (m AMSL), heading (deg from "
                        "north, clockwise); default the home of missions/delivery_path1.waypoints, facing east. With a "
                        "negative latitude write --home=LAT,...")
    s.add_argument("--vehicle", choices=tuple(srv.VEHICLES), default="arm",
                   help="arm: articulated arm holding the package (default); rigid: arm and package as one block")
    s.add_argument("--gui", action="store_true", help="open the PyBullet GUI")
    s.add_argument("--tcp", type=_arg_type(srv.parse_address), default=tcp, metavar="HOST:PORT",
                   help=f"TCP server for ground stations, channels 1-3 (default {tcp[0]}:{tcp[1]})")
    s.add_argument("--udp-out", type=_arg_type(srv.parse_address), default=udp, metavar="HOST:PORT",
                   help=f"send channel 0 to this UDP address; replies come back (default {udp[0]}:{udp[1]})")
    s.add_argument("--storage", type=Path, default=srv.DEFAULT_STORAGE, metavar="DIR",
                   help=f"folder for parameters and mission, kept across restarts (default ./{srv.DEFAULT_STORAGE})")
    s.add_argument("--seed", type=int, default=1, help="seed of every random draw (default 1)")
    s.add_argument("--gnss", choices=srv.GNSS_PROFILES, default="rtk", help="GNSS receiver profile (default rtk)")


def _sitl(args: argparse.Namespace) -> int:
    from sitl.runner import DEFAULT_HEADING_DEG, DEFAULT_HOME
    from sitl.server import SitlOptions, run_sitl

    home, heading = args.home if args.home is not None else (DEFAULT_HOME, DEFAULT_HEADING_DEG)
    logging.basicConfig(level=logging.INFO, format="quadarm sitl: %(message)s", stream=sys.stderr)
    return run_sitl(SitlOptions(speedup=args.speedup, home=home, heading_deg=heading, vehicle=args.vehicle,
                                gui=args.gui, tcp=args.tcp, udp_out=args.udp_out, storage=args.storage,
                                seed=args.seed, gnss=args.gnss))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadarm", description="quadarm flight stack tools")
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("delivery", help="fly the delivery path in SITL and write a report")
    d.add_argument("--mission", type=Path, default=Path("missions/delivery_path1.waypoints"),
                   help="mission file, QGC WPL 110 or .plan (default missions/delivery_path1.waypoints)")
    d.add_argument("--out", type=Path, default=Path("out/delivery"), help="output folder (default out/delivery)")
    kind = d.add_mutually_exclusive_group()
    kind.add_argument("--rigid", action="store_true", help="arm and package as one rigid block below the body")
    kind.add_argument("--no-payload", action="store_true", help="fly the bare airframe, no arm, no package")
    d.add_argument("--seed", type=int, default=1, help="seed of every random draw (default 1)")
    d.add_argument("--speedup", type=float, default=None, help="pace at N× real time (default: as fast as possible)")
    d.add_argument("--gui", action="store_true", help="open the PyBullet GUI")
    _add_sitl_parser(sub)
    p = sub.add_parser("paramdoc", help="regenerate or check docs/parameters.md")
    p.add_argument("--check", action="store_true")
    args = ap.parse_args(argv)
    if args.cmd == "delivery":
        if args.speedup is not None and args.speedup <= 0:
            ap.error("--speedup must be positive")
        return _delivery(args)
    if args.cmd == "sitl":
        return _sitl(args)
    from gcs_tools.paramdoc import main as paramdoc_main

    return paramdoc_main(["--check"] if args.check else [])


if __name__ == "__main__":
    sys.exit(main())
