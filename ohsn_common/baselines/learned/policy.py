"""The learned baselines as robot policies for the harness (deterministic, recurrent state kept)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ohsn_common.baselines.learned.config import env_config
from ohsn_common.baselines.learned.env import NavObservation, action_to_command
from ohsn_common.baselines.learned.network import NavPolicyNet, load
from ohsn_common.interfaces.policy import RobotPolicy, Truth
from ohsn_common.sim.config import Scenario
from ohsn_common.state import Command, Observation, RobotState


class LearnedNavPolicy(RobotPolicy):
    def __init__(
        self,
        algo: str,
        scenario: Scenario,
        net: NavPolicyNet | None = None,
        weights: Path | None = None,
    ):
        self.algo = algo
        self.name = algo
        self.sc = scenario
        self.net = net if net is not None else load(algo, weights)
        self.builder = NavObservation(env_config(algo), scenario.robot, scenario.dt)
        self.state = self.net.initial_state()

    def reset(self, truth: Truth | None = None) -> None:
        self.builder.reset()
        self.state = self.net.initial_state()  # the recurrent state starts afresh every episode

    def act(self, robot: RobotState, goal: np.ndarray, obs: Observation) -> Command:
        o = self.builder.build(robot, goal, obs)
        with torch.inference_mode():
            a, self.state = self.net(
                {k: torch.from_numpy(v[None]) for k, v in o.items()}, self.state
            )
        return action_to_command(a[0].numpy(), self.sc.robot)
