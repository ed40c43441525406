"""`ohsn bench-sim`: time of one simulator step (ORCA humans + robot + ray-cast sensing)."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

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
