"""A ground-station client for an ArduCopter-compatible vehicle over MAVLink 2 (``quadarm sitl`` or a real one).

One :class:`Vehicle` is one connection to one vehicle (the first autopilot HEARTBEAT
picks its system and component ids). Every message the vehicle sends while a call waits
is recorded: STATUSTEXT (the reason a refusal gives), the latest message of each type
(the :meth:`Vehicle.status` snapshot), MISSION_ITEM_REACHED. Every wait is bounded by a
wall-clock time-out and ends in a typed error that says what did not come and what to
check. Errors subclass builtins (:class:`TimeoutError`, :class:`RuntimeError`,
:class:`LookupError`, :class:`ValueError`) and :class:`VehicleError` (the operation
failed) or :class:`UsageError` (the request itself is wrong), which is how ``quadarm``
maps them to exit codes 1 and 2.

What pymavlink provides, used as it is: :func:`pymavlink.mavutil.mavlink_connection`
(TCP, UDP and serial links, framing, the MAVLink 2 codec, message objects), the dialect's
enums (names of MAV_RESULT, MAV_CMD, MAV_MISSION_RESULT) and ArduCopter's mode table
(:func:`pymavlink.mavutil.mode_mapping_byname`). Mission files are read with
:mod:`pymavlink.mavwp` (see :mod:`quadarm_common.missionfile`).

What pymavlink lacks, written here by hand:

- the GCS side of the mission protocol: upload (MISSION_COUNT, then each item as the
  vehicle requests it, MISSION_ITEM_INT or the legacy MISSION_ITEM as it asks, to the final
  MISSION_ACK), download (MISSION_REQUEST_LIST, MISSION_REQUEST_INT item by item, our
  MISSION_ACK) and clear, each with retries: the last message is sent again after
  :data:`RETRY_S` of silence, and the operation gives up after ``timeout_s`` without
  progress (mavwp only holds items; ``mavutil``'s ``waypoint_*_send`` only send one message);
- COMMAND_LONG with its COMMAND_ACK: resent every :data:`RETRY_S` with the confirmation
  counter raised each time (MAVLink's command protocol) until acknowledged; IN_PROGRESS is
  followed to the final result; a refusal carries the STATUSTEXT the vehicle sent with it;
- parameters: read by name, set with confirmation (the PARAM_VALUE echo; a refused set is
  told by the unchanged value and the vehicle's STATUSTEXT), the whole list with the gaps
  re-read by index;
- GCS HEARTBEAT once a second while connected, as a ground station must send;
- MAVLink2 signing with a key file (:mod:`gcs_tools.signing`): every frame sent is signed,
  unsigned or badly signed frames from the vehicle are dropped, and SETUP_SIGNING
  (:meth:`Vehicle.setup_signing`) puts a key on the vehicle or takes it off.

Time here is the wall clock (``time.monotonic``): a ground station waits in real time,
whatever the vehicle's own clock does.
"""

from __future__ import annotations

import math
import os
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.mavlink.mission_protocol import legacy_to_int_xy
from fcu.mavlink.param_protocol import float32, float32_to_decimal
from fcu.mission import items as mi
from fcu.mission.items import MissionItem
from quadarm_common.missionfile import result_name

MAV = mavlink  # enums and constants only; messages are built by the connection's own codec (conn.mav)
Message = Any  # a pymavlink message object (MAVLink_*_message)

DEFAULT_ENDPOINT = "tcp:127.0.0.1:5760"  # quadarm sitl's (and ArduPilot SITL's) TCP port
DEFAULT_TIMEOUT_S = 10.0  # default time-out of one exchange with the vehicle, s
GCS_SYSID = 255  # MAVProxy's and QGroundControl's system id (the vehicle's SYSID_MYGCS default)
GCS_COMPID = MAV.MAV_COMP_ID_MISSIONPLANNER  # 190
RETRY_S = 1.0  # silence after which a request is sent again, s
CONNECT_RETRY_S = 0.2  # pause between TCP connection attempts, s
HEARTBEAT_PERIOD_S = 1.0  # our GCS HEARTBEAT, s
STATUSTEXT_GRACE_S = 0.5  # after a refusal, how long to wait for the STATUSTEXT that says why, s
PARAM_LIST_STALL_S = 0.5  # no PARAM_VALUE of the list for this long: re-read the missing ones by index, s
PARAM_REREAD_BATCH = 20  # missing parameters asked for at once
STREAM_RATE_HZ = 4  # REQUEST_DATA_STREAM rate for watch and fly (MAVProxy's default)
FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: arm / disarm regardless of checks (common.xml)
PARAM_INDEX_NONE = 65535  # PARAM_VALUE.param_index of a value not sent as part of the list
PARAM_ID_LEN = 16  # PARAM_*.param_id: at most 16 characters
INTEGER_PARAM_TYPES = frozenset(range(MAV.MAV_PARAM_TYPE_UINT8, MAV.MAV_PARAM_TYPE_INT64 + 1))  # 1..8
REASON_SEVERITY = MAV.MAV_SEVERITY_WARNING  # STATUSTEXT at or above this severity (lower number) explain refusals
GRIPPER_SERVO = 9  # the output the gripper is on (this vehicle's fixed map; ArduPilot: SERVOn_FUNCTION 28)
GRIP_DEFAULTS_PWM = (1900, 1100)  # GRIP_GRAB, GRIP_RELEASE when the vehicle does not say (ArduPilot's defaults)
MODE_NAMES = mavutil.mode_mapping_byname(MAV.MAV_TYPE_QUADROTOR)  # ArduCopter: name -> custom_mode
MODE_BY_NUMBER = {n: name for name, n in MODE_NAMES.items()}
MANIP_NAMES = {mi.MANIP_REACH: "MANIP_REACH", mi.MANIP_STOW: "MANIP_STOW"}
_ITEM_REFUSAL = re.compile(r"^Item (\d+):")


# ---------------------------------------------------------------------- errors
class VehicleError(Exception):
    """The vehicle refused, failed, or did not answer (``quadarm`` exit code 1)."""


