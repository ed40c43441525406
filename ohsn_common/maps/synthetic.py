"""Synthetic building maps (rooms, doors, pillars, tables) written as ROS map_server files.

For the map-loading benchmark (`ohsn bench-map`) and the tests: a seeded floor plan of
square rooms with a door in every inner wall, a few pillars and tables per room, drawn
straight into an occupancy image the way map_saver writes one (254 free, 0 occupied,
205 unknown outside the building).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

FREE, OCCUPIED, UNKNOWN = 254, 0, 205  # map_saver's trinary grey levels


def building_image(
    size_m: float, resolution: float, room_m: float = 10.0, seed: int = 0
) -> np.ndarray:
    """(h, w) uint8 image, row 0 at the top (largest y), of a square building of rooms.

    Walls are 0.2 m thick, doors 1.2 m wide, pillars 0.4 m squares, tables 0.8 x 1.6 m;
    a 1 m band of unknown space surrounds the outer wall.
    """
    rng = np.random.default_rng(seed)
    n = round(size_m / resolution)
    img = np.full((n, n), FREE, dtype=np.uint8)

    def cells(m: float) -> int:
        return max(1, round(m / resolution))

    band, wall, door = cells(1.0), cells(0.2), cells(1.2)
    img[:band, :] = img[-band:, :] = img[:, :band] = img[:, -band:] = UNKNOWN
    lo, hi = band, n - band
    img[lo : lo + wall, lo:hi] = img[hi - wall : hi, lo:hi] = OCCUPIED
    img[lo:hi, lo : lo + wall] = img[lo:hi, hi - wall : hi] = OCCUPIED
    step = cells(room_m)
    lines = list(range(lo + step, hi - wall, step))
    for c in lines:  # inner walls, each cut by a door in every room it bounds
        img[lo:hi, c : c + wall] = OCCUPIED
        img[c : c + wall, lo:hi] = OCCUPIED
    edges = [lo, *lines, hi]
    for a, b in itertools.pairwise(edges):
        for c in lines:
            d = int(rng.integers(a + wall + 1, max(a + wall + 2, b - door - 1)))
            img[d : d + door, c : c + wall] = FREE
            img[c : c + wall, d : d + door] = FREE
    for r0, r1 in itertools.pairwise(edges):
        for c0, c1 in itertools.pairwise(edges):
            _furnish(img, rng, (r0 + wall, r1 - wall), (c0 + wall, c1 - wall), resolution)
    return img


def _furnish(
    img: np.ndarray,
    rng: np.random.Generator,
    rows: tuple[int, int],
    cols: tuple[int, int],
    resolution: float,
) -> None:
    """Two pillars and one table at random places inside one room (kept off its walls)."""

    def cells(m: float) -> int:
        return max(1, round(m / resolution))

    margin = cells(1.5)
    for h, w in ((cells(0.4), cells(0.4)), (cells(0.4), cells(0.4)), (cells(0.8), cells(1.6))):
        r_hi, c_hi = rows[1] - margin - h, cols[1] - margin - w
        if r_hi <= rows[0] + margin or c_hi <= cols[0] + margin:
            continue
        r = int(rng.integers(rows[0] + margin, r_hi))
        c = int(rng.integers(cols[0] + margin, c_hi))
        img[r : r + h, c : c + w] = OCCUPIED


def write_map(
    folder: Path,
    img: np.ndarray,
    resolution: float,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    name: str = "map",
    extra_yaml: str = "",
) -> Path:
    """Write `img` as <name>.pgm and <name>.yaml (map_server's format); returns the YAML path."""
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(folder / f"{name}.pgm")
    yaml = folder / f"{name}.yaml"
    yaml.write_text(
        f"image: {name}.pgm\nmode: trinary\nresolution: {resolution}\n"
        f"origin: [{origin[0]}, {origin[1]}, {origin[2]}]\nnegate: 0\n"
        f"occupied_thresh: 0.65\nfree_thresh: 0.196\n{extra_yaml}"
    )
    return yaml
