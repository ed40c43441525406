"""The scenario TOML's [map] table: walls given by hand, or a ROS map_server map.

```toml
[map]
segments = [[-5.0, 1.0, 5.0, 1.0], [-5.0, -1.0, 5.0, -1.0]]  # [x0, y0, x1, y1], m
polygons = [[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]]  # solid obstacles, m
file = "floor.yaml"                                          # or a map_server map
```

The three may be combined (all their edges are walls). An empty table, or none,
is the open plane: the scenario's episodes stay exactly as they were.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class MapConfig:
    """The scenario TOML's [map] table."""

    segments: tuple[tuple[float, ...], ...] = ()  # [[x0, y0, x1, y1], ...] m
    polygons: tuple[tuple[tuple[float, ...], ...], ...] = ()  # [[[x, y], ...], ...] m, solid
    file: str = ""  # a ROS map_server YAML (relative to the scenario file)

    def __post_init__(self) -> None:
        for i, s in enumerate(self.segments):
            if len(s) != 4:
                raise ValueError(f"segments[{i}]: expected [x0, y0, x1, y1], got {list(s)}")
            _check_finite(s, f"segments[{i}]")
            if s[0] == s[2] and s[1] == s[3]:
                raise ValueError(f"segments[{i}]: both ends are the same point")
        for i, poly in enumerate(self.polygons):
            _check_polygon(poly, f"polygons[{i}]")

    @property
    def empty(self) -> bool:
        return not (self.segments or self.polygons or self.file)


def _check_finite(values: tuple[float, ...], where: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{where}: every coordinate must be finite")


def _check_polygon(poly: tuple[tuple[float, ...], ...], where: str) -> None:
    """At least 2 vertices of [x, y], finite, no edge of zero length, not a zero-area sliver."""
    if len(poly) < 2:
        raise ValueError(f"{where}: needs at least 2 vertices, got {len(poly)}")
    for j, v in enumerate(poly):
        if len(v) != 2:
            raise ValueError(f"{where}[{j}]: expected [x, y], got {list(v)}")
        _check_finite(v, f"{where}[{j}]")
    k = len(poly)
    for j in range(k if k > 2 else 1):
        a, b = poly[j], poly[(j + 1) % k]
        if a[0] == b[0] and a[1] == b[1]:
            raise ValueError(f"{where}: vertices {j} and {(j + 1) % k} are the same point")
    if k > 2 and abs(signed_area(poly)) <= 1e-12 * _extent(poly) ** 2:
        raise ValueError(f"{where}: the vertices are collinear (zero area)")
    crossing = _self_crossing(poly)
    if crossing:
        raise ValueError(
            f"{where}: edges {crossing[0]} and {crossing[1]} cross (not a simple polygon)"
        )


def _self_crossing(poly: tuple[tuple[float, ...], ...]) -> tuple[int, int] | None:
    """Two non-adjacent edges that share a point (RVO2 needs simple polygons); O(k²), for the
    hand-written polygons of a TOML file (a map's contours are simple by construction)."""
    k = len(poly)
    for i in range(k):
        for j in range(i + 2, k):
            if i == 0 and j == k - 1:
                continue  # adjacent through the closing edge
            a, b = poly[i], poly[(i + 1) % k]
            c, d = poly[j], poly[(j + 1) % k]
            if _cross(a, b, c, d):
                return i, j
    return None


def _orient(a: tuple[float, ...], b: tuple[float, ...], c: tuple[float, ...]) -> float:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _cross(
    a: tuple[float, ...], b: tuple[float, ...], c: tuple[float, ...], d: tuple[float, ...]
) -> bool:
    d1, d2, d3, d4 = _orient(c, d, a), _orient(c, d, b), _orient(a, b, c), _orient(a, b, d)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return True

    def on(p: tuple[float, ...], q: tuple[float, ...], r: tuple[float, ...]) -> bool:
        return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(
            p[1], q[1]
        )

    return (
        (d1 == 0 and on(c, d, a))
        or (d2 == 0 and on(c, d, b))
        or (d3 == 0 and on(a, b, c))
        or (d4 == 0 and on(a, b, d))
    )


def signed_area(poly: tuple[tuple[float, ...], ...]) -> float:
    """Shoelace area: > 0 when the vertices run counter-clockwise."""
    k = len(poly)
    return 0.5 * sum(
        poly[j][0] * poly[(j + 1) % k][1] - poly[(j + 1) % k][0] * poly[j][1] for j in range(k)
    )


def _extent(poly: tuple[tuple[float, ...], ...]) -> float:
    xs = [v[0] for v in poly]
    ys = [v[1] for v in poly]
    return max(max(xs) - min(xs), max(ys) - min(ys), 1e-300)
