"""The failsafes that answer a lost ground station or radio, a low battery and a geofence breach (ArduCopter's).

Parameters keep ArduCopter's names, units, values and (where they fit this vehicle) defaults:

- ground station: ``FS_GCS_ENABLE``, ``FS_GCS_TIMEOUT``, with ``SYSID_MYGCS`` naming whose heartbeat
  counts (fcu/gcs.py: only that system id's, as in ArduCopter; MAVSDK is 245, QGroundControl and
  MAVProxy 255); armed only once such a heartbeat has been seen, as ArduCopter's;
- radio (RC): ``FS_THR_ENABLE``. RC comes over MAVLink here (RC_CHANNELS_OVERRIDE, MANUAL_CONTROL:
  fcu/rc.py), so "the radio is lost" means the four stick overrides lapsed (``RC_OVERRIDE_TIME``)
  after they were live while armed; a vehicle flown by missions and commands alone, which never had
  sticks, has nothing to lose (ArduCopter, which expects a receiver, refuses to arm without one);
  ``FS_OPTIONS`` 1 continues AUTO and 4 continues GUIDED on it, as ArduCopter's;
- thrust loss: a motor above 90 % of full throttle for 1 s in flight is reported as ArduCopter's
  "Potential thrust loss (motor N)" (a weak or failing rotor: the others cannot share its load any
  more); ``ARM_THRLOSS_ACT`` then stows the manipulator (1) and also releases the package (2), or
  does nothing (0, the default: dropping a package is the operator's decision);
- battery: ``BATT_LOW_VOLT``, ``BATT_CRT_VOLT`` (the voltage must stay below for ``BATT_LOW_TIMER``:
  a sag during a climb is not a failsafe; ArduCopter does the same with the raw voltage),
  ``BATT_LOW_MAH``, ``BATT_CRT_MAH`` (remaining capacity of ``BATT_CAPACITY``, at once),
  ``BATT_FS_LOW_ACT``, ``BATT_FS_CRT_ACT``; critical is checked before low, and each level acts once;
- geofence: ``FENCE_ENABLE``, ``FENCE_TYPE`` (bitmask, ArduCopter's: 1 maximum altitude, 2 circle
  about home, 4 the stored inclusion / exclusion polygons and circles; 8, the minimum altitude, is
  not built), ``FENCE_RADIUS``, ``FENCE_ALT_MAX``, ``FENCE_MARGIN``, ``FENCE_ACTION``,
  ``FENCE_OPTIONS`` (bit 1, value 2: the inclusion zones allow their union instead of their
  intersection). The stored fence is uploaded as the MAVLink mission type FENCE
  (:mod:`fcu.mission.fence`, checked whole before it replaces the old one; accepted while armed, as
  ArduPilot does, and flown from the next failsafe update); the vehicle measures itself against it in
  :mod:`fcu.fence` and passes the result in as :attr:`FailsafeInputs.fence_zone`: breached outside an
  inclusion zone (outside all of them with FENCE_OPTIONS 2) or inside an exclusion zone. Every fence
  type is a distance outside its limit (m; negative inside), all through the same path: a breach acts
  once, and again each 20 m further out (if a pilot or a script takes over and keeps going); 100 m
  outside the vehicle lands where it is (ArduCopter's AC_Fence backup and give-up distances); the
  fence re-arms when the vehicle is back inside every fence by ``FENCE_MARGIN``, and arming needs the
  vehicle inside by ``FENCE_MARGIN`` (ArduCopter clears a polygon breach on the boundary itself and has
  no backup distance for it; here all fence types behave alike).

:class:`FailsafeMonitor` is pure bookkeeping: each update takes the vehicle's view and returns the
failsafes that have just triggered, with the action asked for; the vehicle (fcu/copter.py) turns an
action into a mode (RTL needs home and a position, else LAND; BRAKE needs a position, else LAND); a
landing goes on instead when FS_OPTIONS says so (8), as in ArduCopter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

from fcu.fence import ZoneDistance
from fcu.params import param

US_PER_S = 1_000_000


class Action(Enum):
    NONE = "none"
    LAND = "LAND"
    RTL = "RTL"
    BRAKE = "BRAKE"  # BRAKE, or LAND without a position
    TERMINATE = "terminate"  # motors off at once


_GCS_ACTIONS = {0: Action.NONE, 1: Action.RTL, 3: Action.RTL, 4: Action.LAND, 5: Action.LAND, 6: Action.RTL,
                7: Action.BRAKE}
_BATT_ACTIONS = {0: Action.NONE, 1: Action.LAND, 2: Action.RTL, 3: Action.RTL, 4: Action.LAND, 5: Action.TERMINATE,
                 6: Action.RTL, 7: Action.BRAKE}
_FENCE_ACTIONS = {0: Action.NONE, 1: Action.RTL, 2: Action.LAND, 4: Action.BRAKE}
_THR_ACTIONS = {0: Action.NONE, 1: Action.RTL, 2: Action.RTL, 3: Action.LAND, 4: Action.RTL, 5: Action.LAND,
                6: Action.RTL, 7: Action.BRAKE}
FS_THR_CONTINUE_AUTO = 2  # FS_THR_ENABLE 2: RTL, but AUTO continues its mission (ArduCopter's older spelling)
FS_OPT_CONTINUE_AUTO_RC = 1  # FS_OPTIONS bit 0 (RC_CONTINUE_IF_AUTO)
FS_OPT_CONTINUE_GUIDED_RC = 4  # FS_OPTIONS bit 2 (RC_CONTINUE_IF_GUIDED)
FS_OPT_CONTINUE_AUTO_GCS = 2  # FS_OPTIONS bit 1 (ArduCopter's FailsafeOption GCS_CONTINUE_IF_AUTO)
FS_OPT_CONTINUE_LANDING = 8  # FS_OPTIONS bit 3 (CONTINUE_IF_LANDING): a landing goes on whatever the failsafe
_BATT_ACT_VALUES = ((0, "none"), (1, "LAND"), (2, "RTL"), (3, "SmartRTL or RTL"), (4, "SmartRTL or LAND"),
                    (5, "terminate"), (6, "auto DO_LAND_START or RTL"), (7, "BRAKE or LAND"))
THRUST_LOSS_FRAC = 0.9  # a motor's throttle (0..1) above this ...
THRUST_LOSS_S = 1.0  # ... for this long in flight is a potential thrust loss (ArduCopter's thrust_loss_check), s
THRLOSS_STOW = 1  # ARM_THRLOSS_ACT values
THRLOSS_STOW_RELEASE = 2
FENCE_ALT = 1
FENCE_CIRCLE = 2
FENCE_POLYGON = 4  # the stored inclusion / exclusion polygons and circles (ArduCopter's "Polygon")
FENCE_OPT_UNION = 2  # FENCE_OPTIONS bit 1: the inclusion zones allow their union (AC_Fence INCLUSION_UNION)
FENCE_BACKUP_M = 20.0  # a breach acts again 20 m further out (ArduPilot's AC_Fence backup distances)
FENCE_GIVE_UP_M = 100.0  # this far outside, the vehicle lands where it is (ArduCopter's give-up distance)


@dataclass
class FailsafeParams:
    """GCS, radio, battery and geofence failsafe parameters (ArduCopter names and values)."""

    gcs_enable: int = param("FS_GCS_ENABLE", 0, "", 0, 7, "Action when the ground station's heartbeat is lost "
                            "for FS_GCS_TIMEOUT (SmartRTL is not built: its values fall back as ArduCopter's do).",
                            integer=True, values=((0, "disabled"), (1, "RTL"), (3, "SmartRTL or RTL"),
                                                  (4, "SmartRTL or LAND"), (5, "LAND"),
                                                  (6, "auto DO_LAND_START or RTL"), (7, "BRAKE or LAND")))
    gcs_timeout: float = param("FS_GCS_TIMEOUT", 5, "s", 2, 120, "Heartbeat silence that counts as a lost "
                               "ground station.")
    thr_enable: int = param("FS_THR_ENABLE", 1, "", 0, 7, "Action when the pilot's RC (its MAVLink overrides) "
                            "lapses in flight after it was live while armed (SmartRTL is not built: its values "
                            "fall back as ArduCopter's do).", integer=True,
                            values=((0, "disabled"), (1, "RTL"), (2, "continue AUTO, else RTL"), (3, "LAND"),
                                    (4, "SmartRTL or RTL"), (5, "SmartRTL or LAND"), (6, "auto DO_LAND_START or RTL"),
                                    (7, "BRAKE or LAND")))
    options: int = param("FS_OPTIONS", 0, "", 0, 15, "Bitmask, ArduCopter's bits: 1 continue AUTO on an RC "
                         "failsafe, 2 continue AUTO on a GCS failsafe, 4 continue GUIDED on an RC failsafe, "
                         "8 continue a landing on any failsafe (its higher bits are not built).",
                         integer=True, values=((0, "none"), (1, "continue AUTO on RC failsafe"),
                                               (2, "continue AUTO on GCS failsafe"),
                                               (4, "continue GUIDED on RC failsafe"), (8, "continue if landing")))
    batt_low_volt: float = param("BATT_LOW_VOLT", 0, "V", 0, 100, "Low-battery voltage (0: no voltage check); "
                                 "the voltage must stay below it for BATT_LOW_TIMER.")
    batt_crt_volt: float = param("BATT_CRT_VOLT", 0, "V", 0, 100, "Critical-battery voltage (0: no check).")
    batt_low_mah: float = param("BATT_LOW_MAH", 0, "mAh", 0, 1e6, "Low-battery remaining capacity (0: no check).")
    batt_crt_mah: float = param("BATT_CRT_MAH", 0, "mAh", 0, 1e6, "Critical-battery remaining capacity "
                                "(0: no check).")
    batt_capacity: float = param("BATT_CAPACITY", 0, "mAh", 0, 1e6, "Capacity of the battery, for the "
                                 "remaining-capacity checks and the remaining percentage (0: unknown).")
    batt_low_timer: float = param("BATT_LOW_TIMER", 10, "s", 0, 120, "How long the voltage must stay below a "
                                  "threshold before the failsafe (0 disables the voltage checks, as ArduPilot's).")
    batt_fs_low_act: int = param("BATT_FS_LOW_ACT", 0, "", 0, 7, "Action at low battery.", integer=True,
                                 values=_BATT_ACT_VALUES)
    batt_fs_crt_act: int = param("BATT_FS_CRT_ACT", 0, "", 0, 7, "Action at critical battery.", integer=True,
                                 values=_BATT_ACT_VALUES)
    thrloss_act: int = param("ARM_THRLOSS_ACT", 0, "", 0, 2, "What the manipulator does at a potential thrust "
                             "loss (a motor above 90 % for 1 s in flight).", integer=True,
                             values=((0, "nothing"), (1, "stow the arm"), (2, "stow the arm, release the package")))
    fence_enable: int = param("FENCE_ENABLE", 0, "", 0, 1, "Geofence on.", integer=True,
                              values=((0, "off"), (1, "on")))
    fence_type: int = param("FENCE_TYPE", 7, "", 1, 7, "Bitmask: 1 maximum altitude, 2 circle about home, "
                            "4 the inclusion / exclusion polygons and circles uploaded as the MAVLink fence "
                            "(ArduCopter's 'Polygon'; 8, minimum altitude, is not built).", integer=True,
                            values=((1, "altitude"), (2, "circle"), (3, "altitude and circle"), (4, "polygon"),
                                    (5, "altitude and polygon"), (6, "circle and polygon"), (7, "all")))
    fence_radius: float = param("FENCE_RADIUS", 300, "m", 30, 10000, "Radius of the circular fence about home.")
    fence_alt_max: float = param("FENCE_ALT_MAX", 100, "m", 10, 1000, "Maximum altitude above home.")
    fence_margin: float = param("FENCE_MARGIN", 2, "m", 1, 10, "Distance inside the fence that counts as back "
                                "inside after a breach, and inside which arming is allowed.")
    fence_action: int = param("FENCE_ACTION", 1, "", 0, 4, "Action at a breach.", integer=True,
                              values=((0, "report only"), (1, "RTL or LAND"), (2, "LAND"), (4, "BRAKE or LAND")))
    fence_options: int = param("FENCE_OPTIONS", 0, "", 0, 2, "Bitmask, ArduCopter's bit 1: 2 the allowed area is "
                               "the union of the inclusion polygons and circles (breached only outside all of "
                               "them), else their intersection (outside any). Its bits 0 and 2 are not built.",
                               integer=True, values=((0, "intersection of inclusion zones"),
                                                     (2, "union of inclusion zones")))


class FailsafeInputs(NamedTuple):
    """One update's view: time (µs), armed, flying, the last GCS heartbeat (µs, None: never), the battery
    (V, mAh drawn; None: no monitor), the position relative to home (NED m; None: no home or position),
    how far outside the stored fence's zones the vehicle is (:class:`~fcu.fence.ZoneDistance`, m; None:
    no zones, no origin or no position), and whether the pilot's RC is live."""

    now_us: int
    armed: bool
    flying: bool
    gcs_heartbeat_us: int | None
    voltage_v: float | None
    consumed_mah: float | None
    rel_home_ned_m: tuple[float, float, float] | None
    fence_zone: ZoneDistance | None = None
    rc_ok: bool = False  # the pilot's four stick channels hold live overrides (fcu/rc.py ``valid``)
    motor_throttle: tuple[float, ...] = ()  # each motor's throttle, 0..1 (empty: not flying or no motors)


