"""What the services get of a map: a window of walls around the robot (the `Map` message).

A 200 m x 200 m building at 5 cm has ~10^4 wall segments, a scanned one more: too many
to send every step, and nobody downstream needs the far side of the building. So the
sender cuts a window: every segment that comes closer than `radius` to the robot (whole
segments: a long corridor wall stays one). It cuts a new one when the robot has moved
`radius` / 2 from the window's centre, so the walls within radius / 2 of the robot are
always there (10 m with the default 20 m radius: the sensor's 5 m and the MPC's reach
of a few metres, with room to spare); between cuts it re-sends the same window once a
second, for late joiners. A window that would hold more than `max_segments` shrinks to
the `max_segments` nearest (its `radius` says how far it is complete). A map that fits
whole is sent whole (`complete`), and never needs a new cut.

Pure: the sender (sim_source; ros2_bridge through `MapFeed`) turns a `MapWindow` into the
message body (`map_body`).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from ohsn_common.maps.geometry import Walls, segment_distances

MAX_SEGMENTS = 4096  # = schemas.MAX_SEGMENTS (maps/ sits below the wire format; a test ties them)
WINDOW_RADIUS_M = 20.0
RESEND_PERIOD_S = 1.0


def map_id(walls: Walls) -> str:
    """The map's content hash: 16 hex digits of the sha256 of its segments' float64 bytes."""
    return hashlib.sha256(np.ascontiguousarray(walls.segments).tobytes()).hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class MapWindow:
    center: tuple[float, float]
    radius: float  # m: every segment nearer the centre than this is in `segments`
    complete: bool  # every segment of the map is in `segments`
    segments: np.ndarray  # (j, 4), in the map's order

    def stale(self, position: np.ndarray) -> bool:
        """The robot has moved half the radius from the centre: cut a new window."""
        if self.complete:
            return False
        dx, dy = float(position[0]) - self.center[0], float(position[1]) - self.center[1]
        return math.hypot(dx, dy) > 0.5 * self.radius

    def covers(self, position: np.ndarray, reach: float) -> bool:
        """Every wall within `reach` of `position` is in this window (the receiver's test: a
        window it cannot trust near the robot is a map it does not have)."""
        if self.complete:
            return True
        dx, dy = float(position[0]) - self.center[0], float(position[1]) - self.center[1]
        return math.hypot(dx, dy) + reach <= self.radius


def cut_window(
    walls: Walls,
    center: np.ndarray,
    radius: float = WINDOW_RADIUS_M,
    max_segments: int = MAX_SEGMENTS,
) -> MapWindow:
    """The segments nearer than `radius` to `center`, at most `max_segments` (nearest first
    to go in: the radius shrinks to the distance of the first one left out)."""
    c = (float(center[0]), float(center[1]))
    segs = walls.segments
    if segs.shape[0] <= max_segments:
        return MapWindow(c, radius, True, segs.copy())
    d = np.empty(segs.shape[0])
    segment_distances(c[0], c[1], segs, d)
    keep = d < radius
    if keep.sum() > max_segments:
        radius = float(np.partition(d, max_segments)[max_segments])  # the first left out
        keep = d < radius
    return MapWindow(c, radius, False, segs[keep])


def map_body(mid: str, win: MapWindow, t: float) -> dict:
    """The Map message's body of window `win` of map `mid`, at data time `t`."""
    return {"t": t, "map_id": mid, "cx": win.center[0], "cy": win.center[1],
            "radius": win.radius, "complete": win.complete, "segments": win.segments}  # fmt: skip


class MapFeed:
    """When a sender of one map sends which window: a cut at the first call, a new cut when
    the robot has moved half the radius (MapWindow.stale), otherwise the same window again
    every RESEND_PERIOD_S (for late joiners)."""

    def __init__(self, walls: Walls) -> None:
        self.walls = walls
        self.map_id = map_id(walls)
        self.window: MapWindow | None = None
        self.sent_at = -math.inf

    def due(self, position: np.ndarray, now: float) -> MapWindow | None:
        """The window to send at `now` (monotonic s) for a robot at `position`, or None."""
        if self.window is None or self.window.stale(position):
            self.window = cut_window(self.walls, position)
        elif now - self.sent_at < RESEND_PERIOD_S:
            return None
        self.sent_at = now
        return self.window
