"""Scripted SITL flights shared by the main job, the benchmarks and the SITL tests.

A scenario drives the FCU through its command interface (arm, take-off, waypoints,
land), exactly as a ground station will once the MAVLink link exists, and records the
true pose beside the FCU's reference at every FCU tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from fcu.arm.gripper import GripState
from fcu.copter import Copter
from fcu.trajectory import Waypoint
from quadarm_common.missionfile import LocalMission, LocalWaypoint
from sitl.arm_sim import HELD_PACKAGE
from sitl.physics import PhysicsConfig
from sitl.runner import SimConfig, Simulation

Vec3 = tuple[float, float, float]

# MathWorks "Quadcopter Payload Delivery" example, path 1: x/y horizontal (x east, y north), z up (m).
DELIVERY_PATH_1: tuple[Vec3, ...] = ((-2.0, -2.0, 0.14), (-2.0, -2.0, 6.0), (0.0, 0.0, 6.0), (2.0, 0.0, 6.0),
                                     (5.0, 0.0, 0.14))


@dataclass
class FlightRecord:
    """Time series of one flight, in the path's frame (x east, y north, z up; m, s)."""

    t_s: list[float] = field(default_factory=list)
    ref: list[Vec3] = field(default_factory=list)
    pos: list[Vec3] = field(default_factory=list)
    est: list[Vec3] = field(default_factory=list)
    scored: list[bool] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)

    def errors(self) -> list[Vec3]:
        return [(p[0] - r[0], p[1] - r[1], p[2] - r[2]) for p, r, s in zip(self.pos, self.ref, self.scored,
                                                                             strict=True) if s]

    def rms(self) -> dict[str, float]:
        err = self.errors()
        n = max(1, len(err))
        return {ax: math.sqrt(sum(e[i] ** 2 for e in err) / n) for i, ax in enumerate("xyz")}

    def max_abs(self) -> dict[str, float]:
        err = self.errors()
        return {ax: max((abs(e[i]) for e in err), default=0.0) for i, ax in enumerate("xyz")}


def path_to_ned(p: Vec3, rest_height_m: float) -> Vec3:
    """Path point (x east, y north, z = height of the landing gear above ground) -> FCU NED of the body origin."""
    return (p[1], p[0], -(p[2] + rest_height_m))


def ned_to_path(p: Vec3, rest_height_m: float) -> Vec3:
    return (p[1], p[0], -p[2] - rest_height_m)


ESTIMATORS = {"eskf": 3, "truth": 10}
LAND_POINT_TOL_M = 0.1  # a NAV_LAND this close to the last waypoint lands where the vehicle is


@dataclass(frozen=True, slots=True)
class DeliveryConfig:
    """Settings of a delivery-path flight."""

    path: Sequence[Vec3]
    speed_m_s: float = 1.0
    payload: bool = True
    sensors: bool = True
    seed: int = 1
    hold_start_s: float = 3.0
    hold_end_s: float = 3.0
    gnss_profile: str = "rtk"
    estimator: str = "eskf"  # "eskf" (AHRS_EKF_TYPE 3) or "truth" (10)
    arm: bool = False  # the articulated arm holding the package, instead of the rigid block
    configure: Callable[[Copter], None] | None = None


def configure_estimator(sim: Simulation, estimator: str, gnss_profile: str) -> None:
    """Select the estimator and set what a user sets for the receiver fitted.

    That is the magnetic declination (ArduPilot: COMPASS_AUTODEC from the world magnetic
    model) and, with an RTK-grade receiver, GNSS as the height source.
    """
    c = sim.fcu
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator {estimator!r} is not one of {', '.join(ESTIMATORS)}")
    if sim.suite is None and estimator != "truth":
        raise ValueError("a flight without sensor models can only fly on the truth estimator")
    c.params.set("AHRS_EKF_TYPE", ESTIMATORS[estimator])
    if estimator == "eskf":
        c.params.set("COMPASS_DEC", math.radians(sim.suite.config.mag.declination))
        if gnss_profile == "rtk":
            c.params.set("EK3_SRC1_POSZ", 3)


def path_mission(path: Sequence[Vec3], speed_m_s: float, hold_start_s: float, hold_end_s: float) -> LocalMission:
    """A mission from path points (x east, y north, z = gear height, m): take off at the first point,
    hold there, fly the rest, hold at the last point, land. Local NED about the first point."""
    x0, y0, _ = path[0]
    wps = [LocalWaypoint((p[1] - y0, p[0] - x0, -p[2]), speed_m_s, 0.0) for p in path]
    wps[0] = LocalWaypoint(wps[0].pos_ned_m, speed_m_s, hold_start_s)
    wps[-1] = LocalWaypoint(wps[-1].pos_ned_m, speed_m_s, hold_end_s)
    n, e, _ = wps[-1].pos_ned_m
    wps.append(LocalWaypoint((n, e, 0.0), speed_m_s, 0.0))  # NAV_LAND where the path ends
    return LocalMission((0.0, 0.0, 0.0), max(path[0][2], 0.1), tuple(wps), land=True)


