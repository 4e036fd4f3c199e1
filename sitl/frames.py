"""The one boundary between PyBullet's frames and the FCU's.

PyBullet works in a world ENU frame (x east, y north, z up) with body FLU axes
(x forward, y left, z up) and quaternions ``[x, y, z, w]``. The FCU works in NED
(north, east, down) with body FRD axes and quaternions ``(w, x, y, z)``. Every
conversion goes through these named functions; nothing else in ``sitl/`` flips a sign.
"""

from __future__ import annotations

import math

from fcu.messages import Quat, Vec3

_S = math.sqrt(0.5)


def enu_to_ned(v: Vec3) -> Vec3:
    """World vector ENU -> NED."""
    return (v[1], v[0], -v[2])


def ned_to_enu(v: Vec3) -> Vec3:
    """World vector NED -> ENU (the same swap; it is its own inverse)."""
    return (v[1], v[0], -v[2])


def flu_to_frd(v: Vec3) -> Vec3:
    """Body vector FLU -> FRD."""
    return (v[0], -v[1], -v[2])


def frd_to_flu(v: Vec3) -> Vec3:
    """Body vector FRD -> FLU (its own inverse)."""
    return (v[0], -v[1], -v[2])


def pb_quat_to_ned_frd(q_xyzw: tuple[float, float, float, float]) -> Quat:
    """PyBullet body-FLU-to-ENU quaternion [x, y, z, w] -> FCU body-FRD-to-NED (w, x, y, z).

    q_ned_frd = q_ned←enu ⊗ q_enu←flu ⊗ q_flu←frd, with q_ned←enu a half turn about
    (1, 1, 0)/√2 and q_flu←frd a half turn about x; expanded, it is
    √½ · (w + z, x + y, x − y, w − z) up to an overall sign, returned with w ≥ 0.
    """
    x, y, z, w = q_xyzw
    q = (_S * (w + z), _S * (x + y), _S * (x - y), _S * (w - z))
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return q


def ned_frd_to_pb_quat(q: Quat) -> tuple[float, float, float, float]:
    """Inverse of :func:`pb_quat_to_ned_frd`: (w, x, y, z) NED/FRD -> PyBullet [x, y, z, w] ENU/FLU."""
    a, b, c, d = q  # a = s(w+z), b = s(x+y), c = s(x-y), d = s(w-z)
    w = _S * (a + d)
    z = _S * (a - d)
    x = _S * (b + c)
    y = _S * (b - c)
    return (x, y, z, w)


def heading_to_enu_yaw(heading_deg: float) -> float:
    """Compass heading (deg from north, clockwise) -> PyBullet ENU yaw (rad from east, counter-clockwise).

    yaw_enu = 90° − heading, wrapped to [−π, π); heading 90° (east) is yaw 0 exactly.
    """
    return math.radians((90.0 - heading_deg + 180.0) % 360.0 - 180.0)
