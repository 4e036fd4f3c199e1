"""Flight modes, numbered as ArduCopter's (so a ground station shows the right names).

See :mod:`fcu.modes.base` for the protocol, the mode table and :func:`~fcu.modes.base.next_mode`.
"""

from fcu.modes._legacy import GuidedMode, LandMode, LandParams, hold_setpoint

__all__ = ["GuidedMode", "LandMode", "LandParams", "hold_setpoint"]
