"""Recorded humans: ETH/UCY trajectory files replayed as non-cooperative people.

File format (see data/ethucy/README.md): one observation a line,
`frame_id  pedestrian_id  x  y` (x, y in metres). Time is frame id × the
file's frame period (`recorded.frame_period_s`, seconds per unit of frame
id): the UCY files and ETH-hotel come from 25 fps video annotated every 10
frames, so 0.04 s (the default) gives rows 0.4 s apart; ETH-univ
(`biwi_eth` / `seq_eth`) is 15 fps video annotated every 6 frames, so
1/15 ≈ 0.0667 s. Read at the wrong period a scene is replayed too fast or
too slow, which is why the loader warns on implausible walking speeds.

What the loader does with what it reads:
- rejects (one line naming file, line and problem): rows that are not 4
  columns, non-numeric or non-finite values, coordinates beyond ±1e5 m,
  duplicate (frame, id) rows, fewer than 2 distinct frames;
- warns (one line each; also recorded in results.json): median speed outside
  0.3–2.0 m/s, any speed above 4 m/s, gaps longer than 2 s inside a track,
  ids that look like frame numbers (swapped columns);
- splits a track at every gap longer than 2 s (the person is absent during
  the gap; nothing is interpolated across it), and drops track pieces with a
  single row (no motion to replay);
- interpolates each piece linearly onto the simulator's step.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import itertools
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ohsn_common.errors import ConfigError

DEFAULT_FRAME_PERIOD_S = 0.04  # s per frame id: UCY and ETH-hotel (25 fps, rows every 10 frames)
MAX_COORD_M = 1e5  # beyond this a "position" is not a walking scene in metres
MAX_GAP_S = 2.0  # a track with a longer hole is split there
PLAUSIBLE_MEDIAN_SPEED = (0.3, 2.0)  # m/s, walking
MAX_PLAUSIBLE_SPEED = 4.0  # m/s, running at most


@dataclass(frozen=True)
class Recording:
    """Dense replay tables on the simulator grid: step k is time k * dt from the first frame."""

    name: str
    dt: float
    ids: np.ndarray  # (N,) recorded pedestrian ids
    pos: np.ndarray  # (T, N, 2) m
    vel: np.ndarray  # (T, N, 2) m/s, slope of the interpolating segment
    present: np.ndarray  # (T, N) bool
    sha256: str  # of the file's bytes: episodes are seeded by content, not by file name
    warnings: tuple[str, ...]  # implausible data the user should know about

    @property
    def n_steps(self) -> int:
        return int(self.pos.shape[0])


@dataclass(frozen=True)
class Rows:
    """The parsed file: one entry per observation, with the line it came from."""

    frame: np.ndarray  # (m,)
    pid: np.ndarray  # (m,)
    xy: np.ndarray  # (m, 2)
    line: np.ndarray  # (m,) 1-based line numbers


def read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: recorded trajectory file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read recorded trajectories ({exc.strerror})") from None


def parse_rows(path: Path, data: bytes) -> Rows:
    """Every observation of the file; a one-line error naming file and line for anything bad."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (expected `frame id x y` rows)") from None
    vals: list[list[float]] = []
    lines: list[int] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 4:
            raise ConfigError(
                f"{path}:{lineno}: expected 4 columns (frame id x y), got {len(parts)}"
            )
        try:
            row = [float(p) for p in parts]
        except ValueError:
            raise ConfigError(f"{path}:{lineno}: non-numeric value in {line[:60]!r}") from None
        if not all(math.isfinite(v) for v in row):
            raise ConfigError(f"{path}:{lineno}: non-finite value in {line[:60]!r}")
        if max(abs(row[2]), abs(row[3])) > MAX_COORD_M:
            raise ConfigError(
                f"{path}:{lineno}: coordinate {max(abs(row[2]), abs(row[3])):.3g} m is beyond "
                f"±{MAX_COORD_M:.0e} m; positions must be metres in the scene"
            )
        vals.append(row)
        lines.append(lineno)
    if not vals:
        raise ConfigError(f"{path}: no trajectory rows")
    a = np.asarray(vals)
    return Rows(a[:, 0], a[:, 1], a[:, 2:4].copy(), np.asarray(lines))


