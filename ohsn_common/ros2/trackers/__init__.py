"""Tracker adapters, one module per message type, one interface: `TYPE`, `MSGS` (the .msg
texts of a non-standard type, registered in rosbags' typestore) and `decode(msg) ->
Detections` (people in the message's frame, ids and velocities where the tracker has them)."""

from types import ModuleType

from ohsn_common.ros2.trackers import hunav, leg_tracker, people, pose_array, spencer, vision
from ohsn_common.ros2.trackers.base import Detections

ADAPTERS: dict[str, ModuleType] = {
    mod.TYPE: mod for mod in (people, pose_array, leg_tracker, hunav, spencer, vision)
}

__all__ = ["ADAPTERS", "Detections"]
