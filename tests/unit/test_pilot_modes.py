"""Pilot and position-hold modes, closed loop on a toy plant (no PyBullet).

The plant is a point mass whose attitude follows the demanded one through a first-order lag
(time constant TAU_ATT_S) and whose thrust acts along its body z axis; like the attitude loop,
it re-projects a demanded thrust vector on its current thrust axis at every substep. STABILIZE
and ALT_HOLD fly it through ``manual_step``, LOITER and BRAKE through the real position
cascade (``position_step``).
"""

import itertools
import math

import pytest

from fcu.control.manual import MANUAL_RESET, ManualState, limit_lean, manual_step, pilot_thrust_fraction
from fcu.control.position import GRAVITY_M_S2, POS_RESET, PosControlParams, position_step
from fcu.geometry import (
    quat_conj,
    quat_from_euler,
    quat_from_rotvec,
    quat_mul,
    quat_normalize,
    quat_to_euler,
    quat_to_rotvec,
    tilt_angle,
    wrap_pi,
)
from fcu.messages import NO_SATURATION, AttitudeSetpoint, VehicleState
from fcu.modes.base import MODE_TABLE, ManualSetpoint, ModeContext, RcInput
from fcu.modes.loiter import BRAKE_JERK_TIME_S, BrakeMode, LoiterMode, LoiterParams
from fcu.modes.pilot import (
    AltHoldMode,
    HeadingHold,
    PilotParams,
    StabilizeMode,
    pilot_climb_rate,
    pilot_lean_angles,
)
from fcu.params import ParamRegistry
from fcu.rc import RcParams

DT = 0.01  # the position-loop / mode period, s
SUBSTEPS = 4  # plant substeps per period (the attitude loop's 400 Hz)
TAU_ATT_S = 0.08
MAX_THRUST_N = 4 * 44.13
DEG = math.pi / 180.0


def centred(throttle: float = 0.5, **kw: float) -> RcInput:
    return RcInput(1, kw.get("roll", 0.0), kw.get("pitch", 0.0), kw.get("yaw", 0.0), throttle, True)


NO_RC = RcInput()


