"""MPC robot policies for the harness: a horizon choice + a cooperation source + the MPC core."""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from ohsn_common.baselines.base import RobotPolicy, Truth
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.controller import InvalidInputError, MpcController, MpcResult
from ohsn_common.sim.config import Scenario
from ohsn_common.state import Command, Observation, RobotState


class CoopSource(Protocol):
    """Where P(cooperative) per tracked person comes from."""

    name: str
    uses_truth: bool

    def reset(self, truth: Truth | None) -> None: ...

    def probs(self, robot: RobotState, obs: Observation) -> np.ndarray: ...


class NoCoop:
    """Every person treated alike, as non-cooperative (the conservative assumption)."""

    name = "none"
    uses_truth = False

    def reset(self, truth: Truth | None) -> None:
        pass

    def probs(self, robot: RobotState, obs: Observation) -> np.ndarray:
        return np.zeros(len(obs))


class OracleCoop:
    """The simulator's hidden flags: an upper bound for what Stage I can give."""

    name = "oracle"
    uses_truth = True

    def __init__(self) -> None:
        self._truth: Truth | None = None

    def reset(self, truth: Truth | None) -> None:
        self._truth = truth

    def probs(self, robot: RobotState, obs: Observation) -> np.ndarray:
        if self._truth is None:
            raise RuntimeError("oracle cooperation needs the episode's truth")
        return self._truth.cooperative(obs.ids).astype(float)


class HorizonSource(Protocol):
    def reset(self) -> None: ...

    def horizon(
        self, robot: RobotState, goal: np.ndarray, obs: Observation, p_coop: np.ndarray
    ) -> int: ...


class FixedHorizon:
    def __init__(self, h: int) -> None:
        self.h = h

    def reset(self) -> None:
        pass

    def horizon(
        self, robot: RobotState, goal: np.ndarray, obs: Observation, p_coop: np.ndarray
    ) -> int:
        return self.h


class MpcPolicy(RobotPolicy):
    def __init__(
        self,
        scenario: Scenario,
        horizon: HorizonSource,
        coop: CoopSource,
        cfg: MpcConfig | None = None,
    ) -> None:
        self.sc = scenario
        self.cfg = cfg or MpcConfig(dt=scenario.dt)
        self.mpc = MpcController(scenario.robot, scenario.humans.radius, self.cfg)
        self.horizon_source = horizon
        self.coop = coop
        self.uses_truth = coop.uses_truth
        self._last: MpcResult | None = None
        self._last_fallback = ""

    def reset(self, truth: Truth | None = None) -> None:
        self.mpc.reset()
        self.coop.reset(truth)
        self.horizon_source.reset()
        self._last = None

    def act(self, robot: RobotState, goal: np.ndarray, obs: Observation) -> Command:
        try:
            p = self.coop.probs(robot, obs)
            h = self.horizon_source.horizon(robot, goal, obs, p)
            self._last = self.mpc.solve(robot, goal, obs.pos, obs.vel, p, h)
            self._last_fallback = self._last.fallback
            return self._last.command
        except InvalidInputError:
            # Garbage in (NaN from a tracker, say): stop as fast as the robot may.
            self._last = None
            self._last_fallback = "invalid_input"
            dv = self.sc.robot.accel_max * self.sc.dt
            v = robot.v if math.isfinite(robot.v) else 0.0
            return Command(math.copysign(max(abs(v) - dv, 0.0), v), 0.0)

    def step_stats(self) -> dict[str, Any]:
        if self._last is None:
            return {"fallback": self._last_fallback}
        r = self._last
        return {
            "horizon": r.horizon,
            "solve_ms": r.solve_ms,
            "fallback": r.fallback,
            "plan": r.plan,
        }
