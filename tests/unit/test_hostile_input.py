"""Hostile MAVLink input that the fuzzer (sitl/fuzz.py) found to raise, corrupt or lock the vehicle: one test each.

The vehicle is the whole FCU on a NullHal with three byte links; a pymavlink ground station writes the frames
into link 1 and the link's own input row (``gcs.receive``) handles them, as it does every tick. The flying cases
put the supervisor's phase at FLYING by hand (no physics here): the handlers look only at that.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.copter import Copter
from fcu.geo import GeoPoint
from fcu.hal import NullHal
from fcu.mavlink.commands import MAX_TARGET_DIST_M, within_reach
from fcu.mavlink.signing import INITIAL_TIMESTAMP_MAX, TIMESTAMP_MAX
from fcu.modes.base import GUIDED, LAND
from fcu.supervisor import Phase

MAV = mavlink
CH = 1
HOME = GeoPoint(47.3977240, 8.5455675, 488.0)
MASK_VELOCITY = 0x0DC7  # SET_POSITION_TARGET type_mask: velocity only (position, acceleration, yaw rate ignored)
MASK_VELOCITY_YAW_RATE = 0x05C7  # velocity and yaw rate (yaw ignored)
MASK_POSITION = 0x0DF8  # position only


class _Buf:
    def __init__(self) -> None:
        self.data = bytearray()

    def write(self, b: bytes) -> None:
        self.data += b


class Rig:
    """A vehicle on a NullHal (with a GNSS origin) and a ground station on link 1."""

    def __init__(self) -> None:
        self.hal = NullHal(n_links=3)
        self.hal.origin = HOME
        self.copter = Copter(self.hal)
        self.out = _Buf()
        self.gcs = MAV.MAVLink(self.out, srcSystem=255, srcComponent=190)
        self.dec = MAV.MAVLink(_Buf(), srcSystem=255, srcComponent=190)
        self.dec.robust_parsing = True

    def deliver(self) -> list:
        """Hand what the ground station encoded to the vehicle's input row; returns the vehicle's replies."""
        self.hal.rx[CH] += self.out.data
        self.out.data.clear()
        self.copter.gcs.receive()
        data = bytes(self.hal.tx[CH])
        self.hal.tx[CH].clear()
        return [m for m in (self.dec.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]

    def fly(self, mode: int) -> None:
        """The handlers' view of a vehicle in the air in ``mode``."""
        c = self.copter
        c.sup_state = c.sup_state._replace(phase=Phase.FLYING)
        if c.modes.number != mode:
            c.modes.force(mode, c.mode_context())

    def ack(self, msgs: list, command: int) -> int:
        acks = [m.result for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == command]
        assert len(acks) == 1, msgs
        return acks[0]

    def texts(self) -> list[str]:
        return self.copter.statustext.texts()


@pytest.fixture
def rig() -> Rig:
    return Rig()


@pytest.mark.parametrize("option", [math.inf, -math.inf, math.nan])
def test_reposition_with_a_non_finite_option_bitmask_is_denied(rig, option):
    """Found: COMMAND_INT DO_REPOSITION, param2 = inf, flying in another mode than GUIDED: round(inf) raised
    OverflowError out of the handler (NaN gave a ValueError's text as the reason)."""
    rig.fly(LAND)
    rig.gcs.command_int_send(1, 1, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV.MAV_CMD_DO_REPOSITION, 0, 0,
                             2.5, option, 0.0, 0.0, 0, 0, 10.0)
    msgs = rig.deliver()
    assert rig.ack(msgs, MAV.MAV_CMD_DO_REPOSITION) == MAV.MAV_RESULT_DENIED
    assert rig.copter.gcs.handler_errors == 0
    assert rig.copter.modes.number == LAND
    assert "Command refused: a parameter is not finite" in rig.texts()


@pytest.mark.parametrize(("mask", "yaw", "yaw_rate"), [
    (MASK_VELOCITY & ~0x400, math.nan, 0.0),  # yaw used, NaN
    (MASK_VELOCITY & ~0x400, math.inf, 0.0),
    (MASK_VELOCITY_YAW_RATE, 0.0, math.nan),  # yaw rate used, NaN
    (MASK_VELOCITY_YAW_RATE, 0.0, -math.inf),
])
def test_a_velocity_target_with_a_non_finite_yaw_is_ignored(rig, mask, yaw, yaw_rate):
    """Found: SET_POSITION_TARGET_GLOBAL_INT as a velocity with yaw NaN, in GUIDED: the yaw went into the
    reference, the position controller raised 'cannot normalise quaternion (nan ...)' every tick after."""
    rig.fly(GUIDED)
    rig.gcs.set_position_target_global_int_send(0, 1, 1, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask,
                                                0, 0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw, yaw_rate)
    rig.deliver()
    assert rig.copter.guided._vel_target is None
    assert "Target: not finite, ignored" in rig.texts()
    assert rig.copter.gcs.handler_errors == 0