class UsageError(ValueError):
    """The request itself is wrong: a name, a number, a file (``quadarm`` exit code 2)."""


class VehicleTimeoutError(VehicleError, TimeoutError):
    """Nothing (or not what was asked for) came from the vehicle in time; the message says what and from where."""


class NoHeartbeatError(VehicleTimeoutError):
    """No vehicle HEARTBEAT on the endpoint: nothing is there, or it is not a MAVLink vehicle."""


class CommandFailedError(VehicleError, RuntimeError):
    """A COMMAND_ACK other than ACCEPTED; ``result`` holds the command, MAV_RESULT and the vehicle's reasons."""

    def __init__(self, result: CommandResult) -> None:
        super().__init__(result.describe())
        self.result = result


class MissionRefusedError(VehicleError, RuntimeError):
    """A MISSION_ACK with an error. ``result``: MAV_MISSION_RESULT; ``seq``: the item refused (None: the
    count or the clear); ``reason``: the vehicle's STATUSTEXT, or ""."""

    def __init__(self, message: str, result: int, seq: int | None, reason: str) -> None:
        super().__init__(message)
        self.result = result
        self.seq = seq
        self.reason = reason


class ParamRefusedError(VehicleError, RuntimeError):
    """A PARAM_SET the vehicle did not take: it still holds ``held``; ``reason`` is its STATUSTEXT, or ""."""

    def __init__(self, name: str, wanted: float, held: float, reason: str) -> None:
        why = f" ({reason})" if reason else ""
        super().__init__(f"PARAM_SET {name} {format_value(wanted)} refused{why}: "
                         f"the vehicle keeps {format_value(held)}")
        self.name = name
        self.wanted = wanted
        self.held = held
        self.reason = reason


class UnknownParamError(VehicleError, LookupError):
    """The vehicle has no parameter of that name."""

    def __init__(self, name: str, reason: str) -> None:
        super().__init__(f"no parameter {name} on the vehicle ({reason}); `quadarm params save FILE` lists them")
        self.name = name


class LinkError(VehicleError, ConnectionError):
    """The endpoint cannot be opened (a bad address, a port in use, no such serial device)."""


class SigningRefusedError(VehicleError, RuntimeError):
    """The vehicle refused SETUP_SIGNING; the message is its STATUSTEXT (armed, the wrong link, …)."""


class UnknownModeError(UsageError):
    """A mode name that ArduCopter does not have."""


# ---------------------------------------------------------------------- small values
def format_value(value: float) -> str:
    """A parameter value as people write it: 500, 0.1, nan (the shortest decimal of its float32)."""
    if not math.isfinite(value):
        return str(value)
    v = float32_to_decimal(value)
    return str(int(v)) if v == int(v) and abs(v) < 1e15 else repr(v)


def command_name(command: int) -> str:
    """``MAV_CMD_COMPONENT_ARM_DISARM``; this vehicle's manipulator commands get their meaning too."""
    entry = MAV.enums["MAV_CMD"].get(command)
    name = entry.name if entry is not None else f"MAV_CMD {command}"
    return f"{name} ({MANIP_NAMES[command]})" if command in MANIP_NAMES else name


def mav_result_name(result: int) -> str:
    """``MAV_RESULT`` → ``FAILED`` (the name without its prefix)."""
    entry = MAV.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else f"MAV_RESULT {result}"


def mode_number(mode: str | int) -> int:
    """An ArduCopter mode by name (any case) or number → its custom_mode number; raises :class:`UnknownModeError`."""
    if isinstance(mode, int):
        return mode
    text = mode.strip()
    if re.fullmatch(r"\d+", text):
        return int(text)
    number = MODE_NAMES.get(text.upper())
    if number is None:
        raise UnknownModeError(f"unknown mode {mode!r}: ArduCopter's modes are "
                               f"{', '.join(sorted(MODE_NAMES, key=MODE_NAMES.__getitem__))} (or give a number)")
    return number


def mode_name(number: int) -> str:
    """custom_mode → ArduCopter's name, or ``MODE n``."""
    return MODE_BY_NUMBER.get(number, f"MODE {number}")


@dataclass(frozen=True, slots=True)
class StatusText:
    """One STATUSTEXT: MAV_SEVERITY (0 emergency … 7 debug), the text, when it arrived (monotonic s)."""

    severity: int
    text: str
    t_s: float


@dataclass(frozen=True, slots=True)
class CommandResult:
    """A command's final COMMAND_ACK: MAV_CMD, MAV_RESULT, progress (%), and the reasons the vehicle gave."""

    command: int
    result: int
    progress: int
    reasons: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.result == MAV.MAV_RESULT_ACCEPTED

    def describe(self) -> str:
        """``COMMAND_ACK for MAV_CMD_X: FAILED (the vehicle's reason)``."""
        why = f" ({'; '.join(self.reasons)})" if self.reasons else ""
        return f"COMMAND_ACK for {command_name(self.command)}: {mav_result_name(self.result)}{why}"


@dataclass(frozen=True, slots=True)
class ParamValue:
    """A parameter as the vehicle reported it: name, value, MAV_PARAM_TYPE, index (65535: not from the list), count."""

    name: str
    value: float
    param_type: int
    index: int
    count: int

    @property
    def text(self) -> str:
        """The value as a ``.parm`` file writes it (integers without a decimal point)."""
        if self.param_type in INTEGER_PARAM_TYPES and math.isfinite(self.value):
            return str(round(self.value))
        return format_value(self.value)


