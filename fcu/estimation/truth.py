"""Truth "estimator": passes the simulator's true state through (ArduPilot SITL's AHRS_EKF_TYPE 10).

Only meaningful where the HAL provides ``truth_state`` (simulation). On a board that
has no truth it reports itself unhealthy and the pre-arm check refuses to arm.
"""

from __future__ import annotations

from fcu.estimation.interface import EKF_FLAGS_ALL_GOOD, EKF_UNINITIALIZED, EstimatorHealth, SensorInputs
from fcu.messages import VehicleState

_NO_STATE = VehicleState(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                         (0.0, 0.0, 0.0), valid=False)


class TruthEstimator:
    """Returns ``inputs.truth``; holds the last state when truth stops arriving."""

    name = "truth"

    def __init__(self) -> None:
        self._state = _NO_STATE
        self._health = EstimatorHealth(EKF_UNINITIALIZED, reason="no truth state from the HAL")

    def update(self, inputs: SensorInputs) -> VehicleState:
        if inputs.truth is not None and inputs.truth.valid:
            self._state = inputs.truth
            self._health = EstimatorHealth(EKF_FLAGS_ALL_GOOD, arm_ready=True)
        return self._state

    def health(self) -> EstimatorHealth:
        return self._health