def test_a_finite_velocity_target_is_still_flown(rig):
    rig.fly(GUIDED)
    rig.gcs.set_position_target_global_int_send(0, 1, 1, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MASK_VELOCITY,
                                                0, 0, 0.0, 1e38, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    rig.deliver()
    vn, ve, vd = rig.copter.guided._vel_target
    assert vn == pytest.approx(rig.copter.wpnav.speed * 0.01) and ve == 0.0 and vd == 0.0  # limited to WPNAV_SPEED


def _local_target(rig: Rig, frame: int, x: float, y: float, z: float) -> None:
    rig.gcs.set_position_target_local_ned_send(0, 1, 1, frame, MASK_POSITION, x, y, z, 0, 0, 0, 0, 0, 0, 0, 0)


@pytest.mark.parametrize(("frame", "x", "y", "z"), [
    (MAV.MAV_FRAME_LOCAL_NED, 1e30, 0.0, -5.0),
    (MAV.MAV_FRAME_LOCAL_NED, 0.0, 0.0, -1e38),
    (MAV.MAV_FRAME_LOCAL_OFFSET_NED, 3.4028234e38, 3.4028234e38, 0.0),
    (MAV.MAV_FRAME_LOCAL_NED, MAX_TARGET_DIST_M + 1.0, 0.0, -5.0),
])
def test_local_position_targets_beyond_reach_are_ignored(rig, frame, x, y, z):
    """Found: SET_POSITION_TARGET_LOCAL_NED x = 1e30 (or z = -1e38) in GUIDED was taken and flown toward for ever."""
    rig.fly(GUIDED)
    _local_target(rig, frame, x, y, z)
    rig.deliver()
    assert rig.copter.guided._pending is None
    assert "Target: too far from the origin, ignored" in rig.texts()


def test_a_local_position_target_within_reach_is_flown(rig):
    rig.fly(GUIDED)
    _local_target(rig, MAV.MAV_FRAME_LOCAL_NED, 10.0, -3.0, -5.0)
    rig.deliver()
    assert rig.copter.guided._pending is not None and rig.copter.guided._pending[0][0].pos_ned_m == (10.0, -3.0, -5.0)


@pytest.mark.parametrize(("lat_e7", "lon_e7", "alt_m"), [
    (473_977_240, 85_455_675, 1e9),  # above home, a million km up
    (-890_000_000, 1_790_000_000, 10.0),  # the far side of the earth
])
def test_global_position_targets_beyond_reach_are_ignored(rig, lat_e7, lon_e7, alt_m):
    rig.fly(GUIDED)
    rig.gcs.set_position_target_global_int_send(0, 1, 1, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MASK_POSITION,
                                                lat_e7, lon_e7, alt_m, 0, 0, 0, 0, 0, 0, 0, 0)
    rig.deliver()
    assert rig.copter.guided._pending is None
    assert "Target: too far from the origin, ignored" in rig.texts()


def test_reposition_beyond_reach_is_denied(rig):
    rig.fly(GUIDED)
    rig.gcs.command_long_send(1, 1, MAV.MAV_CMD_DO_REPOSITION, 0, -1.0, 0.0, 0.0, math.nan, 0.0, 0.0, 1e38)
    msgs = rig.deliver()
    assert rig.ack(msgs, MAV.MAV_CMD_DO_REPOSITION) == MAV.MAV_RESULT_DENIED
    assert rig.copter.guided._pending is None


def test_a_home_beyond_reach_is_denied_and_home_kept(rig):
    """DO_SET_HOME to the far side of the earth, or a million km up: DENIED, as ArduCopter refuses a home
    more than 50 km from the EKF origin."""
    rig.copter.home_ned_m = (1.0, 2.0, 0.0)
    for lat, lon, alt in ((-47.0, -171.0, 488.0), (47.3977, 8.5456, 1e9)):
        rig.gcs.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_HOME, 0, 0.0, 0, 0, 0, lat, lon, alt)
        msgs = rig.deliver()
        assert rig.ack(msgs, MAV.MAV_CMD_DO_SET_HOME) == MAV.MAV_RESULT_DENIED
    assert rig.copter.home_ned_m == (1.0, 2.0, 0.0)
    rig.gcs.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_HOME, 0, 0.0, 0, 0, 0, 47.3978, 8.5456, 490.0)
    msgs = rig.deliver()
    assert rig.ack(msgs, MAV.MAV_CMD_DO_SET_HOME) == MAV.MAV_RESULT_ACCEPTED  # 11 m away, 2 m up: taken