@dataclass(frozen=True, slots=True)
class Status:
    """What the vehicle last reported. None: not reported (yet). Angles deg, altitudes m, voltage V."""

    mode: str
    armed: bool
    system_status: str
    lat_deg: float | None
    lon_deg: float | None
    alt_rel_m: float | None  # above home
    alt_amsl_m: float | None
    battery_v: float | None
    battery_pct: int | None
    mission_seq: int | None
    mission_total: int | None
    mission_state: str | None
    gripper: str  # what telemetry tells of the gripper (see Vehicle.gripper_text)
    heartbeat_age_s: float | None

    def line(self) -> str:
        """One status line: mode, armed, position, battery, mission item, gripper."""
        pos = ("position ?" if self.lat_deg is None or self.lon_deg is None
               else f"{self.lat_deg:.7f},{self.lon_deg:.7f}")
        alt = "alt ?" if self.alt_rel_m is None else f"alt {self.alt_rel_m:6.2f} m"
        batt = "batt ?" if self.battery_v is None else f"batt {self.battery_v:.2f} V"
        if self.battery_pct is not None:
            batt += f" {self.battery_pct}%"
        mission = "mission ?" if self.mission_seq is None else (
            f"item {self.mission_seq}/{self.mission_total} {self.mission_state or ''}".rstrip())
        stale = "" if self.heartbeat_age_s is None or self.heartbeat_age_s < 3.0 else \
            f"  (no HEARTBEAT for {self.heartbeat_age_s:.0f} s)"
        return (f"{self.mode:<9} {'ARMED   ' if self.armed else 'disarmed'}  {pos}  {alt}  {batt}  {mission}  "
                f"gripper {self.gripper}{stale}")


