"""An occupancy map as a grid: free cells, a distance field for fast queries, and its walls.

Two representations of one map, kept consistent (tests/test_maps_load.py checks
that they agree within a cell):

- `OccupancyGrid.distance(points)`: the distance (m) from each point to the nearest
  solid cell's edge, read from a precomputed field (bilinear between cell centres).
  O(1) a point whatever the map's size; exact to about a quarter cell.
- `grid_polygons(...)`: the boundaries of the solid cells as polygons (solid on the
  left of every edge: an obstacle is counter-clockwise, the wall around a free
  region clockwise), simplified to about one cell, for ORCA, the swept collision
  test, rays and line of sight (`Walls`).

Cells outside the image are solid: a map is a closed world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """Free cells and their distance field; row 0 is the bottom row (smallest y)."""

    free: np.ndarray  # (h, w) bool
    resolution: float  # m per cell
    origin: tuple[
        float, float, float
    ]  # x, y (m), yaw (rad) of the lower-left corner of cell (0, 0)
    field: np.ndarray  # (h, w) float32 m: centre to nearest solid edge; -resolution/2 in solid

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(n,) distance (m) from each of the (n, 2) points to the nearest wall; 0 in walls."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        out = np.empty(pts.shape[0])
        x0, y0, yaw = self.origin
        _field_at(self.field, x0, y0, math.cos(yaw), math.sin(yaw), self.resolution, pts, out)
        return out

    def free_at(self, point: np.ndarray, radius: float) -> bool:
        """A disc of `radius` at `point` lies in free space (its centre cell free, no wall nearer)."""
        x0, y0, yaw = self.origin
        dx, dy = float(point[0]) - x0, float(point[1]) - y0
        c, s = math.cos(yaw), math.sin(yaw)
        col = math.floor((c * dx + s * dy) / self.resolution)
        row = math.floor((-s * dx + c * dy) / self.resolution)
        h, w = self.free.shape
        if not (0 <= row < h and 0 <= col < w and self.free[row, col]):
            return False
        return bool(self.distance(np.array([point]))[0] >= radius)


def distance_field(free: np.ndarray, resolution: float) -> np.ndarray:
    """The float32 field of `OccupancyGrid`: OpenCV's exact Euclidean distance transform
    (DIST_MASK_PRECISE), shifted by half a cell onto the cells' edges. Chosen by measurement
    (docs/maps.md): on a 16 M-cell map it takes ~0.5 s and ~70 MB, where scipy's
    distance_transform_edt takes ~4 s and ~600 MB (int32 feature transform, float64 passes)."""
    import cv2

    src = np.pad(free.view(np.uint8), 1, constant_values=0)  # beyond the map is solid
    d = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE, dstType=cv2.CV_32F)
    out: np.ndarray = np.ascontiguousarray(d[1:-1, 1:-1], dtype=np.float32)
    del d
    np.multiply(out, np.float32(resolution), out=out)
    # Solid cells (0) become -half a cell: the boundary, midway between centres, reads 0.
    np.subtract(out, np.float32(0.5 * resolution), out=out)
    return out


@njit(cache=True)
def _field_at(
    field: np.ndarray,
    x0: float,
    y0: float,
    c: float,
    s: float,
    res: float,
    pts: np.ndarray,
    out: np.ndarray,
) -> None:
    """Bilinear read of the field between cell centres; outside the grid reads as solid."""
    h, w = field.shape
    solid = -0.5 * res
    for i in range(pts.shape[0]):
        dx = pts[i, 0] - x0
        dy = pts[i, 1] - y0
        u = (c * dx + s * dy) / res - 0.5  # column coordinate, 0 at the first cell's centre
        v = (-s * dx + c * dy) / res - 0.5
        if not (-0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
            out[i] = 0.0
            continue
        j0 = math.floor(u)
        i0 = math.floor(v)
        fu = u - j0
        fv = v - i0
        acc = 0.0
        for di in range(2):
            for dj in range(2):
                r = i0 + di
                k = j0 + dj
                val = field[r, k] if (0 <= r < h and 0 <= k < w) else solid
                wgt = (fv if di else 1.0 - fv) * (fu if dj else 1.0 - fu)
                acc += wgt * val
        out[i] = max(acc, 0.0)


def grid_polygons(free: np.ndarray, tolerance_cells: float = 0.5) -> list[np.ndarray]:
    """The solid cells' boundaries, in cell units (x = column, y = row, cell (0, 0) spanning
    [0, 1]²), solid on the left, simplified to `tolerance_cells`.

    OpenCV traces the boundary pixels of the solid (8-connected, so a diagonal line of
    pixels stays a wall) through their centres; the simplified chains are then pushed out
    by half a cell, onto the cells' edges."""
    import cv2

    solid = np.pad((~free).view(np.uint8), 1, constant_values=1)  # beyond the map is solid
    contours, hierarchy = cv2.findContours(solid, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    hh, ww = solid.shape
    polys = []
    for i, cnt in enumerate(contours):
        is_hole = hierarchy[0, i, 3] >= 0
        if not is_hole and cv2.boundingRect(cnt) == (0, 0, ww, hh):
            continue  # the outline of the map's own solid frame
        chain = cv2.approxPolyDP(cnt, tolerance_cells, True)[:, 0, :].astype(np.float64) - 1.0
        chain = _dedupe(chain)
        if (_signed_area(chain) < 0.0) != is_hole:  # outer boundaries CCW, holes CW
            chain = chain[::-1]
        polys.append(_push_out(chain, 0.5) + 0.5)  # + 0.5: a cell's centre is at its middle
    return polys


def _dedupe(chain: np.ndarray) -> np.ndarray:
    keep = np.any(chain != np.roll(chain, -1, axis=0), axis=1)
    return chain[keep] if keep.any() else chain[:1]


def _signed_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _push_out(chain: np.ndarray, h: float) -> np.ndarray:
    """Offset a closed chain (solid on its left) by h to its right, onto the cells' edges.

    A vertex moves along the mitre of its two edges' normals; where the chain turns sharply
    around the solid (a one-cell spur's tip: the chain comes back on itself) it becomes two
    vertices (a square cap); a sharp inward turn keeps a mitre at most 2h long."""
    if chain.shape[0] == 1:  # a lone solid cell
        x, y = chain[0]
        return np.array([[x - h, y - h], [x + h, y - h], [x + h, y + h], [x - h, y + h]])
    e = np.roll(chain, -1, axis=0) - chain  # edge i: vertex i -> i + 1
    d = e / np.linalg.norm(e, axis=1)[:, None]
    n = np.column_stack([d[:, 1], -d[:, 0]])  # right-hand normals
    da, na = np.roll(d, 1, axis=0), np.roll(n, 1, axis=0)  # the edge into each vertex
    cosine = 1.0 + np.sum(na * n, axis=1)
    left_turn = (da[:, 0] * d[:, 1] - da[:, 1] * d[:, 0]) >= 0.0
    cap = (cosine < 0.5) & left_turn
    mitre = chain + h * (na + n) / np.maximum(cosine, 0.5)[:, None]
    first = np.where(cap[:, None], chain + h * (na + da), mitre)
    second = chain + h * (n - d)
    out = np.empty((chain.shape[0] + int(cap.sum()), 2))
    idx = np.arange(chain.shape[0]) + np.concatenate([[0], np.cumsum(cap)[:-1]])
    out[idx] = first
    out[idx[cap] + 1] = second[cap]
    return out
