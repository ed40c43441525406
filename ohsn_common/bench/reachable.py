"""What any robot could reach: an upper bound on success where nobody sees the robot.

When no one in an episode cooperates (the suite's overtaking corridors, the open plane's
`low`, recorded ETH/UCY people), the people's paths do not depend on the robot at all. Whether
*some* robot could have reached the goal without touching anyone is then a property of the
episode, not of a planner, and it can be answered exactly enough to say when a success target
is out of reach for every method.

The robot is relaxed to make this a bound: a disc of the robot's radius that moves in any
direction at up to v_max from the first instant (no heading, no turn rate, no acceleration
limit), asked only to keep `margin` metres of surface distance from every person (0: not
touching) and to stay clear of the walls. Its reachable set lives on a grid of `GRID_M`
cells and is advanced in `SUB` sub-steps of the control period: grown by v_max * dt / SUB
(a disc stencil, within 2 % of round), then cut by the free space of that instant (people interpolated linearly
between the simulator's steps, as its swept collision test does). An episode is reachable if
the set meets the goal tolerance before the time limit. Grid and sub-steps make the bound
approximate by a few centimetres and milliseconds; the relaxed robot only ever makes it
generous, so a planner below it may still improve, and a target above it cannot be met.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from ohsn_common.errors import ConfigError
from ohsn_common.maps.geometry import Walls, points_wall_distance
from ohsn_common.progress import tracked
from ohsn_common.sim.metrics import wilson_interval
from ohsn_common.sim.scenarios import Episode, Scenario, make_episode

GRID_M = 0.025  # m per cell
SUB = 2  # sub-steps per control period (v_max 1 m/s, dt 0.25 s: 5 cells per sub-step)
# A sub-step's reach on the grid: the cells within its radius plus this much (cells). The hull
# of the integer offsets within 5.3 cells lies between 98 % and 102 % of the 5-cell disc in
# every direction; without it, straight on, the reach would be rounded down a whole cell.
STENCIL_SLACK = 0.3
OPEN_PAD_M = 4.0  # m around the robot's start and goal: the grid of a world without walls


@dataclass(frozen=True)
class Grid:
    x0: float  # the first cell's centre
    y0: float
    shape: tuple[int, int]
    free: np.ndarray  # (nx, ny) cells whose robot disc clears every wall


def crowd_paths(episode: Episode, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """((steps + 1, n, 2) positions, (steps + 1, n) present) of the episode's people, stepped
    without a robot. Refused when anyone cooperates: their path would depend on the robot."""
    crowd = episode.crowd.clone()
    if np.any(crowd.cooperative):
        raise ConfigError(
            f"{episode.scenario.name}: {int(np.count_nonzero(crowd.cooperative))} cooperative "
            "people; their paths depend on the robot, so no bound holds for every robot (the "
            "bound needs a crowd where nobody sees the robot: e.g. pedestrian_overtaking, "
            "robot_overtaking, low, recorded scenes)"
        )
    far, still = np.array([1e6, 1e6]), np.zeros(2)  # nobody sees it anyway
    pos, present = [crowd.pos.copy()], [crowd.present.copy()]
    for _ in range(steps):
        crowd.step(far, still)
        pos.append(crowd.pos.copy())
        present.append(crowd.present.copy())
    return np.array(pos), np.array(present)


def world_grid(episode: Episode) -> Grid:
    """The cells the relaxed robot may use: the walls' bounding box (or, without walls, the
    start and goal's, padded)."""
    walls = episode.walls
    if walls.empty:
        pts = np.vstack([episode.robot_start[:2], episode.goal])
        return grid_of(walls, pts.min(axis=0) - OPEN_PAD_M, pts.max(axis=0) + OPEN_PAD_M,
                       episode.scenario.robot.radius)  # fmt: skip
    ends = walls.segments.reshape(-1, 2)
    return grid_of(walls, ends.min(axis=0), ends.max(axis=0), episode.scenario.robot.radius)


def grid_of(walls: Walls, lo: np.ndarray, hi: np.ndarray, radius: float) -> Grid:
    """Cells from lo to hi, each free where a disc of `radius` there touches no wall."""
    nx, ny = (math.ceil((hi[k] - lo[k]) / GRID_M) + 1 for k in (0, 1))
    xs = lo[0] + GRID_M * np.arange(nx)
    ys = lo[1] + GRID_M * np.arange(ny)
    cells = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    free = np.ones(cells.shape[0], dtype=bool)
    if not walls.empty:
        d = np.empty(cells.shape[0])
        points_wall_distance(np.ascontiguousarray(cells), walls.segments, d)
        free = d >= radius
    return Grid(float(lo[0]), float(lo[1]), (nx, ny), free.reshape(nx, ny))


