"""The ROS map_server map format: a YAML of metadata and a PGM/PNG occupancy image.

Read the way Nav2's map_io does it (so that a map a Nav2 user hands over means the
same here): YAML keys `image`, `resolution`, `origin` [x, y, yaw], `negate`,
`occupied_thresh`, `free_thresh` (all required, as in Nav2) and `mode` (trinary,
the default; scale; raw). A pixel's shade is the mean of its colour channels in
[0, 1] (trinary also averages in the opacity, so a transparent pixel is darker); occupancy p = 1 - shade (shade when
negated). Image row 0 is the top (largest y) and column 0 the left (smallest x);
the origin is the pose of the lower-left pixel's corner.

Here only one bit per cell matters: free or not. A cell is FREE when Nav2 would
call it free (trinary / scale: p < free_thresh; raw: value 0); occupied and
unknown cells are both solid (no one walks into unmapped space).
"""

from __future__ import annotations

import functools
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ohsn_common.errors import ConfigError

MODES = ("trinary", "scale", "raw")
# map_saver's default free_thresh (Nav2): below 25 % occupancy a cell is free. The same rule
# reads a nav_msgs/msg/OccupancyGrid message (`grid_free`), so a map means the same whether it
# comes as files or from /map.
FREE_THRESH = 0.25
REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")


@dataclass(frozen=True)
class MapMeta:
    """The YAML's content, checked."""

    yaml: Path
    image: Path
    resolution: float  # m per cell
    origin: tuple[float, float, float]  # x, y (m), yaw (rad) of the lower-left corner
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str


def _number(value: Any, key: str, where: Path) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{where}: not a map: {key} must be a number, got {value!r}")
    return float(value)


def read_yaml(path: Path) -> MapMeta:
    """The map's YAML, checked; ConfigError '<file>: <problem>' on anything wrong."""
    from ruamel.yaml import YAML, YAMLError

    try:
        data = YAML(typ="safe", pure=True).load(path.read_bytes())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such map file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    except YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({_yaml_problem(exc)})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: not a map: expected the keys {', '.join(REQUIRED)}")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise ConfigError(f"{path}: not a map: missing {', '.join(missing)}")
    if not isinstance(data["image"], str) or not data["image"]:
        raise ConfigError(f"{path}: not a map: image must be a file name")
    origin = data["origin"]
    if not isinstance(origin, list) or len(origin) != 3:
        raise ConfigError(f"{path}: not a map: origin must be [x, y, yaw], got {origin!r}")
    res = _number(data["resolution"], "resolution", path)
    if res <= 0:
        raise ConfigError(f"{path}: resolution must be > 0 m per cell, got {res}")
    occ = _number(data["occupied_thresh"], "occupied_thresh", path)
    free = _number(data["free_thresh"], "free_thresh", path)
    if not 0.0 <= free < occ <= 1.0:
        raise ConfigError(
            f"{path}: bad thresholds: need 0 <= free_thresh < occupied_thresh <= 1, "
            f"got free_thresh {free}, occupied_thresh {occ}"
        )
    negate = data["negate"]
    if negate not in (0, 1) or isinstance(negate, float):
        raise ConfigError(f"{path}: not a map: negate must be 0 or 1, got {negate!r}")
    mode = data.get("mode", "trinary")
    if mode not in MODES:
        raise ConfigError(f"{path}: mode must be one of {', '.join(MODES)}, got {mode!r}")
    image = Path(data["image"])
    return MapMeta(
        yaml=path,
        image=image if image.is_absolute() else path.parent / image,
        resolution=res,
        origin=(
            _number(origin[0], "origin[0]", path),
            _number(origin[1], "origin[1]", path),
            _number(origin[2], "origin[2]", path),
        ),
        negate=bool(negate),
        occupied_thresh=occ,
        free_thresh=free,
        mode=str(mode),
    )


def _yaml_problem(exc: Exception) -> str:
    """ruamel's own words for the problem, and its line, on one line."""
    problem = getattr(exc, "problem", None) or str(exc).strip().splitlines()[0]
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}" if mark is not None else ""
    return " ".join(str(problem).split())[:120] + where


