"""`ohsn bench-coop` and `ohsn bench-horizon`: per-step inference time, 20 people, one thread."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from ohsn_common.sim.config import RobotConfig
from ohsn_common.state import Observation, RobotState


def crowd_stream(n_people: int, steps: int, seed: int):
    """A robot and n people milling around it, all visible, for a stream of observations."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-4, 4, (n_people, 2))
    vel = rng.normal(0, 0.5, (n_people, 2))
    for k in range(steps):
        vel = 0.9 * vel + rng.normal(0, 0.1, vel.shape)
        pos = pos + 0.25 * vel
        robot = RobotState(0.1 * k, 0.0, 0.0, 0.8, 0.0)
        yield robot, Observation(0.25 * k, np.arange(n_people), pos.copy(), vel.copy())


def _timed(fn, stream) -> np.ndarray:
    times = []
    for robot, obs in stream:
        t0 = time.perf_counter()
        fn(robot, obs)
        times.append(time.perf_counter() - t0)
    warm = min(20, len(times) // 2)  # skip warm-up (first calls allocate)
    return np.asarray(times[warm:]) * 1e3


def _stats(arr: np.ndarray, what: str, target: float) -> dict[str, Any]:
    res = {"what": what, "steps": int(arr.size), "median_ms": float(np.median(arr)),
           "p99_ms": float(np.percentile(arr, 99)), "max_ms": float(arr.max()), "target_median_ms": target}  # fmt: skip
    res["text"] = (f"{what}: median {res['median_ms']:.3f} ms, p99 {res['p99_ms']:.3f} ms, "
                   f"max {res['max_ms']:.3f} ms over {arr.size} steps (target median <= {target} ms)")  # fmt: skip
    return res


def bench_coop(people: int, steps: int, seed: int) -> dict[str, Any]:
    from ohsn_common.coop.infer import CoopEstimator

    torch.set_num_threads(1)
    est = CoopEstimator()
    arr = _timed(est.step, crowd_stream(people, steps, seed))
    return _stats(
        arr, f"Stage I inference, {people} people, L = {est.net.cfg.window}, 1 thread", 2.0
    )


def bench_horizon(people: int, steps: int, seed: int) -> dict[str, Any]:
    from ohsn_common.horizon.infer import LearnedHorizon

    torch.set_num_threads(1)
    pol = LearnedHorizon(RobotConfig())
    goal = np.array([10.0, 0.0])
    p = np.full(people, 0.3)
    arr = _timed(lambda r, o: pol.horizon(r, goal, o, p), crowd_stream(people, steps, seed))
    return _stats(arr, f"Stage II horizon policy, {people} people, 1 thread", 1.0)
