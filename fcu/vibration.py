"""Vibration levels and accelerometer clipping, as ArduPilot's VIBRATION message reports them.

Per IMU sample (400 Hz): the accelerometer's low-frequency content (a first-order filter at
``FLOOR_HZ``) is taken out, and the square of the rest is averaged by a second filter at
``LEVEL_HZ``; the level is its square root, per axis, m/s² (ArduPilot's AP_InertialSensor computes
its vibration levels the same way, with 5 Hz and 2 Hz filters). Clipping: the samples' ``clipped``
count, which the IMU's driver fills (an axis at the sensor's range), summed since boot. ArduPilot's
guide counts levels below 15 m/s² as good, above 30 m/s² as a problem, and any growing clip count
as one.
"""

from __future__ import annotations

import math

from fcu.messages import ImuSample

FLOOR_HZ = 5.0
LEVEL_HZ = 2.0


class VibrationMonitor:
    """Vibration levels (m/s², per FRD axis) and the clip count of the primary IMU."""

    def __init__(self) -> None:
        self._f: tuple[float, float, float] | None = None  # the floor (low-frequency part), m/s²
        self._sq = (0.0, 0.0, 0.0)  # the mean square of the rest, (m/s²)²
        self.clipping = 0
        self._dt_us = 0
        self._kf = self._kl = 0.0

    def update(self, s: ImuSample) -> None:
        """Take one IMU sample (called at the IMU rate: kept to a few operations)."""
        if s.clipped:
            self.clipping += s.clipped
        a0, a1, a2 = s.accel_frd_m_s2
        if s.dt_us != self._dt_us:
            if s.dt_us <= 0:
                return
            dt = s.dt_us * 1e-6
            self._dt_us = s.dt_us
            self._kf = 1.0 - math.exp(-2.0 * math.pi * FLOOR_HZ * dt)
            self._kl = 1.0 - math.exp(-2.0 * math.pi * LEVEL_HZ * dt)
        f = self._f
        if f is None:
            if math.isfinite(a0 + a1 + a2):
                self._f = (a0, a1, a2)
            return
        kf, kl = self._kf, self._kl
        f0 = f[0] + kf * (a0 - f[0])
        f1 = f[1] + kf * (a1 - f[1])
        f2 = f[2] + kf * (a2 - f[2])
        d0, d1, d2 = a0 - f0, a1 - f1, a2 - f2
        q = self._sq
        sq = (q[0] + kl * (d0 * d0 - q[0]), q[1] + kl * (d1 * d1 - q[1]), q[2] + kl * (d2 * d2 - q[2]))
        if math.isfinite(sq[0] + sq[1] + sq[2]):  # a non-finite sample is skipped, never kept
            self._f, self._sq = (f0, f1, f2), sq

    @property
    def levels(self) -> tuple[float, float, float]:
        """Vibration level per axis, m/s²."""
        q = self._sq
        return (math.sqrt(q[0]), math.sqrt(q[1]), math.sqrt(q[2]))