class Trigger(NamedTuple):
    """A failsafe that has just triggered: which (``"gcs"``, ``"radio"``, ``"thrust loss"``, ``"battery low"``,
    ``"battery critical"``, ``"fence"``; ``"... cleared"`` when one ends), the action asked for, and the
    words for the STATUSTEXT."""

    kind: str
    action: Action
    text: str


def fence_breach(p: FailsafeParams, rel: tuple[float, float, float] | None, margin_m: float = 0.0,
                 zone: ZoneDistance | None = None) -> str | None:
    """Which fence the vehicle is beyond, ``margin_m`` inside each limit, in words short enough for a
    STATUSTEXT (50 characters with its prefix); None when inside. ``rel``: NED m from home (None: the
    altitude and circle fences are not looked at); ``zone``: the stored zones' verdict (polygon fence)."""
    if rel is not None:
        if p.fence_type & FENCE_ALT and -rel[2] > p.fence_alt_max - margin_m:
            return f"altitude {-rel[2]:.1f} m > {p.fence_alt_max:g} m"
        if p.fence_type & FENCE_CIRCLE and math.hypot(rel[0], rel[1]) > p.fence_radius - margin_m:
            return f"{math.hypot(rel[0], rel[1]):.1f} m from home > {p.fence_radius:g} m"
    if zone is not None and p.fence_type & FENCE_POLYGON:
        return zone.words(margin_m)
    return None


