"""RC input from MAVLink: override semantics, MANUAL_CONTROL mapping, time-out, clamping, bad values."""

import math
from types import SimpleNamespace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fcu.mavlink.link import MAV, GcsLink
from fcu.rc import RcParams, RcReceiver, pwm_to_stick, pwm_to_throttle

SYSID = 1
KEEP = 0xFFFF  # UINT16_MAX
T0 = 10_000_000


class Clock:
    def __init__(self, t: int = T0) -> None:
        self.t = t

    def __call__(self) -> int:
        return self.t


def make(**overrides):
    p = RcParams()
    for k, v in overrides.items():
        setattr(p, k, v)
    clock = Clock()
    return RcReceiver(p, clock, sysid=lambda: SYSID), clock, p


def override(*chans: int, high: tuple[int, ...] = ()) -> object:
    """An RC_CHANNELS_OVERRIDE message: channels 1..8 from ``chans`` (rest KEEP), 9..18 from ``high`` (rest 0)."""
    c = list(chans) + [KEEP] * (8 - len(chans))
    h = list(high) + [0] * (10 - len(high))
    return MAV.MAVLink_rc_channels_override_message(SYSID, 1, *c, *h)


def manual(x: int, y: int, z: int, r: int, target: int = SYSID) -> object:
    return MAV.MAVLink_manual_control_message(target, x, y, z, r, 0)


# --- normalisation (against hand-worked numbers, RC 1100/1500/1900, dead zone 20) ----------------

@pytest.mark.parametrize(("pwm", "expected"), [
    (1100, -1.0), (1900, 1.0), (1500, 0.0), (1519, 0.0), (1481, 0.0), (1520, 0.0),
    (1710, 0.5), (1290, -0.5), (1000, -1.0), (2100, 1.0),
])
def test_stick_normalisation_cuts_the_dead_zone_and_keeps_full_deflection(pwm, expected):
    assert pwm_to_stick(pwm, 1100, 1500, 1900, 20) == pytest.approx(expected)


@pytest.mark.parametrize(("pwm", "expected"), [(1100, 0.0), (1500, 0.5), (1900, 1.0), (1300, 0.25), (900, 0.0),
                                               (2000, 1.0)])
def test_throttle_normalisation(pwm, expected):
    assert pwm_to_throttle(pwm, 1100, 1900) == pytest.approx(expected)


# --- RC_CHANNELS_OVERRIDE ------------------------------------------------------------------------

def test_override_maps_channels_to_sticks():
    rc, clock, _ = make()
    rc.handle_rc_channels_override(None, override(1900, 1290, 1300, 1100))
    s = rc.read(clock.t)
    assert s.valid and s.t_us == T0
    assert (s.roll, s.pitch, s.throttle, s.yaw) == pytest.approx((1.0, -0.5, 0.25, -1.0))


def test_high_pitch_pwm_is_nose_up():
    rc, clock, _ = make()
    rc.handle_rc_channels_override(None, override(1500, 1900, 1500, 1500))
    assert rc.read(clock.t).pitch == pytest.approx(1.0)  # RcInput: positive pitch = nose up


def test_rcmap_selects_the_channels():
    rc, clock, _ = make(map_roll=4, map_pitch=3, map_throttle=2, map_yaw=1)
    rc.handle_rc_channels_override(None, override(1100, 1900, 1710, 1290))
    s = rc.read(clock.t)
    assert (s.roll, s.pitch, s.throttle, s.yaw) == pytest.approx((-0.5, 0.5, 1.0, -1.0))


def test_uint16_max_keeps_a_channel_and_zero_releases_it():
    rc, clock, _ = make()
    rc.handle_rc_channels_override(None, override(1900, 1500, 1500, 1500))
    clock.t += 1_000_000
    rc.handle_rc_channels_override(None, override(KEEP, 1710, KEEP, KEEP))
    s = rc.read(clock.t)
    assert s.valid and s.roll == pytest.approx(1.0) and s.pitch == pytest.approx(0.5)
    # A kept channel is not refreshed: its override ages from when it was set.
    clock.t = T0 + 3_000_000
    assert not rc.read(clock.t).valid
    assert rc.pwm(2, clock.t) == 1710 and rc.pwm(1, clock.t) is None
    rc.handle_rc_channels_override(None, override(1500, 1500, 1500, 0))  # channel 4 released
    assert not rc.read(clock.t).valid and rc.pwm(4, clock.t) is None


