"""Run in a fresh interpreter (`python -m tests.first_steps coop|planner [predictor]`): a
stage is built and warmed up as its service does it, then given its first real steps, fed from
decoded messages. Prints, as JSON, the numba kernels those steps still had to compile or load
(each costs 0.4-1 s in a new process; a fresh install compiles them) and the first step's time.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from ohsn_common import bodies
from ohsn_common import messages as m
from ohsn_common.state import RobotState


def kernel_signatures() -> dict[str, tuple]:
    """Every numba kernel of the project loaded so far, with the signatures it has."""
    return {
        f"{name}.{attr}": tuple(str(s) for s in obj.signatures)
        for name, mod in list(sys.modules.items())
        if name.startswith("ohsn_common")
        for attr, obj in vars(mod).items()
        if hasattr(obj, "signatures") and hasattr(obj, "py_func")
    }


def tracks(k: int):
    pos = np.array([[3.0 - 0.25 * k, 0.3], [3.0, -1.0 + 0.2 * k], [4.0, 0.0], [-2.0, 1.0]])
    body = {"t": 0.25 * k, "ids": np.arange(4), "pos": pos, "vel": np.full((4, 2), 0.1)}
    return bodies.observation_of(m.decode(m.encode(m.TRACKS, body, k, 0, "t"), m.TRACKS))


def odometry() -> RobotState:
    body = {"t": 0.0, "x": 0, "y": 0, "theta": 0, "v": 0, "omega": 0}  # ints: the wire has floats
    return bodies.robot_of(m.decode(m.encode(m.ODOMETRY, body, 0, 0, "t"), m.ODOMETRY))


def first_steps(kind: str, predictor: str = "cv") -> dict:
    if kind == "coop":
        from ohsn_common.coop.infer import CoopEstimator

        est = CoopEstimator()
        fresh = est.history.step == -1 and not est.history._tracks

        def step(k: int) -> None:
            est.step(odometry(), tracks(k))
    else:
        from ohsn_common.mpc.planner import make_planner
        from ohsn_common.sim.scenarios import BUILTIN

        planner = make_planner(BUILTIN["mid"], predictor, True)
        planner.warm_up(max_peds=4)
        fs = planner.foresight
        fresh = fs is not None and fs.last is None and planner.mpc._prev_u is None

        def step(k: int) -> None:
            assert planner.step(odometry(), np.array([6.0, 0.0]), tracks(k), np.full(4, 0.5), 5)

    before = kernel_signatures()
    times = []
    for k in range(3):
        t0 = time.perf_counter()
        step(k)
        times.append(time.perf_counter() - t0)
    after = kernel_signatures()
    return {
        "kernels": sorted(before),
        "loaded_by_steps": sorted(k for k in after if after[k] != before.get(k)),
        "fresh": fresh,
        "step_ms": [round(t * 1e3, 2) for t in times],
    }


if __name__ == "__main__":
    print(json.dumps(first_steps(*sys.argv[1:])))
