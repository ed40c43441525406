"""The horizon inference core: graph observation -> policy network -> h (argmax, deterministic)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ohsn_common.horizon.network import HorizonPolicyNet, load
from ohsn_common.interfaces.graph import GraphConfig, GraphObservation
from ohsn_common.sim.config import RobotConfig
from ohsn_common.state import Observation, RobotState


class LearnedHorizon:
    """HorizonSource for MpcPolicy (and the horizon_policy service)."""

    def __init__(
        self,
        robot_cfg: RobotConfig,
        net: HorizonPolicyNet | None = None,
        weights: Path | None = None,
        graph: GraphConfig | None = None,
    ) -> None:
        if net is None:
            net, payload = load(weights)
            graph = graph or GraphConfig(**payload.get("graph", {}))
        self.net = net
        self.graph = GraphObservation(graph or GraphConfig(), robot_cfg, net.meta["h_max"])

    def reset(self) -> None:
        self.graph.reset()

    def horizon(
        self, robot: RobotState, goal: np.ndarray, obs: Observation, p_coop: np.ndarray
    ) -> int:
        o = self.graph.build(robot, goal, obs, p_coop)
        with torch.inference_mode():
            logits = self.net(
                torch.from_numpy(o["robot"][None]),
                torch.from_numpy(o["peds"][None]),
                torch.from_numpy(o["mask"][None]),
            )
        h = int(torch.argmax(logits[0])) + 1
        self.graph.record_horizon(h)
        return h