def test_channels_above_8_use_zero_and_max_to_keep_and_max_minus_one_to_release():
    rc, clock, _ = make(map_yaw=9)
    rc.handle_rc_channels_override(None, override(1500, 1500, 1500, 1500, high=(1710,)))
    assert rc.read(clock.t).yaw == pytest.approx(0.5)
    rc.handle_rc_channels_override(None, override(high=(0,)))
    rc.handle_rc_channels_override(None, override(high=(KEEP,)))
    assert rc.pwm(9, clock.t) == 1710
    rc.handle_rc_channels_override(None, override(high=(KEEP - 1,)))
    assert rc.pwm(9, clock.t) is None and not rc.read(clock.t).valid


def test_override_times_out_after_rc_override_time():
    rc, _, p = make()
    rc.handle_rc_channels_override(None, override(1600, 1500, 1500, 1500))
    assert rc.read(T0 + 2_999_999).valid
    late = rc.read(T0 + 3_000_000)
    assert not late.valid
    assert (late.roll, late.pitch, late.yaw, late.throttle) == (0.0, 0.0, 0.0, 0.0)  # neutral when not valid
    assert late.t_us == T0
    p.override_time = 0.5
    assert not rc.read(T0 + 500_000).valid and rc.read(T0 + 499_999).valid


def test_negative_override_time_never_times_out_and_zero_disables():
    rc, _, p = make(override_time=-1.0)
    rc.handle_rc_channels_override(None, override(1500, 1500, 1500, 1500))
    assert rc.read(T0 + 3_600_000_000).valid
    p.override_time = 0.0
    assert not rc.read(T0).valid
    rc2, clock2, _ = make(override_time=0.0)
    rc2.handle_rc_channels_override(None, override(1500, 1500, 1500, 1500))
    assert not rc2.read(clock2.t).valid and rc2.stats.ignored == 1


def test_out_of_band_pwm_is_rejected_and_in_band_clamped():
    rc, clock, _ = make()
    rc.handle_rc_channels_override(None, override(1500, 1500, 1500, 1500))
    clock.t += 100_000
    rc.handle_rc_channels_override(None, override(3000, 2150, 799, 1000))
    s = rc.read(clock.t)
    assert rc.stats.rejected == 2  # 3000 and 799
    assert s.roll == 0.0  # the rejected pulse left the old value
    assert s.pitch == 1.0 and s.yaw == -1.0  # 2150 and 1000 are clamped to RC_MAX / RC_MIN
    assert s.throttle == 0.5


def test_non_numbers_are_ignored_without_raising():
    rc, clock, _ = make()
    rc.handle_rc_channels_override(None, override(1500, 1500, 1500, 1500))
    bad = SimpleNamespace(chan1_raw=math.nan, chan2_raw="1500", chan3_raw=1600.5, chan4_raw=math.inf,
                          chan5_raw=None)
    rc.handle_rc_channels_override(None, bad)
    s = rc.read(clock.t)
    assert s.valid and (s.roll, s.pitch, s.yaw, s.throttle) == (0.0, 0.0, 0.0, 0.5)
    assert rc.stats.rejected == 5


def test_misordered_pwm_range_falls_back_to_defaults():
    rc, clock, _ = make(pwm_min=1600, pwm_trim=1500, pwm_max=1400)
    rc.handle_rc_channels_override(None, override(1900, 1500, 1500, 1500))
    assert rc.read(clock.t).roll == pytest.approx(1.0)


# --- MANUAL_CONTROL --------------------------------------------------------------------------------

def test_manual_control_axes_map_as_arducopter():
    rc, clock, _ = make()
    rc.handle_manual_control(None, manual(x=1000, y=500, z=250, r=-1000))
    s = rc.read(clock.t)
    assert s.valid
    assert s.pitch == pytest.approx(-1.0)  # x forward = nose down
    # y = 500 -> 1700 µs -> (1700 - 1520) / 380
    assert s.roll == pytest.approx(180 / 380)
    assert s.throttle == pytest.approx(0.25)
    assert s.yaw == pytest.approx(-1.0)


