"""What the simulated crowd will do: roll a copy forward (the oracle's truth; never a
method's input except through `Truth` in `-future` / `-oracle` methods)."""

from __future__ import annotations

import numpy as np


def crowd_future(crowd, dt: float, plan: np.ndarray, steps: int):
    """Roll a copy of `crowd` forward `steps` steps with the robot visiting `plan` (k, 2)."""
    sim = crowd.clone()
    pos = np.empty((steps + 1, sim.n, 2))
    present = np.empty((steps + 1, sim.n), dtype=bool)
    pos[0], present[0] = sim.pos, sim.present
    last = plan.shape[0] - 1
    for k in range(steps):
        here = plan[min(k, last)]
        before = plan[min(k - 1, last)] if k > 0 else here
        sim.step(here, (here - before) / dt)
        pos[k + 1], present[k + 1] = sim.pos, sim.present
    return sim.ids, pos, present
