"""The pilot modes (STABILIZE, ALT_HOLD, LOITER, BRAKE) and the RC receiver, built for the vehicle."""

from __future__ import annotations


def build_extra_modes(vehicle, reg) -> list:
    """Register the parameter groups of the pilot modes and RC input; return the mode objects."""
    return []