# ---------------------------------------------------------------------- the client
class Vehicle:
    """One MAVLink connection to one vehicle. Make it with :meth:`connect`; close it (or use ``with``).

    ``timeout_s`` is the default time-out of one exchange (a reply, or progress of a mission
    transfer), s.
    """

    def __init__(self, conn: Any, endpoint: str, sysid: int, compid: int, timeout_s: float = DEFAULT_TIMEOUT_S
                 ) -> None:
        self.conn = conn
        self.endpoint = endpoint
        self.sysid = sysid
        self.compid = compid
        self.timeout_s = timeout_s
        self.statustexts: list[StatusText] = []
        self.last: dict[str, Message] = {}  # the latest message of each type from the vehicle
        self.last_heartbeat_s: float | None = None
        self.reached: list[int] = []  # MISSION_ITEM_REACHED seqs, in arrival order
        self.listeners: list[Callable[[Message], None]] = []  # called with every message from the vehicle
        self.grip_pwm: tuple[int, int] = GRIP_DEFAULTS_PWM  # GRIP_GRAB, GRIP_RELEASE (for the gripper text)
        self._next_heartbeat_s = 0.0
        self.signing_key: bytes | None = None  # the key this connection signs with (None: unsigned)
        self.hint = ""  # said after every time-out: what is likely wrong (e.g. the vehicle signs, we do not)
        conn.target_system, conn.target_component = sysid, compid
        _raise_on_close(conn, endpoint)

    # -- connecting ------------------------------------------------------------------
    @classmethod
    def connect(cls, endpoint: str = DEFAULT_ENDPOINT, timeout_s: float = DEFAULT_TIMEOUT_S,
                tlog: str | os.PathLike[str] | None = None, signing_key: bytes | None = None) -> Vehicle:
        """Open ``endpoint`` (pymavlink syntax: ``tcp:HOST:PORT``, ``udpin:0.0.0.0:14550``, ``/dev/ttyACM0``, …)
        and wait for the vehicle's HEARTBEAT; raises :class:`NoHeartbeatError` after ``timeout_s``.

        ``tlog``: a file to which pymavlink writes every message received, as a telemetry log
        (8-byte big-endian µs timestamp before each frame; ``mavlogdump.py`` reads it).
        ``signing_key``: 32 bytes (:func:`gcs_tools.signing.read_key_file`): sign every frame and accept
        only frames signed with it (the vehicle's MAVLink2 signing must be on with the same key).
        """
        os.environ.setdefault("MAVLINK20", "1")  # speak MAVLink 2 from our first byte (pymavlink reads this)
        mavutil.set_dialect("ardupilotmega")
        deadline = time.monotonic() + timeout_s
        conn = cls._open(endpoint, deadline, timeout_s)
        _raise_on_close(conn, endpoint)
        try:
            if tlog is not None:
                conn.setup_logfile(os.fspath(tlog), mode="wb")
            if signing_key is not None:
                from gcs_tools.signing import enable_signing

                enable_signing(conn, signing_key)
            hb = cls._first_heartbeat(conn, deadline, beat=signing_key is not None)
            if hb is None:
                raise NoHeartbeatError(cls._no_heartbeat_text(conn, endpoint, timeout_s, signing_key is not None))
            vehicle = cls(conn, endpoint, hb.get_srcSystem(), hb.get_srcComponent(), timeout_s)
            vehicle.signing_key = signing_key
            if signing_key is None:
                from gcs_tools.signing import frame_is_signed

                if frame_is_signed(hb):
                    vehicle.hint = ("the vehicle signs its messages (MAVLink2 signing is on) and ignores unsigned "
                                    "commands: give --signing-key FILE")
        except BaseException:
            if getattr(conn, "logfile", None) is not None:
                conn.logfile.close()
            conn.close()
            raise
        vehicle._record(hb)
        vehicle._send_heartbeat()
        return vehicle

    @staticmethod
    def _open(endpoint: str, deadline: float, timeout_s: float) -> Any:
        """The pymavlink connection; a TCP endpoint is tried until ``deadline`` (the vehicle may be starting)."""
        while True:
            try:
                # retries=0: one attempt per call, no "sleeping" lines printed by pymavlink; we retry here.
                return mavutil.mavlink_connection(endpoint, source_system=GCS_SYSID, source_component=GCS_COMPID,
                                                  retries=0, autoreconnect=False)
            except (TimeoutError, ConnectionError) as err:
                if time.monotonic() + CONNECT_RETRY_S >= deadline:
                    raise NoHeartbeatError(f"no HEARTBEAT from {endpoint} within {timeout_s:g} s: cannot connect "
                                           f"({err.strerror or err}); is `quadarm sitl` running?") from None
                time.sleep(CONNECT_RETRY_S)
            except (OSError, ValueError) as err:  # a bad address, a port in use, a missing serial device
                raise LinkError(f"cannot open {endpoint}: {err}; check --connect (pymavlink syntax, "
                                "e.g. tcp:127.0.0.1:5760 or udpin:0.0.0.0:14550)") from None

    @staticmethod
    def _first_heartbeat(conn: Any, deadline: float, beat: bool = False) -> Message | None:
        """The first HEARTBEAT of an autopilot (not another ground station), or None by ``deadline``.

        ``beat``: send our HEARTBEAT at once and every second meanwhile. With signing, the vehicle's
        timestamp may lag ours by more than the minute a new stream may be late (a vehicle restarted
        from an old stored timestamp): our first good frame moves it forward, as MAVProxy's do."""
        next_beat = time.monotonic()
        while True:
            now = time.monotonic()
            left = deadline - now
            if left <= 0:
                return None
            if beat and now >= next_beat:
                conn.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE)
                next_beat = now + HEARTBEAT_PERIOD_S
            wait = min(left, HEARTBEAT_PERIOD_S) if beat else left
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=wait)
            if hb is not None and hb.type != MAV.MAV_TYPE_GCS and hb.autopilot != MAV.MAV_AUTOPILOT_INVALID:
                return hb

    @staticmethod
    def _no_heartbeat_text(conn: Any, endpoint: str, timeout_s: float, signing: bool) -> str:
        s = conn.mav.signing
        refused = (s.reject_count, s.badsig_count)
        if signing and any(refused):
            return (f"no HEARTBEAT from {endpoint} passed the signature check within {timeout_s:g} s "
                    f"({refused[0]} frames unsigned, {refused[1]} signed with another key or replayed): is "
                    "signing on on the vehicle with this key (`quadarm signing setup --key FILE`)?")
        return (f"no HEARTBEAT from {endpoint} within {timeout_s:g} s: is `quadarm sitl` running (or the vehicle "
                "powered and on this port)?")

    def close(self) -> None:
        """Close the connection and the tlog, if any (idempotent)."""
        if self.conn is not None:
            if getattr(self.conn, "logfile", None) is not None:
                self.conn.logfile.close()
            self.conn.close()
            self.conn = None

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- receiving -------------------------------------------------------------------
    def _send_heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE)
        self._next_heartbeat_s = time.monotonic() + HEARTBEAT_PERIOD_S

    def _record(self, msg: Message) -> None:
        mtype = msg.get_type()
        if mtype == "STATUSTEXT":
            self.statustexts.append(StatusText(int(msg.severity), str(msg.text).rstrip("\x00"), time.monotonic()))
        elif mtype == "MISSION_ITEM_REACHED":
            self.reached.append(int(msg.seq))
        elif mtype == "HEARTBEAT":
            if msg.get_srcComponent() != self.compid:
                return
            self.last_heartbeat_s = time.monotonic()
        self.last[mtype] = msg
        for listener in self.listeners:
            listener(msg)

    def recv(self, timeout_s: float) -> Message | None:
        """The next message from the vehicle within ``timeout_s`` (s), recorded; None when nothing came."""
        deadline = time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            if now >= self._next_heartbeat_s:
                self._send_heartbeat()
            left = deadline - now
            if left <= 0:
                return None
            msg = self.conn.recv_match(blocking=True, timeout=min(left, HEARTBEAT_PERIOD_S))
            if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != self.sysid:
                continue
            self._record(msg)
            return msg

    def pump(self, duration_s: float) -> None:
        """Receive and record everything for ``duration_s`` (s)."""
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            self.recv(left)

    def wait(self, match: Callable[[Message], bool], what: str, timeout_s: float | None = None) -> Message:
        """The first message for which ``match`` is true; :class:`VehicleTimeoutError` naming ``what`` if none comes."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            msg = self.recv(left)
            if msg is not None and match(msg):
                return msg
        raise VehicleTimeoutError(self._timeout_text(what, timeout))

    def _timeout_text(self, what: str, timeout_s: float) -> str:
        hint = f"; {self.hint}" if self.hint else ""
        return f"no {what} from {self.endpoint} within {timeout_s:g} s{hint}"

    def exchange(self, send: Callable[[], None], match: Callable[[Message], bool], what: str,
                 timeout_s: float | None = None, retry_s: float = RETRY_S) -> Message:
        """``send()``, then wait for a message ``match`` accepts, calling ``send()`` again every ``retry_s``
        until it comes; :class:`VehicleTimeoutError` naming ``what`` after ``timeout_s``. ``match`` may raise."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        start = time.monotonic()
        deadline = start + timeout
        send()
        next_send = start + retry_s
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise VehicleTimeoutError(self._timeout_text(what, timeout))
            if now >= next_send:
                send()
                next_send = now + retry_s
            msg = self.recv(min(deadline, next_send) - now)
            if msg is not None and match(msg):
                return msg

    def texts_since(self, mark: int, severity: int = REASON_SEVERITY) -> list[str]:
        """STATUSTEXTs received since ``mark`` (an index into :attr:`statustexts`) at ``severity`` or worse."""
        return [t.text for t in self.statustexts[mark:] if t.severity <= severity]

    def reasons_since(self, mark: int, prefix: str = "") -> list[str]:
        """The warnings since ``mark`` (starting with ``prefix``), waiting up to :data:`STATUSTEXT_GRACE_S` for
        one: a vehicle may send its reason just after the refusal (this one does, in the same tick)."""
        deadline = time.monotonic() + STATUSTEXT_GRACE_S
        while True:
            found = [t for t in self.texts_since(mark) if t.startswith(prefix)]
            left = deadline - time.monotonic()
            if found or left <= 0:
                return found
            self.recv(left)

    def _to_me(self, msg: Message) -> bool:
        """A reply meant for us (or for everyone)."""
        target = getattr(msg, "target_system", 0)
        return target in (0, GCS_SYSID)

    # -- commands ----------------------------------------------------------------------
    def command_long(self, command: int, *params: float, timeout_s: float | None = None,
                     final_timeout_s: float | None = None) -> CommandResult:
        """COMMAND_LONG ``command`` with up to 7 params; its final COMMAND_ACK (see the module docstring).

        ``timeout_s``: for the first COMMAND_ACK (resending every :data:`RETRY_S`);
        ``final_timeout_s``: for the final one after IN_PROGRESS (default ``timeout_s``).
        Raises :class:`VehicleTimeoutError`; a refusal is returned, not raised (see :meth:`command`).
        """
        if len(params) > 7:
            raise ValueError("COMMAND_LONG has 7 params")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        timeout = self.timeout_s if timeout_s is None else timeout_s
        mark = len(self.statustexts)
        confirmation = [0]
        name = command_name(command)

        def send() -> None:
            self.conn.mav.command_long_send(self.sysid, self.compid, command, confirmation[0], *p)
            confirmation[0] = min(confirmation[0] + 1, 255)

        def is_ack(m: Message) -> bool:
            return m.get_type() == "COMMAND_ACK" and m.command == command and self._to_me(m)

        ack = self.exchange(send, is_ack, f"COMMAND_ACK for {name}", timeout)
        if ack.result == MAV.MAV_RESULT_IN_PROGRESS:
            ack = self.wait(lambda m: is_ack(m) and m.result != MAV.MAV_RESULT_IN_PROGRESS,
                            f"final COMMAND_ACK for {name} (after IN_PROGRESS)",
                            timeout if final_timeout_s is None else final_timeout_s)
        reasons = () if ack.result == MAV.MAV_RESULT_ACCEPTED else self.reasons_since(mark)
        return CommandResult(command, int(ack.result), int(getattr(ack, "progress", 0)), tuple(reasons))

    def command(self, command: int, *params: float, timeout_s: float | None = None,
                final_timeout_s: float | None = None) -> CommandResult:
        """:meth:`command_long`, raising :class:`CommandFailedError` unless the result is ACCEPTED."""
        result = self.command_long(command, *params, timeout_s=timeout_s, final_timeout_s=final_timeout_s)
        if not result.ok:
            raise CommandFailedError(result)
        return result

    def arm(self, force: bool = False) -> CommandResult:
        """Arm the motors (``force``: skip the pre-arm checks, MAVLink's 21196)."""
        return self.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_MAGIC if force else 0)

    def disarm(self, force: bool = False) -> CommandResult:
        """Disarm (``force``: even in flight: the vehicle falls)."""
        return self.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_MAGIC if force else 0)

    def set_mode(self, mode: str | int) -> int:
        """Change the flight mode (ArduCopter name, any case, or number) with DO_SET_MODE; returns the number."""
        number = mode_number(mode)
        self.command(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)
        return number

    def takeoff(self, alt_m: float) -> CommandResult:
        """NAV_TAKEOFF to ``alt_m`` (m above home) in GUIDED, armed; yaw unchanged (NaN)."""
        return self.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m)

    def mission_start(self) -> CommandResult:
        """MISSION_START from the first item (switches to AUTO, as ArduCopter does)."""
        return self.command(MAV.MAV_CMD_MISSION_START, 0, 0)

    def gripper(self, grab: bool, final_timeout_s: float | None = None, instance: int = 1) -> CommandResult:
        """DO_GRIPPER grab or release; returns when the gripper confirms (the final COMMAND_ACK)."""
        return self.command(MAV.MAV_CMD_DO_GRIPPER, instance, 1 if grab else 0, final_timeout_s=final_timeout_s)

    def manip_reach(self, x_m: float, y_m: float, z_m: float, psi_deg: float = math.nan, elbow: int = 1,
                    final_timeout_s: float | None = None) -> CommandResult:
        """MANIP_REACH (MAV_CMD_USER_1): the gripper to (x, y, z) of the arm frame (FRD at the mount, m),
        approach angle ``psi_deg`` (NaN: 90, straight down), elbow ±1; returns when the arm holds the pose."""
        return self.command(mi.MANIP_REACH, x_m, y_m, z_m, psi_deg, elbow, 0, 0, final_timeout_s=final_timeout_s)

    def manip_stow(self, final_timeout_s: float | None = None) -> CommandResult:
        """MANIP_STOW (MAV_CMD_USER_2): fold the arm; returns when it is stowed."""
        return self.command(mi.MANIP_STOW, final_timeout_s=final_timeout_s)

    def request_streams(self, rate_hz: int = STREAM_RATE_HZ) -> None:
        """REQUEST_DATA_STREAM of every group at ``rate_hz`` on this link (ArduCopter streams nothing unasked)."""
        self.conn.mav.request_data_stream_send(self.sysid, self.compid, MAV.MAV_DATA_STREAM_ALL, rate_hz, 1)

    # -- signing -----------------------------------------------------------------------
    def setup_signing(self, key: bytes | None, timeout_s: float | None = None) -> str:
        """SETUP_SIGNING: put ``key`` (32 bytes) on the vehicle, or turn its signing off (None: the all-zero
        key); then this connection signs with the new key (or no more) and waits for a HEARTBEAT that
        shows the vehicle does too. Returns the vehicle's answer (its STATUSTEXT, sent with the settings
        the request went with). Raises :class:`SigningRefusedError` with the vehicle's reason (armed, not
        on SIGN_SETUP_CHAN's link) and :class:`VehicleTimeoutError`.

        The initial timestamp is the wall clock (10 µs units since 2015), never below the one this
        connection signs with already. The key goes only into this one message: it is not printed,
        and the tlog holds only what the vehicle sent.
        """
        from gcs_tools.signing import (
            KEY_BYTES,
            disable_signing,
            enable_signing,
            frame_is_signed,
            signing_timestamp_now,
        )

        new = bytes(KEY_BYTES) if key is None else bytes(key)
        if len(new) != KEY_BYTES:
            raise UsageError(f"a signing key is {KEY_BYTES} bytes")
        stamp = 0 if key is None else max(signing_timestamp_now(), self.conn.mav.signing.timestamp)

        def send() -> None:
            self.conn.mav.setup_signing_send(self.sysid, self.compid, list(new), stamp)

        def answer(m: Message) -> bool:
            text = str(getattr(m, "text", ""))
            return m.get_type() == "STATUSTEXT" and (text.startswith("Signing: setup refused")
                                                     or text.startswith("Signing: on") or text == "Signing: off")

        reply = str(self.exchange(send, answer, "STATUSTEXT answering SETUP_SIGNING", timeout_s).text)
        if "refused" in reply:
            raise SigningRefusedError(f"SETUP_SIGNING refused by {self.endpoint}: {reply}")
        if key is None:
            disable_signing(self.conn)
        else:
            enable_signing(self.conn, new)
        self.signing_key = key
        self.hint = ""
        want = "a signed HEARTBEAT (the new key)" if key is not None else "an unsigned HEARTBEAT"
        self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == self.compid
                  and (m.get_signed() if key is not None else not frame_is_signed(m)),
                  f"{want} after SETUP_SIGNING", timeout_s)
        return reply

    # -- parameters --------------------------------------------------------------------
    @staticmethod
    def _check_name(name: str) -> bytes:
        if not name or len(name) > PARAM_ID_LEN or not all("!" <= c <= "~" for c in name):
            raise UsageError(f"{name!r} cannot be a parameter name (1-{PARAM_ID_LEN} printable characters, "
                             "no spaces)")
        return name.encode("ascii")

    @staticmethod
    def _param_value(m: Message) -> ParamValue:
        return ParamValue(str(m.param_id), float(m.param_value), int(m.param_type), int(m.param_index),
                          int(m.param_count))

    @staticmethod
    def _param_match(name: str) -> Callable[[Message], bool]:
        """PARAM_VALUE of ``name``; raises :class:`UnknownParamError` on this vehicle's "Unknown parameter"."""
        unknown = f"Unknown parameter {name}"

        def match(m: Message) -> bool:
            if m.get_type() == "PARAM_VALUE":
                return str(m.param_id) == name
            if m.get_type() == "STATUSTEXT" and str(m.text).rstrip("\x00") == unknown:
                raise UnknownParamError(name, f"the vehicle says {unknown!r}")
            return False

        return match

    def param_get(self, name: str, timeout_s: float | None = None) -> ParamValue:
        """One parameter by name (PARAM_REQUEST_READ); raises :class:`UnknownParamError` or a time-out."""
        raw = self._check_name(name)
        match = self._param_match(name)
        try:
            reply = self.exchange(lambda: self.conn.mav.param_request_read_send(self.sysid, self.compid, raw, -1),
                                  match, f"PARAM_VALUE for {name}", timeout_s)
        except VehicleTimeoutError as err:
            raise VehicleTimeoutError(f"{err}: the vehicle may have no such parameter "
                                      "(`quadarm params save FILE` lists them)") from None
        return self._param_value(reply)

    def param_set(self, name: str, value: float, timeout_s: float | None = None,
                  known: ParamValue | None = None) -> tuple[ParamValue, ParamValue]:
        """Set a parameter and confirm it; returns (before, now). ``known``: its current value, when already read.

        Raises :class:`ParamRefusedError` (with the vehicle's reason) when the vehicle keeps
        another value, :class:`UnknownParamError`, or a time-out.
        """
        before = known if known is not None else self.param_get(name, timeout_s)
        raw = self._check_name(name)
        mark = len(self.statustexts)
        reply = self.exchange(lambda: self.conn.mav.param_set_send(self.sysid, self.compid, raw, float(value),
                                                                   before.param_type),
                              self._param_match(name), f"PARAM_VALUE for {name} after PARAM_SET", timeout_s)
        now = self._param_value(reply)
        if float32(now.value) != float32(float(value)):
            reasons = self.reasons_since(mark, prefix=f"{name}:")
            reason = reasons[-1].removeprefix(f"{name}:").strip() if reasons else ""
            raise ParamRefusedError(name, float(value), now.value, reason)
        return before, now

    def param_list(self, timeout_s: float | None = None) -> dict[str, ParamValue]:
        """Every parameter (PARAM_REQUEST_LIST; the ones missed are re-read by index), by name.

        ``timeout_s``: the longest time without a new parameter before giving up.
        """
        timeout = self.timeout_s if timeout_s is None else timeout_s
        got: dict[int, ParamValue] = {}
        count: int | None = None
        self.conn.mav.param_request_list_send(self.sysid, self.compid)
        last_progress = last_ask = time.monotonic()
        while count is None or len(got) < count:
            now = time.monotonic()
            if now - last_progress >= timeout:
                have = f"{len(got)} of {count}" if count is not None else "none"
                raise VehicleTimeoutError(f"parameter list from {self.endpoint} incomplete: {have} after "
                                          f"{timeout:g} s without progress")
            if now - last_ask >= PARAM_LIST_STALL_S:
                last_ask = now
                if count is None:
                    self.conn.mav.param_request_list_send(self.sysid, self.compid)
                else:
                    missing = [i for i in range(count) if i not in got][:PARAM_REREAD_BATCH]
                    for index in missing:
                        self.conn.mav.param_request_read_send(self.sysid, self.compid, b"", index)
            msg = self.recv(min(PARAM_LIST_STALL_S, timeout))
            if msg is None or msg.get_type() != "PARAM_VALUE":
                continue
            pv = self._param_value(msg)
            if pv.index == PARAM_INDEX_NONE or pv.index >= pv.count:
                continue
            count = pv.count
            if pv.index not in got:
                got[pv.index] = pv
                last_progress = last_ask = time.monotonic()
        return {pv.name: pv for pv in sorted(got.values(), key=lambda p: p.name)}

    # -- missions ----------------------------------------------------------------------
    def _mission_refusal(self, ack: Message, mark: int, what: str, default_seq: int | None) -> MissionRefusedError:
        reasons = self.reasons_since(mark)
        reason = "; ".join(reasons)
        seq = default_seq
        for text in reasons:
            found = _ITEM_REFUSAL.match(text)
            if found:
                seq = int(found.group(1))
        at = f"at item {seq}" if seq is not None else what
        why = f" ({reason})" if reason else ""
        return MissionRefusedError(f"mission refused {at}: {result_name(int(ack.type))}{why}", int(ack.type), seq,
                                   reason)

    def _is_mission_reply(self, m: Message, types: Iterable[str]) -> bool:
        return (m.get_type() in types and self._to_me(m)
                and getattr(m, "mission_type", MAV.MAV_MISSION_TYPE_MISSION) == MAV.MAV_MISSION_TYPE_MISSION)

    def mission_upload(self, items: Sequence[MissionItem], timeout_s: float | None = None) -> int:
        """Upload a mission (home first, as the vehicle stores items: degrees × 1e7); returns the item count.

        The vehicle asks for each item; it gets it as MISSION_ITEM_INT, or as a legacy
        MISSION_ITEM when it asks with MISSION_REQUEST. After :data:`RETRY_S` of silence the
        last message is sent again; with no progress for ``timeout_s`` the upload is given up
        (:class:`VehicleTimeoutError`). A MISSION_ACK with an error raises
        :class:`MissionRefusedError` naming the item and the vehicle's reason.
        """
        timeout = self.timeout_s if timeout_s is None else timeout_s
        n = len(items)
        mav = self.conn.mav
        mark = len(self.statustexts)

        def send_count() -> None:
            mav.mission_count_send(self.sysid, self.compid, n, MAV.MAV_MISSION_TYPE_MISSION)

        def send_item(seq: int, legacy: bool) -> None:
            it = items[seq]
            if legacy:
                mav.mission_item_send(self.sysid, self.compid, seq, it.frame, it.command, 0, it.autocontinue,
                                      it.param1, it.param2, it.param3, it.param4, _legacy_xy(it, it.x),
                                      _legacy_xy(it, it.y), it.z, MAV.MAV_MISSION_TYPE_MISSION)
            else:
                mav.mission_item_int_send(self.sysid, self.compid, seq, it.frame, it.command, 0, it.autocontinue,
                                          it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
                                          MAV.MAV_MISSION_TYPE_MISSION)

        resend: Callable[[], None] = send_count
        resend()
        highest = -1  # the highest seq sent
        last_progress = last_send = time.monotonic()
        while True:
            now = time.monotonic()
            if now - last_progress >= timeout:
                where = "MISSION_COUNT" if highest < 0 else f"item {highest}"
                raise VehicleTimeoutError(f"mission upload to {self.endpoint} stalled after {where}: no "
                                          f"MISSION_REQUEST or MISSION_ACK within {timeout:g} s")
            if now - last_send >= RETRY_S:
                resend()
                last_send = now
            msg = self.recv(min(RETRY_S - (now - last_send), timeout - (now - last_progress)))
            if msg is None or not self._is_mission_reply(msg, ("MISSION_REQUEST_INT", "MISSION_REQUEST",
                                                               "MISSION_ACK")):
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type == MAV.MAV_MISSION_ACCEPTED:
                    if highest == n - 1 or n == 0:
                        return n
                    continue  # an old acknowledgement (of an earlier upload or clear)
                raise self._mission_refusal(msg, mark, f"at MISSION_COUNT ({n} items)",
                                            highest if highest >= 0 else None)
            seq = int(msg.seq)
            if not 0 <= seq < n:
                continue
            legacy = msg.get_type() == "MISSION_REQUEST"

            def send_requested(seq: int = seq, legacy: bool = legacy) -> None:
                send_item(seq, legacy)

            resend = send_requested
            resend()
            last_send = time.monotonic()
            if seq > highest:
                highest = seq
                last_progress = last_send

    def mission_download(self, timeout_s: float | None = None) -> list[MissionItem]:
        """Download the mission (home first: the vehicle reports its real home as item 0); [] when it holds none."""
        mav = self.conn.mav
        mark = len(self.statustexts)

        def count_or_error(m: Message) -> bool:
            if not self._is_mission_reply(m, ("MISSION_COUNT", "MISSION_ACK")):
                return False
            if m.get_type() == "MISSION_ACK":
                if m.type == MAV.MAV_MISSION_ACCEPTED:
                    return False
                raise self._mission_refusal(m, mark, "the download", None)
            return True

        reply = self.exchange(lambda: mav.mission_request_list_send(self.sysid, self.compid,
                                                                    MAV.MAV_MISSION_TYPE_MISSION),
                              count_or_error, "MISSION_COUNT (after MISSION_REQUEST_LIST)", timeout_s)
        items: list[MissionItem] = []
        for seq in range(int(reply.count)):
            def item_or_error(m: Message, seq: int = seq) -> bool:
                if not self._is_mission_reply(m, ("MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK")):
                    return False
                if m.get_type() == "MISSION_ACK":
                    if m.type == MAV.MAV_MISSION_ACCEPTED:
                        return False
                    raise self._mission_refusal(m, mark, f"at item {seq} of the download", seq)
                return int(m.seq) == seq

            m = self.exchange(lambda seq=seq: mav.mission_request_int_send(self.sysid, self.compid, seq,
                                                                           MAV.MAV_MISSION_TYPE_MISSION),
                              item_or_error, f"MISSION_ITEM_INT {seq}", timeout_s)
            items.append(_item_from_message(m))
        if items:
            mav.mission_ack_send(self.sysid, self.compid, MAV.MAV_MISSION_ACCEPTED, MAV.MAV_MISSION_TYPE_MISSION)
        return items

    def mission_clear(self, timeout_s: float | None = None) -> None:
        """MISSION_CLEAR_ALL, confirmed by MISSION_ACK; raises :class:`MissionRefusedError` on an error."""
        mark = len(self.statustexts)
        ack = self.exchange(lambda: self.conn.mav.mission_clear_all_send(self.sysid, self.compid,
                                                                         MAV.MAV_MISSION_TYPE_MISSION),
                            lambda m: self._is_mission_reply(m, ("MISSION_ACK",)),
                            "MISSION_ACK (after MISSION_CLEAR_ALL)", timeout_s)
        if ack.type != MAV.MAV_MISSION_ACCEPTED:
            raise self._mission_refusal(ack, mark, "the clear", None)

    # -- state -------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        """The armed flag of the last HEARTBEAT."""
        hb = self.last.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> int | None:
        """custom_mode of the last HEARTBEAT."""
        hb = self.last.get("HEARTBEAT")
        return None if hb is None else int(hb.custom_mode)

    @property
    def alt_rel_m(self) -> float | None:
        """Altitude above home (m) of the last GLOBAL_POSITION_INT."""
        gp = self.last.get("GLOBAL_POSITION_INT")
        return None if gp is None else gp.relative_alt / 1000.0

    def prearm_ok(self) -> bool | None:
        """SYS_STATUS's pre-arm bit: True / False, or None when the vehicle does not report it."""
        st = self.last.get("SYS_STATUS")
        bit = MAV.MAV_SYS_STATUS_PREARM_CHECK
        if st is None or not st.onboard_control_sensors_present & bit:
            return None
        return bool(st.onboard_control_sensors_health & bit)

    def wait_armable(self, timeout_s: float) -> bool:
        """Wait (up to ``timeout_s``) until the pre-arm checks pass; False if they did not (or are not reported)."""
        deadline = time.monotonic() + timeout_s
        while True:
            ok = self.prearm_ok()
            if ok:
                return True
            left = deadline - time.monotonic()
            if left <= 0 or (ok is None and "SYS_STATUS" in self.last):
                return False
            self.recv(left)

    def load_grip_pwm(self) -> None:
        """Read GRIP_GRAB and GRIP_RELEASE (for :meth:`gripper_text`); keeps ArduPilot's defaults if absent."""
        try:
            grab = self.param_get("GRIP_GRAB", timeout_s=min(self.timeout_s, 2.0)).value
            release = self.param_get("GRIP_RELEASE", timeout_s=min(self.timeout_s, 2.0)).value
        except (UnknownParamError, VehicleTimeoutError):
            return
        self.grip_pwm = (round(grab), round(release))

    def gripper_text(self) -> str:
        """What telemetry tells of the gripper: the pulse on its servo output (SERVO_OUTPUT_RAW, commanded, not
        confirmed) as grab / release by GRIP_GRAB / GRIP_RELEASE, and the last gripper STATUSTEXT.

        MAVLink has no gripper-state message; the jaw switch and the confirmation are the
        vehicle's own (a DO_GRIPPER's final COMMAND_ACK says whether it confirmed).
        """
        servo = self.last.get("SERVO_OUTPUT_RAW")
        parts = []
        if servo is not None:
            pwm = int(getattr(servo, f"servo{GRIPPER_SERVO}_raw", 0))
            grab, release = self.grip_pwm
            if pwm == 0:
                parts.append(f"servo{GRIPPER_SERVO} off")
            else:
                near = "grab" if abs(pwm - grab) <= 50 else "release" if abs(pwm - release) <= 50 else "neutral"
                parts.append(f"servo{GRIPPER_SERVO} {pwm}us ({near})")
        texts = [t.text for t in self.statustexts if "gripper" in t.text.lower()]
        if texts:
            parts.append(repr(texts[-1]))
        return " ".join(parts) if parts else "?"

    def status(self) -> Status:
        """A snapshot of what the vehicle last reported (see :class:`Status`)."""
        hb = self.last.get("HEARTBEAT")
        gp = self.last.get("GLOBAL_POSITION_INT")
        st = self.last.get("SYS_STATUS")
        mc = self.last.get("MISSION_CURRENT")
        lat = lon = amsl = rel = None
        if gp is not None:
            rel, amsl = gp.relative_alt / 1000.0, gp.alt / 1000.0
            if gp.lat != 0 or gp.lon != 0:
                lat, lon = gp.lat / 1e7, gp.lon / 1e7
        volts = pct = None
        if st is not None:
            if st.voltage_battery != 0xFFFF:
                volts = st.voltage_battery / 1000.0
            if st.battery_remaining >= 0:
                pct = int(st.battery_remaining)
        seq = total = state = None
        if mc is not None:
            seq, total = int(mc.seq), int(mc.total)
            entry = MAV.enums["MISSION_STATE"].get(int(getattr(mc, "mission_state", 0)))
            state = entry.name.removeprefix("MISSION_STATE_") if entry is not None else None
        system = "?"
        if hb is not None:
            entry = MAV.enums["MAV_STATE"].get(int(hb.system_status))
            system = entry.name.removeprefix("MAV_STATE_") if entry is not None else str(hb.system_status)
        age = None if self.last_heartbeat_s is None else time.monotonic() - self.last_heartbeat_s
        return Status(mode_name(self.mode) if self.mode is not None else "?", self.armed, system, lat, lon, rel,
                      amsl, volts, pct, seq, total, state, self.gripper_text(), age)


