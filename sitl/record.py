"""What the simulator knows and a ground station cannot: the truth of a flight, written when it ends.

``quadarm sitl --record DIR`` keeps a :class:`FlightRecorder` on the simulation. It samples the
true pose, the motor and servo outputs, the manipulator's joints and the package body at
:data:`RECORD_RATE_HZ`, integrates the battery's energy, and at the end writes:

- ``DIR/truth.csv``: time (s), true position (NED m about the origin), Euler angles (rad),
  velocity (m/s), motor PWM 1–4, servo PWM 5–9, joint angles θ1..θ4 (rad, the encoders), package position
  (ENU m, empty without a package), whether the gripper holds it;
- ``DIR/fcu_log.csv``: the FCU's on-board log (``fcu.log.FlightLog.to_text``);
- ``DIR/sim.json``: the package (where it started and where it rests, held or not, grasps and
  releases), the battery (charge and energy used), the simulated duration, the vehicle build.

The ground side (``gcs_tools/delivery.py``) judges a delivery from these, never from what
the vehicle says about itself. Files are written atomically.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from fcu.geometry import quat_to_euler
from quadarm_common.files import atomic_write_bytes
from sitl.runner import Simulation

RECORD_RATE_HZ = 20
COLUMNS = ("t_s", "n_m", "e_m", "d_m", "roll_rad", "pitch_rad", "yaw_rad", "vn_m_s", "ve_m_s", "vd_m_s",
           "m1", "m2", "m3", "m4", "s5", "s6", "s7", "s8", "s9", "q1", "q2", "q3", "q4",
           "pkg_e_m", "pkg_n_m", "pkg_u_m", "pkg_held")


class FlightRecorder:
    """Samples a :class:`~sitl.runner.Simulation` (as an observer of its FCU ticks) and writes the record."""

    def __init__(self, sim: Simulation, vehicle: str) -> None:
        self.sim = sim
        self.vehicle = vehicle
        self.rows: list[tuple] = []
        self._period_us = 1_000_000 // RECORD_RATE_HZ
        self._next_us = 0
        self._energy_j = 0.0
        self._last_batt_us: int | None = None
        arm = sim.arm_sim
        self.package_start = None if arm is None else arm.package_pos_enu()
        sim.observers.append(self._observe)

    def _observe(self, sim: Simulation) -> None:
        t = sim.t_us
        battery = sim.battery
        if battery is not None:
            v, i = battery.voltage_v, sim.physics.electrical_current_a(battery.voltage_v)
            if self._last_batt_us is not None and math.isfinite(v * i):
                self._energy_j += v * i * (t - self._last_batt_us) * 1e-6
            self._last_batt_us = t
        if t < self._next_us:
            return
        self._next_us = t + self._period_us
        tr = sim.physics.truth()
        roll, pitch, yaw = quat_to_euler(tr.att_q)
        servo = sim.hal.servo_pwm
        arm = sim.arm_sim
        q = (math.nan,) * 4
        pkg = (math.nan,) * 3
        held = 0
        if arm is not None:
            j = sim.fcu.payload.joints  # the encoders' reading, as the FCU has it
            if j is not None:
                q = tuple(j.q_rad)
            p = arm.package_pos_enu()
            if p is not None:
                pkg = tuple(p)
            held = int(arm.holding)
        self.rows.append((t * 1e-6, *tr.pos_ned_m, roll, pitch, yaw, *tr.vel_ned_m_s, *sim.hal.motor_pwm,
                          *(servo.get(ch, 0) for ch in range(5, 10)), *q, *pkg, held))

    def summary(self) -> dict:
        sim = self.sim
        arm = sim.arm_sim
        package = None
        if arm is not None and arm.package_body is not None:
            package = {"start_enu_m": _round(self.package_start), "rest_enu_m": _round(arm.package_pos_enu()),
                       "held": arm.holding, "grasps": arm.grasp_count, "releases": arm.release_count}
        battery = None
        if sim.battery is not None:
            battery = {"consumed_mah": round(sim.battery.consumed_mah, 1), "energy_wh": round(self._energy_j / 3600, 3),
                       "voltage_v": round(sim.battery.voltage_v, 3)}
        return {"vehicle": self.vehicle, "sim_time_s": round(sim.t_us * 1e-6, 3), "package": package,
                "battery": battery, "origin": list(sim.hal.gnss_origin() or ())}

    def write(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        lines = [",".join(COLUMNS)]
        lines += [",".join(_fmt(v) for v in row) for row in self.rows]
        atomic_write_bytes(folder / "truth.csv", ("\n".join(lines) + "\n").encode())
        atomic_write_bytes(folder / "fcu_log.csv", self.sim.fcu.log.to_text().encode())
        atomic_write_bytes(folder / "sim.json", (json.dumps(self.summary(), indent=2) + "\n").encode())


def _fmt(v: float) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.5f}"
    return str(v)


def _round(p) -> list[float] | None:
    return None if p is None else [round(float(v), 4) for v in p]
