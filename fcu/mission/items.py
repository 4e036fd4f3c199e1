"""One mission item, as MAVLink's MISSION_ITEM_INT carries it, and the command numbers flown.

Positions of global frames are kept as integers, degrees × 1e7 (``x`` latitude, ``y``
longitude), altitude ``z`` in metres in the item's frame, exactly as MISSION_ITEM_INT
sends them, so that a mission downloads bit for bit as it was uploaded. A legacy
MISSION_ITEM (float degrees) is converted once, on receipt. Item 0 is home (ArduPilot's
convention): it is stored, but the vehicle reports its real home in its place.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

MAV = mavlink

# Navigation commands
NAV_WAYPOINT = MAV.MAV_CMD_NAV_WAYPOINT  # 16
NAV_LOITER_UNLIM = MAV.MAV_CMD_NAV_LOITER_UNLIM  # 17
NAV_LOITER_TURNS = MAV.MAV_CMD_NAV_LOITER_TURNS  # 18
NAV_LOITER_TIME = MAV.MAV_CMD_NAV_LOITER_TIME  # 19
NAV_RETURN_TO_LAUNCH = MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20
NAV_LAND = MAV.MAV_CMD_NAV_LAND  # 21
NAV_TAKEOFF = MAV.MAV_CMD_NAV_TAKEOFF  # 22
NAV_SPLINE_WAYPOINT = MAV.MAV_CMD_NAV_SPLINE_WAYPOINT  # 82
NAV_DELAY = MAV.MAV_CMD_NAV_DELAY  # 93
NAV_PAYLOAD_PLACE = MAV.MAV_CMD_NAV_PAYLOAD_PLACE  # 94
# Conditions
CONDITION_DELAY = MAV.MAV_CMD_CONDITION_DELAY  # 112
CONDITION_YAW = MAV.MAV_CMD_CONDITION_YAW  # 115
# Do commands
DO_JUMP = MAV.MAV_CMD_DO_JUMP  # 177
DO_CHANGE_SPEED = MAV.MAV_CMD_DO_CHANGE_SPEED  # 178
DO_SET_HOME = MAV.MAV_CMD_DO_SET_HOME  # 179
DO_SET_SERVO = MAV.MAV_CMD_DO_SET_SERVO  # 183
DO_SET_ROI_LOCATION = MAV.MAV_CMD_DO_SET_ROI_LOCATION  # 195
DO_SET_ROI = MAV.MAV_CMD_DO_SET_ROI  # 201
DO_GRIPPER = MAV.MAV_CMD_DO_GRIPPER  # 211
# Manipulator commands of this vehicle (documented in docs/mavlink.md):
#   MANIP_REACH (MAV_CMD_USER_1, 31010): param1 x, param2 y, param3 z of the gripper target in the
#     arm frame A (FRD-aligned at the mount, m), param4 approach angle ψ (deg; NaN = 90, straight
#     down), param5/x elbow (+1 / -1; 0 = +1). Completes when the arm holds the pose.
#   MANIP_STOW (MAV_CMD_USER_2, 31011): fold the arm; completes when stowed.
MANIP_REACH = MAV.MAV_CMD_USER_1  # 31010
MANIP_STOW = MAV.MAV_CMD_USER_2  # 31011

NAV_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH,
                          NAV_LAND, NAV_TAKEOFF, NAV_SPLINE_WAYPOINT, NAV_DELAY, NAV_PAYLOAD_PLACE})
CONDITION_COMMANDS = frozenset({CONDITION_DELAY, CONDITION_YAW})
DO_COMMANDS = frozenset({DO_JUMP, DO_CHANGE_SPEED, DO_SET_HOME, DO_SET_SERVO, DO_SET_ROI_LOCATION, DO_SET_ROI,
                         DO_GRIPPER, MANIP_REACH, MANIP_STOW})
SUPPORTED_COMMANDS = NAV_COMMANDS | CONDITION_COMMANDS | DO_COMMANDS

COMMAND_NAMES = {
    NAV_WAYPOINT: "NAV_WAYPOINT", NAV_LOITER_UNLIM: "NAV_LOITER_UNLIM", NAV_LOITER_TURNS: "NAV_LOITER_TURNS",
    NAV_LOITER_TIME: "NAV_LOITER_TIME", NAV_RETURN_TO_LAUNCH: "NAV_RETURN_TO_LAUNCH", NAV_LAND: "NAV_LAND",
    NAV_TAKEOFF: "NAV_TAKEOFF", NAV_SPLINE_WAYPOINT: "NAV_SPLINE_WAYPOINT", NAV_DELAY: "NAV_DELAY",
    NAV_PAYLOAD_PLACE: "NAV_PAYLOAD_PLACE", CONDITION_DELAY: "CONDITION_DELAY", CONDITION_YAW: "CONDITION_YAW",
    DO_JUMP: "DO_JUMP", DO_CHANGE_SPEED: "DO_CHANGE_SPEED", DO_SET_HOME: "DO_SET_HOME",
    DO_SET_SERVO: "DO_SET_SERVO", DO_SET_ROI_LOCATION: "DO_SET_ROI_LOCATION", DO_SET_ROI: "DO_SET_ROI",
    DO_GRIPPER: "DO_GRIPPER", MANIP_REACH: "MANIP_REACH (USER_1)", MANIP_STOW: "MANIP_STOW (USER_2)",
}

# Frames accepted for items with a position
FRAME_GLOBAL = MAV.MAV_FRAME_GLOBAL  # 0: altitude AMSL
FRAME_MISSION = MAV.MAV_FRAME_MISSION  # 2: no position (do / condition commands)
FRAME_GLOBAL_RELATIVE_ALT = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT  # 3: altitude above home
FRAME_GLOBAL_INT = MAV.MAV_FRAME_GLOBAL_INT  # 5
FRAME_GLOBAL_RELATIVE_ALT_INT = MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT  # 6
FRAME_GLOBAL_TERRAIN_ALT = MAV.MAV_FRAME_GLOBAL_TERRAIN_ALT  # 10 (refused: no terrain data)
ABSOLUTE_FRAMES = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})
GLOBAL_FRAMES = ABSOLUTE_FRAMES | RELATIVE_FRAMES
DEG_E7 = 10_000_000  # MISSION_ITEM_INT's x / y unit: degrees × 1e7


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One stored mission item (MISSION_ITEM_INT fields).

    seq: index (0 = home). frame: MAV_FRAME. command: MAV_CMD. param1..param4: as the
    command defines them. x, y: latitude and longitude, degrees × 1e7, for global frames
    (for other frames the integer the GCS sent). z: altitude, m (relative to home for
    the _RELATIVE_ALT frames, AMSL for GLOBAL). autocontinue: MAVLink's flag (kept and
    returned; ArduPilot, like this vehicle, always continues).
    """

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: int = 1

    @property
    def lat_deg(self) -> float:
        return self.x / DEG_E7

    @property
    def lon_deg(self) -> float:
        return self.y / DEG_E7

    @property
    def is_nav(self) -> bool:
        return self.command in NAV_COMMANDS

    def with_seq(self, seq: int) -> MissionItem:
        return MissionItem(seq, self.frame, self.command, self.param1, self.param2, self.param3, self.param4,
                           self.x, self.y, self.z, self.autocontinue)

    def name(self) -> str:
        return COMMAND_NAMES.get(self.command, f"command {self.command}")
