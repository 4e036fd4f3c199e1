"""The vehicle's published state: one snapshot that telemetry and the logger read, and the STATUSTEXT queue.

:class:`VehicleStatus` is rebuilt by the composition root (``fcu/copter.py``) once per
main-loop tick from the objects that own each part (estimator, mode manager, supervisor,
motors, payload, mission). Telemetry encoders (``fcu/mavlink/telemetry.py``) and the flight
log read it and nothing else, so what a ground station sees is exactly what the vehicle
flies on. Frames and units as in :mod:`fcu.messages`.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

from fcu.estimation.interface import EstimatorHealth
from fcu.geo import GeoPoint
from fcu.messages import BatterySample, GnssSample, Quat, Vec3, VehicleState

# MAV_SEVERITY (MAVLink common.xml)
SEV_EMERGENCY, SEV_ALERT, SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO, SEV_DEBUG = range(8)
STATUSTEXT_MAX_CHARS = 50  # STATUSTEXT.text is 50 characters (longer texts are cut, as ArduPilot does)
STATUSTEXT_QUEUE_LEN = 100  # messages kept for the GCS; older ones are dropped, as a full radio queue would


class StatusText(NamedTuple):
    """One message for the ground station: time (µs), MAV_SEVERITY, text (≤ 50 characters)."""

    t_us: int
    severity: int
    text: str


class StatusTextQueue:
    """Messages waiting to be sent as STATUSTEXT, and the history kept for reports and tests.

    ``pending`` is drained by the link (every ground station gets each message once);
    ``history`` keeps the last :data:`STATUSTEXT_QUEUE_LEN` for the flight report.
    """

    def __init__(self) -> None:
        self.pending: deque[StatusText] = deque(maxlen=STATUSTEXT_QUEUE_LEN)
        self.history: deque[StatusText] = deque(maxlen=STATUSTEXT_QUEUE_LEN)
        self.dropped = 0

    def push(self, t_us: int, severity: int, text: str) -> None:
        msg = StatusText(t_us, severity, text[:STATUSTEXT_MAX_CHARS])
        if len(self.pending) == self.pending.maxlen:
            self.dropped += 1
        self.pending.append(msg)
        self.history.append(msg)

    def drain(self) -> list[StatusText]:
        out = list(self.pending)
        self.pending.clear()
        return out

    def texts(self) -> list[str]:
        return [m.text for m in self.history]

    def __iter__(self):
        """(t_us, text) pairs of the history (the shape older callers read)."""
        return iter([(m.t_us, m.text) for m in self.history])


class VehicleStatus(NamedTuple):
    """Everything the ground station is told, as of ``t_us``.

    mode: ArduCopter mode number. armed / flying: motor arming and airborne (not landed).
    landed_state: MAV_LANDED_STATE (1 on ground, 2 in air, 3 taking off, 4 landing).
    system_status: MAV_STATE (3 standby, 4 active, 5 critical, ...).
    pos_ned_m / vel_ned_m_s / att_q / rate_frd_rad_s: the estimate flown on (valid: aligned).
    origin: geodetic position of the NED origin (None before the first fix).
    home_ned_m: home in the local frame (None until set, at arming or DO_SET_HOME).
    gnss: newest fix; battery: newest battery sample; ekf: estimator health.
    throttle_frac: collective output 0..1. motor_pwm_us: outputs 1..4; servo_pwm_us: the
    others, by 1-based channel. prearm_ok / prearm_reason: the arming checks now.
    mission_seq / mission_total / mission_state: MISSION_CURRENT's fields.
    gripper_state: GripState value. manip_mode: ArmMode value (-1: no arm), manip_stowed.
    payload_kg: mass held. sensors_present / enabled / health: SYS_STATUS bitmasks
    (MAV_SYS_STATUS_SENSOR).
    """

    t_us: int
    mode: int
    armed: bool
    flying: bool
    landed_state: int
    system_status: int
    valid: bool
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    att_q: Quat
    rate_frd_rad_s: Vec3
    origin: GeoPoint | None
    home_ned_m: Vec3 | None
    home_yaw_rad: float
    gnss: GnssSample | None
    battery: BatterySample | None
    ekf: EstimatorHealth
    throttle_frac: float
    motor_pwm_us: tuple[int, ...]
    servo_pwm_us: tuple[tuple[int, int], ...]
    prearm_ok: bool
    prearm_reason: str
    mission_seq: int
    mission_total: int
    mission_state: int
    gripper_state: int
    manip_mode: int
    manip_stowed: bool
    payload_kg: float
    sensors_present: int
    sensors_enabled: int
    sensors_health: int
    boot_us: int = 0
    truth: VehicleState | None = None  # the simulator's true state (SIMSTATE); None on a board
    vibration_m_s2: Vec3 = (0.0, 0.0, 0.0)  # VIBRATION's levels, per FRD axis
    clipping: int = 0  # IMU axes found at their range since boot