def test_within_reach():
    assert within_reach((0.0, 0.0, 0.0)) and within_reach((30_000.0, -40_000.0, -9_999.0))
    assert not within_reach((30_000.0, 40_001.0, 0.0)) and not within_reach((0.0, 0.0, 10_001.0))
    assert not within_reach((math.nan, 0.0, 0.0)) and not within_reach((0.0, math.inf, 0.0))


@pytest.mark.parametrize(("rate", "expected_deg_s"), [(1e38, 60.0), (-math.inf, -60.0), (math.nan, 0.0),
                                                       (math.radians(30.0), 30.0)])
def test_a_velocity_targets_yaw_rate_is_limited_to_wpnav_yaw_rate(rig, rate, expected_deg_s):
    """Found: a velocity target with yaw_rate 1e38 rad/s spun the reference; the vehicle lost its EKF position
    and failed safe to LAND. The rate is now limited to WPNAV_YAW_RATE (60 deg/s by default)."""
    g = rig.copter.guided
    g.set_velocity(0, (1.0, 0.0, 0.0), None, rate)
    assert math.degrees(g._vel_yaw_rate) == pytest.approx(expected_deg_s)


def test_setup_signing_without_timestamp_headroom_is_refused(rig):
    """Found: SETUP_SIGNING (unsigned, from anyone while signing is off) with initial_timestamp 2**48 - 1: the
    vehicle's timestamp could never move again, every stream's second frame was a replay and, after a restart,
    every signed frame: signing locked for good. Now refused; the last accepted value leaves 10 years."""
    key = list(range(1, 33))
    for ts in (TIMESTAMP_MAX, INITIAL_TIMESTAMP_MAX + 1):
        rig.gcs.setup_signing_send(1, 1, key, ts)
        rig.deliver()
        assert not rig.copter.gcs.signing.on
        assert rig.texts()[-1] == "Signing: setup refused: bad initial_timestamp"
    rig.gcs.setup_signing_send(1, 1, key, INITIAL_TIMESTAMP_MAX)
    msgs = rig.deliver()
    assert rig.copter.gcs.signing.on
    assert any(m.get_type() == "STATUSTEXT" and m.text == "Signing: on, key set" for m in msgs)
    # and signed traffic still flows: two frames of one stream, the second later than the first
    for codec in (rig.gcs, rig.dec):
        codec.signing.secret_key = bytes(key)
        codec.signing.sign_outgoing = True
        codec.signing.link_id = 1
        codec.signing.timestamp = INITIAL_TIMESTAMP_MAX + 1
    for _ in range(2):
        rig.gcs.command_long_send(1, 1, MAV.MAV_CMD_REQUEST_MESSAGE, 0, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                  0, 0, 0, 0, 0, 0)
        msgs = rig.deliver()
        assert rig.ack(msgs, MAV.MAV_CMD_REQUEST_MESSAGE) == MAV.MAV_RESULT_ACCEPTED
    assert rig.copter.gcs.signing.counters.replayed == 0


def test_a_handler_that_raises_is_counted_and_reported_and_the_loop_goes_on(rig):
    """What the fuzzer counts: the link catches a handler's exception, counts it per channel
    (``GcsServices.handler_errors``), says so in a STATUSTEXT, and the vehicle keeps serving the link."""
    def broken(ch, msg):
        raise RuntimeError("boom")

    rig.copter.gcs.link.handlers["TIMESYNC"] = broken
    rig.gcs.timesync_send(0, 123)
    rig.deliver()
    assert rig.copter.gcs.handler_errors == 1
    assert rig.copter.gcs.link.channels[CH].stats.last_error == "TIMESYNC: RuntimeError: boom"
    assert "MAVLink TIMESYNC handler: RuntimeError" in rig.texts()
    rig.gcs.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
    msgs = rig.deliver()
    assert [m.param_id for m in msgs if m.get_type() == "PARAM_VALUE"] == ["WPNAV_SPEED"]