def _disc_stencil(radius_cells: float) -> np.ndarray:
    k = math.ceil(radius_cells + STENCIL_SLACK)
    a = np.arange(-k, k + 1)
    di, dj = np.meshgrid(a, a, indexing="ij")
    keep = di**2 + dj**2 <= (radius_cells + STENCIL_SLACK) ** 2
    return np.stack([di[keep], dj[keep]], axis=1).astype(np.int64)


@njit(cache=True)
def _grow(reach, grown, free, stencil, box, pad) -> np.ndarray:
    """grown = reach dilated by the stencil, on wall-free cells; the box it may fill. Only the
    set's edge (a reached cell beside a free one not reached) is stamped: the stamps of the
    cells inside it fall inside the set itself."""
    nx, ny = free.shape
    out = np.array([max(box[0] - pad, 0), min(box[1] + pad, nx - 1),
                    max(box[2] - pad, 0), min(box[3] + pad, ny - 1)])  # fmt: skip
    grown[out[0] : out[1] + 1, out[2] : out[3] + 1] = False
    grown[box[0] : box[1] + 1, box[2] : box[3] + 1] = reach[
        box[0] : box[1] + 1, box[2] : box[3] + 1
    ]
    for i in range(box[0], box[1] + 1):
        for j in range(box[2], box[3] + 1):
            if reach[i, j] and _on_edge(reach, free, i, j):
                for m in range(stencil.shape[0]):
                    ii, jj = i + stencil[m, 0], j + stencil[m, 1]
                    if 0 <= ii < nx and 0 <= jj < ny and free[ii, jj]:
                        grown[ii, jj] = True
    return out


@njit(cache=True, inline="always")
def _on_edge(reach, free, i, j) -> bool:
    nx, ny = free.shape
    for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        ii, jj = i + di, j + dj
        if 0 <= ii < nx and 0 <= jj < ny and free[ii, jj] and not reach[ii, jj]:
            return True
    return False


@njit(cache=True)
def _block(grown, box, x0, y0, g, people, present, clear) -> None:
    """Cells closer than `clear` to someone present lose their place in `grown`."""
    for p in range(people.shape[0]):
        if not present[p]:
            continue
        px, py = people[p, 0], people[p, 1]
        i0 = max(math.floor((px - clear - x0) / g), box[0])
        i1 = min(math.ceil((px + clear - x0) / g), box[1])
        j0 = max(math.floor((py - clear - y0) / g), box[2])
        j1 = min(math.ceil((py + clear - y0) / g), box[3])
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                if math.hypot(x0 + i * g - px, y0 + j * g - py) < clear:
                    grown[i, j] = False


@njit(cache=True)
def _first_arrival(
    free: np.ndarray,  # (nx, ny) wall-free cells
    x0: float,
    y0: float,
    g: float,
    start: np.ndarray,  # (2,) cell
    goal: np.ndarray,  # (2,) m
    goal_tol: float,
    people: np.ndarray,  # (S + 1, n, 2) at the sub-steps
    present: np.ndarray,  # (S + 1, n)
    clear: float,  # centre distance a person needs kept (radii + margin)
    stencil: np.ndarray,  # (m, 2) cell offsets of one sub-step's reach
) -> int:
    """The first sub-step at which the reachable set meets the goal (-1: never)."""
    reach = np.zeros(free.shape, dtype=np.bool_)
    grown = np.zeros(free.shape, dtype=np.bool_)
    reach[start[0], start[1]] = True
    box = np.array([start[0], start[0], start[1], start[1]])  # i_lo, i_hi, j_lo, j_hi of reach
    pad = np.abs(stencil).max()
    for s in range(1, people.shape[0]):
        out = _grow(reach, grown, free, stencil, box, pad)
        _block(grown, out, x0, y0, g, people[s], present[s], clear)
        box[:] = (free.shape[0], -1, free.shape[1], -1)
        for i in range(out[0], out[1] + 1):
            for j in range(out[2], out[3] + 1):
                reach[i, j] = grown[i, j]
                if grown[i, j]:
                    box[:] = (min(box[0], i), max(box[1], i), min(box[2], j), max(box[3], j))
                    if math.hypot(x0 + i * g - goal[0], y0 + j * g - goal[1]) < goal_tol:
                        return s
        if box[1] < 0:  # nowhere left to be
            return -1
    return -1