def map_sha256(path: Path) -> str:
    """The map's content: the bytes of its YAML and of its image (not their names).

    Every episode's seed asks for it, so it is kept per file state (path, size, mtime)."""
    try:
        st = path.stat()
    except OSError:
        raise ConfigError(f"{path}: no such map file") from None
    meta = read_yaml(path)
    try:
        ist = meta.image.stat()
    except OSError:
        raise ConfigError(f"{path}: image {meta.image}: no such file") from None
    return _sha256(str(path), st.st_size, st.st_mtime_ns, ist.st_size, ist.st_mtime_ns)


@functools.lru_cache(maxsize=64)
def _sha256(path: str, *_file_state: int) -> str:
    meta = read_yaml(Path(path))
    data = Path(path).read_bytes()
    h = hashlib.sha256(len(data).to_bytes(8, "little") + data)  # the length: one way to split
    try:
        h.update(meta.image.read_bytes())
    except OSError:
        raise ConfigError(f"{path}: image {meta.image}: no such file") from None
    return h.hexdigest()


def _levels(img: Any, meta: MapMeta) -> tuple[np.ndarray, int, int]:
    """The image as small integers plus how to read them: (values, channels, full scale).

    Channels are summed in integers (uint16), so the free/solid decision of each
    possible sum can be tabulated once: no float image of the map's size is made."""
    mode = img.mode
    if mode in ("I;16", "I;16B", "I;16L", "I"):
        return np.asarray(img, dtype=np.uint16), 1, 65535
    alpha = "A" in img.getbands() or "transparency" in img.info
    if mode in ("1", "L") and not alpha:
        return np.asarray(img.convert("L")), 1, 255
    if not alpha:
        rgb = np.asarray(img.convert("RGB"))
        return rgb[..., 0].astype(np.uint16) + rgb[..., 1] + rgb[..., 2], 3, 255
    rgba = np.asarray(img.convert("RGBA"))
    rgb_sum = rgba[..., 0].astype(np.uint16) + rgba[..., 1] + rgba[..., 2]
    a = rgba[..., 3]
    if meta.mode == "trinary":  # Nav2 averages the opacity in as a fourth channel
        # (its `MaxRGB - alphaQuantum()`: GraphicsMagick's alpha counts transparency)
        return rgb_sum + a, 4, 255
    # scale / raw: the alpha only matters as "not opaque" (scale: unknown); fold it into
    # one value out of the table's range
    out = rgb_sum.copy()
    out[a != 255] = 3 * 255 + 1
    return out, 3, 255


def _free_table(meta: MapMeta, channels: int, full: int) -> np.ndarray:
    """free[v] for every summed value v (Nav2's arithmetic, one entry per level)."""
    sums = np.arange(channels * full + 2, dtype=np.float64)
    shade = sums / channels / full
    occ = shade if meta.negate else 1.0 - shade
    free = np.round(shade * 255) == 0 if meta.mode == "raw" else occ < meta.free_thresh
    if meta.mode == "scale":
        free[-1] = False  # not opaque: unknown
    return free


def read_free(meta: MapMeta) -> np.ndarray:
    """(h, w) bool, True where free, row 0 at the BOTTOM (smallest y) as in an OccupancyGrid."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(meta.image) as img:
            img.load()
            values, channels, full = _levels(img, meta)
    except FileNotFoundError:
        raise ConfigError(f"{meta.yaml}: image {meta.image}: no such file") from None
    except (UnidentifiedImageError, Image.DecompressionBombError, OSError, ValueError) as exc:
        raise ConfigError(f"{meta.yaml}: image {meta.image}: cannot read ({exc})") from None
    table = _free_table(meta, channels, full)
    free = table[values]
    return np.ascontiguousarray(free[::-1])  # Nav2 flips the rows: image row 0 is the top


def grid_free(data: np.ndarray, width: int, height: int, free_thresh: float = FREE_THRESH):
    """(height, width) bool, True where free, of an OccupancyGrid message's `data` (int8, -1
    unknown, 0..100 occupancy in %, row-major from cell (0, 0) at the origin: row 0 is already
    the bottom, no flip). Free below `free_thresh` as for an image; unknown and occupied are
    solid (no one walks into unmapped space)."""
    v = np.asarray(data).reshape(height, width)
    return np.ascontiguousarray((v >= 0) & (v < free_thresh * 100.0))
