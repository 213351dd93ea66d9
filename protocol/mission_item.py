"""One mission item, as both sides of the link speak it (MISSION_ITEM_INT terms).

`MissionItem` carries seq, frame, command, current, autocontinue, param1-4, x / y (lat /
lon in degrees * 1e7 for global frames, else 0), z (metres) and the mission type. The
MAV_FRAME_* and MAV_CMD_* values and the frame and command sets below come from
pymavlink's enums (protocol.mavlink), never copied by hand. What a vehicle does with an
item (ArduPilot's frame rewriting, its home item) is the vehicle's own code.
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.mavlink import mavlink as M

# Frames -------------------------------------------------------------------------------
MAV_FRAME_GLOBAL = M.MAV_FRAME_GLOBAL
MAV_FRAME_MISSION = M.MAV_FRAME_MISSION
MAV_FRAME_GLOBAL_RELATIVE_ALT = M.MAV_FRAME_GLOBAL_RELATIVE_ALT
MAV_FRAME_GLOBAL_INT = M.MAV_FRAME_GLOBAL_INT
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
MAV_FRAME_GLOBAL_TERRAIN_ALT = M.MAV_FRAME_GLOBAL_TERRAIN_ALT
MAV_FRAME_GLOBAL_TERRAIN_ALT_INT = M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT

AMSL_FRAMES = frozenset({MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT})  # altitude above sea level
RELATIVE_ALT_FRAMES = frozenset({MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                 MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})  # above home
TERRAIN_FRAMES = frozenset({MAV_FRAME_GLOBAL_TERRAIN_ALT, MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})

# Commands -----------------------------------------------------------------------------
MAV_CMD_NAV_WAYPOINT = M.MAV_CMD_NAV_WAYPOINT
MAV_CMD_NAV_LOITER_TIME = M.MAV_CMD_NAV_LOITER_TIME
MAV_CMD_NAV_RETURN_TO_LAUNCH = M.MAV_CMD_NAV_RETURN_TO_LAUNCH
MAV_CMD_NAV_LAND = M.MAV_CMD_NAV_LAND
MAV_CMD_NAV_TAKEOFF = M.MAV_CMD_NAV_TAKEOFF
MAV_CMD_NAV_PAYLOAD_PLACE = M.MAV_CMD_NAV_PAYLOAD_PLACE
MAV_CMD_NAV_LAST = M.MAV_CMD_NAV_LAST  # below it: navigation items, which carry a position
MAV_CMD_DO_CHANGE_SPEED = M.MAV_CMD_DO_CHANGE_SPEED
MAV_CMD_DO_SET_SERVO = M.MAV_CMD_DO_SET_SERVO
MAV_CMD_DO_GRIPPER = M.MAV_CMD_DO_GRIPPER
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION = M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION = M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
MAV_CMD_NAV_RALLY_POINT = M.MAV_CMD_NAV_RALLY_POINT

FENCE_COMMANDS = frozenset({
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
})
RALLY_COMMANDS = frozenset({MAV_CMD_NAV_RALLY_POINT})
# CONDITION_* (112-159) and DO_* (176-252): items that act, not places to fly to.
_FIRST_CONDITION = M.MAV_CMD_CONDITION_DELAY
_END_OF_DO = 256

# Parameter values of the items a drop mission uses.
GRIPPER_RELEASE = M.GRIPPER_ACTION_RELEASE
GRIPPER_GRAB = M.GRIPPER_ACTION_GRAB
SPEED_TYPE_GROUND = M.SPEED_TYPE_GROUNDSPEED

# Mission types ------------------------------------------------------------------------
MISSION_TYPE_MISSION = M.MAV_MISSION_TYPE_MISSION
MISSION_TYPE_FENCE = M.MAV_MISSION_TYPE_FENCE
MISSION_TYPE_RALLY = M.MAV_MISSION_TYPE_RALLY
MISSION_TYPE_ALL = M.MAV_MISSION_TYPE_ALL


def command_name(command: int) -> str:
    entry = M.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD({command})"


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT. x/y are lat/lon in degrees * 1e7 for global frames, else 0."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MISSION_TYPE_MISSION

    @classmethod
    def at(cls, seq: int, frame: int, command: int, lat: float, lon: float, alt: float,
           **params: float) -> MissionItem:
        """An item at a position given as float degrees."""
        return cls(seq=seq, frame=frame, command=command, x=round(lat * 1e7),
                   y=round(lon * 1e7), z=float(alt), **params)  # type: ignore[arg-type]

    @property
    def lat(self) -> float:
        return self.x / 1e7

    @property
    def lon(self) -> float:
        return self.y / 1e7

    @property
    def is_nav(self) -> bool:
        """A NAV_* command below MAV_CMD_NAV_LAST: a place to fly to (or RTL, LAND)."""
        return self.command < MAV_CMD_NAV_LAST

    @property
    def is_do(self) -> bool:
        """A DO_* (176-252) or CONDITION_* (112-159) command: not a navigation item."""
        return _FIRST_CONDITION <= self.command < _END_OF_DO

    @property
    def relative_alt(self) -> bool:
        """The altitude z is above home (GLOBAL_RELATIVE_ALT frames)."""
        return self.frame in RELATIVE_ALT_FRAMES

    def to_message(self, target_system: int, target_component: int):
        """MISSION_ITEM_INT addressed to (target_system, target_component)."""
        return M.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4,
            self.x, self.y, self.z, self.mission_type)

    @classmethod
    def from_message(cls, msg) -> MissionItem:
        """From MISSION_ITEM_INT, or from the float MISSION_ITEM some peers send."""
        if msg.get_type() == "MISSION_ITEM":
            x, y = round(msg.x * 1e7), round(msg.y * 1e7)
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current,
                   autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2,
                   param3=msg.param3, param4=msg.param4, x=x, y=y, z=msg.z,
                   mission_type=getattr(msg, "mission_type", MISSION_TYPE_MISSION))

    def describe(self) -> str:
        return f"#{self.seq} {command_name(self.command)}"