def check_rows(path: Path, rows: Rows) -> None:
    """Reject what no frame period can make sense of: duplicates, a single frame."""
    order = np.lexsort((rows.line, rows.frame, rows.pid))
    key = np.column_stack([rows.pid[order], rows.frame[order]])
    dup = np.flatnonzero(np.all(key[1:] == key[:-1], axis=1))
    if dup.size:
        first, second = rows.line[order][dup[0]], rows.line[order][dup[0] + 1]
        i, f = key[dup[0]]
        raise ConfigError(
            f"{path}:{max(first, second)}: duplicate row for frame {f:g}, id {i:g} "
            f"(also on line {min(first, second)})"
        )
    if np.unique(rows.frame).size < 2:
        raise ConfigError(f"{path}: fewer than 2 frames; a recording needs motion to replay")


@dataclass(frozen=True)
class Piece:
    """A contiguous part of one person's track (no gap longer than MAX_GAP_S)."""

    pid: float
    t: np.ndarray  # (k,) s, increasing
    xy: np.ndarray  # (k, 2)
    line: np.ndarray  # (k,)


def split_tracks(rows: Rows, frame_period_s: float, t0: float) -> tuple[list[Piece], list[float]]:
    """Per person, their rows in time order, cut at gaps > MAX_GAP_S; also the gaps cut."""
    pieces: list[Piece] = []
    gaps: list[float] = []
    order = np.lexsort((rows.frame, rows.pid))
    pid, frame = rows.pid[order], rows.frame[order]
    xy, line = rows.xy[order], rows.line[order]
    starts = np.flatnonzero(np.r_[True, pid[1:] != pid[:-1]])
    ends = np.r_[starts[1:], pid.size]
    for s, e in zip(starts, ends):
        t = (frame[s:e] - t0) * frame_period_s
        dts = np.diff(t)
        cuts = np.flatnonzero(dts > MAX_GAP_S + 1e-9)
        gaps.extend(dts[cuts].tolist())
        bounds = np.r_[0, cuts + 1, t.size]
        for a, b in itertools.pairwise(bounds):
            if b - a >= 2:
                pieces.append(Piece(float(pid[s]), t[a:b], xy[s:e][a:b], line[s:e][a:b]))
    return pieces, gaps


def plausibility_warnings(
    path: Path, rows: Rows, pieces: list[Piece], gaps: list[float], frame_period_s: float
) -> list[str]:
    """One line per kind of implausible data, with a hint at the likely cause."""
    out: list[str] = []
    speeds = [np.hypot(*np.diff(p.xy, axis=0).T) / np.diff(p.t) for p in pieces]
    lines = [p.line[1:] for p in pieces]
    if speeds:
        sp, ln = np.concatenate(speeds), np.concatenate(lines)
        med = float(np.median(sp))
        lo, hi = PLAUSIBLE_MEDIAN_SPEED
        if not lo <= med <= hi:
            out.append(
                f"{path}: median walking speed {med:.3g} m/s is outside {lo}–{hi} m/s at "
                f"frame_period_s = {frame_period_s:g} s per frame id; "
                + _speed_hint(med, frame_period_s)
            )
        fast = sp > MAX_PLAUSIBLE_SPEED
        if fast.any():
            k = int(np.argmax(sp))
            out.append(
                f"{path}:{int(ln[k])}: {int(fast.sum())} step(s) faster than "
                f"{MAX_PLAUSIBLE_SPEED:g} m/s (fastest {sp[k]:.3g} m/s): a jump in the data "
                "(bad coordinate, id reused for another person) is replayed as a teleport"
            )
    if gaps:
        out.append(
            f"{path}: {len(gaps)} gap(s) longer than {MAX_GAP_S:g} s inside tracks (longest "
            f"{max(gaps):.3g} s): each track is split there, the person is absent in between"
        )
    swapped = _looks_swapped(rows)
    if swapped:
        out.append(f"{path}: {swapped}")
    return out


