"""Ray-cast sensing: which humans the robot sees, with range, field of view and occlusion
(by other people and, among walls, by the walls: a ray stops at the first wall)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ohsn_common.maps.geometry import ray_wall_hits

NO_WALLS = np.empty((0, 4))


@njit(cache=True)
def visible_mask(
    origin: np.ndarray,
    heading: float,
    pos: np.ndarray,
    radius: np.ndarray,
    present: np.ndarray,
    sensor_range: float,
    fov: float,
    n_rays: int,
) -> np.ndarray:
    """Boolean mask of the humans some ray hits first, among those within `sensor_range`."""
    return visible_mask_walls(
        origin, heading, pos, radius, present, sensor_range, fov, n_rays, NO_WALLS
    )


@njit(cache=True)
def visible_mask_walls(
    origin: np.ndarray,
    heading: float,
    pos: np.ndarray,
    radius: np.ndarray,
    present: np.ndarray,
    sensor_range: float,
    fov: float,
    n_rays: int,
    walls: np.ndarray,
) -> np.ndarray:
    """Boolean mask of the humans some ray hits first, among those within `sensor_range`;
    a ray that meets a wall (`walls`, (m, 4) segments) before a person does not see them.

    `n_rays` rays are spread evenly over the field of view `fov` (radians,
    centred on `heading`; 2*pi means all around). Each human is only cast
    against the rays inside its angular extent, so the cost scales with the
    rays that hit something, not with n_rays * n_humans.
    """
    n = pos.shape[0]
    full = fov >= 2.0 * math.pi - 1e-9
    if full:
        step = 2.0 * math.pi / n_rays
        start = 0.0
    else:
        step = fov / max(n_rays - 1, 1)
        start = heading - 0.5 * fov
    ray_t = np.full(n_rays, np.inf)
    ray_owner = np.full(n_rays, -1, dtype=np.int64)
    inside = -1
    for j in range(n):
        if not present[j]:
            continue
        cx = pos[j, 0] - origin[0]
        cy = pos[j, 1] - origin[1]
        d2 = cx * cx + cy * cy
        r = radius[j]
        if d2 <= r * r:
            inside = j  # the sensor is inside this human: it sees nothing else
            continue
        d = math.sqrt(d2)
        if d - r > sensor_range:
            continue  # too far to occlude anyone within range along any ray
        _cast(j, cx, cy, d, r, start, step, n_rays, full, ray_t, ray_owner)
    out = np.zeros(n, dtype=np.bool_)
    if inside >= 0:
        out[inside] = True
        return out
    r2 = sensor_range * sensor_range
    ang = np.empty(1)
    wall_t = np.empty(1)
    for k in range(n_rays):
        j = ray_owner[k]
        if j >= 0 and not out[j]:
            cx = pos[j, 0] - origin[0]
            cy = pos[j, 1] - origin[1]
            if cx * cx + cy * cy <= r2:
                if walls.shape[0] > 0:
                    ang[0] = start + k * step
                    ray_wall_hits(origin[0], origin[1], ang, ray_t[k], walls, wall_t)
                    if wall_t[0] < ray_t[k]:
                        continue  # a wall stops this ray before the person
                out[j] = True
    return out


@njit(cache=True)
def _cast(
    j: int,
    cx: float,
    cy: float,
    d: float,
    r: float,
    start: float,
    step: float,
    n_rays: int,
    full: bool,
    ray_t: np.ndarray,
    ray_owner: np.ndarray,
) -> None:
    """Human j (centre c relative to the sensor, at distance d, radius r) against the rays
    within its angular extent: where it is the nearest hit so far, the ray becomes its."""
    d2 = cx * cx + cy * cy
    half = math.asin(min(1.0, r / d))
    centre = math.atan2(cy, cx)
    if not full:
        # The bearing relative to the middle of the field of view, wrapped into [-pi, pi):
        # unwrapped, a person across the +-pi line from a heading near +-pi fell outside
        # every ray index (invisible though in view).
        mid = start + 0.5 * step * (n_rays - 1)
        centre = mid + (centre - mid + math.pi) % (2.0 * math.pi) - math.pi
    k_lo = math.ceil((centre - half - start) / step)
    k_hi = math.floor((centre + half - start) / step)
    for kk in range(k_lo, k_hi + 1):
        if full:
            k = kk % n_rays
        else:
            if kk < 0 or kk >= n_rays:
                continue
            k = kk
        ang = start + k * step
        ux = math.cos(ang)
        uy = math.sin(ang)
        b = ux * cx + uy * cy
        disc = b * b - (d2 - r * r)
        if disc < 0.0 or b <= 0.0:
            continue  # numerical edge of the extent
        t = b - math.sqrt(disc)
        if t < ray_t[k]:
            ray_t[k] = t
            ray_owner[k] = j
