"""The Stage I inference core: tracks in, P(cooperative) per current track out.

Pure (no transport): it keeps each track's last L steps across calls, so
people who vanish behind someone and reappear keep their history (as a gap
in the mask), and it forgets tracks unseen for a whole window. The same core
serves the MPC methods in-process and the coop_inference service.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ohsn_common.baselines.base import Truth
from ohsn_common.coop import model as coop_model
from ohsn_common.coop.features import TrackHistory
from ohsn_common.state import Observation, RobotState


class CoopEstimator:
    def __init__(
        self, net: coop_model.CoopTransformer | None = None, weights: Path | None = None
    ) -> None:
        self.net = net if net is not None else coop_model.load(weights)
        self.net.eval()
        self.history = TrackHistory(self.net.cfg)

    def reset(self) -> None:
        self.history.reset()

    def step(self, robot: RobotState, obs: Observation) -> np.ndarray:
        """Update the histories with this observation; P(cooperative) in `obs.ids` order."""
        self.history.update(robot, obs)
        if len(obs) == 0:
            return np.zeros(0)
        win = self.history.window(obs.ids, robot)
        with torch.inference_mode():
            feats = torch.from_numpy(win.feats[None])
            mask = torch.from_numpy(win.mask[None])
            p = self.net.probs(feats, mask)[0, 1:].numpy()
        return p.astype(float)


class StageICoop:
    """CoopSource for MpcPolicy: probabilities from the Stage I Transformer."""

    name = "stage1"
    uses_truth = False

    def __init__(self, estimator: CoopEstimator | None = None) -> None:
        self.estimator = estimator or CoopEstimator()

    def reset(self, truth: Truth | None) -> None:
        self.estimator.reset()

    def probs(self, robot: RobotState, obs: Observation) -> np.ndarray:
        return self.estimator.step(robot, obs)
