"""MPC robot policies for the harness: a horizon choice + a cooperation source + the MPC core."""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np

from ohsn_common.interfaces.policy import RobotPolicy, Truth
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.controller import InvalidInputError
from ohsn_common.mpc.planner import Planner, Step
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.kinematics import braking_speed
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
    """Stage III as a robot policy: cooperation -> horizon -> prediction -> foresight -> MPC.

    Without a predictor the MPC extrapolates at constant velocity inside the QP
    (the paper's MPC); without foresight it warm-starts from its last solution.
    """

    def __init__(
        self,
        scenario: Scenario,
        horizon: HorizonSource,
        coop: CoopSource,
        planner: Planner | None = None,
    ) -> None:
        """Without a planner: the paper's MPC (constant velocity, no foresight)."""
        self.sc = scenario
        self.planner = planner or Planner(
            scenario.robot, scenario.humans.radius, MpcConfig(dt=scenario.dt)
        )
        self.cfg = self.planner.cfg
        self.horizon_source = horizon
        self.coop = coop
        self.uses_truth = coop.uses_truth or self.planner.uses_truth
        self._last: Step | None = None
        self._last_fallback = ""
        self._t_ms = 0.0

    @property
    def mpc(self):
        return self.planner.mpc

    def reset(self, truth: Truth | None = None) -> None:
        self.coop.reset(truth)
        self.horizon_source.reset()
        self.planner.reset(truth)
        self._last = None

    def act(self, robot: RobotState, goal: np.ndarray, obs: Observation) -> Command:
        t0 = time.perf_counter()
        try:
            p = self.coop.probs(robot, obs)
            h = self.horizon_source.horizon(robot, goal, obs, p)
            t0 = time.perf_counter()
            self._last = self.planner.step(robot, goal, obs, p, h)
            self._last_fallback = self._last.result.fallback
            return self._last.result.command
        except InvalidInputError:
            # Garbage in (NaN from a tracker, say): stop as fast as the robot may.
            self._last = None
            self.planner.forget()
            self._last_fallback = "invalid_input"
            return Command(braking_speed(robot.v, self.sc.robot.accel_max, self.sc.dt), 0.0)
        finally:
            self._t_ms = (time.perf_counter() - t0) * 1e3

    def step_stats(self) -> dict[str, Any]:
        if self._last is None:
            return {"fallback": self._last_fallback}
        r = self._last.result
        stats = {
            "horizon": r.horizon,
            # Stage III's whole step (prediction, foresight, QP), what the onboard MPC costs;
            # r.solve_ms is the QP part alone.
            "solve_ms": self._t_ms,
            "fallback": r.fallback,
            "plan": r.plan,
        }
        if self._last.plan is not None:
            stats["foresight_kind"] = self._last.plan.kind
        return stats
