"""The pilot modes (STABILIZE, ALT_HOLD, LOITER, BRAKE) and the RC receiver, built for the vehicle.

They register their parameter groups (PILOT_*, LOIT_*, RC_*), give the vehicle an
:class:`~fcu.rc.RcReceiver` (RC_CHANNELS_OVERRIDE and MANUAL_CONTROL; the ground-station
services register it on the link) and the attitude law of the pilot modes
(:func:`fcu.control.manual.manual_step`), whose state is reset on every arming and mode change.
"""

from __future__ import annotations

from fcu.control.manual import MANUAL_RESET, manual_step
from fcu.control.position import GRAVITY_M_S2
from fcu.modes.base import ManualSetpoint
from fcu.modes.loiter import BrakeMode, LoiterMode, LoiterParams
from fcu.modes.pilot import AltHoldMode, PilotParams, StabilizeMode
from fcu.rc import RcParams, RcReceiver


def build_extra_modes(vehicle, reg) -> list:
    """Register the parameter groups of the pilot modes and RC input; return the mode objects."""
    pilot = reg.add_group(PilotParams(), "Pilot input (PILOT)")
    loiter = reg.add_group(LoiterParams(), "Loiter (LOIT)")
    rc = reg.add_group(RcParams(), "RC input over MAVLink (RC)")
    vehicle.rc_receiver = RcReceiver(rc, vehicle.hal.now_us)
    psc = vehicle.psc
    state = {"s": MANUAL_RESET, "mode_changes": -1, "armed": False}

    def manual(sp: ManualSetpoint, dt: float):
        changes = vehicle.modes.changes
        if changes != state["mode_changes"] or vehicle.armed != state["armed"]:
            state["s"], state["mode_changes"], state["armed"] = MANUAL_RESET, changes, vehicle.armed
        hover = (psc.mass + vehicle.payload.mass_kg) * GRAVITY_M_S2
        att, state["s"] = manual_step(psc, state["s"], sp, vehicle.est, vehicle.motors.saturation, dt, hover,
                                      4.0 * vehicle.mot.thst_max)
        return att

    vehicle._manual = manual
    return [StabilizeMode(pilot, psc), AltHoldMode(pilot, psc), LoiterMode(loiter, pilot, psc), BrakeMode(psc)]