def _speed_hint(median: float, frame_period_s: float) -> str:
    ratio = median / 1.2  # a typical walking speed
    if 300 < ratio < 3000:
        return "the coordinates look like millimetres; the file must be in metres"
    if 30 < ratio < 300:
        return "the coordinates look like centimetres; the file must be in metres"
    fix = frame_period_s * ratio
    return (
        f"if the time scale is wrong, frame_period_s = {fix:.3g} would give 1.2 m/s "
        "(ETH-univ `biwi_eth` is 1/15 s per frame, UCY and ETH-hotel 0.04 s); "
        "also check that the columns are `frame id x y`"
    )


def _looks_swapped(rows: Rows) -> str:
    """Frame ids step by 1 while person ids share a step > 1: the two columns are likely swapped."""
    f = np.unique(rows.frame)
    p = np.unique(rows.pid)
    if f.size < 3 or p.size < 3:
        return ""
    f_step = float(np.median(np.diff(f)))
    p_step = float(np.median(np.diff(p)))
    if f_step <= 1.0 < p_step:
        return (
            f"frame ids step by {f_step:g} while person ids step by {p_step:g}: the `frame` and "
            "`id` columns look swapped (expected `frame id x y`)"
        )
    return ""


@functools.lru_cache(maxsize=16)
def load_recording(
    path_str: str, dt: float, frame_period_s: float = DEFAULT_FRAME_PERIOD_S
) -> Recording:
    """Parse, check and resample a trajectory file; implausible data is warned about on stderr."""
    if not (frame_period_s > 0 and math.isfinite(frame_period_s)):
        raise ConfigError(f"recorded.frame_period_s must be positive, got {frame_period_s}")
    path = Path(path_str)
    data = read_bytes(path)
    rows = parse_rows(path, data)
    check_rows(path, rows)
    t0 = float(rows.frame.min())
    pieces, gaps = split_tracks(rows, frame_period_s, t0)
    warnings = plausibility_warnings(path, rows, pieces, gaps, frame_period_s)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr, flush=True)
    if not pieces:
        raise ConfigError(f"{path}: no person is seen in two frames; nothing moves to replay")
    ids = np.unique([p.pid for p in pieces]).astype(np.int64)
    col = {int(i): j for j, i in enumerate(ids)}
    t_end = max(float(p.t[-1]) for p in pieces)
    n_steps = math.floor(t_end / dt + 1e-9) + 1
    grid = np.arange(n_steps) * dt
    pos = np.zeros((n_steps, ids.size, 2))
    vel = np.zeros((n_steps, ids.size, 2))
    present = np.zeros((n_steps, ids.size), dtype=bool)
    for p in pieces:
        j = col[int(p.pid)]
        inside = (grid >= p.t[0] - 1e-9) & (grid <= p.t[-1] + 1e-9)
        g = grid[inside]
        pos[inside, j, 0] = np.interp(g, p.t, p.xy[:, 0])
        pos[inside, j, 1] = np.interp(g, p.t, p.xy[:, 1])
        seg = np.clip(np.searchsorted(p.t, g, side="right") - 1, 0, p.t.size - 2)
        dts = np.maximum(p.t[seg + 1] - p.t[seg], 1e-9)
        vel[inside, j] = (p.xy[seg + 1] - p.xy[seg]) / dts[:, None]
        present[inside, j] = True
    sha = hashlib.sha256(data).hexdigest()
    return Recording(path.stem, dt, ids, pos, vel, present, sha, tuple(warnings))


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

    def clone(self) -> RecordedCrowd:
        """An independent replay from the same step; the (read-only) tables are shared."""
        return copy.copy(self)