def fence_outside(p: FailsafeParams, rel: tuple[float, float, float] | None,
                  zone: ZoneDistance | None) -> dict[str, float]:
    """How far outside each enabled fence the vehicle is, m (negative: inside by that much), by fence:
    ``"alt"`` (above FENCE_ALT_MAX), ``"circle"`` (beyond FENCE_RADIUS from home), ``"polygon"`` (the zones)."""
    out: dict[str, float] = {}
    if rel is not None:
        if p.fence_type & FENCE_ALT:
            out["alt"] = -rel[2] - p.fence_alt_max
        if p.fence_type & FENCE_CIRCLE:
            out["circle"] = math.hypot(rel[0], rel[1]) - p.fence_radius
    if zone is not None and p.fence_type & FENCE_POLYGON:
        out["polygon"] = zone.outside_m
    return out


class FailsafeMonitor:
    """Edge-triggered GCS, radio, battery and fence failsafes over :class:`FailsafeParams`."""

    def __init__(self, params: FailsafeParams) -> None:
        self.params = params
        self.gcs_lost = False
        self.rc_seen = False  # the pilot's RC was live since arming
        self.rc_lost = False
        self.thrust_loss = False  # reported since arming
        self._hi_since: int | None = None
        self.batt_level = 0  # 0 fine, 1 low, 2 critical (acted on; never goes back down in flight)
        self.fence_breached = False
        self._backup: dict[str, float] = {}  # per fence (fence_outside's keys): m outside at which a breach acts again
        self._gave_up = False
        self._why = ""
        self._low_since: int | None = None
        self._crt_since: int | None = None
        self._mah_offset = 0.0

    def reset_battery(self, consumed_mah: float | None) -> None:
        """MAV_CMD_BATTERY_RESET: the battery is full again from now (the charge drawn so far no longer counts)."""
        self._mah_offset = consumed_mah or 0.0
        self.batt_level = 0
        self._low_since = self._crt_since = None

    def consumed_mah(self, raw_mah: float | None) -> float | None:
        return None if raw_mah is None else raw_mah - self._mah_offset

    def remaining_pct(self, raw_mah: float | None) -> int:
        """Remaining capacity, % of BATT_CAPACITY (-1: unknown), as BATTERY_STATUS reports it."""
        cap = self.params.batt_capacity
        used = self.consumed_mah(raw_mah)
        if cap <= 0 or used is None:
            return -1
        return max(0, min(100, round(100.0 * (1.0 - used / cap))))

    def update(self, inp: FailsafeInputs) -> list[Trigger]:
        p = self.params
        out: list[Trigger] = []
        now = inp.now_us
        if not inp.armed:
            self.gcs_lost = False
            self.rc_seen = self.rc_lost = False
            self.thrust_loss = False
            self._hi_since = None
            self.fence_breached = False
            self._gave_up = False
            self._low_since = self._crt_since = None
            return out
        # -- ground station
        hb = inp.gcs_heartbeat_us
        if p.gcs_enable and hb is not None:
            silent = now - hb > p.gcs_timeout * US_PER_S
            if silent and not self.gcs_lost:
                self.gcs_lost = True
                out.append(Trigger("gcs", _GCS_ACTIONS.get(p.gcs_enable, Action.RTL),
                                   f"GCS failsafe: no heartbeat for {p.gcs_timeout:g} s"))
            elif not silent and self.gcs_lost:
                self.gcs_lost = False
                out.append(Trigger("gcs cleared", Action.NONE, "GCS failsafe cleared"))
        # -- radio: only a pilot who had the sticks can lose them
        if inp.rc_ok:
            self.rc_seen = True
            if self.rc_lost:
                self.rc_lost = False
                out.append(Trigger("radio cleared", Action.NONE, "Radio failsafe cleared"))
        elif self.rc_seen and not self.rc_lost and p.thr_enable:
            self.rc_lost = True
            out.append(Trigger("radio", _THR_ACTIONS.get(p.thr_enable, Action.RTL), "Radio failsafe: RC lost"))
        # -- thrust loss: one motor pinned near full throttle
        thr = inp.motor_throttle
        if inp.flying and thr and max(thr) > THRUST_LOSS_FRAC:
            if self._hi_since is None:
                self._hi_since = now
            elif now - self._hi_since >= THRUST_LOSS_S * US_PER_S and not self.thrust_loss:
                self.thrust_loss = True
                motor = max(range(len(thr)), key=thr.__getitem__) + 1
                out.append(Trigger("thrust loss", Action.NONE, f"Potential thrust loss (motor {motor})"))
        else:
            self._hi_since = None
        # -- battery
        level = self._battery_level(inp)
        if level > self.batt_level:
            self.batt_level = level
            kind = "battery critical" if level == 2 else "battery low"
            act = _BATT_ACTIONS.get(p.batt_fs_crt_act if level == 2 else p.batt_fs_low_act, Action.NONE)
            out.append(Trigger(kind, act, f"Battery failsafe: {kind.split()[1]} ({self._why})"))
        # -- fence
        if p.fence_enable and inp.flying:
            rel, zone = inp.rel_home_ned_m, inp.fence_zone
            outs = fence_outside(p, rel, zone)
            if outs:
                out += self._fence_update(p, rel, zone, outs)
        return out

    def _fence_update(self, p: FailsafeParams, rel: tuple[float, float, float] | None, zone: ZoneDistance | None,
                      outs: dict[str, float]) -> list[Trigger]:
        """The fence's part of :meth:`update`; ``outs``: :func:`fence_outside`, not empty."""
        outside = max(0.0, *outs.values())
        if not self.fence_breached:
            why = fence_breach(p, rel, 0.0, zone)
            if why is None:
                return []
            self.fence_breached = True
            self._backup = {kind: d + FENCE_BACKUP_M for kind, d in outs.items()}
            return [Trigger("fence", _FENCE_ACTIONS.get(p.fence_action, Action.RTL), f"Fence breach: {why}")]
        for kind, d in outs.items():  # a fence that appeared during the breach (uploaded, enabled) starts here
            self._backup.setdefault(kind, d + FENCE_BACKUP_M)
        if fence_breach(p, rel, p.fence_margin, zone) is None:
            self.fence_breached = False
            self._gave_up = False
            return [Trigger("fence cleared", Action.NONE, "Fence breach cleared")]
        if outside > FENCE_GIVE_UP_M and not self._gave_up:
            self._gave_up = True
            return [Trigger("fence", Action.LAND, f"Fence: {outside:.0f} m outside, landing")]
        if not self._gave_up and any(d > self._backup[kind] for kind, d in outs.items()):
            # still going out (the pilot or a script took over after the first action): act again
            for kind, d in outs.items():
                self._backup[kind] = max(d, self._backup[kind] - FENCE_BACKUP_M) + FENCE_BACKUP_M
            return [Trigger("fence", _FENCE_ACTIONS.get(p.fence_action, Action.RTL),
                            f"Fence breach again: {outside:.0f} m outside")]
        return []

    def _battery_level(self, inp: FailsafeInputs) -> int:
        p = self.params
        now = inp.now_us
        v = inp.voltage_v
        used = self.consumed_mah(inp.consumed_mah)
        remaining = p.batt_capacity - used if used is not None and p.batt_capacity > 0 else None
        self._why = ""
        timer_us = p.batt_low_timer * US_PER_S
        voltage_checks = v is not None and p.batt_low_timer > 0
        # critical first; a voltage must stay below its threshold for the timer, a capacity acts at once
        for level, volt, mah, since in ((2, p.batt_crt_volt, p.batt_crt_mah, "_crt_since"),
                                        (1, p.batt_low_volt, p.batt_low_mah, "_low_since")):
            if voltage_checks and volt > 0 and v < volt:
                t0 = getattr(self, since)
                if t0 is None:
                    setattr(self, since, now)
                elif now - t0 > timer_us:
                    self._why = f"{v:.1f} V below {volt:g} V"
                    return level
            else:
                setattr(self, since, None)
            if remaining is not None and mah > 0 and remaining < mah:
                self._why = f"{remaining:.0f} mAh left, below {mah:g}"
                return level
        return 0
