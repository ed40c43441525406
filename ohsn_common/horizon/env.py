"""The gymnasium environment of Stage II: one step = pick h, the MPC acts, the world advances.

Per step, in deployment order: Stage I reads the tracks (P(cooperative)),
the graph observation is built, the policy picks h, the MPC solves with h and
those probabilities, the world advances, the reward of eqs 7–12 is paid.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ohsn_common.horizon.config import HorizonEnvConfig
from ohsn_common.horizon.reward import step_reward
from ohsn_common.interfaces.episode import truth_of
from ohsn_common.interfaces.graph import GraphObservation, ped_features, robot_features
from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.planner import make_planner
from ohsn_common.mpc.policy import CoopSource, NoCoop, OracleCoop
from ohsn_common.sim.scenarios import BUILTIN, load_scenario, make_episode
from ohsn_common.sim.world import World


def make_coop(kind: str) -> CoopSource:
    if kind == "none":
        return NoCoop()
    if kind == "oracle":
        return OracleCoop()
    if kind == "stage1":
        from ohsn_common.coop.infer import StageICoop

        return StageICoop()
    raise ValueError(f"unknown cooperation source {kind!r}")


class HorizonEnv(gym.Env):
    # gymnasium.Env declares metadata an instance attribute (no ClassVar); override it alike.
    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        cfg: HorizonEnvConfig | None = None,
        episode_seed: int = 5000,
        mpc_cfg: MpcConfig | None = None,
        coop: CoopSource | None = None,
    ) -> None:
        super().__init__()
        self.cfg = cfg or HorizonEnvConfig()
        self.mpc_cfg = mpc_cfg or MpcConfig()
        self.scenarios = [BUILTIN.get(s) or load_scenario(s) for s in self.cfg.scenarios]
        sc0 = self.scenarios[0]
        # The Stage III that `ours` runs: the default predictor and foresight.
        self.planner = make_planner(sc0, self.cfg.predictor, self.cfg.foresight, self.mpc_cfg)
        self.coop = coop or make_coop(self.cfg.coop)
        self.graph = GraphObservation(self.cfg.graph, sc0.robot, self.mpc_cfg.h_max)
        self.episode_seed = episode_seed
        self.h_max = self.mpc_cfg.h_max
        n = self.cfg.graph.max_peds
        self.observation_space = spaces.Dict(
            {
                "robot": spaces.Box(-np.inf, np.inf, (robot_features(self.cfg.graph),), np.float32),
                "peds": spaces.Box(-np.inf, np.inf, (n, ped_features(self.cfg.graph)), np.float32),
                "mask": spaces.Box(0.0, 1.0, (n,), np.float32),
            }
        )
        self.action_space = spaces.Discrete(self.h_max)
        self._episode_counter = 0
        self.world: World | None = None

    # -- helpers ---------------------------------------------------------------
    def _observe(self) -> dict[str, np.ndarray]:
        assert self.world is not None
        w = self.world
        self._obs = w.observe()
        self._p = self.coop.probs(w.robot, self._obs)
        return self.graph.build(w.robot, w.goal, self._obs, self._p)

    # -- gymnasium API -----------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._episode_counter = int(self.np_random.integers(0, 2**31 - 1))
        opts = options or {}
        sc = self.scenarios[int(opts.get("scenario", self._episode_counter % len(self.scenarios)))]
        index = int(opts.get("episode", self._episode_counter))
        self._episode_counter += 1
        self.world = World(make_episode(sc, self.episode_seed, index))
        self.planner.reset()
        self.coop.reset(truth_of(self.world) if self.coop.uses_truth else None)
        self.graph.reset()
        self.outcome = "running"
        return self._observe(), {"scenario": sc.name, "episode": index}

    def step(self, action):
        assert self.world is not None, "call reset() first"
        w = self.world
        h = int(action) + 1
        res = self.planner.step(w.robot, w.goal, self._obs, self._p, h).result
        d0 = float(np.hypot(*(w.robot.position - w.goal)))
        p_seen = self._p
        info = w.step(res.command)
        d1 = float(np.hypot(*(w.robot.position - w.goal)))
        self.graph.record_horizon(h)
        terms = step_reward(
            self.cfg.reward, info.outcome, d0, d1, w.robot.v, w.robot.omega, h, self.h_max, p_seen
        )
        self.outcome = info.outcome
        # A timeout is a failure of the task (eq 10 pays -20 for it), not an
        # external cut: it terminates, and PPO does not bootstrap past it.
        terminated = info.done
        info_out = {"outcome": info.outcome, "horizon": h, "fallback": res.fallback, "terms": terms}
        return self._observe(), terms.total, terminated, False, info_out
