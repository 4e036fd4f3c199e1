"""The estimator seam: every estimator (truth, ESKF, ...) honours this interface.

The scheduler's estimator task gathers the newest sensor samples into a
:class:`SensorInputs` and calls :meth:`Estimator.update` once per main-loop tick (400 Hz).
The estimator returns the state the controllers fly on, and reports its health in the
terms of MAVLink's ``EKF_STATUS_REPORT`` so failsafes and telemetry can use it.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

from fcu.messages import BaroSample, GnssSample, ImuSample, MagSample, VehicleState

# EKF_STATUS_FLAGS bits (MAVLink common.xml, enum ESTIMATOR_STATUS_FLAGS / EKF_STATUS_FLAGS).
EKF_ATTITUDE = 1
EKF_VELOCITY_HORIZ = 2
EKF_VELOCITY_VERT = 4
EKF_POS_HORIZ_REL = 8
EKF_POS_HORIZ_ABS = 16
EKF_POS_VERT_ABS = 32
EKF_POS_VERT_AGL = 64
EKF_CONST_POS_MODE = 128
EKF_PRED_POS_HORIZ_REL = 256
EKF_PRED_POS_HORIZ_ABS = 512
EKF_UNINITIALIZED = 1024
EKF_GPS_GLITCHING = 32768

EKF_FLAGS_ALL_GOOD = (
    EKF_ATTITUDE
    | EKF_VELOCITY_HORIZ
    | EKF_VELOCITY_VERT
    | EKF_POS_HORIZ_REL
    | EKF_POS_HORIZ_ABS
    | EKF_POS_VERT_ABS
    | EKF_PRED_POS_HORIZ_REL
    | EKF_PRED_POS_HORIZ_ABS
)


class SensorInputs(NamedTuple):
    """Newest samples for one estimator update; ``None`` where no new sample arrived."""

    t_us: int
    imu: ImuSample | None
    gnss: GnssSample | None = None
    baro: BaroSample | None = None
    mag: MagSample | None = None
    truth: VehicleState | None = None


class EstimatorHealth(NamedTuple):
    """Health in EKF_STATUS_REPORT terms.

    flags: EKF_STATUS_FLAGS bitmask. *_ratio: innovation test ratios (innovation²
    over gate² × innovation variance; > 1 means rejected). arm_ready: the pre-arm
    check passes; reason says why not when it does not.
    """

    flags: int
    velocity_ratio: float = 0.0
    pos_horiz_ratio: float = 0.0
    pos_vert_ratio: float = 0.0
    mag_ratio: float = 0.0
    arm_ready: bool = False
    reason: str = ""


class Estimator(Protocol):
    """Contract of every state estimator."""

    name: str

    def update(self, inputs: SensorInputs) -> VehicleState:
        """Consume the new samples and return the current state estimate. Never raises."""
        ...

    def health(self) -> EstimatorHealth: ...
