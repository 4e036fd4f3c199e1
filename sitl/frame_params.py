"""Per-frame default parameters, as ArduPilot's SITL loads a defaults file per vehicle model.

The FCU's built-in defaults describe the delivery vehicle with its articulated arm. The
simulator can also fly the airframe bare or with the arm and package as one rigid block
(the flying-core configuration); for those the vehicle's mass properties differ, and a
user would set them in the parameter file of that airframe. The figures come from the
simulated vehicle itself, as a real one would be weighed and swung.
"""

from __future__ import annotations

from sitl.physics import QuadPhysics
from sitl.realism import REALISTIC


def frame_defaults(physics: QuadPhysics) -> dict[str, float]:
    """Parameters for the frame ``physics`` was built as."""
    mass, _com, (ixx, iyy, izz) = physics.composite_inertia()
    params: dict[str, float] = {"VEH_IXX": round(float(ixx), 4), "VEH_IYY": round(float(iyy), 4),
                                "VEH_IZZ": round(float(izz), 4),
                                # the thrust compensation, as a user sets it: MOT_THST_MAX holds at the fresh
                                # 12S pack's voltage under hover load (SIM_MOT_VREF), it stops at 3.3 V a cell
                                "MOT_BAT_VOLT_MAX": REALISTIC["MOT_BAT_VOLT_MAX"], "MOT_BAT_VOLT_MIN": 39.6}
    if physics.cfg.arm:
        # The package, when held, is added by the FCU itself (ARM_PKG_MASS).
        params.update({"VEH_MASS": round(mass, 4), "GRIP_FB_TYPE": 1})
    else:
        params.update({"VEH_MASS": round(mass, 4), "ARM_ENABLE": 0, "GRIP_ENABLE": 0})
    return params
