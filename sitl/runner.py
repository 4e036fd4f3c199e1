"""Lock-step SITL runner: FCU tick -> PWM -> physics sub-steps -> sensors, in simulated time.

The loop is explicit and owns nothing but the order of calls (RotorPy style): the
physics world, the sensor suite, the HAL and the FCU are built separately and passed
in. Time is integer microseconds; the FCU ticks every 2500 µs (400 Hz) and the
physics every 1000 µs (1 kHz), so the FCU sees 2 or 3 physics steps per tick, always
at the same instants. By default the loop runs as fast as the CPU allows;
``speedup`` paces it at N× real time (wall-clock pacing is a wrapper, never inside
the FCU). ``sitl/server.py`` wraps the same loop with the ground-station sockets.

Where on earth: the world is flat, its origin (0, 0, 0) on the ground. ``SimConfig.home``
is the geodetic point below the vehicle's start position and ``heading_deg`` the way it
faces; the HAL's ``gnss_origin`` is the world origin's geodetic point, derived from them.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fcu.copter import MAIN_RATE_HZ, Copter
from fcu.geo import GeoPoint, ned_to_geo, valid_lat_lon
from sitl.arm_sim import ArmSim, PackageConfig
from sitl.faults import FaultEvent, FaultParams, FaultSchedule, SensorFaults, SimControlParams, sim_param_groups
from sitl.frame_params import frame_defaults
from sitl.frames import enu_to_ned, heading_to_enu_yaw
from sitl.hal_sim import SimHal
from sitl.physics import PhysicsConfig, QuadPhysics
from sitl.realism import PRESETS, GnssRealism, ImuRealism, RealismParams
from sitl.wind import WindModel, WindParams

# The home of missions/delivery_path1.waypoints (its item 0): lat, lon (deg), ground altitude (m AMSL).
DEFAULT_HOME = GeoPoint(47.3977240337, 8.5455674582, 488.0)
# Facing east: PyBullet's yaw 0 (ENU), the start pose every flight had before homes existed.
DEFAULT_HEADING_DEG = 90.0


@dataclass(frozen=True, slots=True)
class SimConfig:
    """What to simulate: physics settings, sensor profile and seed, pacing, and where on earth.

    ``home`` is the geodetic point of the ground below the vehicle's start position (lat, lon
    in deg; the ground's altitude in m AMSL, as ArduPilot SITL's ``--home``); ``heading_deg``
    the vehicle's heading at start (deg from north, clockwise). The heading sets the physics
    start yaw: leave ``physics.start_yaw_enu_rad`` at its default.
    """

    physics: PhysicsConfig = PhysicsConfig()
    sensors: bool = True
    gnss_profile: str = "rtk"
    seed: int = 1
    speedup: float | None = None
    battery_rate_hz: int = 10
    package: PackageConfig | None = None  # with the articulated arm: where the package starts (None: no package)
    home: GeoPoint = DEFAULT_HOME
    heading_deg: float = DEFAULT_HEADING_DEG


WIND_SEED_KEY = 0x57494E44  # mixed with the seed for the turbulence's own stream ("WIND")
REALISM_SEED_KEY = 0x56494245  # ... and for the vibration's ("VIBE")


def physics_for(cfg: SimConfig) -> PhysicsConfig:
    """The physics settings with the start yaw that ``cfg.heading_deg`` gives.

    Raises ValueError when ``cfg.physics.start_yaw_enu_rad`` was set to a yaw the heading
    contradicts (the heading is the one place to say which way the vehicle faces).
    """
    if not math.isfinite(cfg.heading_deg):
        raise ValueError(f"heading_deg must be finite, got {cfg.heading_deg}")
    yaw = heading_to_enu_yaw(cfg.heading_deg)
    given = cfg.physics.start_yaw_enu_rad
    if given == yaw:
        return cfg.physics
    if given != PhysicsConfig().start_yaw_enu_rad:
        raise ValueError(f"physics.start_yaw_enu_rad = {given} contradicts heading_deg = {cfg.heading_deg}; "
                         "set the start heading with SimConfig.heading_deg only")
    return dataclasses.replace(cfg.physics, start_yaw_enu_rad=yaw)


def world_origin(home: GeoPoint, start_enu_m: tuple[float, float, float]) -> GeoPoint:
    """Geodetic point of the world origin, given the home below a vehicle that starts at ``start_enu_m``.

    The ground is flat at the home's altitude, so the origin's altitude is the home's. Raises
    ValueError for a home off the globe (latitude beyond ±90°, longitude beyond ±180°, a
    non-finite altitude).
    """
    if not (valid_lat_lon(home.lat_deg, home.lon_deg) and math.isfinite(home.alt_amsl_m)):
        raise ValueError(f"home {tuple(home)} is not a latitude in [-90, 90], a longitude in [-180, 180] "
                         "and a finite altitude")
    n, e, _ = enu_to_ned(start_enu_m)
    return ned_to_geo(home, (-n, -e, 0.0))


class Simulation:
    """A vehicle in a world: physics + sensors + HAL + FCU, stepped in lock-step.

    The simulator's parameters (``SIM_*``: the sensor models, the wind, the faults, the pace) are
    registered with the vehicle's, so they are set like any other (over MAVLink too) and take
    effect at once; :meth:`add_faults` schedules sets of them (and gusts) at given times.
    """

    def __init__(self, cfg: SimConfig = SimConfig(), copter_factory: Callable[[SimHal], Copter] | None = None,
                 storage=None) -> None:
        self.cfg = cfg
        self.physics = QuadPhysics(physics_for(cfg))
        self.suite = None
        self.battery = None
        sc = None
        if cfg.sensors:
            from sitl.sensors import BatteryModel, SensorConfig, SensorSuite

            sc = SensorConfig.profile(cfg.gnss_profile)
            self.suite = SensorSuite(sc, cfg.seed)
            self.battery = BatteryModel(sc.battery)
        origin = world_origin(cfg.home, self.physics.cfg.start_enu_m)
        self.hal = SimHal(self.physics, self.suite, storage, origin=origin)
        self.wind_params = WindParams()
        self.wind = WindModel(self.wind_params, np.random.default_rng([cfg.seed, WIND_SEED_KEY]))
        self.physics.wind = self.wind
        self.fault_params = FaultParams()
        self.physics.faults = self.fault_params
        if cfg.sensors:
            self.hal.faults = SensorFaults(self.fault_params, origin.lat_deg)
        self.control = SimControlParams(speedup=float(cfg.speedup or 0.0))
        self.realism = RealismParams()
        self.physics.realism = self.realism
        if cfg.sensors:
            af = self.physics.af
            hover = math.sqrt(self.physics.total_mass_kg() * 9.80665 / 4.0 / af.k_f)
            self.hal.imu_realism = ImuRealism(self.realism, np.random.default_rng([cfg.seed, REALISM_SEED_KEY]),
                                              hover)
            self.hal.gnss_realism = GnssRealism(self.realism, np.random.default_rng([cfg.seed, REALISM_SEED_KEY, 1]))
            self.hal.realism = self.realism
            self.hal.hover_thrust_n = self.physics.total_mass_kg() * 9.80665
        self.hal.sim_param_groups = sim_param_groups(sc, self.wind_params, self.fault_params, self.control,
                                                     self.realism)
        self.schedule = FaultSchedule()
        self.arm_sim = None
        if cfg.physics.arm:
            self.arm_sim = ArmSim(self.physics, self.hal, seed=cfg.seed, package=cfg.package)
        if copter_factory is not None:
            self.fcu = copter_factory(self.hal)
        else:
            self.fcu = Copter(self.hal, defaults=frame_defaults(self.physics))
        self.fcu.params.subscribe(self._on_param_set)
        self.fcu_period_us = 1_000_000 // MAIN_RATE_HZ
        self.next_fcu_us = 0
        self._battery_period_us = 1_000_000 // cfg.battery_rate_hz
        self._next_battery_us = 0
        self._wall0 = time.perf_counter()
        self._sim0_us = 0
        self._paced_at = self.control.speedup
        self.observers: list[Callable[[Simulation], None]] = []

    @property
    def t_us(self) -> int:
        return self.physics.t_us

    def close(self) -> None:
        self.physics.close()

    def _on_param_set(self, name: str, value: float) -> None:
        """SIM_PRESET writes its set of realism parameters, through the registry (saved, sent to the GCS)."""
        if name == "SIM_PRESET":
            for k, v in PRESETS[int(value)].items():
                self.fcu.params.set(k, v)

    def add_faults(self, events: list[FaultEvent]) -> None:
        """Schedule ``events`` (times in simulated s from boot) with those already scheduled and not yet due.

        Raises ParamError for an event naming no parameter or with a value it refuses, ValueError for
        a bad time or gust, before anything is scheduled.
        """
        FaultSchedule.check(events, self.fcu.params.meta)
        pending = self.schedule.events[len(self.schedule.applied):]
        applied = self.schedule.applied
        self.schedule = FaultSchedule([*pending, *events])
        self.schedule.applied = applied

    def step(self) -> None:
        """One physics step, preceded by an FCU tick when one is due."""
        ph = self.physics
        t = ph.t_us
        sched = self.schedule
        if sched.next_us is not None and t >= sched.next_us:
            sched.due(t, self.fcu.params.set, self.wind.add_gust)
        if t >= self.next_fcu_us:
            self.fcu.tick()
            self.next_fcu_us += self.fcu_period_us
            for obs in self.observers:
                obs(self)
        ph.step()
        suite = self.suite
        if suite is not None and ph.t_us >= suite.next_due_us:
            suite.step(ph.truth())
        if self.battery is not None and ph.t_us >= self._next_battery_us:
            self._next_battery_us += self._battery_period_us
            v = self.battery.voltage_v
            sample = self.battery.step(ph.t_us, self._battery_period_us * 1e-6, ph.electrical_current_a(v))
            self.hal.set_battery(sample)
            ph.battery_voltage_v = sample.voltage_v

    def run_for(self, seconds: float) -> None:
        self.run_until(lambda: False, seconds, raise_on_timeout=False)

    def run_until(self, done: Callable[[], bool], timeout_s: float, raise_on_timeout: bool = True) -> bool:
        """Step until ``done()`` (checked every FCU tick) or ``timeout_s`` of simulated time."""
        end = self.physics.t_us + round(timeout_s * 1e6)
        check_every = self.fcu_period_us
        next_check = self.physics.t_us
        control = self.control
        while self.physics.t_us < end:
            self.step()
            if self.physics.t_us >= next_check:
                next_check += check_every
                if done():
                    return True
                if control.speedup:
                    self._pace(control.speedup)
        if raise_on_timeout:
            raise TimeoutError(f"condition not met within {timeout_s} s of simulated time")
        return False

    def _pace(self, speedup: float) -> None:
        if speedup != self._paced_at:  # SIM_SPEEDUP changed: pace from here
            self._paced_at = speedup
            self._wall0 = time.perf_counter()
            self._sim0_us = self.physics.t_us
        ahead = (self.physics.t_us - self._sim0_us) * 1e-6 / speedup - (time.perf_counter() - self._wall0)
        if ahead > 0.002:
            time.sleep(ahead)
