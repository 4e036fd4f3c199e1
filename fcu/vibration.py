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
        self._floor: list[float] | None = None
        self._sq = [0.0, 0.0, 0.0]
        self.clipping = 0

    def update(self, s: ImuSample) -> None:
        self.clipping += s.clipped
        a = s.accel_frd_m_s2
        if not (math.isfinite(a[0]) and math.isfinite(a[1]) and math.isfinite(a[2])) or s.dt_us <= 0:
            return
        dt = s.dt_us * 1e-6
        kf = min(1.0, 2.0 * math.pi * FLOOR_HZ * dt)
        kl = min(1.0, 2.0 * math.pi * LEVEL_HZ * dt)
        fl = self._floor
        if fl is None:
            self._floor = [a[0], a[1], a[2]]
            return
        sq = self._sq
        for j in range(3):
            fl[j] += kf * (a[j] - fl[j])
            d = a[j] - fl[j]
            sq[j] += kl * (d * d - sq[j])

    @property
    def levels(self) -> tuple[float, float, float]:
        """Vibration level per axis, m/s²."""
        return (math.sqrt(self._sq[0]), math.sqrt(self._sq[1]), math.sqrt(self._sq[2]))
