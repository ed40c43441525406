"""Recorded humans: ETH/UCY trajectory files replayed as non-cooperative people.

File format (see data/ethucy/README.md): one observation a line,
`frame_id  pedestrian_id  x  y`, frames every 0.4 s. Each person's track is
linearly interpolated onto the simulator's step; a person is present only
inside the span of their recorded frames.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ohsn_common.errors import ConfigError

FRAME_PERIOD_S = 0.4  # consecutive rows of one person (frame ids step by 10 at 25 fps)


@dataclass(frozen=True)
class Recording:
    """Dense replay tables on the simulator grid: step k is time k * dt from the first frame."""

    name: str
    dt: float
    ids: np.ndarray  # (N,) recorded pedestrian ids
    pos: np.ndarray  # (T, N, 2) m
    vel: np.ndarray  # (T, N, 2) m/s, slope of the interpolating segment
    present: np.ndarray  # (T, N) bool

    @property
    def n_steps(self) -> int:
        return int(self.pos.shape[0])


def parse_rows(path: Path) -> np.ndarray:
    """(rows, 4) float array of frame, id, x, y; a clear error for anything malformed."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: recorded trajectory file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read recorded trajectories ({exc})") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 4:
            raise ConfigError(
                f"{path}:{lineno}: expected 4 columns (frame id x y), got {len(parts)}"
            )
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise ConfigError(f"{path}:{lineno}: non-numeric value in {line.strip()!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise ConfigError(f"{path}:{lineno}: non-finite value in {line.strip()!r}")
        rows.append(vals)
    if not rows:
        raise ConfigError(f"{path}: no trajectory rows")
    return np.asarray(rows)


@functools.lru_cache(maxsize=8)
def load_recording(path_str: str, dt: float) -> Recording:
    path = Path(path_str)
    rows = parse_rows(path)
    frames = np.unique(rows[:, 0])
    frame_step = np.min(np.diff(frames)) if frames.size > 1 else 1.0
    t_rows = (rows[:, 0] - frames[0]) / frame_step * FRAME_PERIOD_S
    ids = np.unique(rows[:, 1]).astype(np.int64)
    t_end = float(t_rows.max())
    n_steps = math.floor(t_end / dt + 1e-9) + 1
    grid = np.arange(n_steps) * dt
    pos = np.zeros((n_steps, ids.size, 2))
    vel = np.zeros((n_steps, ids.size, 2))
    present = np.zeros((n_steps, ids.size), dtype=bool)
    for j, pid in enumerate(ids):
        sel = rows[:, 1] == pid
        t = t_rows[sel]
        order = np.argsort(t)
        t = t[order]
        xy = rows[sel][order][:, 2:4]
        if t.size < 2:
            continue  # one sighting gives no motion; skip the person
        inside = (grid >= t[0] - 1e-9) & (grid <= t[-1] + 1e-9)
        g = grid[inside]
        pos[inside, j, 0] = np.interp(g, t, xy[:, 0])
        pos[inside, j, 1] = np.interp(g, t, xy[:, 1])
        seg = np.clip(np.searchsorted(t, g, side="right") - 1, 0, t.size - 2)
        dts = np.maximum(t[seg + 1] - t[seg], 1e-9)
        vel[inside, j] = (xy[seg + 1] - xy[seg]) / dts[:, None]
        present[inside, j] = True
    return Recording(path.stem, dt, ids, pos, vel, present)


class RecordedCrowd:
    """Replays a window of a recording; people outside their recorded span are absent."""

    def __init__(self, rec: Recording, start_step: int, radius: float) -> None:
        window = slice(start_step, rec.n_steps)
        used = rec.present[window].any(axis=0)
        self._pos = rec.pos[window][:, used]
        self._vel = rec.vel[window][:, used]
        self._present = rec.present[window][:, used]
        self.ids = rec.ids[used]
        self.n = int(self.ids.size)
        self.radius = np.full(self.n, radius)
        self.cooperative = np.zeros(self.n, dtype=bool)
        self.goals = np.full((self.n, 2), np.nan)  # unknown: real people's goals are hidden
        self._k = 0
        self._sync()

    def _sync(self) -> None:
        k = min(self._k, self._pos.shape[0] - 1)
        # Past the end of the recording people stay absent (the scene empties).
        self.present = self._present[k] if self._k < self._pos.shape[0] else np.zeros(self.n, bool)
        self.pos = self._pos[k]
        self.vel = self._vel[k]

    def step(self, robot_pos: np.ndarray, robot_vel: np.ndarray) -> None:
        self._k += 1
        self._sync()
