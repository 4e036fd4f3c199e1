"""What the vehicle keeps in the HAL's storage, and what it does when a stored blob is bad.

Four blobs, each written whole through the HAL's atomic ``storage_write`` and each with a format
version and a CRC-32 (``zlib.crc32``):

========================  ==============================  =========================================
blob                      owner                           when it is bad at boot
========================  ==============================  =========================================
``params.txt``            :mod:`fcu.params`               defaults (and the airframe's) kept
``mission.dat``           :mod:`fcu.mission.store`        no mission
``fence.dat``             :mod:`fcu.mission.fence`        no stored fence
``signing.dat``           :mod:`fcu.mavlink.signing`      signing off
========================  ==============================  =========================================

A bad blob (cut short, a flipped byte, an unknown format, unreadable storage) is never applied in
part: the vehicle boots as if it were not there, says so (STATUSTEXT at CRITICAL, and the reason in
``Copter.param_problems``), and refuses to arm until the operator has dealt with it. The signing key
store has its own check in the same spirit (``SigningService.store_fault``: redo SETUP_SIGNING); this
module covers the other three. A fault stands until:

- parameters: a load of a good blob (a reboot, which saves then reads them; PREFLIGHT_STORAGE read).
  Sets made meanwhile are saved as usual, so the blob in storage is good from the first save on;
- mission and fence: a new one stored (an upload or a clear).

The bad blob itself stays in storage until the next write replaces it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from fcu.mission.fence import FENCE_STORAGE_NAME
from fcu.mission.store import STORAGE_NAME as MISSION_STORAGE_NAME
from fcu.params import STORAGE_NAME as PARAMS_STORAGE_NAME


@dataclass(frozen=True, slots=True)
class StorageFault:
    """One stored blob refused at its last load.

    blob: its storage name. reason: why (the loader's words). boot_text: the STATUSTEXT at boot (at most
    50 characters). prearm: the reason the arming check gives (at most 50 characters).
    """

    blob: str
    reason: str
    boot_text: str
    prearm: str


class _Params(Protocol):
    store_fault: str


class _Store(Protocol):
    @property
    def fault(self) -> str | None: ...


def storage_faults(params: _Params, mission: _Store, fence: _Store) -> list[StorageFault]:
    """The faults standing now: the parameter registry's, the mission store's, the fence store's."""
    out = []
    if params.store_fault:
        out.append(StorageFault(PARAMS_STORAGE_NAME, params.store_fault, "Storage: parameters bad, using defaults",
                                "PreArm: stored params bad, check them and reboot"))
    if mission.fault:
        out.append(StorageFault(MISSION_STORAGE_NAME, mission.fault, "Storage: mission bad, no mission loaded",
                                "PreArm: stored mission bad, upload it again"))
    if fence.fault:
        out.append(StorageFault(FENCE_STORAGE_NAME, fence.fault, "Storage: fence bad, no fence loaded",
                                "PreArm: stored fence bad, upload it again"))
    return out
