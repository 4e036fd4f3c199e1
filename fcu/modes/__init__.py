"""Flight modes, numbered as ArduCopter's (so a ground station shows the right names).

See :mod:`fcu.modes.base` for the protocol, the mode table and :func:`~fcu.modes.base.next_mode`;
each mode lives in its own module (``guided``, ``land``, ``rtl``, ``auto``, ``pilot``, ``loiter``).
"""
