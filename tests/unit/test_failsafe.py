"""The GCS, radio, battery and geofence failsafes' bookkeeping (fcu/failsafe.py): when each triggers, once,
and clears."""

from __future__ import annotations

from fcu.failsafe import Action, FailsafeInputs, FailsafeMonitor, FailsafeParams, fence_breach

S = 1_000_000


def inputs(t_s: float, armed=True, flying=True, hb_s: float | None = None, volt=50.0, mah=0.0,
           rel=(0.0, 0.0, -5.0)) -> FailsafeInputs:
    return FailsafeInputs(round(t_s * S), armed, flying, None if hb_s is None else round(hb_s * S), volt, mah, rel)


def test_gcs_failsafe_needs_a_heartbeat_seen_triggers_once_after_the_timeout_and_clears():
    m = FailsafeMonitor(FailsafeParams(gcs_enable=1, gcs_timeout=5))
    assert m.update(inputs(100.0)) == []  # never heard a ground station: nothing to lose
    assert m.update(inputs(5.0, hb_s=0.0)) == []  # exactly the timeout: not yet
    (t,) = m.update(inputs(5.1, hb_s=0.0))
    assert (t.kind, t.action) == ("gcs", Action.RTL) and "no heartbeat for 5 s" in t.text
    assert m.update(inputs(9.0, hb_s=0.0)) == []  # once
    (t,) = m.update(inputs(9.5, hb_s=9.4))
    assert t.kind == "gcs cleared"
    m2 = FailsafeMonitor(FailsafeParams(gcs_enable=5))
    assert m2.update(inputs(10.0, hb_s=0.0))[0].action == Action.LAND
    assert FailsafeMonitor(FailsafeParams(gcs_enable=0)).update(inputs(10.0, hb_s=0.0)) == []
    assert m.update(inputs(50.0, armed=False, hb_s=0.0)) == [] and not m.gcs_lost


def test_radio_failsafe_only_after_the_sticks_were_live_while_armed_once_and_clears():
    m = FailsafeMonitor(FailsafeParams())  # FS_THR_ENABLE 1 (RTL), ArduCopter's default
    assert m.update(inputs(1.0)._replace(rc_ok=False)) == []  # never had sticks (missions, GUIDED): no failsafe
    assert m.update(inputs(2.0)._replace(rc_ok=True)) == []
    (t,) = m.update(inputs(3.0)._replace(rc_ok=False))
    assert (t.kind, t.action, t.text) == ("radio", Action.RTL, "Radio failsafe: RC lost")
    assert m.update(inputs(4.0)._replace(rc_ok=False)) == []  # once
    (t,) = m.update(inputs(5.0)._replace(rc_ok=True))
    assert t.kind == "radio cleared"
    assert m.update(inputs(6.0, armed=False)._replace(rc_ok=True)) == [] and not m.rc_seen
    assert m.update(inputs(7.0)._replace(rc_ok=False)) == []  # a new arming: the sticks must be live first
    land = FailsafeMonitor(FailsafeParams(thr_enable=3))
    land.update(inputs(1.0)._replace(rc_ok=True))
    assert land.update(inputs(2.0)._replace(rc_ok=False))[0].action == Action.LAND
    off = FailsafeMonitor(FailsafeParams(thr_enable=0))
    off.update(inputs(1.0)._replace(rc_ok=True))
    assert off.update(inputs(2.0)._replace(rc_ok=False)) == []


def test_a_voltage_sag_shorter_than_the_timer_is_not_a_failsafe_but_a_held_low_voltage_is():
    p = FailsafeParams(batt_low_volt=44.4, batt_crt_volt=42.0, batt_low_timer=10, batt_fs_low_act=2,
                       batt_fs_crt_act=1)
    m = FailsafeMonitor(p)
    assert m.update(inputs(0.0, volt=43.0)) == []
    assert m.update(inputs(9.0, volt=43.0)) == []
    assert m.update(inputs(9.5, volt=45.0)) == []  # back above: the timer starts again
    assert m.update(inputs(19.0, volt=43.0)) == []
    assert m.update(inputs(29.0, volt=43.0)) == []
    (t,) = m.update(inputs(29.1, volt=43.0))
    assert (t.kind, t.action) == ("battery low", Action.RTL) and "43.0 V below 44.4 V" in t.text
    assert m.update(inputs(30.0, volt=41.0)) == []  # critical needs its own 10 s
    (t,) = m.update(inputs(40.1, volt=41.0))
    assert (t.kind, t.action) == ("battery critical", Action.LAND)
    assert m.update(inputs(60.0, volt=50.0)) == [] and m.batt_level == 2  # a battery does not recover in flight


