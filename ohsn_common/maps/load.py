"""From a scenario's [map] table to the world's geometry: `walls_of`, `grid_of`, `free_at`.

A map is built once per content (the same table and the same file bytes give the same
objects, kept in a small cache), so every episode and every method of a run share one.
"""

from __future__ import annotations

import functools
import math
import time
import weakref
from pathlib import Path

import numpy as np
from numba import njit

from ohsn_common.errors import ConfigError
from ohsn_common.maps.config import MapConfig
from ohsn_common.maps.geometry import EMPTY_WALLS, Walls, point_wall_distance
from ohsn_common.maps.grid import OccupancyGrid, distance_field, grid_polygons
from ohsn_common.maps.ros import map_sha256, read_free, read_yaml


def walls_of(map_cfg: MapConfig) -> Walls:
    """Every wall of the [map] table; EMPTY_WALLS for none. ConfigError "<file>: <problem>"."""
    if map_cfg.empty:
        return EMPTY_WALLS
    return _walls(map_cfg, map_sha256(Path(map_cfg.file)) if map_cfg.file else "")


def grid_of(map_cfg: MapConfig) -> OccupancyGrid | None:
    """The occupancy grid (and distance field) of the table's map file; None without one."""
    if not map_cfg.file:
        return None
    return _load_file(map_cfg.file, map_sha256(Path(map_cfg.file)))[0]


@functools.lru_cache(maxsize=8)
def _walls(map_cfg: MapConfig, file_sha: str) -> Walls:
    polys = [_ccw(np.array(p, dtype=np.float64)) for p in map_cfg.polygons]
    if map_cfg.file:
        polys += list(_load_file(map_cfg.file, file_sha)[1])
    return walls_from(np.array(map_cfg.segments, dtype=np.float64).reshape(-1, 4), polys)


def walls_from(segments: np.ndarray, polygons: list[np.ndarray]) -> Walls:
    """Walls of stand-alone segments and polygons (whose edges become segments too)."""
    return Walls(np.concatenate([segments, *(polygon_edges(p) for p in polygons)]), tuple(polygons))


@functools.lru_cache(maxsize=4)
def _load_file(file: str, _sha: str) -> tuple[OccupancyGrid, tuple[np.ndarray, ...]]:
    """build_map, kept per content (the sha keys the cache)."""
    return build_map(Path(file))


def build_map(
    file: Path, timings: dict[str, float] | None = None
) -> tuple[OccupancyGrid, tuple[np.ndarray, ...]]:
    """(grid, polygons in world coordinates) of a map_server map, uncached; `timings` gets
    the seconds of each stage (for `ohsn bench-map`)."""
    clock = Stopwatch(timings)
    meta = read_yaml(file)
    free = read_free(meta)
    clock.lap("image_s")
    if not free.any():
        raise ConfigError(f"{file}: no free cell: every cell is occupied or unknown")
    res = meta.resolution
    grid = OccupancyGrid(free, res, meta.origin, distance_field(free, res))
    clock.lap("distance_field_s")
    cells = grid_polygons(free)
    clock.lap("contours_s")
    polys = to_world(cells, res, meta.origin)
    clock.lap("to_world_s")
    return grid, polys


def to_world(
    cells: list[np.ndarray], resolution: float, origin: tuple[float, float, float]
) -> tuple[np.ndarray, ...]:
    """grid_polygons' cell-unit polygons in world coordinates (origin: the pose of cell
    (0, 0)'s lower-left corner, as map_server's YAML and an OccupancyGrid's info give it)."""
    x0, y0, yaw = origin
    rot = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])
    return tuple(p @ (resolution * rot) + (x0, y0) for p in cells)


class Stopwatch:
    """Laps into a dict (or nowhere)."""

    def __init__(self, into: dict[str, float] | None) -> None:
        self.into = into
        self.t = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        if self.into is not None:
            self.into[name] = now - self.t
        self.t = now


def load_map(file: str | Path) -> tuple[OccupancyGrid, Walls]:
    """A map_server map's grid and walls (for tools and the benchmark)."""
    cfg = MapConfig(file=str(file))
    grid = grid_of(cfg)
    assert grid is not None
    return grid, walls_of(cfg)


def polygon_edges(p: np.ndarray) -> np.ndarray:
    """(k, 4) edges of a closed polygon; a two-vertex polygon is its one segment."""
    if p.shape[0] == 2:
        return p.reshape(1, 4)
    return np.hstack([p, np.roll(p, -1, axis=0)])


def _ccw(p: np.ndarray) -> np.ndarray:
    """The polygon counter-clockwise (a solid obstacle, RVO2's convention)."""
    if p.shape[0] < 3:
        return p
    return p if _area2(p) > 0.0 else p[::-1].copy()


def _area2(p: np.ndarray) -> float:
    """Twice the signed (shoelace) area: > 0 counter-clockwise."""
    x, y = p[:, 0], p[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def free_at(walls_or_grid: Walls | OccupancyGrid, point: np.ndarray, radius: float) -> bool:
    """A disc of `radius` at `point` touches no wall and lies outside every solid.

    With Walls, "outside every solid" is by winding number: a counter-clockwise polygon
    is solid inside; a clockwise one (a map's wall around a free region) is free inside,
    and when there is one, everything outside all of them is solid (beyond the map)."""
    if isinstance(walls_or_grid, OccupancyGrid):
        return walls_or_grid.free_at(point, radius)
    px, py = float(point[0]), float(point[1])
    if point_wall_distance(px, py, walls_or_grid.segments) < radius:
        return False
    verts, starts, any_cw = _flat(walls_or_grid)
    if verts.shape[0] == 0:
        return True
    return bool(_winding(px, py, verts, starts) == (-1 if any_cw else 0))


def not_free_message(where: str, what: str, point: np.ndarray, radius: float) -> str:
    """The one line for a start or goal that is in a wall (the world's draw uses it)."""
    return (
        f"{where}: {what} ({float(point[0]):.2f}, {float(point[1]):.2f}) is inside a wall or "
        f"within {radius:g} m of one"
    )


_FLAT: weakref.WeakKeyDictionary[Walls, tuple[np.ndarray, np.ndarray, bool]] = (
    weakref.WeakKeyDictionary()
)


def _flat(walls: Walls) -> tuple[np.ndarray, np.ndarray, bool]:
    """The polygons of 3+ vertices as one vertex array with start offsets, once per Walls."""
    got = _FLAT.get(walls)
    if got is None:
        rings = [p for p in walls.polygons if p.shape[0] >= 3]
        verts = np.concatenate(rings) if rings else np.empty((0, 2))
        starts = np.cumsum([0] + [p.shape[0] for p in rings]).astype(np.int64)
        any_cw = any(_area2(p) < 0.0 for p in rings)
        got = (verts, starts, any_cw)
        _FLAT[walls] = got
    return got


@njit(cache=True)
def _winding(px: float, py: float, verts: np.ndarray, starts: np.ndarray) -> int:
    """Sum of the winding numbers of all rings around the point (Sunday's crossing rule)."""
    total = 0
    for r in range(starts.shape[0] - 1):
        a, b = starts[r], starts[r + 1]
        for i in range(a, b):
            j = i + 1 if i + 1 < b else a
            x0, y0, x1, y1 = verts[i, 0], verts[i, 1], verts[j, 0], verts[j, 1]
            side = (x1 - x0) * (py - y0) - (px - x0) * (y1 - y0)
            if y0 <= py < y1 and side > 0.0:
                total += 1
            elif y1 <= py < y0 and side < 0.0:
                total -= 1
    return total
