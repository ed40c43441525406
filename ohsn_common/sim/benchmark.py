"""`ohsn bench-sim`: time of one simulator step (ORCA humans + robot + ray-cast sensing), and
of the ORCA humans' step on the open plane and among static obstacles."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ohsn_common.sim.crowd import OrcaCrowd
from ohsn_common.sim.orca_obstacles import obstacle_vertices
from ohsn_common.sim.scenarios import load_scenario, make_episode
from ohsn_common.sim.world import World
from ohsn_common.state import Command


def bench_sim(scenario_spec: str, steps: int, seed: int) -> dict[str, Any]:
    sc = load_scenario(scenario_spec)
    # Warm-up: the first call compiles (or loads) the numba kernels.
    World(make_episode(sc, seed, 0)).step(Command(0.0, 0.0))
    times: list[float] = []
    episode = 0
    while len(times) < steps:
        world = World(make_episode(sc, seed, episode))
        episode += 1
        while not world.done and len(times) < steps:
            goal_dir = math.atan2(world.goal[1] - world.robot.y, world.goal[0] - world.robot.x)
            cmd = Command(0.8, 2.0 * math.remainder(goal_dir - world.robot.theta, 2 * math.pi))
            t0 = time.perf_counter()
            world.step(cmd)
            world.observe()
            times.append(time.perf_counter() - t0)
    arr = np.asarray(times) * 1e3
    res = {
        "scenario": sc.name,
        "humans": sc.humans.count,
        "steps": int(arr.size),
        "episodes": episode,
        "median_ms": float(np.median(arr)),
        "p99_ms": float(np.percentile(arr, 99)),
        "max_ms": float(arr.max()),
        "target_median_ms": 0.3,
    }
    res["text"] = (
        f"simulator step ({sc.name}, {sc.humans.count} humans, step + observe): "
        f"median {res['median_ms']:.3f} ms, p99 {res['p99_ms']:.3f} ms, max {res['max_ms']:.3f} ms "
        f"over {res['steps']} steps / {episode} episodes (target median <= 0.3 ms)"
    )
    return res


def pillar_room(half: float, pillar_at: float, pillar_half: float) -> list[np.ndarray]:
    """RVO2 polygons of a square room: its bounding wall (clockwise) and four square pillars
    (counter-clockwise) centred at (+-pillar_at, +-pillar_at)."""
    wall = np.array([[-half, -half], [-half, half], [half, half], [half, -half]])
    square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]) * pillar_half
    centres = [(sx * pillar_at, sy * pillar_at) for sx in (-1, 1) for sy in (-1, 1)]
    return [wall] + [square + np.array(c) for c in centres]


def _time_crowd(crowd: OrcaCrowd, robot: np.ndarray, steps: int, times: list[float]) -> None:
    still = np.zeros(2)
    for _ in range(steps):
        t0 = time.perf_counter()
        crowd.step(robot, still)
        times.append(time.perf_counter() - t0)


def bench_orca_walls(scenario_spec: str, steps: int, seed: int) -> dict[str, Any]:
    """The humans' step (ORCA + limits, robot standing) on the open plane and, from the same
    episodes, in a room round the crowd's circle with four 1 m pillars."""
    sc = load_scenario(scenario_spec)
    half = sc.spawn.circle_radius + sc.spawn.noise + 1.0
    obst = obstacle_vertices(pillar_room(half, 3.0, 0.5))
    per_episode = 100
    times: dict[str, list[float]] = {"open": [], "walls": []}
    for ep in range((steps + per_episode - 1) // per_episode + 1):
        e = make_episode(sc, seed, ep)
        c = e.crowd
        assert isinstance(c, OrcaCrowd)
        walled = c.clone()
        walled.obstacles = obst  # the same humans, now among walls
        n = per_episode if ep else 2  # episode 0 is the warm-up (compiles the kernels)
        for name, crowd in (("open", c.clone()), ("walls", walled.clone())):
            _time_crowd(crowd, e.robot_start[:2], n, times[name] if ep else [])
    res: dict[str, Any] = {"scenario": sc.name, "humans": sc.humans.count}
    for name, t in times.items():
        arr = np.asarray(t[:steps]) * 1e3
        res[f"{name}_median_ms"] = float(np.median(arr))
        res[f"{name}_p99_ms"] = float(np.percentile(arr, 99))
    res["ratio"] = res["walls_median_ms"] / res["open_median_ms"]
    res["text"] = (
        f"ORCA humans' step ({sc.name}, {sc.humans.count} humans, robot standing): open plane "
        f"median {res['open_median_ms']:.3f} ms (p99 {res['open_p99_ms']:.3f}), room "
        f"{2 * half:.1f} m with 4 pillars + bounding wall median {res['walls_median_ms']:.3f} ms "
        f"(p99 {res['walls_p99_ms']:.3f}); ratio {res['ratio']:.2f} (target <= 2)"
    )
    return res
