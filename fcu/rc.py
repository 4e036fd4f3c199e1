"""Pilot input from MAVLink: RC_CHANNELS_OVERRIDE and MANUAL_CONTROL -> :class:`~fcu.modes.base.RcInput`.

The vehicle has no radio receiver; a ground station (or MAVSDK's ManualControl plugin) flies
it by MAVLink. As in ArduPilot, both messages become per-channel *overrides*, a PWM value and
the time it was set, and the sticks are read from the channels that RCMAP_* name:

- RC_CHANNELS_OVERRIDE (ArduPilot ``GCS_MAVLINK::handle_rc_channels_override``, MAVLink
  common.xml): on channels 1–8, UINT16_MAX means "leave this channel as it is" and 0
  means "release it" (to the radio; here: no value); on channels 9–18, 0 and UINT16_MAX
  both mean "leave it" and UINT16_MAX − 1 means "release it".
- MANUAL_CONTROL (ArduCopter ``GCS_MAVLINK_Copter::handle_manual_control_axes`` and
  ``GCS_MAVLINK::manual_override``): y (−1000..1000) drives the roll channel, x the pitch
  channel *reversed* (x > 0 is stick forward, nose down, a low pitch PWM), z (0..1000) the
  throttle channel and r the yaw channel, each mapped linearly onto RC_MIN..RC_MAX. A packet
  with z < 0 is ignored (a copter has no negative thrust); an axis at INT16_MAX ("invalid")
  releases its channel. Only packets whose ``target`` is this system are taken.

An override counts for RC_OVERRIDE_TIME after it was set (ArduPilot ``RC_Channel::has_override``:
0 disables overrides, a negative value never times out). :meth:`RcReceiver.read` gives the
sticks, normalised as ``RcInput`` defines them, and ``valid`` only while all four stick
channels hold a live override; otherwise neutral sticks with ``valid`` False (the radio failsafe,
``FS_THR_ENABLE`` in fcu/failsafe.py, acts on it). Normalisation follows ArduPilot's
``RC_Channel``: roll, pitch and yaw are ±1 about RC_TRIM with the RC_DZ dead zone cut out and the
rest rescaled so full deflection still reads ±1 (``pwm_to_angle_dz_trim``); throttle is 0..1 over RC_MIN..RC_MAX.

Bad input never raises: non-finite or non-integer values and pulses outside
[:data:`PWM_ABS_MIN_US`, :data:`PWM_ABS_MAX_US`] are ignored and counted, MANUAL_CONTROL
axes beyond ±1000 are clamped, and PWM is clamped to RC_MIN..RC_MAX when normalised.

Limitations: one RC_MIN / RC_TRIM / RC_MAX / RC_DZ set serves every channel (ArduPilot has
RCn_MIN, RCn_TRIM, RCn_MAX, RCn_DZ and RCn_REVERSED per channel), with no reversal; the
throttle has no dead zone at the bottom (the centre dead band of the altitude-holding modes
is THR_DZ, in :mod:`fcu.modes.pilot`); the sender's system id is not checked against a
SYSID_MYGCS unless the vehicle passes ``gcs_sysid``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from fcu.modes.base import RcInput
from fcu.params import param

N_CHANNELS = 18  # RC_CHANNELS_OVERRIDE carries 18 channels
N_PRIMARY_OVERRIDE = 8  # channels 1..8 use 0 for "release", 9..18 use UINT16_MAX - 1
UINT16_MAX = 0xFFFF
RELEASE_HIGH_CHANNELS = UINT16_MAX - 1  # channels 9..18: give the channel back
INT16_MAX = 0x7FFF  # MANUAL_CONTROL: this axis is invalid
MANUAL_AXIS_MAX = 1000  # MANUAL_CONTROL axes are normalised to ±1000 (z: 0..1000 for a copter)
PWM_ABS_MIN_US = 800  # pulses outside this band are not RC (ArduPilot's RC_MIN_LIMIT_PWM / RC_MAX_LIMIT_PWM)
PWM_ABS_MAX_US = 2200
US_PER_S = 1_000_000
_DEFAULT_MIN, _DEFAULT_TRIM, _DEFAULT_MAX = 1100, 1500, 1900


@dataclass
class RcParams:
    """RC_* and RCMAP_* parameters (ArduPilot names where ArduPilot has them).

    RC_MIN, RC_TRIM, RC_MAX and RC_DZ stand for ArduPilot's per-channel RCn_MIN, RCn_TRIM,
    RCn_MAX and RCn_DZ: one set serves every channel (a limitation of this build).
    """

    override_time: float = param(
        "RC_OVERRIDE_TIME", 3.0, "s", -1.0, 120.0,
        "Time an RC override (RC_CHANNELS_OVERRIDE or MANUAL_CONTROL) stays in force after the last message; "
        "0 disables overrides, a negative value never times out.")
    pwm_min: int = param("RC_MIN", _DEFAULT_MIN, "PWM", PWM_ABS_MIN_US, PWM_ABS_MAX_US,
                         "Stick pulse at full low deflection, every channel (ArduPilot: RCn_MIN).", integer=True)
    pwm_trim: int = param("RC_TRIM", _DEFAULT_TRIM, "PWM", PWM_ABS_MIN_US, PWM_ABS_MAX_US,
                          "Stick pulse at centre, every channel (ArduPilot: RCn_TRIM).", integer=True)
    pwm_max: int = param("RC_MAX", _DEFAULT_MAX, "PWM", PWM_ABS_MIN_US, PWM_ABS_MAX_US,
                         "Stick pulse at full high deflection, every channel (ArduPilot: RCn_MAX).", integer=True)
    dead_zone: int = param("RC_DZ", 20, "PWM", 0, 200,
                           "Dead zone about RC_TRIM of the roll, pitch and yaw sticks (ArduPilot: RCn_DZ; ArduCopter "
                           "defaults these channels to 20).", integer=True)
    map_roll: int = param("RCMAP_ROLL", 1, "", 1, 16, "Input channel of roll.", integer=True)
    map_pitch: int = param("RCMAP_PITCH", 2, "", 1, 16, "Input channel of pitch.", integer=True)
    map_throttle: int = param("RCMAP_THROTTLE", 3, "", 1, 16, "Input channel of throttle.", integer=True)
    map_yaw: int = param("RCMAP_YAW", 4, "", 1, 16, "Input channel of yaw.", integer=True)


def pwm_to_stick(pwm: float, lo: float, trim: float, hi: float, dead_zone: float) -> float:
    """A centred stick's pulse (µs) -> deflection in [-1, 1] (ArduPilot ``pwm_to_angle_dz_trim``).

    The pulse is clamped to [lo, hi]; within ``dead_zone`` µs of ``trim`` it reads 0, and
    beyond it the rest of each half is rescaled so that lo and hi still read -1 and +1.
    """
    p = min(max(pwm, lo), hi)
    top = trim + dead_zone
    bottom = trim - dead_zone
    if p > top and hi > top:
        return (p - top) / (hi - top)
    if p < bottom and bottom > lo:
        return (p - bottom) / (bottom - lo)
    return 0.0


def pwm_to_throttle(pwm: float, lo: float, hi: float) -> float:
    """Throttle pulse (µs) -> [0, 1] over [lo, hi], clamped."""
    if hi <= lo:
        return 0.0
    return min(max((pwm - lo) / (hi - lo), 0.0), 1.0)


def _as_int(v: Any) -> int | None:
    """``v`` as an int if it is a finite, whole number; else None."""
    if isinstance(v, bool):
        return None
    if isinstance(v, int):
        return v
    if isinstance(v, float) and math.isfinite(v) and v == int(v):
        return int(v)
    return None


@dataclass(slots=True)
class RcStats:
    """Counters of the receiver: messages taken, messages ignored (not for us, z < 0, disabled) and values rejected."""

    overrides: int = 0
    manual_controls: int = 0
    ignored: int = 0
    rejected: int = 0


class _Link(Protocol):
    sysid: int

    def register(self, msg_type: str, handler: Callable[[Any, Any], None]) -> None: ...


class RcReceiver:
    """Per-channel RC overrides from MAVLink, read as normalised sticks.

    ``now_us`` is the injected clock (µs); ``sysid`` this vehicle's system id (MANUAL_CONTROL
    is taken only when addressed to it; by default the link's, once :meth:`register` is
    called); ``gcs_sysid``, if given, the only sender system whose overrides are taken
    (ArduPilot's SYSID_MYGCS check).
    """

    def __init__(self, params: RcParams, now_us: Callable[[], int], sysid: Callable[[], int] | None = None,
                 gcs_sysid: Callable[[], int] | None = None) -> None:
        self.params = params
        self._now_us = now_us
        self._sysid = sysid
        self._gcs_sysid = gcs_sysid
        self._value = [0] * N_CHANNELS  # PWM µs; 0 = no override
        self._time_us = [0] * N_CHANNELS
        self.stats = RcStats()
        self.ever_valid = False  # all four sticks have been live at least once

    # -- MAVLink -----------------------------------------------------------------------------
    def register(self, link: _Link) -> None:
        """Take RC_CHANNELS_OVERRIDE and MANUAL_CONTROL from ``link`` (a :class:`~fcu.mavlink.link.GcsLink`)."""
        if self._sysid is None:
            self._sysid = lambda: link.sysid
        link.register("RC_CHANNELS_OVERRIDE", self.handle_rc_channels_override)
        link.register("MANUAL_CONTROL", self.handle_manual_control)

    def _from_our_gcs(self, msg: Any) -> bool:
        if self._gcs_sysid is None:
            return True
        try:
            return int(msg.get_srcSystem()) == self._gcs_sysid()
        except (AttributeError, TypeError, ValueError):
            return False

    def handle_rc_channels_override(self, channel: object, msg: Any) -> None:
        """RC_CHANNELS_OVERRIDE: set, keep or release each of the 18 channels (see the module docstring)."""
        if not self._from_our_gcs(msg) or self.params.override_time == 0:
            self.stats.ignored += 1
            return
        now = self._now_us()
        for i in range(N_CHANNELS):
            raw = _as_int(getattr(msg, f"chan{i + 1}_raw", 0 if i >= N_PRIMARY_OVERRIDE else UINT16_MAX))
            if raw is None:
                self.stats.rejected += 1
                continue
            if i < N_PRIMARY_OVERRIDE:
                if raw == UINT16_MAX:
                    continue
                if raw == 0:
                    self._release(i)
                    continue
            else:
                if raw in (0, UINT16_MAX):
                    continue
                if raw == RELEASE_HIGH_CHANNELS:
                    self._release(i)
                    continue
            self._set(i, raw, now)
        self.stats.overrides += 1

    def handle_manual_control(self, channel: object, msg: Any) -> None:
        """MANUAL_CONTROL: x, y, z, r onto the pitch (reversed), roll, throttle and yaw channels."""
        target = _as_int(getattr(msg, "target", None))
        sysid = self._sysid() if self._sysid is not None else None
        if target is None or target != sysid or not self._from_our_gcs(msg) or self.params.override_time == 0:
            self.stats.ignored += 1
            return
        z = getattr(msg, "z", INT16_MAX)
        z_int = _as_int(z)
        if z_int is not None and z_int < 0:  # a copter does not do negative thrust: the packet is dropped
            self.stats.ignored += 1
            return
        now = self._now_us()
        p = self.params
        lo, _, hi = self._range()
        self._manual_axis(p.map_roll, getattr(msg, "y", INT16_MAX), lo, hi, now, centred=True, reverse=False)
        self._manual_axis(p.map_pitch, getattr(msg, "x", INT16_MAX), lo, hi, now, centred=True, reverse=True)
        self._manual_axis(p.map_throttle, z, lo, hi, now, centred=False, reverse=False)
        self._manual_axis(p.map_yaw, getattr(msg, "r", INT16_MAX), lo, hi, now, centred=True, reverse=False)
        self.stats.manual_controls += 1

    def _manual_axis(self, ch: int, value: Any, lo: int, hi: int, now: int, centred: bool, reverse: bool) -> None:
        i = ch - 1
        if not 0 <= i < N_CHANNELS:
            return
        v = _as_int(value)
        if v is None:
            self.stats.rejected += 1
            return
        if v == INT16_MAX:  # the axis is invalid: its channel is released (ArduPilot sets override 0)
            self._release(i)
            return
        if reverse:
            v = -v
        if centred:
            v = min(max(v, -MANUAL_AXIS_MAX), MANUAL_AXIS_MAX)
            frac = (v + MANUAL_AXIS_MAX) / (2.0 * MANUAL_AXIS_MAX)
        else:
            v = min(max(v, 0), MANUAL_AXIS_MAX)
            frac = v / MANUAL_AXIS_MAX
        self._set(i, round(lo + (hi - lo) * frac), now)

    # -- channel store -----------------------------------------------------------------------
    def _set(self, i: int, pwm: int, now: int) -> None:
        if not PWM_ABS_MIN_US <= pwm <= PWM_ABS_MAX_US:
            self.stats.rejected += 1  # not a stick pulse; the old value ages out as before
            return
        self._value[i] = pwm
        self._time_us[i] = now

    def _release(self, i: int) -> None:
        self._value[i] = 0
        self._time_us[i] = 0

    def _live(self, i: int, now_us: int) -> bool:
        if self._value[i] == 0:
            return False
        timeout = self.params.override_time
        if timeout < 0:
            return True
        if timeout == 0:
            return False
        return now_us - self._time_us[i] < timeout * US_PER_S

    def pwm(self, channel: int, now_us: int) -> int | None:
        """The live override of ``channel`` (1-based) in µs, or None (none, released or timed out)."""
        i = channel - 1
        if not 0 <= i < N_CHANNELS or not self._live(i, now_us):
            return None
        return self._value[i]

    def _range(self) -> tuple[int, int, int]:
        """(RC_MIN, RC_TRIM, RC_MAX), or the defaults when they are not ordered min < trim < max."""
        p = self.params
        if p.pwm_min < p.pwm_trim < p.pwm_max:
            return p.pwm_min, p.pwm_trim, p.pwm_max
        return _DEFAULT_MIN, _DEFAULT_TRIM, _DEFAULT_MAX

    def read(self, now_us: int) -> RcInput:
        """The sticks at ``now_us`` (µs); ``valid`` only while roll, pitch, throttle and yaw all hold live overrides.

        When not valid the sticks read neutral (centred, throttle 0): the modes must not fly
        them, and the vehicle's RC failsafe acts on ``valid``.
        """
        p = self.params
        chans = (p.map_roll - 1, p.map_pitch - 1, p.map_throttle - 1, p.map_yaw - 1)
        t_last = max((self._time_us[i] for i in chans if 0 <= i < N_CHANNELS), default=0)
        if not all(0 <= i < N_CHANNELS and self._live(i, now_us) for i in chans):
            return RcInput(t_us=t_last, valid=False)
        self.ever_valid = True
        lo, trim, hi = self._range()
        dz = max(0, p.dead_zone)
        r, pt, t, y = (self._value[i] for i in chans)
        return RcInput(
            t_us=t_last,
            roll=pwm_to_stick(r, lo, trim, hi, dz),
            pitch=pwm_to_stick(pt, lo, trim, hi, dz),
            yaw=pwm_to_stick(y, lo, trim, hi, dz),
            throttle=pwm_to_throttle(t, lo, hi),
            valid=True,
        )
