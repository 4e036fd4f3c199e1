"""The attitude and heading reference: sensor reads and the state estimator, as two scheduler tasks.

``read_sensors`` takes the newest IMU, GNSS, baro and compass samples from the HAL and
measures the loop interval from the clock (clamped to [0.5, 2] main periods; the 400 Hz
tasks use it); ``update`` runs the estimator on them and publishes the estimate the
controllers fly on. A non-finite estimate is never published: the last good one is kept
and the reject counted. :meth:`Ahrs.usable` says whether the estimate may be flown on
(valid and fresh); the estimate's time stops with its IMU, so a dead IMU shows as a stale
estimate (``health()`` itself is too dear to call every tick).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcu.estimation.interface import Estimator, SensorInputs
from fcu.messages import BaroSample, GnssSample, MagSample, VehicleState
from fcu.params import param
from fcu.vibration import VibrationMonitor

ESTIMATE_STALE_US = 100_000  # an estimate older than this is not flown on
_Z3 = (0.0, 0.0, 0.0)


@dataclass
class InsParams:
    """Inertial sensor parameters (ArduPilot's INS_* names)."""

    accel_filter: float = param("INS_ACCEL_FILTER", 20, "Hz", 0, 256, "Low-pass (two poles) on the estimated "
                                "acceleration that the arm's gravity compensation and reaction force use, against "
                                "vibration; 0: unfiltered. The estimator itself integrates the raw samples.")


class Ahrs:
    """Sensors in, estimate out. ``hal`` is the board; ``period_s`` the main-loop period."""

    def __init__(self, hal, estimator: Estimator, period_s: float, ins: InsParams | None = None) -> None:
        self.ins = ins if ins is not None else InsParams()
        self.accel_filtered_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)  # INS_ACCEL_FILTER'ed
        self._af1 = [0.0, 0.0, 0.0]
        self._af2 = [0.0, 0.0, 0.0]
        self.hal = hal
        self.estimator = estimator
        self.period_s = period_s
        self.dt = period_s
        self.est = VehicleState(0, _Z3, _Z3, _Z3, (1.0, 0.0, 0.0, 0.0), _Z3, valid=False)
        self.nonfinite_estimates = 0
        self.gnss: GnssSample | None = None  # newest fix (kept for telemetry)
        self._imu = None
        self._gnss: GnssSample | None = None
        self._baro: BaroSample | None = None
        self._mag: MagSample | None = None
        self._tick_us: int | None = None
        self.vibration = VibrationMonitor()  # VIBRATION's levels and clip count (fcu/vibration.py)

    def read_sensors(self) -> None:
        hal = self.hal
        now = hal.now_us()
        last, self._tick_us = self._tick_us, now
        p = self.period_s
        dt = (now - last) * 1e-6 if last is not None else p
        self.dt = p * 0.5 if dt < p * 0.5 else min(dt, 2.0 * p)
        imu = self._imu = hal.read_imu()
        if imu is not None:
            self.vibration.update(imu)
        g = hal.read_gnss()
        if g is not None:
            self._gnss = self.gnss = g
        b = hal.read_baro()
        if b is not None:
            self._baro = b
        m = hal.read_mag()
        if m is not None:
            self._mag = m

    def update(self) -> None:
        now = self.hal.now_us()
        inputs = SensorInputs(now, self._imu, self._gnss, self._baro, self._mag, self.hal.truth_state())
        self._gnss = self._baro = self._mag = None
        est = self.estimator.update(inputs)
        # Every number of the state must be finite (a sum is, only when all its terms are).
        if not math.isfinite(sum(est.pos_ned_m) + sum(est.vel_ned_m_s) + sum(est.accel_ned_m_s2) + sum(est.att_q)
                             + sum(est.rate_frd_rad_s)):
            self.nonfinite_estimates += 1
        else:
            self.est = est
            self._filter_accel(est.accel_ned_m_s2)

    def _filter_accel(self, a: tuple[float, float, float]) -> None:
        """Two cascaded first-order low-passes at INS_ACCEL_FILTER (Hz) over the main-loop period."""
        hz = self.ins.accel_filter
        if hz <= 0.0:
            self.accel_filtered_ned_m_s2 = a
            return
        k = 1.0 - math.exp(-2.0 * math.pi * hz * self.dt)
        f1, f2 = self._af1, self._af2
        for j in range(3):
            f1[j] += k * (a[j] - f1[j])
            f2[j] += k * (f1[j] - f2[j])
        self.accel_filtered_ned_m_s2 = (f2[0], f2[1], f2[2])

    def usable(self, now_us: int) -> bool:
        """Valid (aligned) and fresh: the loops may fly on it."""
        e = self.est
        return e.valid and now_us - e.t_us <= ESTIMATE_STALE_US