class Plant:
    """Point mass with a lagged attitude; NED, SI."""

    def __init__(self, mass_kg: float, pos=(0.0, 0.0, -10.0), vel=(0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        self.m = mass_kg
        self.p = list(pos)
        self.v = list(vel)
        self.a = [0.0, 0.0, 0.0]
        self.q = quat_from_euler(0.0, 0.0, yaw)
        self.t_us = 0

    def state(self) -> VehicleState:
        return VehicleState(self.t_us, tuple(self.p), tuple(self.v), tuple(self.a), self.q, (0.0, 0.0, 0.0), True)

    @property
    def euler(self):
        return quat_to_euler(self.q)

    def step(self, sp: AttitudeSetpoint, dt: float = DT) -> None:
        h = dt / SUBSTEPS
        for _ in range(SUBSTEPS):
            err = quat_to_rotvec(quat_mul(quat_conj(self.q), sp.q_d))
            k = h / TAU_ATT_S
            self.q = quat_normalize(quat_mul(self.q, quat_from_rotvec((err[0] * k, err[1] * k, err[2] * k))))
            w, x, y, z = self.q
            zb = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
            f = sp.thrust_ned_n
            if f[0] or f[1] or f[2]:
                thrust = max(0.0, -(f[0] * zb[0] + f[1] * zb[1] + f[2] * zb[2]))
            else:
                thrust = sp.thrust_n
            self.a = [-zb[0] * thrust / self.m, -zb[1] * thrust / self.m, GRAVITY_M_S2 - zb[2] * thrust / self.m]
            for i in range(3):
                self.v[i] += self.a[i] * h
                self.p[i] += self.v[i] * h
        self.t_us += round(dt * 1e6)


def ctx_of(plant: Plant, rc: RcInput, flying: bool = True) -> ModeContext:
    return ModeContext(plant.t_us, plant.state(), plant.euler[2], rc, None, flying)


class ManualSim:
    """A pilot mode flying the plant through manual_step."""

    def __init__(self, mode, plant: Plant, psc: PosControlParams, hover_n: float | None = None) -> None:
        self.mode, self.plant, self.psc = mode, plant, psc
        self.hover_n = psc.mass * GRAVITY_M_S2 if hover_n is None else hover_n
        self.state = MANUAL_RESET
        self.sp: ManualSetpoint | None = None
        self.att: AttitudeSetpoint | None = None
        mode.enter(ctx_of(plant, NO_RC))

    def run(self, rc: RcInput, seconds: float, record=None) -> None:
        for _ in range(round(seconds / DT)):
            self.sp = self.mode.update(ctx_of(self.plant, rc))
            self.att, self.state = manual_step(self.psc, self.state, self.sp, self.plant.state(), NO_SATURATION, DT,
                                               self.hover_n, MAX_THRUST_N)
            self.plant.step(self.att)
            if record is not None:
                record(self.plant)


class PositionSim:
    """A position mode flying the plant through the position cascade."""

    def __init__(self, mode, plant: Plant, psc: PosControlParams, flying: bool = True) -> None:
        self.mode, self.plant, self.psc = mode, plant, psc
        self.pos_state = POS_RESET
        self.flying = flying
        self.ref = None
        mode.enter(ctx_of(plant, NO_RC, flying))

    def run(self, rc: RcInput, seconds: float, record=None) -> None:
        for _ in range(round(seconds / DT)):
            self.ref = self.mode.update(ctx_of(self.plant, rc, self.flying))
            att, self.pos_state = position_step(self.psc, self.pos_state, self.ref, self.plant.state(),
                                                NO_SATURATION, DT)
            self.plant.step(att)
            if record is not None:
                record(self.plant)


def hspeed(plant: Plant) -> float:
    return math.hypot(plant.v[0], plant.v[1])


# --- the stick and thrust laws ------------------------------------------------------------------------

@pytest.mark.parametrize("hover", [0.2, 0.3, 0.457, 0.5, 0.6])
def test_mid_stick_is_hover_thrust_and_the_curve_is_monotonic(hover):
    assert pilot_thrust_fraction(0.5, hover) == pytest.approx(hover, abs=1e-12)
    assert pilot_thrust_fraction(0.0, hover) == 0.0
    assert pilot_thrust_fraction(1.0, hover) == pytest.approx(1.0)
    us = [i / 100 for i in range(101)]
    fr = [pilot_thrust_fraction(u, hover) for u in us]
    assert all(b > a for a, b in itertools.pairwise(fr))


def test_thrust_curve_expo_is_limited_as_arducopter():
    # Beyond hover 0.6875 (expo -0.5) mid-stick stops following the hover figure.
    assert pilot_thrust_fraction(0.5, 0.9) == pytest.approx(0.5 - 0.375 * -0.5)
    assert pilot_thrust_fraction(0.5, 0.05) == pytest.approx(0.125)


def test_lean_angles_are_circularly_limited():
    amax = 30 * DEG
    roll, pitch = pilot_lean_angles(1.0, 1.0, amax)
    assert pitch == pytest.approx(amax / math.sqrt(2))
    assert roll == pytest.approx(math.atan(math.cos(pitch) * math.tan(amax / math.sqrt(2))))
    # ArduCopter limits the lateral tilts circularly, then converts the roll tilt to an Euler roll:
    # the total tilt at the corner is a little under ANGLE_MAX.
    assert 0.95 * amax < tilt_angle(quat_from_euler(roll, pitch, 0.0)) <= amax
    assert pilot_lean_angles(0.5, 0.0, amax) == pytest.approx((15 * DEG, 0.0))
    assert limit_lean(0.6, 0.8, 0.5) == pytest.approx((0.3, 0.4))


def test_climb_rate_dead_band_and_limits():
    p = PilotParams()
    assert pilot_climb_rate(0.5, p) == 0.0
    assert pilot_climb_rate(0.6, p) == 0.0 and pilot_climb_rate(0.4, p) == 0.0
    assert pilot_climb_rate(1.0, p) == pytest.approx(2.5)
    assert pilot_climb_rate(0.0, p) == pytest.approx(-2.5)  # PILOT_SPEED_DN 0: PILOT_SPEED_UP
    p.speed_dn = 100
    assert pilot_climb_rate(0.0, p) == pytest.approx(-1.0)
    assert pilot_climb_rate(0.8, p) == pytest.approx(2.5 * 0.2 / 0.4)


# --- STABILIZE -------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("roll_s", "pitch_s"), [(0.5, 0.0), (0.0, -0.5), (-0.8, 0.3), (1.0, 1.0)])
def test_stabilize_lean_tracks_the_stick_and_boost_keeps_altitude(roll_s, pitch_s):
    psc = PosControlParams()
    plant = Plant(psc.mass)
    sim = ManualSim(StabilizeMode(PilotParams(), psc), plant, psc)
    sim.run(centred(0.5, roll=roll_s, pitch=pitch_s), 1.5)
    want_roll, want_pitch = pilot_lean_angles(roll_s, pitch_s, 30 * DEG)
    roll, pitch, _ = plant.euler
    assert roll == pytest.approx(want_roll, abs=0.2 * DEG)
    assert pitch == pytest.approx(want_pitch, abs=0.2 * DEG)
    assert tilt_angle(plant.q) <= 30 * DEG + 1e-6
    # Mid-stick with angle boost: the vertical force stays at the weight while leaning.
    assert abs(plant.v[2]) < 0.05
    if pitch_s < 0:  # nose down accelerates forward (north at yaw 0)
        assert plant.v[0] > 1.0


def test_stabilize_throttle_climbs_and_sinks():
    psc = PosControlParams()
    up = Plant(psc.mass)
    ManualSim(StabilizeMode(PilotParams(), psc), up, psc).run(centred(0.9), 1.0)
    down = Plant(psc.mass)
    ManualSim(StabilizeMode(PilotParams(), psc), down, psc).run(centred(0.2), 1.0)
    assert up.v[2] < -3.0
    assert down.v[2] > 2.0


def test_stabilize_yaw_stick_turns_at_pilot_y_rate():
    psc, pilot = PosControlParams(), PilotParams()
    plant = Plant(psc.mass)
    sim = ManualSim(StabilizeMode(pilot, psc), plant, psc)
    sim.run(centred(0.5, yaw=0.5), 0.5)
    y0 = plant.euler[2]
    sim.run(centred(0.5, yaw=0.5), 0.5)
    rate = wrap_pi(plant.euler[2] - y0) / 0.5
    assert rate == pytest.approx(0.5 * pilot.y_rate * DEG, rel=0.02)
    # Centred: the heading is held where it is.
    sim.run(centred(0.5), 1.0)
    y1 = plant.euler[2]
    sim.run(centred(0.5), 1.0)
    assert abs(wrap_pi(plant.euler[2] - y1)) < 0.1 * DEG


def test_stabilize_without_rc_levels_and_hovers():
    psc = PosControlParams()
    plant = Plant(psc.mass)
    sim = ManualSim(StabilizeMode(PilotParams(), psc), plant, psc)
    sim.run(centred(0.5, roll=1.0), 1.0)
    assert plant.euler[0] > 25 * DEG
    sim.run(NO_RC, 1.0)
    assert tilt_angle(plant.q) < 0.2 * DEG
    assert sim.sp.throttle_frac == 0.5 and sim.sp.yaw_rate_rad_s == 0.0


def test_stabilize_on_the_ground_spools_only_on_throttle():
    mode = StabilizeMode(PilotParams(), PosControlParams())
    plant = Plant(8.0, pos=(0.0, 0.0, 0.0))
    assert not mode.wants_flight(ctx_of(plant, centred(0.0), flying=False))
    assert not mode.wants_flight(ctx_of(plant, NO_RC, flying=False))
    assert mode.wants_flight(ctx_of(plant, centred(0.3), flying=False))


# --- ALT_HOLD ---------------------------------------------------------------------------------------------

def test_alt_hold_stops_and_holds_altitude_at_centre_stick_with_a_mass_error():
    psc, pilot = PosControlParams(), PilotParams()
    plant = Plant(psc.mass * 1.1, pos=(0.0, 0.0, -10.0), vel=(0.0, 0.0, 1.0))  # 10 % heavier than believed
    sim = ManualSim(AltHoldMode(pilot, psc), plant, psc)
    sim.run(centred(0.5), 5.0)
    z5 = plant.p[2]
    sim.run(centred(0.5), 5.0)
    # Entered descending at 1 m/s: the demand ramps to zero at PILOT_ACCEL_Z, v²/(2a) = 0.2 m lower;
    # the PSC_VELZ integrator takes out the 10 % weight error (P alone would leave 7 cm).
    assert plant.p[2] == pytest.approx(-10.0 + 1.0 / (2 * pilot.accel_z * 0.01), abs=0.02)
    assert abs(plant.p[2] - z5) < 0.01
    assert abs(plant.v[2]) < 0.01


@pytest.mark.parametrize(("throttle", "climb"), [(1.0, 2.5), (0.0, -2.5), (0.8, 2.5 * 0.2 / 0.4)])
def test_alt_hold_climb_rate_follows_the_stick(throttle, climb):
    psc = PosControlParams()
    plant = Plant(psc.mass)
    sim = ManualSim(AltHoldMode(PilotParams(), psc), plant, psc)
    sim.run(centred(throttle), 3.0)
    assert -plant.v[2] == pytest.approx(climb, abs=0.03)


def test_alt_hold_dead_band_and_lean_hold_altitude():
    psc = PosControlParams()
    plant = Plant(psc.mass)
    sim = ManualSim(AltHoldMode(PilotParams(), psc), plant, psc)
    sim.run(centred(0.58, roll=0.7, pitch=-0.3), 4.0)
    assert abs(plant.p[2] + 10.0) < 0.05  # inside THR_DZ and leaning: the altitude is kept
    assert tilt_angle(plant.q) > 20 * DEG


def test_alt_hold_without_rc_levels_and_holds():
    psc = PosControlParams()
    plant = Plant(psc.mass)
    sim = ManualSim(AltHoldMode(PilotParams(), psc), plant, psc)
    sim.run(centred(1.0, roll=0.5), 1.0)
    sim.run(NO_RC, 2.0)
    z = plant.p[2]
    sim.run(NO_RC, 3.0)
    assert tilt_angle(plant.q) < 0.2 * DEG
    assert abs(plant.p[2] - z) < 0.02


def test_alt_hold_on_the_ground_stays_down_until_the_stick_rises():
    mode = AltHoldMode(PilotParams(), PosControlParams())
    plant = Plant(8.0, pos=(0.0, 0.0, 0.0))
    ctx = ctx_of(plant, centred(0.5), flying=False)
    mode.enter(ctx)
    sp = mode.update(ctx)
    assert sp.climb_rate_m_s < 0.0 and not mode.wants_flight(ctx)
    ctx = ctx_of(plant, centred(0.9), flying=False)
    assert mode.wants_flight(ctx) and mode.update(ctx).climb_rate_m_s >= 0.0


def test_manual_step_rejects_non_finite_input_and_holds_the_last_output():
    psc = PosControlParams()
    plant = Plant(psc.mass)
    sp = ManualSetpoint(0, 0.1, 0.0, 0.0, 0.0, climb_rate_m_s=0.0)
    hover = psc.mass * GRAVITY_M_S2
    out, s = manual_step(psc, MANUAL_RESET, sp, plant.state(), NO_SATURATION, DT, hover, MAX_THRUST_N)
    bad = sp._replace(t_us=10_000, roll_rad=math.nan)
    out2, s2 = manual_step(psc, s, bad, plant.state(), NO_SATURATION, DT, hover, MAX_THRUST_N)
    assert out2 == out and s2 == s
    out3, s3 = manual_step(psc, MANUAL_RESET, bad, plant.state(), NO_SATURATION, DT, hover, MAX_THRUST_N)
    assert out3.thrust_n == hover and tilt_angle(out3.q_d) == 0.0 and s3 == MANUAL_RESET
    out4, _ = manual_step(psc, s, sp._replace(t_us=10_000), plant.state(), NO_SATURATION, math.inf, hover,
                          MAX_THRUST_N)
    assert out4 == out


def test_manual_step_reinitialises_the_hold_after_a_gap_or_stabilize():
    psc = PosControlParams()
    hover = psc.mass * GRAVITY_M_S2
    plant = Plant(psc.mass, pos=(0.0, 0.0, -5.0))
    sp = ManualSetpoint(0, 0.0, 0.0, 0.0, 0.0, climb_rate_m_s=0.0)
    _, s = manual_step(psc, MANUAL_RESET, sp, plant.state(), NO_SATURATION, DT, hover, MAX_THRUST_N)
    assert s.alt_hold and s.alt_d_m == -5.0
    plant.p[2] = -8.0
    _, s_gap = manual_step(psc, s, sp._replace(t_us=500_000), plant.state(), NO_SATURATION, DT, hover, MAX_THRUST_N)
    assert s_gap.alt_d_m == pytest.approx(-8.0)
    _, s_stab = manual_step(psc, s, sp._replace(t_us=10_000, throttle_frac=0.5, climb_rate_m_s=None), plant.state(),
                            NO_SATURATION, DT, hover, MAX_THRUST_N)
    assert isinstance(s_stab, ManualState) and not s_stab.alt_hold


# --- LOITER ---------------------------------------------------------------------------------------------

def test_loiter_brakes_at_loit_brk_accel_once_the_sticks_centre():
    psc, pilot, lp = PosControlParams(), PilotParams(), LoiterParams()
    plant = Plant(psc.mass, yaw=-30 * DEG)
    mode = LoiterMode(lp, pilot, psc)
    sim = PositionSim(mode, plant, psc)
    sim.run(centred(0.5, pitch=-1.0), 4.0)
    v = hspeed(plant)
    assert 7.0 < v < lp.speed * 0.01
    start = (plant.p[0], plant.p[1])
    decel = []
    sim.run(centred(0.5), 15.0, record=lambda p: decel.append(math.hypot(*sim.ref.accel_ned_m_s2[:2])))
    # The reference slows by a drag of at most a_pilot·v/LOIT_SPEED plus the brake, at most LOIT_BRK_ACCEL:
    # more than the drag alone could give, never more than both.
    a_b, jerk = lp.brk_accel * 0.01, lp.brk_jerk * 0.01
    drag_max = mode.pilot_accel_max_m_s2() * v / (lp.speed * 0.01)
    assert 1.2 * drag_max < max(decel) <= drag_max + a_b + 0.01
    assert max(decel[:round(0.95 * lp.brk_delay / DT)]) <= drag_max + 0.01  # no brake before LOIT_BRK_DELAY
    bound = v * lp.brk_delay + v * a_b / jerk + v * v / (2 * a_b) + 0.5
    assert math.hypot(plant.p[0] - start[0], plant.p[1] - start[1]) < bound
    assert hspeed(plant) < 0.01


def test_loiter_speed_is_limited_and_centred_sticks_brake_to_a_hold():
    psc, pilot, lp = PosControlParams(), PilotParams(), LoiterParams()
    lp.speed = 500
    plant = Plant(psc.mass, yaw=90 * DEG)  # facing east
    sim = PositionSim(LoiterMode(lp, pilot, psc), plant, psc)
    peak = [0.0]
    sim.run(centred(0.5, pitch=-1.0), 8.0, record=lambda p: peak.__setitem__(0, max(peak[0], hspeed(p))))
    v = hspeed(plant)
    assert v >= 0.95 * 5.0 and peak[0] <= 5.0 * 1.03
    assert plant.v[1] > 4.5 and abs(plant.v[0]) < 0.1  # forward is east
    # Sticks centred: braking after LOIT_BRK_DELAY, at most LOIT_BRK_ACCEL after a jerk-limited rise.
    start = (plant.p[0], plant.p[1])
    sim.run(centred(0.5), 12.0)
    a_b, jerk = lp.brk_accel * 0.01, lp.brk_jerk * 0.01
    bound = v * lp.brk_delay + v * a_b / jerk + v * v / (2 * a_b) + 0.5
    travelled = math.hypot(plant.p[0] - start[0], plant.p[1] - start[1])
    assert travelled < bound
    assert hspeed(plant) < 0.02
    held = (plant.p[0], plant.p[1])
    sim.run(centred(0.5), 3.0)
    assert math.hypot(plant.p[0] - held[0], plant.p[1] - held[1]) < 0.02
    assert abs(plant.p[2] + 10.0) < 0.05


def test_loiter_without_rc_holds_position():
    psc = PosControlParams()
    plant = Plant(psc.mass, pos=(3.0, -2.0, -20.0))
    sim = PositionSim(LoiterMode(LoiterParams(), PilotParams(), psc), plant, psc)
    sim.run(NO_RC, 5.0)
    assert math.dist(plant.p, (3.0, -2.0, -20.0)) < 0.02


def test_loiter_climbs_at_pilot_speed_up_and_yaws():
    psc, pilot = PosControlParams(), PilotParams()
    plant = Plant(psc.mass)
    mode = LoiterMode(LoiterParams(), pilot, psc)
    sim = PositionSim(mode, plant, psc)
    sim.run(centred(1.0, yaw=0.2), 4.0)
    assert -plant.v[2] == pytest.approx(2.5, abs=0.05)
    assert sim.ref.yaw_rate_rad_s == pytest.approx(0.2 * pilot.y_rate * DEG)
    assert hspeed(plant) < 0.05
    sim.run(centred(0.5), 4.0)
    z = plant.p[2]
    sim.run(centred(0.5), 2.0)
    assert abs(plant.p[2] - z) < 0.01


def test_loiter_pilot_acceleration_limit():
    psc, lp = PosControlParams(), LoiterParams()
    mode = LoiterMode(lp, PilotParams(), psc)
    assert mode.pilot_accel_max_m_s2() == pytest.approx(GRAVITY_M_S2 * math.tan(20 * DEG))  # 2/3 of 30°
    lp.acc_max = 200
    assert mode.pilot_accel_max_m_s2() == pytest.approx(2.0)


# --- BRAKE ----------------------------------------------------------------------------------------------

def test_brake_stops_from_5_m_s_within_the_braking_distance_and_holds():
    psc = PosControlParams()
    v0 = 5.0
    plant = Plant(psc.mass, pos=(0.0, 0.0, -15.0), vel=(v0 * 0.6, v0 * 0.8, 0.0), yaw=0.3)
    # Lean the plant as a vehicle cruising at 5 m/s would not need to; start level.
    mode = BrakeMode(psc)
    sim = PositionSim(mode, plant, psc)
    a = mode.decel_m_s2()
    assert a == pytest.approx(0.7 * GRAVITY_M_S2 * math.tan(30 * DEG))
    sim.run(RcInput(), 5.0)
    d = math.hypot(plant.p[0], plant.p[1])
    assert v0 * v0 / (2 * a) * 0.95 < d < v0 * v0 / (2 * a) + v0 * BRAKE_JERK_TIME_S + 0.3
    assert mode.stopped and hspeed(plant) < 0.01
    held = list(plant.p)
    sim.run(RcInput(), 3.0)
    assert math.dist(plant.p, held) < 0.01
    assert plant.euler[2] == pytest.approx(0.3, abs=0.2 * DEG)
    assert abs(plant.p[2] + 15.0) < 0.1


def test_brake_stops_a_climb():
    psc = PosControlParams()
    plant = Plant(psc.mass, pos=(0.0, 0.0, -15.0), vel=(0.0, 0.0, -2.0))
    mode = BrakeMode(psc)
    PositionSim(mode, plant, psc).run(RcInput(), 4.0)
    assert abs(plant.v[2]) < 0.01
    assert -15.0 - (4.0 / (2 * 2.5) + 2.0 * BRAKE_JERK_TIME_S + 0.2) < plant.p[2] < -15.0 - 0.7


def test_brake_on_the_ground_holds_where_it_is():
    psc = PosControlParams()
    plant = Plant(psc.mass, pos=(1.0, 2.0, 0.0))
    mode = BrakeMode(psc)
    ctx = ctx_of(plant, NO_RC, flying=False)
    mode.enter(ctx)
    sp = mode.update(ctx)
    assert sp.pos_ned_m == (1.0, 2.0, 0.0) and sp.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert not mode.wants_flight(ctx)


# --- protocol -------------------------------------------------------------------------------------------

def test_modes_agree_with_the_mode_table():
    psc, pilot = PosControlParams(), PilotParams()
    modes = [StabilizeMode(pilot, psc), AltHoldMode(pilot, psc), LoiterMode(LoiterParams(), pilot, psc),
             BrakeMode(psc)]
    for m in modes:
        row = MODE_TABLE[m.number]
        assert (m.name, m.requires_position, m.allows_arming) == (row.name, row.requires_position, row.allows_arming)
    assert [m.manual_throttle for m in modes] == [True, False, False, False]


def test_parameter_groups_register():
    reg = ParamRegistry()
    for group, title in ((PilotParams(), "Pilot"), (LoiterParams(), "Loiter"), (RcParams(), "RC input")):
        reg.add_group(group, title)
    assert {"PILOT_SPEED_UP", "PILOT_Y_RATE", "THR_DZ", "LOIT_SPEED", "LOIT_BRK_DELAY", "RC_OVERRIDE_TIME",
            "RCMAP_YAW"} <= set(reg.names())


def test_heading_hold_survives_a_non_finite_heading():
    h = HeadingHold()
    h.reset(1.0)
    assert h.step(0.5, math.nan, DT) == 1.0
    h.reset(math.nan)
    assert h.step(1.0, 1.0, 0.1) == pytest.approx(1.1)
    assert h.step(0.0, 1.0 + 20 * DEG, 0.1) == pytest.approx(1.1)  # within YAW_LEAD_MAX of the vehicle
    assert h.step(0.0, 1.1 + 40 * DEG, 0.0) == pytest.approx(1.1 + 10 * DEG)