def _gripper(sim: Simulation, grab: bool, rec: FlightRecord, timeout_s: float = 10.0) -> None:
    """DO_GRIPPER: command it and wait (holding position) until the gripper confirms."""
    c = sim.fcu
    rec.events.append((sim.t_us * 1e-6, "grab" if grab else "release"))
    c.grip(grab)
    done_state = GripState.GRABBED if grab else GripState.RELEASED
    if not sim.run_until(lambda: c.gripper.state == done_state, timeout_s, raise_on_timeout=False):
        rec.events.append((sim.t_us * 1e-6, "gripper did not confirm"))


def fly_path(cfg: DeliveryConfig, sim: Simulation | None = None) -> tuple[FlightRecord, Simulation]:
    """Take off to the path's first point, fly it, land; returns the record and the simulation."""
    return fly_mission(path_mission(cfg.path, cfg.speed_m_s, cfg.hold_start_s, cfg.hold_end_s), cfg, sim)


def fly_mission(mission: LocalMission, cfg: DeliveryConfig, sim: Simulation | None = None
                ) -> tuple[FlightRecord, Simulation]:
    """Fly a checked mission as a ground station would: arm, take off, waypoints, land.

    Home is where the vehicle is armed (as ArduPilot sets it); waypoints are relative to
    it. The waypoint part (from the first waypoint's start to the last one's hold) is
    scored. The heading at take-off is held throughout (ArduPilot's WP_YAW_BEHAVIOR 0).
    """
    start = cfg.path[0]
    if sim is None:
        sim = Simulation(SimConfig(physics=PhysicsConfig(start_enu_m=(start[0], start[1], 0.0), payload=cfg.payload,
                                                         arm=cfg.arm),
                                   sensors=cfg.sensors, seed=cfg.seed, gnss_profile=cfg.gnss_profile,
                                   package=HELD_PACKAGE if cfg.arm and cfg.payload else None))
    c = sim.fcu
    rest = sim.physics.rest_height_m
    rec = FlightRecord()
    scoring = [False]

    def observe(s: Simulation) -> None:
        rec.t_s.append(s.t_us * 1e-6)
        rec.ref.append(ned_to_path(c.ref.pos_ned_m, rest))
        rec.pos.append(ned_to_path(s.physics.truth().pos_ned_m, rest))
        rec.est.append(ned_to_path(c.est.pos_ned_m, rest))
        rec.scored.append(scoring[0])

    sim.observers.append(observe)
    configure_estimator(sim, cfg.estimator, cfg.gnss_profile)
    if cfg.configure is not None:
        cfg.configure(c)
    if sim.arm_sim is not None and sim.arm_sim.holding:
        c.grip(True)  # the package is in the gripper at power-on; the jaw switch confirms it
    sim.run_until(lambda: c.health().arm_ready and (not c.arm_params.enable or (
        c.arm_out is not None and c.arm_out.status.stowed)), 60.0)
    rec.events.append((sim.t_us * 1e-6, "arm"))
    c.arm()
    home = c.est.pos_ned_m
    c.takeoff(mission.takeoff_alt_m)
    sim.run_until(lambda: c.flying and c.guided.done(sim.t_us), 60.0)
    yaw = c.ref.yaw_rad
    rec.events.append((sim.t_us * 1e-6, "waypoints"))
    legs = list(mission.waypoints)
    if mission.land:
        # NAV_LAND: fly over the landing point at the current altitude, then LAND there.
        land = legs.pop()
        last = legs[-1].pos_ned_m if legs else (0.0, 0.0, -mission.takeoff_alt_m)
        if math.hypot(land.pos_ned_m[0] - last[0], land.pos_ned_m[1] - last[1]) > LAND_POINT_TOL_M:
            legs.append(LocalWaypoint((land.pos_ned_m[0], land.pos_ned_m[1], last[2]), land.speed_m_s, 0.0))
    wps = [Waypoint((home[0] + w.pos_ned_m[0], home[1] + w.pos_ned_m[1], home[2] + w.pos_ned_m[2]), yaw, w.hold_s,
                    w.speed_m_s) for w in legs]
    # Waypoints are flown in runs between the mission's actions (DO_GRIPPER at a waypoint).
    cuts = sorted({i for i, _ in mission.actions if i < len(wps)})
    runs, first = [], 0
    for cut in [*cuts, len(wps) - 1]:
        if cut >= first:
            runs.append((first, cut))
            first = cut + 1
    for index, action in mission.actions:
        if index < 0:
            _gripper(sim, action.grab, rec)
    for lo, hi in runs:
        c.fly_waypoints(wps[lo:hi + 1])
        scoring[0] = True
        sim.run_until(lambda: c.guided.done(sim.t_us), 3600.0)
        scoring[0] = False
        for index, action in mission.actions:
            if index == hi:
                _gripper(sim, action.grab, rec)
    if mission.land:
        rec.events.append((sim.t_us * 1e-6, "land"))
        c.land()
        sim.run_until(lambda: not c.armed, 600.0)
        rec.events.append((sim.t_us * 1e-6, "disarmed"))
    sim.observers.remove(observe)
    return rec, sim
