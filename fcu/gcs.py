"""The vehicle's ground-station services: everything MAVLink, wired to the vehicle's parts.

One :class:`~fcu.mavlink.link.GcsLink` carries every HAL byte link; its handler table is
filled here by the services that own each protocol:

- parameters (:mod:`fcu.mavlink.param_protocol`): list, read, set, C-cast floats;
- missions (:mod:`fcu.mavlink.mission_protocol`): upload, download, clear, set current;
- commands, SET_MODE and GUIDED targets (:mod:`fcu.mavlink.commands`);
- telemetry streams, REQUEST_DATA_STREAM, TIMESYNC (:mod:`fcu.mavlink.telemetry`);
- RC input (RC_CHANNELS_OVERRIDE, MANUAL_CONTROL) when the pilot modes are built;
- MAVLink2 signing (:mod:`fcu.mavlink.signing`): SETUP_SIGNING, the stored key, the rejection counters.

Three scheduler rows run it: ``gcs_receive`` first in the tick (what arrived is parsed and
handled within each link's per-tick budget, :mod:`fcu.mavlink.link`, so a mission item is
answered by the next request in the same tick),
``gcs_update`` at 50 Hz (upload time-outs, deferred acknowledgements, MISSION_ITEM_REACHED
and MISSION_CURRENT on progress) and ``gcs_send`` last (the parameter list in progress,
STATUSTEXT, then the streams that are due). The :class:`~fcu.status.VehicleStatus`
snapshot is built only on ticks where something is to be sent.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.mavlink.commands import CommandHandler
from fcu.mavlink.link import GcsLink
from fcu.mavlink.mission_protocol import MissionProtocol
from fcu.mavlink.param_protocol import ParamProtocol
from fcu.mavlink.signing import SigningParams, SigningService
from fcu.mavlink.telemetry import StreamScheduler, Timesync, send_statustext
from fcu.mission import items as mi
from fcu.mission.items import MissionItem
from fcu.mission.runner import MissionState
from fcu.status import VehicleStatus
from fcu.supervisor import Phase

if TYPE_CHECKING:
    from fcu.copter import Copter

MAV = mavlink
S = MAV  # MAV_SYS_STATUS_SENSOR bits
SENSORS_PRESENT = (S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL | S.MAV_SYS_STATUS_SENSOR_3D_MAG
                   | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | S.MAV_SYS_STATUS_SENSOR_GPS
                   | S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                   | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                   | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                   | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_SENSOR_BATTERY)
SENSOR_STALE_US = 500_000  # a sensor silent for this long is reported unhealthy
LANDED = {"ground": MAV.MAV_LANDED_STATE_ON_GROUND, "air": MAV.MAV_LANDED_STATE_IN_AIR,
          "takeoff": MAV.MAV_LANDED_STATE_TAKEOFF, "landing": MAV.MAV_LANDED_STATE_LANDING}


class GcsServices:
    """Every MAVLink service of the vehicle."""

    def __init__(self, vehicle: Copter, mav_params, stream_rates, sign_params: SigningParams | None = None) -> None:
        self.v = vehicle
        hal = vehicle.hal
        self.mav_params = mav_params
        self.link = GcsLink(hal.link_channels(), hal.link_read, hal.link_write, hal.now_us,
                            sysid=mav_params.sysid_thismav,
                            on_error=lambda text: vehicle.send_statustext(text, MAV.MAV_SEVERITY_ERROR),
                            connected=hal.link_connected)
        self._live = self.link.live_channels()  # channels someone may be on, refreshed at 50 Hz
        self._force_streams = False
        text = self._statustext
        self.params = ParamProtocol(vehicle.params, hal.now_us, text,
                                    lambda ch: float(stream_rates[ch].params) if ch < len(stream_rates) else 0.0)
        self.streams = StreamScheduler(hal.now_us, stream_rates)
        self.missions = MissionProtocol(vehicle.mission, hal.now_us, text, self._home_item, self._mission_changed,
                                        self._set_current)
        self.commands = CommandHandler(vehicle, self.link, hal.now_us, text, self.streams)
        self.timesync = Timesync(hal.now_us)
        # MAVLink2 signing: SETUP_SIGNING and the key store; the caller loads the stored key (Copter)
        self.signing = SigningService(self.link, hal, hal.now_us, text, lambda: vehicle.armed,
                                      sign_params if sign_params is not None else SigningParams(),
                                      lambda: (hal.now_us() - vehicle.boot_us) // 1000)
        for service in (self.params, self.streams, self.missions, self.commands, self.timesync, self.signing):
            service.register(self.link)
        if vehicle.rc_receiver is not None:
            vehicle.rc_receiver.register(self.link)
        self.link.register("HEARTBEAT", self._on_heartbeat)
        self.gcs_heartbeat_us: int | None = None  # last HEARTBEAT from SYSID_MYGCS (for a GCS failsafe)
        self._status: VehicleStatus | None = None
        self._status_us = -1
        self._last_mission_seq = -1
        self._last_mission_state = -1
        vehicle.params.subscribe(self._on_param)

    # ---------------------------------------------------------------- scheduler rows
    def receive(self) -> None:
        """gcs_receive: parse and handle what arrived on the live links, within each link's per-tick budget
        (connected or heard from; the list is refreshed at 50 Hz, so a new peer is served within 20 ms)."""
        self.link.service(self._live)

    def send(self) -> None:
        """gcs_send (400 Hz): the parameter list in progress, STATUSTEXT, and the streams that are due."""
        if self.params.streaming:
            self.params.update()
        if self.v.statustext.pending:
            send_statustext(self.v.statustext, self.link)
        if self.streams.due() or self._force_streams:
            self._force_streams = False
            live = self._live
            if live:
                self.streams.update(self.status(), live)

    def update(self) -> None:
        """gcs_update (50 Hz): who listens, upload time-outs, deferred acknowledgements, mission progress."""
        live = self.link.live_channels()
        if live != self._live:
            self._live = live
            self._force_streams = True  # a new listener gets its streams at once
        if self.missions.uploading:
            self.missions.update()
        if self.commands.deferred:
            self.commands.update()
        self.signing.update()
        runner = self.v.auto.runner
        reached = runner.take_reached()
        for seq in reached:
            self.link.send_all(MAV.MAVLink_mission_item_reached_message(seq))
        state = runner.mission_state
        seq = runner.current_seq
        if reached or seq != self._last_mission_seq or state != self._last_mission_state:
            self._last_mission_seq, self._last_mission_state = seq, state
            self.streams.request_once(MAV.MAVLINK_MSG_ID_MISSION_CURRENT)

    # ---------------------------------------------------------------- callbacks
    def _statustext(self, severity: int, text: str) -> None:
        self.v.send_statustext(text, severity)

    def _on_heartbeat(self, ch, msg) -> None:
        # Only SYSID_MYGCS's heartbeat keeps the GCS failsafe away, as in ArduCopter: a second ground
        # station (or MAVSDK's 245, unless SYSID_MYGCS says so) does not hide the loss of the first.
        # With signing on only a signed one gets here (the link keeps unsigned HEARTBEATs from every
        # handler): anyone can forge an unsigned heartbeat, and it must not hide the loss of the GCS.
        if msg.get_srcSystem() == self.mav_params.sysid_mygcs:
            self.gcs_heartbeat_us = self.v.hal.now_us()

    def _on_param(self, name: str, value: float) -> None:
        if name == "SYSID_THISMAV":
            self.link.set_sysid(round(value))
        self.streams.param_changed(name, value)

    def _home_item(self) -> MissionItem | None:
        home = self.v.home_geo()
        if home is None:
            return None
        return MissionItem(0, mi.FRAME_GLOBAL, mi.NAV_WAYPOINT, x=round(home.lat_deg * mi.DEG_E7),
                           y=round(home.lon_deg * mi.DEG_E7), z=home.alt_amsl_m)

    def _mission_changed(self) -> None:
        self.v.auto.runner.mission_changed()

    def _set_current(self, seq: int) -> bool:
        return self.v.auto.runner.set_current(seq)

    # ---------------------------------------------------------------- queries
    @property
    def handler_errors(self) -> int:
        """MAVLink handlers that raised since boot, every channel (the link catches, counts and reports each
        as STATUSTEXT; ``link.channels[k].stats.last_error`` says which message and what it raised)."""
        return sum(ch.stats.handler_errors for ch in self.link.channels)

    def mission_nav_items(self) -> int:
        """Navigation items of the stored mission (after home)."""
        return sum(1 for it in self.v.mission.items[1:] if it.is_nav)

    def manual_attitude(self, sp, dt: float):
        return self.v.manual_attitude(sp, dt)

    def status(self) -> VehicleStatus:
        """The snapshot the streams send, built at most once per tick."""
        v = self.v
        now = v.hal.now_us()
        if self._status is not None and self._status_us == now:
            return self._status
        est = v.est
        phase = v.phase
        flying = v.flying
        mode = v.modes.current
        if not flying:
            landed = LANDED["ground"]
        elif getattr(mode, "taking_off", False):
            landed = LANDED["takeoff"]
        elif v.modes.is_landing:
            landed = LANDED["landing"]
        else:
            landed = LANDED["air"]
        if phase == Phase.BLIND:
            system = MAV.MAV_STATE_CRITICAL
        elif v.armed:
            system = MAV.MAV_STATE_ACTIVE
        else:
            system = MAV.MAV_STATE_STANDBY
        ekf = v.estimator.health()  # computed once: the pre-arm checks and EKF_STATUS_REPORT both read it
        ok, reason = v.prearm_check(ekf)
        manip = v.payload.manip_out
        runner = v.auto.runner
        mission_state = int(runner.mission_state)
        servos = tuple(sorted(v.hal_servo_outputs().items()))  # every non-motor output, DO_SET_SERVO's included
        health = self._sensor_health(now)
        self._status = VehicleStatus(
            t_us=now, mode=mode.number, armed=v.armed, flying=flying, landed_state=landed, system_status=system,
            valid=est.valid, pos_ned_m=est.pos_ned_m, vel_ned_m_s=est.vel_ned_m_s, att_q=est.att_q,
            rate_frd_rad_s=est.rate_frd_rad_s, origin=v.origin(), home_ned_m=v.home_ned_m,
            home_yaw_rad=v.home_yaw_rad, gnss=v.ahrs.gnss, battery=v.battery, ekf=ekf,
            throttle_frac=sum(v.motors.throttle) / 4.0, motor_pwm_us=v.motors.pwm, servo_pwm_us=servos,
            prearm_ok=ok, prearm_reason=reason, mission_seq=runner.current_seq,
            mission_total=runner.total if mission_state != int(MissionState.NO_MISSION) else 0,
            mission_state=mission_state, gripper_state=int(v.payload.gripper.state),
            manip_mode=-1 if manip is None else int(manip.status.mode),
            manip_stowed=v.payload.manip_stowed, payload_kg=v.payload.mass_kg,
            sensors_present=SENSORS_PRESENT, sensors_enabled=SENSORS_PRESENT, sensors_health=health,
            boot_us=v.boot_us, truth=v.hal.truth_state(), vibration_m_s2=v.ahrs.vibration.levels,
            clipping=v.ahrs.vibration.clipping)
        self._status_us = now
        return self._status

    def _sensor_health(self, now: int) -> int:
        v = self.v
        h = SENSORS_PRESENT
        est = v.est
        if not est.valid or now - est.t_us > SENSOR_STALE_US:
            h &= ~(S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL)
        g = v.ahrs.gnss
        if g is None or g.fix_type < 3 or now - g.t_us > SENSOR_STALE_US + 500_000:
            h &= ~S.MAV_SYS_STATUS_SENSOR_GPS
        if v.battery is None:
            h &= ~S.MAV_SYS_STATUS_SENSOR_BATTERY
        # GEOFENCE healthy unless the fence is breached, as ArduPilot (MAVProxy's fence module reads a
        # missing bit as a breach).
        return h if v.failsafe.fence_breached else h | S.MAV_SYS_STATUS_GEOFENCE


__all__ = ["GcsServices"]
