"""Flight modes, numbered as ArduCopter's (so a ground station shows the right names).

A mode turns the vehicle state and its own targets into a trajectory setpoint for the
position controller. Modes present in this build:

- GUIDED (4): follows a :class:`~fcu.trajectory.Trajectory` given by take-off and goto
  commands; with none, holds the position where it entered.
- LAND (9): holds the horizontal position where it entered and descends at LAND_SPEED;
  the land detector then disarms.

Modes that need a position estimate refuse to start without one.
"""

from __future__ import annotations

from dataclasses import dataclass

from fcu.messages import TrajectorySetpoint, VehicleState
from fcu.params import param
from fcu.trajectory import Trajectory

ZERO3 = (0.0, 0.0, 0.0)


@dataclass
class LandParams:
    """LAND_* parameters (ArduCopter names and units)."""

    speed: float = param("LAND_SPEED", 50, "cm/s", 30, 200, "Descent speed of the final stage of a landing.")
    ramp_s: float = param("LAND_RAMP_TIME", 1.0, "s", 0.0, 5.0,
                          "Time over which the descent speed ramps in when LAND starts.")


def hold_setpoint(t_us: int, pos_ned_m: tuple[float, float, float], yaw_rad: float) -> TrajectorySetpoint:
    """A setpoint that holds a position and heading."""
    return TrajectorySetpoint(t_us, pos_ned_m, ZERO3, ZERO3, ZERO3, yaw_rad, 0.0)


class GuidedMode:
    """GUIDED: fly the current trajectory, or hold."""

    number = 4
    name = "GUIDED"
    requires_position = True

    def __init__(self) -> None:
        self.trajectory: Trajectory | None = None
        self._hold: TrajectorySetpoint | None = None

    def enter(self, now_us: int, est: VehicleState, yaw_rad: float) -> None:
        self.trajectory = None
        self._hold = hold_setpoint(now_us, est.pos_ned_m, yaw_rad)

    def set_trajectory(self, traj: Trajectory) -> None:
        self.trajectory = traj

    def update(self, now_us: int, est: VehicleState) -> TrajectorySetpoint:
        if self.trajectory is not None:
            return self.trajectory.sample(now_us)
        assert self._hold is not None, "GUIDED updated before enter()"
        return self._hold

    def done(self, now_us: int) -> bool:
        """True when the current trajectory has been flown (or there is none)."""
        return self.trajectory is None or self.trajectory.done(now_us)


class LandMode:
    """LAND: hold horizontal position, descend at LAND_SPEED."""

    number = 9
    name = "LAND"
    requires_position = True

    def __init__(self, params: LandParams) -> None:
        self.params = params
        self._entry_us = 0
        self._xy = (0.0, 0.0)
        self._yaw = 0.0

    def enter(self, now_us: int, est: VehicleState, yaw_rad: float) -> None:
        self._entry_us = now_us
        self._xy = (est.pos_ned_m[0], est.pos_ned_m[1])
        self._yaw = yaw_rad

    def update(self, now_us: int, est: VehicleState) -> TrajectorySetpoint:
        ramp = self.params.ramp_s
        k = 1.0 if ramp <= 0 else min(1.0, (now_us - self._entry_us) * 1e-6 / ramp)
        v_d = self.params.speed * 0.01 * k
        a_d = self.params.speed * 0.01 / ramp if 0 < k < 1 else 0.0
        # Vertical: pure velocity control (reference position follows the vehicle).
        return TrajectorySetpoint(now_us, (self._xy[0], self._xy[1], est.pos_ned_m[2]), (0.0, 0.0, v_d),
                                  (0.0, 0.0, a_d), ZERO3, self._yaw, 0.0)