def test_remaining_capacity_checks_act_at_once_and_a_battery_reset_clears_them():
    p = FailsafeParams(batt_capacity=10000, batt_low_mah=3000, batt_crt_mah=1000, batt_fs_low_act=2,
                       batt_fs_crt_act=5)
    m = FailsafeMonitor(p)
    assert m.update(inputs(0.0, mah=6999)) == [] and m.remaining_pct(6999) == 30
    assert m.update(inputs(1.0, mah=7001))[0].kind == "battery low"
    assert m.update(inputs(2.0, mah=9001))[0].action == Action.TERMINATE
    m.reset_battery(9001)
    assert m.batt_level == 0 and m.remaining_pct(9001) == 100 and m.consumed_mah(9500) == 499
    assert m.update(inputs(3.0, mah=9500)) == []
    assert FailsafeMonitor(FailsafeParams()).remaining_pct(100) == -1  # capacity unknown


def test_fence_breaches_act_once_in_flight_and_clear_inside_the_margin():
    p = FailsafeParams(fence_enable=1, fence_type=3, fence_radius=30, fence_alt_max=20, fence_margin=2,
                       fence_action=1)
    m = FailsafeMonitor(p)
    assert m.update(inputs(0.0, rel=(29.0, 0.0, -5.0))) == []
    (t,) = m.update(inputs(1.0, rel=(30.5, 0.0, -5.0)))
    assert (t.kind, t.action) == ("fence", Action.RTL) and "30.5 m from home > 30 m" in t.text
    assert m.update(inputs(2.0, rel=(29.0, 0.0, -5.0))) == []  # inside, but not by the margin yet
    assert m.update(inputs(3.0, rel=(27.9, 0.0, -5.0)))[0].kind == "fence cleared"
    (t,) = m.update(inputs(4.0, rel=(0.0, 0.0, -20.5)))
    assert "altitude 20.5 m > 20 m" in t.text
    assert FailsafeMonitor(p).update(inputs(5.0, flying=False, rel=(50.0, 0.0, 0.0))) == []  # on the ground: none
    p.fence_type = 2  # circle only: altitude ignored
    assert fence_breach(p, (0.0, 0.0, -500.0)) is None and fence_breach(p, (0.0, 31.0, 0.0)) is not None
    p.fence_action = 4
    m2 = FailsafeMonitor(p)
    assert m2.update(inputs(0.0, rel=(0.0, 31.0, -5.0)))[0].action == Action.BRAKE
    assert FailsafeMonitor(FailsafeParams()).update(inputs(0.0, rel=(1e4, 0.0, -500.0))) == []  # fence off


def test_a_breach_acts_again_twenty_metres_further_out_and_lands_a_hundred_metres_out():
    p = FailsafeParams(fence_enable=1, fence_type=2, fence_radius=30, fence_action=1)
    m = FailsafeMonitor(p)
    assert m.update(inputs(0.0, rel=(31.0, 0.0, -5.0)))[0].action == Action.RTL
    assert m.update(inputs(1.0, rel=(50.0, 0.0, -5.0))) == []  # within the 20 m backup
    (t,) = m.update(inputs(2.0, rel=(51.5, 0.0, -5.0)))
    assert t.kind == "fence" and t.action == Action.RTL and "again" in t.text
    assert m.update(inputs(3.0, rel=(70.0, 0.0, -5.0))) == []
    (t,) = m.update(inputs(4.0, rel=(131.0, 0.0, -5.0)))
    assert t.action == Action.LAND and "landing" in t.text
    assert m.update(inputs(5.0, rel=(200.0, 0.0, -5.0))) == []  # given up: the landing is not called off


def test_a_motor_pinned_near_full_throttle_for_a_second_is_a_potential_thrust_loss_once():
    m = FailsafeMonitor(FailsafeParams())
    hover, pinned = (0.64, 0.64, 0.64, 0.64), (0.95, 0.72, 0.71, 0.56)
    assert m.update(inputs(1.0)._replace(motor_throttle=hover)) == []
    assert m.update(inputs(2.0)._replace(motor_throttle=pinned)) == []
    assert m.update(inputs(2.5)._replace(motor_throttle=hover)) == []  # a burst: the timer starts again
    assert m.update(inputs(3.0)._replace(motor_throttle=pinned)) == []
    assert m.update(inputs(3.9)._replace(motor_throttle=pinned)) == []
    (t,) = m.update(inputs(4.0)._replace(motor_throttle=pinned))
    assert (t.kind, t.action, t.text) == ("thrust loss", Action.NONE, "Potential thrust loss (motor 1)")
    assert m.update(inputs(6.0)._replace(motor_throttle=pinned)) == []  # once per arming
    assert m.update(inputs(7.0, flying=False)._replace(motor_throttle=pinned)) == []
