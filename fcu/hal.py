"""Hardware abstraction layer: the only door between the FCU and the world.

The FCU calls these methods and nothing else outside ``fcu/``. The SITL implements
them in ``sitl/hal_sim.py``; a real board would implement them over its drivers.

Contract:
- ``now_us`` is the injected clock in integer microseconds; every timeout in the FCU
  uses it, never a wall clock. ``cpu_time_ns`` is a high-resolution counter for profiling only.
- ``read_*`` return the newest sample that became available since the previous call,
  or ``None`` when there is none. They never block.
- ``write_motors`` takes one PWM pulse width (µs) per motor, in motor-number order
  (ArduPilot numbering: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right).
- ``write_servos`` takes a mapping ``channel -> pulse µs`` for the non-motor outputs:
  channels are 1-based output numbers as ArduPilot's SERVOn; the arm joints θ1..θ4 are
  on :data:`SERVO_ARM_J1` … +3 and the gripper on :data:`SERVO_GRIPPER` (a fixed map in
  this build; ArduPilot's SERVOn_FUNCTION remapping is not implemented).
- ``read_joints`` returns the arm servos' feedback (joint encoders, jaw state), or None
  when there is no new sample or no arm.
- ``storage_*`` read and atomically replace a named blob (parameters, mission, fence, signing key):
  a reader sees the old or the new blob, never a mix, also after a crash or a power cut. The FCU
  does not rely on it alone: every blob carries its own format version and CRC-32 and a bad one is
  refused at boot (``fcu/storage.py``). ``storage_read`` may raise OSError; the loaders take that as
  a bad blob.
- ``link_*`` move raw bytes to and from the ground-station links, one byte stream per
  channel (``0 .. link_channels() - 1``: a serial port, a radio, a TCP client, a UDP
  peer); the MAVLink codec in ``fcu/mavlink/`` frames them, one parser per channel.
  ``link_read`` never blocks; ``link_write`` queues (a full queue drops, as a UART does).
- ``gnss_origin`` is the geodetic point that the GNSS samples' local NED frame is about;
  the FCU uses it to speak latitude and longitude to ground stations (``fcu/geo.py``).
- ``truth_state`` exists only in simulation (ArduPilot's SITL "AHRS_EKF_TYPE 10"
  idea); a real board returns ``None``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Protocol, runtime_checkable

from fcu.geo import GeoPoint
from fcu.messages import BaroSample, BatterySample, GnssSample, ImuSample, JointSample, MagSample, VehicleState

SERVO_ARM_J1 = 5  # θ1 base yaw; θ2, θ3, θ4 on 6, 7, 8
SERVO_GRIPPER = 9


@runtime_checkable
class Hal(Protocol):
    """What a board (or the simulator) provides to the FCU."""

    def now_us(self) -> int:
        """Current time of the injected clock, µs."""
        ...

    def cpu_time_ns(self) -> int:
        """A monotonic high-resolution counter (integer ns, any origin; a board's cycle counter, the
        SITL's perf_counter), only for measuring task cost, never for control."""
        ...

    def read_imu(self) -> ImuSample | None: ...

    def read_gnss(self) -> GnssSample | None: ...

    def read_baro(self) -> BaroSample | None: ...

    def read_mag(self) -> MagSample | None: ...

    def read_battery(self) -> BatterySample | None: ...

    def read_joints(self) -> JointSample | None: ...

    def write_motors(self, pwm_us: Sequence[int]) -> None: ...

    def write_servos(self, pwm_us: Mapping[int, int]) -> None: ...

    def storage_read(self, name: str) -> bytes | None: ...

    def storage_write(self, name: str, data: bytes) -> None:
        """Replace blob ``name`` atomically: readers see the old or the new data, never a mix."""
        ...

    def link_channels(self) -> int:
        """How many ground-station byte links this board has (0 = none)."""
        ...

    def link_connected(self, channel: int) -> bool:
        """Someone may be listening on ``channel``: always True for a UART or a radio; False for a
        network slot without a peer. The FCU sends telemetry only on connected channels."""
        ...

    def link_read(self, channel: int, max_bytes: int) -> bytes:
        """Bytes received on ``channel`` since the last call (at most ``max_bytes``; b"" if none)."""
        ...

    def link_write(self, channel: int, data: bytes) -> None:
        """Queue ``data`` for sending on ``channel``."""
        ...

    def gnss_origin(self) -> GeoPoint | None:
        """Geodetic position of the local NED origin that GNSS samples are given about (the
        receiver's datum; ArduPilot's EKF origin), or None before the receiver has one."""
        ...

    def truth_state(self) -> VehicleState | None: ...

    def param_groups(self) -> Sequence[tuple[str, object]]:
        """(title, group) pairs of the board's own parameters, registered with the vehicle's (the
        simulator's ``SIM_*``, as ArduPilot's SITL lists them; a board may have none). Each group
        is a dataclass of :func:`fcu.params.param` fields that the board reads; the vehicle's
        registry is the only writer, so they are set, saved and loaded like any other."""
        ...


class MemoryStorage:
    """A dictionary-backed storage, for tests and for boards without a file system."""

    def __init__(self) -> None:
        self._blobs: dict[str, bytes] = {}

    def storage_read(self, name: str) -> bytes | None:
        return self._blobs.get(name)

    def storage_write(self, name: str, data: bytes) -> None:
        self._blobs[name] = bytes(data)


class NullHal(MemoryStorage):
    """A board with nothing connected: a clock the caller advances, no samples, outputs kept.

    For unit tests that build the whole vehicle without a simulator, and for tools that
    only need the parameter registry. ``t_us`` is the clock; ``n_links`` byte links are
    plain buffers (``rx`` is what the vehicle will read, ``tx`` what it wrote).
    """

    def __init__(self, n_links: int = 0) -> None:
        super().__init__()
        self.t_us = 0
        self.motor_pwm: tuple[int, ...] = ()
        self.servo_pwm: dict[int, int] = {}
        self.rx = [bytearray() for _ in range(n_links)]
        self.tx = [bytearray() for _ in range(n_links)]
        self.origin: GeoPoint | None = None
        self._cpu_ns = 0

    def now_us(self) -> int:
        return self.t_us

    def cpu_time_ns(self) -> int:
        self._cpu_ns += 1000
        return self._cpu_ns

    def read_imu(self) -> None:
        return None

    def read_gnss(self) -> None:
        return None

    def read_baro(self) -> None:
        return None

    def read_mag(self) -> None:
        return None

    def read_battery(self) -> None:
        return None

    def read_joints(self) -> None:
        return None

    def write_motors(self, pwm_us: Sequence[int]) -> None:
        self.motor_pwm = tuple(pwm_us)

    def write_servos(self, pwm_us: Mapping[int, int]) -> None:
        self.servo_pwm.update(pwm_us)

    def link_channels(self) -> int:
        return len(self.rx)

    def link_connected(self, channel: int) -> bool:
        return True

    def link_read(self, channel: int, max_bytes: int) -> bytes:
        buf = self.rx[channel]
        data = bytes(buf[:max_bytes])
        del buf[:max_bytes]
        return data

    def link_write(self, channel: int, data: bytes) -> None:
        self.tx[channel] += data

    def gnss_origin(self) -> GeoPoint | None:
        return self.origin

    def param_groups(self) -> tuple[()]:
        return ()

    def truth_state(self) -> None:
        return None
