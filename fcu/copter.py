"""The vehicle application: parameters, the scheduler table, and the commands a GCS gives.

Read :data:`Copter.TASKS` first: it is the main loop, top to bottom, in data-flow
order (sensors → estimator → mode → position → attitude → rate → motors), then the
slower housekeeping. Everything reaches the world through the HAL passed in.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

from fcu.arm.gripper import GripFeedback, Gripper, GripperParams, GripResult, GripState
from fcu.arm.servo_manager import (
    ArmCommand,
    ArmCommandKind,
    ArmInputs,
    ArmOutput,
    ArmParams,
    ArmResult,
    ArmServoManager,
    prearm_check,
)
from fcu.control.attitude import AttitudeParams
from fcu.control.controller import FlightController, PidCascade
from fcu.control.mixer import (
    GROUND_IDLE,
    SHUT_DOWN,
    SPOOLING_DOWN,
    SPOOLING_UP,
    THROTTLE_UNLIMITED,
    MotorParams,
    mix,
    spool_step,
)
from fcu.control.position import GRAVITY_M_S2, PosControlParams
from fcu.control.rate import RateParams
from fcu.estimation.eskf import EkfParams, Eskf
from fcu.estimation.interface import Estimator, EstimatorHealth, SensorInputs
from fcu.estimation.truth import TruthEstimator
from fcu.geometry import quat_rotate, quat_rotate_inv, quat_to_euler
from fcu.hal import SERVO_ARM_J1, SERVO_GRIPPER, Hal
from fcu.log import FlightLog
from fcu.messages import (
    NO_SATURATION,
    ActuatorSetpoint,
    AttitudeSetpoint,
    BaroSample,
    BatterySample,
    GnssSample,
    JointSample,
    MagSample,
    MixerSaturation,
    RateSetpoint,
    TrajectorySetpoint,
    VehicleState,
)
from fcu.modes import GuidedMode, LandMode, LandParams, hold_setpoint
from fcu.params import ParamError, ParamRegistry, param
from fcu.scheduler import Scheduler, Task
from fcu.trajectory import Limits, Trajectory, Waypoint, WpnavParams

MAIN_RATE_HZ = 400
# The position loop runs at 100 Hz, as PX4's does (it follows EKF2's 100 Hz filter); the
# attitude and rate loops at the main rate.
POS_RATE_HZ = 100
ARM_RATE_HZ = 100  # arm servo manager (smart-servo bus rate)
ARM_FEEDBACK_TIMEOUT_US = 1_000_000
STATUSTEXT_QUEUE = 100  # messages kept for the GCS; older ones are dropped, as a full radio queue would
ESTIMATE_STALE_US = 100_000  # an estimate older than this is not flown on
GRIP_OPEN_GAP_M = 0.10  # jaw opening above which the jaws count as open (jaw-switch feedback)
_MAIN_PERIOD_S = 1.0 / MAIN_RATE_HZ
EKF_TYPE_ESKF = 3
EKF_TYPE_TRUTH = 10


@dataclass
class SystemParams:
    """Top-level parameters."""

    ekf_type: int = param("AHRS_EKF_TYPE", EKF_TYPE_ESKF, "", 3, 10,
                          "State estimator flown on: 3 = the 15-state error-state EKF, 10 = simulator truth "
                          "(SITL only, as ArduPilot's SITL).", integer=True,
                          values=((EKF_TYPE_ESKF, "ESKF"), (EKF_TYPE_TRUTH, "SITL truth")))
    disarm_delay: float = param("DISARM_DELAY", 10, "s", 0, 127,
                                "Disarm after this long armed on the ground without taking off (0 = never).")
    land_trigger_s: float = param("LAND_DET_TIME", 1.0, "s", 0.2, 5.0,
                                  "How long the landed conditions must hold before landing is declared.")
    fs_ekf_thrust: float = param("FS_EKF_THRUST", 0.9, "", 0.5, 1.0,
                                 "Collective thrust, as a fraction of hover thrust, while the estimate is lost in "
                                 "flight (blind descent).")
    fs_ekf_time: float = param("FS_EKF_TIME", 20.0, "s", 5.0, 120.0,
                               "Longest blind descent; the motors stop after it (the vehicle is down or lost).")


class CommandError(ValueError):
    """A command was refused; the message says why (sent to the GCS as STATUSTEXT / result)."""


class Copter:
    """The FCU. Construct with a HAL, then call :meth:`tick` at 400 Hz of the HAL clock."""

    def __init__(self, hal: Hal, load_params: bool = True, defaults: Mapping[str, float] | None = None) -> None:
        """``defaults`` override built-in defaults for this airframe (a defaults file); values
        persisted in the HAL's storage still win over them."""
        self.hal = hal
        self.params = ParamRegistry()
        reg = self.params
        self.sys = reg.add_group(SystemParams(), "System")
        self.psc = reg.add_group(PosControlParams(), "Position controller (PSC)")
        self.atc = reg.add_group(AttitudeParams(), "Attitude controller (ATC)")
        self.rat = reg.add_group(RateParams(), "Rate controller (ATC_RAT) and inertia")
        self.mot = reg.add_group(MotorParams(), "Motors and mixer (MOT)")
        self.wpnav = reg.add_group(WpnavParams(), "Waypoint navigation (WPNAV)")
        self.land_params = reg.add_group(LandParams(), "Landing (LAND)")
        self.ekf_params = reg.add_group(EkfParams(), "State estimator (EK3)")
        self.arm_params = reg.add_group(ArmParams(), "Robotic arm (ARM)")
        self.grip_params = reg.add_group(GripperParams(), "Gripper (GRIP)")
        self.param_problems = []
        for name, value in (defaults or {}).items():
            try:
                reg.set(name, float(value))
            except ParamError as err:
                self.param_problems.append(f"defaults: {err}")
        if load_params:
            self.param_problems += reg.load(hal)
        self._params_dirty = False
        self._estimator_change_pending = False
        reg.subscribe(self._on_param_set)

        self.controller: FlightController = PidCascade(self.psc, self.atc, self.rat)
        self.estimator: Estimator = self._make_estimator()
        self.log = FlightLog()
        self._declare_log()
        self.statustext: deque[tuple[int, str]] = deque(maxlen=STATUSTEXT_QUEUE)

        self.guided = GuidedMode()
        self.land_mode = LandMode(self.land_params)
        self.modes = {m.number: m for m in (self.guided, self.land_mode)}
        self.mode = self.guided

        self.armed = False
        self.flying = False
        self.spool_state = SHUT_DOWN
        self.spool_desired = SHUT_DOWN
        self._spool_ramp = 0.0
        self._armed_us = 0
        self._landed_since_us: int | None = None
        self._takeoff_pending: float | None = None
        self.land_maybe = False
        self._est_failsafe = False
        self._est_failsafe_us = 0
        self._taking_off = False
        self.arm_ff_enabled = True  # the benchmark compares with and without the coupling feed-forward

        z3 = (0.0, 0.0, 0.0)
        self.est = VehicleState(0, z3, z3, z3, (1.0, 0.0, 0.0, 0.0), z3, valid=False)
        self.ref = hold_setpoint(0, z3, 0.0)
        self.att_sp = AttitudeSetpoint(0, (1.0, 0.0, 0.0, 0.0), 0.0, z3)
        self.rate_sp = RateSetpoint(0, z3, 0.0)
        self.act_sp = ActuatorSetpoint(0, 0.0, z3)
        self.saturation: MixerSaturation = NO_SATURATION
        self.motor_pwm: tuple[int, ...] = (self.mot.pwm_min,) * 4
        self.motor_throttle: tuple[float, ...] = (0.0,) * 4
        self._imu = None
        self._gnss: GnssSample | None = None
        self._baro: BaroSample | None = None
        self._mag: MagSample | None = None
        self.battery: BatterySample | None = None
        self.nonfinite_inputs = 0
        self._tick_us: int | None = None
        self._pos_us: int | None = None
        self._pos_period_us = 1_000_000 // POS_RATE_HZ
        self.dt = _MAIN_PERIOD_S

        # Arm and gripper: the manager starts once the first servo feedback arrives.
        self.arm_mgr: ArmServoManager | None = None
        self.arm_out: ArmOutput | None = None
        self.joints: JointSample | None = None
        self._arm_cmd: ArmCommand | None = None
        self.arm_replies: list[tuple[ArmCommand, ArmResult]] = []
        self.gripper = Gripper(self.grip_params, 0)
        self.payload_kg = 0.0
        self.torque_ff_frd_nm = (0.0, 0.0, 0.0)

        self.TASKS = [
            # name, function, rate Hz, budget µs — the main loop, in data-flow order
            Task("read_sensors", self._task_read_sensors, 400, 30),
            Task("estimate", self._task_estimate, 400, 60),
            Task("flight_mode", self._task_flight_mode, POS_RATE_HZ, 20, phase=0),
            Task("position_ctrl", self._task_position, POS_RATE_HZ, 40, phase=0),
            Task("attitude_ctrl", self._task_attitude, 400, 30),
            Task("rate_ctrl", self._task_rate, 400, 30),
            Task("motors_output", self._task_motors, 400, 30),
            Task("arm_servo", self._task_arm, ARM_RATE_HZ, 120, phase=1),
            Task("gripper", self._task_gripper, 50, 20),
            # housekeeping
            Task("land_detector", self._task_land_detector, 50, 20),
            Task("battery", self._task_battery, 10, 20),
            Task("logger", self._task_logger, 50, 40),
            Task("param_save", self._task_param_save, 1, 2000),
        ]
        self.scheduler = Scheduler(MAIN_RATE_HZ, self.TASKS, hal.cpu_time_ns, self._on_task_error)

    # ---------------------------------------------------------------- set-up helpers
    def _make_estimator(self) -> Estimator:
        if self.sys.ekf_type == EKF_TYPE_TRUTH:
            return TruthEstimator()
        return Eskf(self.ekf_params)

    def _on_param_set(self, name: str, value: float) -> None:
        self._params_dirty = True
        if name == "AHRS_EKF_TYPE":
            wanted = "truth" if value == EKF_TYPE_TRUTH else "eskf"
            if self.estimator.name != wanted:
                if self.armed:  # never swap the state source under a flying vehicle
                    self.send_statustext("AHRS_EKF_TYPE takes effect when disarmed")
                    self._estimator_change_pending = True
                else:
                    self.estimator = self._make_estimator()

    def _on_task_error(self, task: str, err: Exception) -> None:
        self.send_statustext(f"internal error in {task}: {type(err).__name__}")

    def send_statustext(self, text: str) -> None:
        """Queue a message for the GCS (STATUSTEXT once the MAVLink link exists)."""
        self.statustext.append((self.hal.now_us(), text[:50]))

    def _declare_log(self) -> None:
        self.log.declare("PSC", ("ref_n", "ref_e", "ref_d", "pos_n", "pos_e", "pos_d",
                                 "rvel_n", "rvel_e", "rvel_d", "vel_n", "vel_e", "vel_d"))
        self.log.declare("ATT", ("roll", "pitch", "yaw", "des_roll", "des_pitch", "des_yaw", "thrust_n"))
        self.log.declare("RATE", ("p", "q", "r", "des_p", "des_q", "des_r"))
        self.log.declare("MOT", ("m1", "m2", "m3", "m4", "sat"))
        self.log.declare("BAT", ("volt", "curr", "mah"))
        self.log.declare("MODE", ("mode", "armed", "flying"))
        self.log.declare("ARM", ("mode", "q1", "q2", "q3", "q4", "ref1", "ref2", "ref3", "ref4", "payload_kg",
                                 "grip_state"))

    # ---------------------------------------------------------------- the loop
    def tick(self) -> None:
        """One main-loop iteration (call at 400 Hz of the HAL clock)."""
        self.scheduler.tick()

    def _task_read_sensors(self) -> None:
        hal = self.hal
        now = hal.now_us()
        # One loop interval per tick, from the clock, clamped to [0.5, 2] periods; the
        # 400 Hz tasks below all use it.
        last, self._tick_us = self._tick_us, now
        dt = (now - last) * 1e-6 if last is not None else _MAIN_PERIOD_S
        self.dt = _MAIN_PERIOD_S * 0.5 if dt < _MAIN_PERIOD_S * 0.5 else min(dt, 2.0 * _MAIN_PERIOD_S)
        self._imu = hal.read_imu()
        g = hal.read_gnss()
        if g is not None:
            self._gnss = g
        b = hal.read_baro()
        if b is not None:
            self._baro = b
        m = hal.read_mag()
        if m is not None:
            self._mag = m

    def _task_estimate(self) -> None:
        now = self.hal.now_us()
        inputs = SensorInputs(now, self._imu, self._gnss, self._baro, self._mag, self.hal.truth_state())
        self._gnss = self._baro = self._mag = None
        est = self.estimator.update(inputs)
        # Every number of the state must be finite (a sum is, only when all its terms are).
        if not math.isfinite(sum(est.pos_ned_m) + sum(est.vel_ned_m_s) + sum(est.accel_ned_m_s2) + sum(est.att_q)
                             + sum(est.rate_frd_rad_s)):
            self.nonfinite_inputs += 1
        else:
            self.est = est
        # Usable: valid (aligned) and fresh. The estimate's time stops with its IMU, so a
        # dead IMU shows as a stale estimate; health() itself is too dear for every tick.
        usable = self.est.valid and now - self.est.t_us <= ESTIMATE_STALE_US
        if self.flying and not usable:
            self._estimator_failsafe(now)
        elif usable and self._est_failsafe:
            self._est_failsafe = False
            self.send_statustext("EKF failsafe cleared")
            self.controller.reset()

    def _estimator_failsafe(self, now: int) -> None:
        """The state estimate is lost in flight (no attitude, or stale): descend blind.

        With no attitude the loops cannot run; the motors then give a slightly sub-hover
        collective (FS_EKF_THRUST of the hover thrust) with no torque, so that the vehicle
        comes down instead of flying on its last command, and stop after FS_EKF_TIME. A
        usable estimate ends it (the mode stays LAND). The full failsafe set (GCS, battery,
        EKF variance, geofence) is a later issue.
        """
        if not self._est_failsafe:
            self._est_failsafe = True
            self._est_failsafe_us = now
            self.send_statustext("EKF failsafe: estimate lost, descending")
            if self.mode is not self.land_mode:
                self.mode = self.land_mode
                self.land_mode.enter(now, self.est, self._yaw())
                self._log_mode()
        elif now - self._est_failsafe_us > self.sys.fs_ekf_time * 1e6:
            self.disarm(reason="EKF failsafe: blind descent ended", force=True)

    def _task_flight_mode(self) -> None:
        now = self.hal.now_us()
        if self._takeoff_pending is not None and self.spool_state == THROTTLE_UNLIMITED:
            self._start_takeoff(now, self._takeoff_pending)
            self._takeoff_pending = None
        if self.flying:
            traj = self.guided.trajectory
            if (self.mode is self.guided and traj is not None and now < traj.t0_us + self._pos_period_us
                    and not self._arm_is_stowed()):
                # Interlock: a new leg waits, holding, until the arm has folded (it must be
                # stowed above ARM_SPD_MAX, and moving off is no longer a hover).
                traj.t0_us = now + self._pos_period_us
            self.ref = self.mode.update(now, self.est)
        else:
            self.ref = hold_setpoint(now, self.est.pos_ned_m, self._yaw())

    def _control_active(self) -> bool:
        return (self.armed and self.spool_state in (SPOOLING_UP, THROTTLE_UNLIMITED) and self.est.valid
                and not self._est_failsafe)

    def _task_position(self) -> None:
        now = self.hal.now_us()
        last, self._pos_us = self._pos_us, now
        period = 1.0 / POS_RATE_HZ
        dt = period if last is None else min(max((now - last) * 1e-6, 0.5 * period), 2.0 * period)
        if self._control_active():
            self.att_sp = self.controller.position(self.ref, self.est, dt)

    def _task_attitude(self) -> None:
        if self._control_active():
            self.rate_sp = self.controller.attitude(self.att_sp, self.est, self.dt)

    def _task_rate(self) -> None:
        if self._control_active() and not self._est_failsafe:
            out = self.controller.rate(self.rate_sp, self.est, self.dt, self.torque_ff_frd_nm)
            if math.isfinite(out.thrust_n + sum(out.torque_frd_nm)):
                self.act_sp = out
            else:  # hold the last good demand; the mixer never sees a non-finite number
                self.nonfinite_inputs += 1
        elif self._est_failsafe and self.armed:
            weight = (self.psc.mass + self.payload_kg) * GRAVITY_M_S2
            self.act_sp = ActuatorSetpoint(self.hal.now_us(), self.sys.fs_ekf_thrust * weight, (0.0, 0.0, 0.0))

    def _task_motors(self) -> None:
        dt = self.dt
        mot = self.mot
        state = self.spool_state
        if state != self.spool_desired or state in (SPOOLING_UP, SPOOLING_DOWN):
            state, self._spool_ramp = spool_step(state, self.spool_desired, self._spool_ramp, dt, mot.spool_time)
            self.spool_state = state
        if state == SHUT_DOWN:
            throttles = (0.0,) * 4
            sat = NO_SATURATION
        elif state == GROUND_IDLE:
            throttles = (mot.spin_arm,) * 4
            sat = NO_SATURATION
            self.controller.reset()
        else:
            res = mix(mot, self.act_sp.thrust_n, self.act_sp.torque_frd_nm, not self.land_maybe)
            if self.land_maybe:  # touching down: no integrator may wind up against the ground
                self.controller.relax_attitude()
            sat = res.saturation
            if state == THROTTLE_UNLIMITED:
                throttles = res.throttle
            else:  # spooling: blend from ground idle to the controller's demand
                r = self._spool_ramp
                throttles = tuple(mot.spin_arm + r * (max(u, mot.spin_min) - mot.spin_arm) for u in res.throttle)
                if not self.flying:
                    self.controller.reset()
        self.saturation = sat
        self.controller.set_saturation(sat)
        self.motor_throttle = throttles
        lo, span = mot.pwm_min, mot.pwm_max - mot.pwm_min
        u0, u1, u2, u3 = throttles
        pwm = (round(lo + span * min(max(u0, 0.0), 1.0)), round(lo + span * min(max(u1, 0.0), 1.0)),
               round(lo + span * min(max(u2, 0.0), 1.0)), round(lo + span * min(max(u3, 0.0), 1.0)))
        self.motor_pwm = pwm
        self.hal.write_motors(pwm)

    def _arm_inputs(self, now: int, j: JointSample) -> ArmInputs:
        e = self.est
        # Apparent gravity in the arm frame A (FRD-aligned): g − a of the vehicle, rotated into the body.
        a = e.accel_ned_m_s2
        g_body = quat_rotate_inv(e.att_q, (-a[0], -a[1], GRAVITY_M_S2 - a[2]))
        speed = math.hypot(e.vel_ned_m_s[0], e.vel_ned_m_s[1])
        hovering = self.flying and self.mode is self.guided and self.guided.done(now) and speed < 0.5
        taking_off = self._takeoff_pending is not None or (
            self.flying and self.mode is self.guided and self._taking_off and not self.guided.done(now))
        return ArmInputs(now, j.q_rad, j.qd_rad_s, self.payload_kg, g_body, hovering, taking_off,
                         self.mode is self.land_mode, speed)

    def _task_arm(self) -> None:
        """Arm-servo manager: joint control, interlocks, and the coupling feed-forward."""
        now = self.hal.now_us()
        j = self.hal.read_joints()
        if j is not None:
            if all(math.isfinite(v) for v in (*j.q_rad, *j.qd_rad_s)):
                self.joints = j
            else:
                self.nonfinite_inputs += 1
        if not self.arm_params.enable:
            self.torque_ff_frd_nm = (0.0, 0.0, 0.0)
            self.controller.set_external_force((0.0, 0.0, 0.0))
            self.arm_out = None
            return
        j = self.joints
        if j is None or now - j.t_us > ARM_FEEDBACK_TIMEOUT_US:
            self.torque_ff_frd_nm = (0.0, 0.0, 0.0)
            self.controller.set_external_force((0.0, 0.0, 0.0))
            if self.arm_out is not None:
                self.send_statustext("Arm: servo feedback lost")
            self.arm_out = None  # nothing is known of the arm: arming and take-off are refused
            return
        if self.arm_mgr is None:
            self.arm_mgr = ArmServoManager(self.arm_params, now, j.q_rad)
        cmd, self._arm_cmd = self._arm_cmd, None
        inputs = self._arm_inputs(now, j)
        out = self.arm_mgr.update(inputs, cmd)
        self.arm_out = out
        if out.reply is not None and cmd is not None:
            self.arm_replies.append((cmd, out.reply.result))
            if out.reply.reason:
                self.send_statustext(f"Arm: {out.reply.reason}")
        self.arm_replies.extend(out.completed)
        st = out.status
        # The vehicle must cancel the moment the arm puts on it (gravity and reaction).
        m = st.moment_frd_nm
        if self.arm_ff_enabled:
            self.torque_ff_frd_nm = (-m[0], -m[1], -m[2])
            # Reaction force beyond the arm's and package's weight (already in the mass the
            # thrust loop uses), rotated into NED, for the thrust vector.
            f, g, ma = st.force_frd_n, inputs.g_arm_m_s2, st.mass_kg
            dyn_frd = (f[0] - ma * g[0], f[1] - ma * g[1], f[2] - ma * g[2])
            self.controller.set_external_force(quat_rotate(self.est.att_q, dyn_frd))
        else:
            self.torque_ff_frd_nm = (0.0, 0.0, 0.0)
            self.controller.set_external_force((0.0, 0.0, 0.0))
        pwm = out.servo.pwm_us
        self.hal.write_servos({SERVO_ARM_J1: pwm[0], SERVO_ARM_J1 + 1: pwm[1], SERVO_ARM_J1 + 2: pwm[2],
                               SERVO_ARM_J1 + 3: pwm[3]})

    def _task_gripper(self) -> None:
        if not self.grip_params.enable and self.payload_kg == 0.0 and self.gripper.state == GripState.IDLE:
            return  # no gripper fitted: nothing to drive (its output stays at the boot value)
        now = self.hal.now_us()
        j = self.joints
        fb = None
        if j is not None and self.grip_params.fb_type == 1:
            fb = GripFeedback(holding=j.jaw_holding, open=j.jaw_gap_m > GRIP_OPEN_GAP_M)
        st = self.gripper.update(now, fb)
        held = self.arm_params.pkg_mass if st.holding else 0.0
        if held != self.payload_kg:
            # Mass change at grasp and release goes straight into the thrust loop.
            self.payload_kg = held
            self.controller.set_payload_mass(held)
        self.hal.write_servos({SERVO_GRIPPER: st.pwm_us})

    def _task_land_detector(self) -> None:
        """Landed when thrust is at its lower limit (or below a quarter of hover) and the vehicle is still."""
        now = self.hal.now_us()
        if not self.armed:
            self._landed_since_us = None
            return
        if not self.flying:
            delay = self.sys.disarm_delay
            if (delay > 0 and self._takeoff_pending is None
                    and now - self._armed_us > delay * 1e6 and self.spool_desired == GROUND_IDLE):
                self.disarm(reason="auto-disarm: armed on the ground without take-off")
            return
        weight = self.psc.mass * GRAVITY_M_S2
        low_thrust = self.saturation.thrust_neg or self.act_sp.thrust_n < 0.25 * weight
        still = all(abs(v) < 0.3 for v in self.est.vel_ned_m_s)
        descending_mode = self.mode is self.land_mode
        # "Maybe landed" (ArduCopter's land_complete_maybe): low thrust while descending in
        # LAND; the mixer then keeps thrust over attitude and the loops stop integrating.
        self.land_maybe = low_thrust and descending_mode
        if low_thrust and still and descending_mode:
            if self._landed_since_us is None:
                self._landed_since_us = now
            elif now - self._landed_since_us >= self.sys.land_trigger_s * 1e6:
                self.flying = False
                self.send_statustext("Landed")
                self.disarm(reason="landed")
        else:
            self._landed_since_us = None

    def _task_battery(self) -> None:
        b = self.hal.read_battery()
        if b is not None:
            self.battery = b

    def _task_logger(self) -> None:
        now = self.hal.now_us()
        r, e = self.ref, self.est
        self.log.write("PSC", (now, *r.pos_ned_m, *e.pos_ned_m, *r.vel_ned_m_s, *e.vel_ned_m_s))
        roll, pitch, yaw = quat_to_euler(e.att_q)
        droll, dpitch, dyaw = quat_to_euler(self.att_sp.q_d)
        self.log.write("ATT", (now, roll, pitch, yaw, droll, dpitch, dyaw, self.act_sp.thrust_n))
        self.log.write("RATE", (now, *e.rate_frd_rad_s, *self.rate_sp.rate_frd_rad_s))
        s = self.saturation
        sat_bits = (s.roll_pos | s.roll_neg) | (s.pitch_pos | s.pitch_neg) << 1 | (s.yaw_pos | s.yaw_neg) << 2 \
            | (s.thrust_pos | s.thrust_neg) << 3
        self.log.write("MOT", (now, *self.motor_pwm, sat_bits))
        if self.battery is not None:
            b = self.battery
            self.log.write("BAT", (now, b.voltage_v, b.current_a, b.consumed_mah))
        if self.arm_out is not None:
            st = self.arm_out.status
            self.log.write("ARM", (now, int(st.mode), *st.q_rad, *st.q_ref_rad, self.payload_kg,
                                   int(self.gripper.state)))

    def _task_param_save(self) -> None:
        if self._params_dirty:
            self._params_dirty = False
            self.params.save(self.hal)

    # ---------------------------------------------------------------- state helpers
    def _yaw(self) -> float:
        return quat_to_euler(self.est.att_q)[2]

    def health(self) -> EstimatorHealth:
        return self.estimator.health()

    def _log_mode(self) -> None:
        self.log.write("MODE", (self.hal.now_us(), self.mode.number, int(self.armed), int(self.flying)))

    # ---------------------------------------------------------------- commands
    def arm(self) -> None:
        """Arm (motors to ground idle) after the pre-arm checks; raises CommandError with the reason."""
        if self.armed:
            return
        h = self.estimator.health()
        if not h.arm_ready:
            raise CommandError(f"PreArm: estimator not ready: {h.reason or 'unhealthy'}")
        if self.mot.pwm_min >= self.mot.pwm_max:
            raise CommandError("PreArm: MOT_PWM_MIN must be below MOT_PWM_MAX")
        self._arm_interlock("PreArm")
        if not self.est.valid:
            raise CommandError("PreArm: no valid state estimate")
        self.armed = True
        self.flying = False
        self._armed_us = self.hal.now_us()
        self.spool_desired = GROUND_IDLE
        self.controller.reset()
        self.mode.enter(self.hal.now_us(), self.est, self._yaw())
        self._log_mode()

    def _arm_is_stowed(self) -> bool:
        return not self.arm_params.enable or (self.arm_out is not None and self.arm_out.status.stowed)

    def _arm_interlock(self, what: str) -> None:
        """Arming, take-off and landing need the arm present, healthy and stowed."""
        if not self.arm_params.enable:
            return
        if self.arm_out is None:
            raise CommandError(f"{what}: arm enabled but no servo feedback (ARM_ENABLE = 0 if not fitted)")
        ok, reason = prearm_check(self.arm_out.status)
        if not ok:
            raise CommandError(f"{what}: {reason}")

    # ---------------------------------------------------------------- arm and gripper commands
    def arm_reach(self, target_arm_m: tuple[float, float, float], psi_rad: float = math.pi / 2,
                  elbow: int = 1) -> None:
        """Move the gripper to a point of the arm frame A (FRD-aligned, m); only while hovering."""
        self._arm_cmd = ArmCommand(ArmCommandKind.REACH_POINT, target_arm_m, psi_rad, elbow)

    def arm_joints(self, q_rad: tuple[float, float, float, float]) -> None:
        """Move the arm to joint angles θ1..θ4 (rad)."""
        self._arm_cmd = ArmCommand(ArmCommandKind.REACH_JOINTS, q_target_rad=q_rad)

    def arm_stow(self) -> None:
        self._arm_cmd = ArmCommand(ArmCommandKind.STOW)

    def grip(self, grab: bool) -> GripResult:
        """DO_GRIPPER: grab (True) or release; the result is final only once the gripper confirms."""
        now = self.hal.now_us()
        return self.gripper.grab(now) if grab else self.gripper.release(now)

    def disarm(self, reason: str = "commanded", force: bool = False) -> None:
        """Disarm; refused in flight unless forced."""
        if not self.armed:
            return
        if self.flying and not force:
            raise CommandError("Disarm refused: vehicle is flying (use force)")
        self.armed = False
        self.flying = False
        self.land_maybe = False
        self.spool_desired = SHUT_DOWN
        self.spool_state = SHUT_DOWN
        self._spool_ramp = 0.0
        self._takeoff_pending = None
        self.send_statustext(f"Disarmed: {reason}")
        if self._estimator_change_pending:
            self._estimator_change_pending = False
            self.estimator = self._make_estimator()
        self._log_mode()

    def set_mode(self, number: int) -> None:
        """Switch flight mode by ArduCopter number; raises CommandError if unknown or not allowed."""
        mode = self.modes.get(number)
        if mode is None:
            raise CommandError(f"mode {number} is not available (have {sorted(self.modes)})")
        if mode.requires_position and not self.est.valid:
            raise CommandError(f"{mode.name} needs a position estimate")
        self.mode = mode
        mode.enter(self.hal.now_us(), self.est, self._yaw())
        self._log_mode()

    def takeoff(self, alt_m: float) -> None:
        """GUIDED take-off to ``alt_m`` above the current position; needs armed on the ground."""
        if not (math.isfinite(alt_m) and 0.1 <= alt_m <= 500.0):
            raise CommandError(f"take-off altitude {alt_m} m must be within 0.1 … 500 m")
        if not self.armed:
            raise CommandError("take-off refused: not armed")
        if self.mode is not self.guided:
            raise CommandError("take-off needs GUIDED mode")
        if self.flying:
            raise CommandError("take-off refused: already flying")
        self._arm_interlock("take-off refused")
        self._takeoff_pending = alt_m
        self.spool_desired = THROTTLE_UNLIMITED

    def _start_takeoff(self, now: int, alt_m: float) -> None:
        p = self.est.pos_ned_m
        yaw = self._yaw()
        start = Waypoint(p, yaw)
        top = Waypoint((p[0], p[1], p[2] - alt_m), yaw)
        self.guided.set_trajectory(Trajectory(start, [top], Limits.from_params(self.wpnav), now))
        self.flying = True
        self._taking_off = True
        self._log_mode()

    def fly_waypoints(self, waypoints: list[Waypoint], speed_m_s: float | None = None,
                      hold_start_s: float = 0.0) -> Trajectory:
        """GUIDED: fly through ``waypoints`` (NED) from the current reference, stopping at each."""
        if not self.flying or self.mode is not self.guided:
            raise CommandError("waypoints need GUIDED mode and a flying vehicle")
        if speed_m_s is not None and not (math.isfinite(speed_m_s) and speed_m_s > 0.0):
            raise CommandError(f"speed {speed_m_s} m/s must be a positive number")
        if not waypoints:
            raise CommandError("no waypoints given")
        now = self.hal.now_us()
        here = self.ref
        try:
            start = Waypoint(here.pos_ned_m, here.yaw_rad, hold_start_s)
            traj = Trajectory(start, waypoints, Limits.from_params(self.wpnav, speed_m_s), now)
        except ValueError as err:
            raise CommandError(str(err)) from None
        self.guided.set_trajectory(traj)
        self._taking_off = False
        return traj

    def land(self) -> None:
        """Switch to LAND."""
        self.set_mode(LandMode.number)

    def reference(self) -> TrajectorySetpoint:
        return self.ref
