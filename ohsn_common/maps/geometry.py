"""Static geometry of a world (walls) and the hot kernels that query it.

Everything that asks "how far is the nearest wall", "does this step touch a wall",
"where does this ray stop" or "can a see b" runs here, on one (m, 4) float64 array
of segments [x0, y0, x1, y1]. The kernels are numba-compiled by hand because they
run inside the simulator's step, the sensor and the metrics (thousands of calls a
second, each on a few dozen segments near the robot): a geometry library's
per-call overhead (shapely: microseconds per object) would dominate. For big maps
the caller first narrows the segments with `Walls.near` (or uses the distance
field of `ohsn_common.maps.load`).

Conventions: a distance is Euclidean, in metres; a segment of zero length is a
point; "touching" counts as crossing in `sight_blocked` (a ray grazing a wall's
end is stopped by it), while `swept_disc_hits` is strict (< r: a disc exactly r
away has not touched).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True, eq=False)  # eq=False: arrays have no single truth value
class Walls:
    """Static geometry of a world. Empty == the open plane (nothing anywhere may change then)."""

    segments: np.ndarray  # (m, 4) float64 [x0, y0, x1, y1]: every wall edge, polygon edges included
    # RVO2 obstacles: each (k, 2) float64 vertices; counter-clockwise = a solid obstacle,
    # clockwise = a bounding wall around free space, k == 2 = one segment
    polygons: tuple[np.ndarray, ...] = ()

    def __post_init__(self) -> None:
        # A copy: the arrays are frozen (every episode of a world shares them), the caller's not.
        segs = np.array(self.segments, dtype=np.float64, order="C").reshape(-1, 4)
        segs.setflags(write=False)
        polys = []
        for p in self.polygons:
            q = np.array(p, dtype=np.float64, order="C")
            if q.ndim != 2 or q.shape[1] != 2 or q.shape[0] < 2:
                raise ValueError(f"a polygon must be (k >= 2, 2) vertices, got shape {q.shape}")
            q.setflags(write=False)
            polys.append(q)
        object.__setattr__(self, "segments", segs)
        object.__setattr__(self, "polygons", tuple(polys))

    @property
    def empty(self) -> bool:
        return self.segments.shape[0] == 0 and not self.polygons

    def near(self, p: np.ndarray, radius: float) -> np.ndarray:
        """(j, 4) segments within `radius` of point p (a copy, in the original order)."""
        if self.segments.shape[0] == 0:
            return np.empty((0, 4))
        d = np.empty(self.segments.shape[0])
        segment_distances(float(p[0]), float(p[1]), self.segments, d)
        return self.segments[d <= radius]


EMPTY_WALLS = Walls(np.empty((0, 4)), ())


@njit(cache=True, inline="always")
def _point_segment_sq(px: float, py: float, x0: float, y0: float, x1: float, y1: float) -> float:
    """Squared distance from a point to a segment (a zero-length segment is its point)."""
    vx = x1 - x0
    vy = y1 - y0
    wx = px - x0
    wy = py - y0
    ll = vx * vx + vy * vy
    t = 0.0
    if ll > 0.0:
        t = min(1.0, max(0.0, (wx * vx + wy * vy) / ll))
    dx = wx - t * vx
    dy = wy - t * vy
    return dx * dx + dy * dy


@njit(cache=True)
def segment_distances(px: float, py: float, segs: np.ndarray, out: np.ndarray) -> None:
    """Distance from one point to each segment, into out (m,)."""
    for j in range(segs.shape[0]):
        out[j] = math.sqrt(
            _point_segment_sq(px, py, segs[j, 0], segs[j, 1], segs[j, 2], segs[j, 3])
        )


@njit(cache=True)
def point_wall_distance(px: float, py: float, segs: np.ndarray) -> float:
    """Distance from a point to the nearest segment; inf when there is none."""
    best = math.inf
    for j in range(segs.shape[0]):
        d = _point_segment_sq(px, py, segs[j, 0], segs[j, 1], segs[j, 2], segs[j, 3])
        best = min(best, d)
    return math.sqrt(best)


@njit(cache=True)
def points_wall_distance(pts: np.ndarray, segs: np.ndarray, out: np.ndarray) -> None:
    """Distance from each of the (n, 2) points to the nearest segment, into out (n,)."""
    for i in range(pts.shape[0]):
        out[i] = point_wall_distance(pts[i, 0], pts[i, 1], segs)


@njit(cache=True, inline="always")
def _orient(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> float:
    """Twice the signed area of a, b, c: > 0 when c is left of a -> b."""
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@njit(cache=True, inline="always")
def _within_box(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> bool:
    """c (collinear with a-b) lies on the segment a-b."""
    return min(ax, bx) <= cx <= max(ax, bx) and min(ay, by) <= cy <= max(ay, by)


@njit(cache=True)
def segments_cross(
    ax: float, ay: float, bx: float, by: float, cx: float, cy: float, dx: float, dy: float
) -> bool:
    """Segments a-b and c-d share at least one point (touching and overlapping included)."""
    d1 = _orient(cx, cy, dx, dy, ax, ay)
    d2 = _orient(cx, cy, dx, dy, bx, by)
    d3 = _orient(ax, ay, bx, by, cx, cy)
    d4 = _orient(ax, ay, bx, by, dx, dy)
    if ((d1 > 0.0 and d2 < 0.0) or (d1 < 0.0 and d2 > 0.0)) and (
        (d3 > 0.0 and d4 < 0.0) or (d3 < 0.0 and d4 > 0.0)
    ):
        return True
    # The touching cases: an end point lies on the other segment.
    return (
        (d1 == 0.0 and _within_box(cx, cy, dx, dy, ax, ay))
        or (d2 == 0.0 and _within_box(cx, cy, dx, dy, bx, by))
        or (d3 == 0.0 and _within_box(ax, ay, bx, by, cx, cy))
        or (d4 == 0.0 and _within_box(ax, ay, bx, by, dx, dy))
    )


@njit(cache=True)
def segment_segment_distance(
    ax: float, ay: float, bx: float, by: float, cx: float, cy: float, dx: float, dy: float
) -> float:
    """Exact distance between segments a-b and c-d: 0 when they cross, else the least of
    the four end-point-to-segment distances (the minimum of two non-crossing segments is
    always reached at an end point of one of them)."""
    if segments_cross(ax, ay, bx, by, cx, cy, dx, dy):
        return 0.0
    s = _point_segment_sq(ax, ay, cx, cy, dx, dy)
    s = min(s, _point_segment_sq(bx, by, cx, cy, dx, dy))
    s = min(s, _point_segment_sq(cx, cy, ax, ay, bx, by))
    s = min(s, _point_segment_sq(dx, dy, ax, ay, bx, by))
    return math.sqrt(s)


@njit(cache=True)
def swept_disc_hits(p0: np.ndarray, p1: np.ndarray, r: float, segs: np.ndarray) -> bool:
    """A disc of radius r moving straight p0 -> p1 comes closer than r to any segment."""
    ax, ay, bx, by = p0[0], p0[1], p1[0], p1[1]
    lox, hix = min(ax, bx) - r, max(ax, bx) + r
    loy, hiy = min(ay, by) - r, max(ay, by) + r
    for j in range(segs.shape[0]):
        x0, y0, x1, y1 = segs[j, 0], segs[j, 1], segs[j, 2], segs[j, 3]
        # Boxes apart (the swept box grown by r): no point of the segment is within r.
        if max(x0, x1) < lox or min(x0, x1) > hix or max(y0, y1) < loy or min(y0, y1) > hiy:
            continue
        if segment_segment_distance(ax, ay, bx, by, x0, y0, x1, y1) < r:
            return True
    return False


@njit(cache=True, inline="always")
def _ray_segment(
    ox: float, oy: float, dx: float, dy: float, x0: float, y0: float, x1: float, y1: float
) -> float:
    """Distance t >= 0 along the unit ray o + t d to the segment; inf when it misses."""
    ex = x1 - x0
    ey = y1 - y0
    wx = x0 - ox
    wy = y0 - oy
    den = dx * ey - dy * ex
    elen = math.sqrt(ex * ex + ey * ey)
    if abs(den) > 1e-12 * elen:
        t = (wx * ey - wy * ex) / den
        u = (wx * dy - wy * dx) / den
        if t >= 0.0 and 0.0 <= u <= 1.0:
            return t
        return math.inf
    # Parallel: only a segment on the ray's own line is hit, at its nearer end ahead
    # (or at once when the origin lies on it).
    if abs(wx * dy - wy * dx) > 1e-12 * max(1.0, math.sqrt(wx * wx + wy * wy)):
        return math.inf
    t0 = wx * dx + wy * dy
    t1 = (x1 - ox) * dx + (y1 - oy) * dy
    if t0 < 0.0 and t1 < 0.0:
        return math.inf
    if (t0 < 0.0) != (t1 < 0.0):
        return 0.0
    return min(t0, t1)


@njit(cache=True)
def ray_distance(
    ox: float, oy: float, dx: float, dy: float, max_range: float, segs: np.ndarray
) -> float:
    """Distance along the unit ray (dx, dy) from (ox, oy) to its first wall; max_range when it
    meets none within it."""
    best = max_range
    for j in range(segs.shape[0]):
        t = _ray_segment(ox, oy, dx, dy, segs[j, 0], segs[j, 1], segs[j, 2], segs[j, 3])
        best = min(best, t)
    return best


@njit(cache=True)
def ray_wall_hits(
    ox: float, oy: float, angles: np.ndarray, max_range: float, segs: np.ndarray, out: np.ndarray
) -> None:
    """Distance along each ray from (ox, oy) at `angles` (rad) to its first wall, into out;
    max_range when a ray meets none within it."""
    for i in range(angles.shape[0]):
        out[i] = ray_distance(ox, oy, math.cos(angles[i]), math.sin(angles[i]), max_range, segs)


@njit(cache=True)
def sight_blocked(ax: float, ay: float, bx: float, by: float, segs: np.ndarray) -> bool:
    """The segment a-b crosses (or touches) a wall: b cannot be seen from a."""
    for j in range(segs.shape[0]):
        if segments_cross(ax, ay, bx, by, segs[j, 0], segs[j, 1], segs[j, 2], segs[j, 3]):
            return True
    return False