def _at_sub_steps(a: np.ndarray) -> np.ndarray:
    """(T + 1, ...) per control step -> (T * SUB + 1, ...), linearly between steps."""
    w = (np.arange(SUB) / SUB).reshape((SUB,) + (1,) * (a.ndim - 1))
    inner = (1 - w)[None] * a[:-1, None] + w[None] * a[1:, None]
    return np.concatenate([inner.reshape(((a.shape[0] - 1) * SUB, *a.shape[1:])), a[-1:]])


def arrival_times(episode: Episode, margins: list[float]) -> list[float | None]:
    """Per margin (m, surface), the seconds the relaxed robot needs to reach the goal keeping
    it from everyone; None where no such robot can within the time limit. The people's paths
    and the grid are made once for all margins."""
    sc = episode.scenario
    pos, present = crowd_paths(episode, sc.max_steps)
    grid = world_grid(episode)
    where = (grid, episode.robot_start[:2], episode.goal, sc.robot.goal_tolerance, pos, present)
    touch = sc.robot.radius + sc.humans.radius
    return [first_arrival_s(*where, touch + m, sc.robot.v_max, sc.dt) for m in margins]


def first_arrival_s(
    grid: Grid,
    start: np.ndarray,  # (2,) m
    goal: np.ndarray,  # (2,) m
    goal_tol: float,
    pos: np.ndarray,  # (T + 1, n, 2) people at each control step
    present: np.ndarray,  # (T + 1, n)
    clear: float,  # centre distance to keep from each person
    v_max: float,
    dt: float,
) -> float | None:
    """The relaxed robot's first arrival within goal_tol of goal (s), None within T steps."""
    cell = np.rint((np.asarray(start, float) - (grid.x0, grid.y0)) / GRID_M).astype(np.int64)
    nx, ny = grid.shape
    if not (0 <= cell[0] < nx and 0 <= cell[1] < ny and grid.free[cell[0], cell[1]]):
        return None
    # Between two steps someone blocks only while present at both (at a step: at that step).
    sub_present = _at_sub_steps(np.asarray(present, float)) > 1.0 - 1e-9
    s = _first_arrival(
        grid.free, grid.x0, grid.y0, GRID_M, cell, np.asarray(goal, float), goal_tol,
        _at_sub_steps(np.asarray(pos, float)), sub_present, clear,
        _disc_stencil(v_max * dt / SUB / GRID_M),
    )  # fmt: skip
    return None if s < 0 else s * dt / SUB


def reachable(
    scenarios: list[Scenario], episodes: int, seed: int, margins: list[float]
) -> dict[str, Any]:
    """Per scenario and margin: how many of the episodes some robot could finish."""
    rows = []
    for sc in scenarios:
        times: dict[float, list[float | None]] = {m: [] for m in margins}
        for i in tracked(range(episodes), sc.name):
            for m, t in zip(margins, arrival_times(make_episode(sc, seed, i), margins)):
                times[m].append(t)
        for m in margins:
            ok = [t for t in times[m] if t is not None]
            lo, hi = wilson_interval(len(ok), episodes)
            rows.append({
                "scenario": sc.name, "margin_m": m, "episodes": episodes,
                "reachable": len(ok), "rate": len(ok) / episodes, "ci": [lo, hi],
                "unreachable": [i for i, t in enumerate(times[m]) if t is None],
                "mean_time_s": float(np.mean(ok)) if ok else None,
            })  # fmt: skip
    return {"seed": seed, "grid_m": GRID_M, "sub_steps": SUB, "rows": rows}


def format_reachable(res: dict[str, Any]) -> str:
    lines = [
        f"Episodes some robot could finish (seed {res['seed']}; a disc at up to v_max in any "
        "direction, keeping the margin's surface distance from everyone):",
        "",
        "| scenario | margin m | reachable % (95 % CI) | mean time s | unreachable episodes |",
        "|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        lo, hi = r["ci"]
        t = "—" if r["mean_time_s"] is None else f"{r['mean_time_s']:.2f}"
        miss = ", ".join(map(str, r["unreachable"][:12])) + (
            " …" if len(r["unreachable"]) > 12 else ""
        )
        lines.append(
            f"| {r['scenario']} | {r['margin_m']:g} | {100 * r['rate']:.1f} "
            f"({100 * lo:.1f}–{100 * hi:.1f}) | {t} | {miss or '—'} |"
        )
    return "\n".join(lines)