def test_manual_control_centre_and_clamp():
    rc, clock, _ = make()
    rc.handle_manual_control(None, manual(x=0, y=0, z=500, r=0))
    s = rc.read(clock.t)
    assert (s.roll, s.pitch, s.yaw, s.throttle) == pytest.approx((0.0, 0.0, 0.0, 0.5))
    rc.handle_manual_control(None, manual(x=-5000, y=5000, z=3000, r=1001))
    s = rc.read(clock.t)
    assert (s.roll, s.pitch, s.yaw, s.throttle) == pytest.approx((1.0, 1.0, 1.0, 1.0))


def test_manual_control_negative_z_drops_the_packet_and_int16_max_releases_an_axis():
    rc, clock, _ = make()
    rc.handle_manual_control(None, manual(x=0, y=1000, z=500, r=0))
    rc.handle_manual_control(None, manual(x=0, y=-1000, z=-1, r=0))
    assert rc.read(clock.t).roll == pytest.approx(1.0) and rc.stats.ignored == 1
    rc.handle_manual_control(None, manual(x=0, y=0x7FFF, z=500, r=0))
    assert not rc.read(clock.t).valid and rc.pwm(1, clock.t) is None


def test_manual_control_for_another_system_is_ignored():
    rc, clock, _ = make()
    rc.handle_manual_control(None, manual(0, 0, 500, 0, target=SYSID + 1))
    rc.handle_manual_control(None, manual(0, 0, 500, 0, target=0))
    assert not rc.read(clock.t).valid and rc.stats.ignored == 2


def test_manual_control_times_out():
    rc, _, _ = make()
    rc.handle_manual_control(None, manual(0, 0, 500, 0))
    assert rc.read(T0 + 2_900_000).valid
    assert not rc.read(T0 + 3_100_000).valid
    assert rc.ever_valid


def test_gcs_sysid_filter():
    p = RcParams()
    clock = Clock()
    rc = RcReceiver(p, clock, sysid=lambda: SYSID, gcs_sysid=lambda: 255)
    msg = override(1500, 1500, 1500, 1500)
    msg.get_srcSystem = lambda: 42
    rc.handle_rc_channels_override(None, msg)
    assert not rc.read(clock.t).valid
    msg.get_srcSystem = lambda: 255
    rc.handle_rc_channels_override(None, msg)
    assert rc.read(clock.t).valid


# --- through the link --------------------------------------------------------------------------------

def test_register_routes_both_messages_through_the_link():
    clock = Clock()
    link = GcsLink(1, lambda ch, n: b"", lambda ch, data: None, clock, sysid=7)
    rc = RcReceiver(RcParams(), clock)
    rc.register(link)
    ch = link.channels[0]
    msg = MAV.MAVLink_manual_control_message(7, 0, -1000, 1000, 0, 0)
    msg._header = MAV.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
    assert link.dispatch(ch, msg)
    s = rc.read(clock.t)
    assert s.valid and s.roll == pytest.approx(-1.0) and s.throttle == pytest.approx(1.0)
    ov = MAV.MAVLink_rc_channels_override_message(7, 1, 1900, KEEP, KEEP, KEEP, KEEP, KEEP, KEEP, KEEP,
                                                  0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    ov._header = MAV.MAVLink_header(ov.id, srcSystem=255, srcComponent=190)
    assert link.dispatch(ch, ov)
    assert rc.read(clock.t).roll == pytest.approx(1.0)
    assert ch.stats.handler_errors == 0


# --- property: nothing a GCS sends makes read() raise or leave its ranges -------------------------

pwm_values = st.one_of(st.integers(0, 0xFFFF), st.sampled_from([0, 0xFFFF, 0xFFFE, 1500, 799, 2201]))


@given(st.lists(pwm_values, min_size=18, max_size=18), st.integers(-40000, 40000), st.integers(-40000, 40000),
       st.integers(-40000, 40000), st.integers(-40000, 40000))
def test_any_input_gives_bounded_sticks(chans, x, y, z, r):
    rc, clock, _ = make()
    rc.handle_rc_channels_override(None, override(*chans[:8], high=tuple(chans[8:])))
    rc.handle_manual_control(None, SimpleNamespace(target=SYSID, x=x, y=y, z=z, r=r))
    s = rc.read(clock.t)
    assert -1.0 <= s.roll <= 1.0 and -1.0 <= s.pitch <= 1.0 and -1.0 <= s.yaw <= 1.0
    assert 0.0 <= s.throttle <= 1.0
    assert all(math.isfinite(v) for v in (s.roll, s.pitch, s.yaw, s.throttle))
