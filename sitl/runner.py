"""Lock-step SITL runner: FCU tick -> PWM -> physics sub-steps -> sensors, in simulated time.

The loop is explicit and owns nothing but the order of calls (RotorPy style): the
physics world, the sensor suite, the HAL and the FCU are built separately and passed
in. Time is integer microseconds; the FCU ticks every 2500 µs (400 Hz) and the
physics every 1000 µs (1 kHz), so the FCU sees 2 or 3 physics steps per tick, always
at the same instants. By default the loop runs as fast as the CPU allows;
``speedup`` paces it at N× real time (wall-clock pacing is a wrapper, never inside
the FCU).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from fcu.copter import MAIN_RATE_HZ, Copter
from sitl.arm_sim import ArmSim, PackageConfig
from sitl.frame_params import frame_defaults
from sitl.hal_sim import SimHal
from sitl.physics import PhysicsConfig, QuadPhysics


@dataclass(frozen=True, slots=True)
class SimConfig:
    """What to simulate: physics settings, sensor profile and seed, pacing."""

    physics: PhysicsConfig = PhysicsConfig()
    sensors: bool = True
    gnss_profile: str = "rtk"
    seed: int = 1
    speedup: float | None = None
    battery_rate_hz: int = 10
    package: PackageConfig | None = None  # with the articulated arm: where the package starts (None: no package)


class Simulation:
    """A vehicle in a world: physics + sensors + HAL + FCU, stepped in lock-step."""

    def __init__(self, cfg: SimConfig = SimConfig(), copter_factory: Callable[[SimHal], Copter] | None = None,
                 storage=None) -> None:
        self.cfg = cfg
        self.physics = QuadPhysics(cfg.physics)
        self.suite = None
        self.battery = None
        if cfg.sensors:
            from sitl.sensors import BatteryModel, SensorConfig, SensorSuite

            sc = SensorConfig.profile(cfg.gnss_profile)
            self.suite = SensorSuite(sc, cfg.seed)
            self.battery = BatteryModel(sc.battery)
        self.hal = SimHal(self.physics, self.suite, storage)
        self.arm_sim = None
        if cfg.physics.arm:
            self.arm_sim = ArmSim(self.physics, self.hal, seed=cfg.seed, package=cfg.package)
        if copter_factory is not None:
            self.fcu = copter_factory(self.hal)
        else:
            self.fcu = Copter(self.hal, defaults=frame_defaults(self.physics))
        self.fcu_period_us = 1_000_000 // MAIN_RATE_HZ
        self.next_fcu_us = 0
        self._battery_period_us = 1_000_000 // cfg.battery_rate_hz
        self._next_battery_us = 0
        self._wall0 = time.perf_counter()
        self._sim0_us = 0
        self.observers: list[Callable[[Simulation], None]] = []

    @property
    def t_us(self) -> int:
        return self.physics.t_us

    def close(self) -> None:
        self.physics.close()

    def step(self) -> None:
        """One physics step, preceded by an FCU tick when one is due."""
        ph = self.physics
        t = ph.t_us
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

    def run_for(self, seconds: float) -> None:
        self.run_until(lambda: False, seconds, raise_on_timeout=False)

    def run_until(self, done: Callable[[], bool], timeout_s: float, raise_on_timeout: bool = True) -> bool:
        """Step until ``done()`` (checked every FCU tick) or ``timeout_s`` of simulated time."""
        end = self.physics.t_us + round(timeout_s * 1e6)
        check_every = self.fcu_period_us
        next_check = self.physics.t_us
        speedup = self.cfg.speedup
        while self.physics.t_us < end:
            self.step()
            if self.physics.t_us >= next_check:
                next_check += check_every
                if done():
                    return True
                if speedup:
                    self._pace(speedup)
        if raise_on_timeout:
            raise TimeoutError(f"condition not met within {timeout_s} s of simulated time")
        return False

    def _pace(self, speedup: float) -> None:
        ahead = (self.physics.t_us - self._sim0_us) * 1e-6 / speedup - (time.perf_counter() - self._wall0)
        if ahead > 0.002:
            time.sleep(ahead)