def _raise_on_close(conn: Any, endpoint: str) -> None:
    """Make a closed TCP connection an error: pymavlink's own handlers print a line and return no data,
    for ever (a vehicle that stopped, or ``quadarm sitl`` with its three TCP channels taken)."""

    def closed() -> None:
        raise LinkError(f"{endpoint} closed the connection: the vehicle stopped, or every TCP channel of it is "
                        "taken (quadarm sitl serves 3 clients)")

    if hasattr(conn, "handle_eof"):
        conn.handle_eof = closed
    if hasattr(conn, "handle_disconnect"):
        conn.handle_disconnect = closed


def _legacy_xy(item: MissionItem, value: int) -> float:
    """x or y of a stored item as a legacy MISSION_ITEM carries it (degrees in global frames)."""
    if item.frame in mi.GLOBAL_FRAMES or item.frame == mi.FRAME_GLOBAL_TERRAIN_ALT:
        return value / mi.DEG_E7
    return float(value)


def _item_from_message(m: Message) -> MissionItem:
    """A downloaded MISSION_ITEM_INT (or legacy MISSION_ITEM) as a stored item."""
    if m.get_type() == "MISSION_ITEM":
        x = legacy_to_int_xy(float(m.x), int(m.frame))
        y = legacy_to_int_xy(float(m.y), int(m.frame))
        xi, yi = (0 if x is None else x), (0 if y is None else y)
    else:
        xi, yi = int(m.x), int(m.y)
    return MissionItem(int(m.seq), int(m.frame), int(m.command), float(m.param1), float(m.param2), float(m.param3),
                       float(m.param4), xi, yi, float(m.z), int(m.autocontinue))
