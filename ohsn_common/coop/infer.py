"""The Stage I inference core: tracks in, P(cooperative) per current track out.

Pure (no transport): it keeps each track's last L steps across calls, so
people who vanish behind someone and reappear keep their history (as a gap
in the mask), and it forgets tracks unseen for a whole window. The same core
serves the MPC methods in-process and the coop_inference service.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from ohsn_common.coop import model as coop_model
from ohsn_common.coop.features import TrackHistory
from ohsn_common.interfaces.policy import Truth
from ohsn_common.state import Observation, RobotState

# Windows are padded to one of these agent counts (robot included) so that a traced graph
# per size serves every crowd; padding is inert (masked), so the answer does not change.
AGENT_BUCKETS = (4, 8, 12, 16, 21, 32, 48, 64, 96, 128, 192, 256, 384, 513)


class CoopEstimator:
    def __init__(
        self,
        net: coop_model.CoopTransformer | None = None,
        weights: Path | None = None,
        trace: bool = True,
    ) -> None:
        self.net = net if net is not None else coop_model.load(weights)
        self.net.eval()
        self.history = TrackHistory(self.net.cfg)
        self.trace = trace
        self._traced: dict[int, torch.jit.ScriptModule] = {}
        if trace:  # trace the usual crowd sizes now, not in the middle of an episode
            cfg = self.net.cfg
            for size in AGENT_BUCKETS[: AGENT_BUCKETS.index(21) + 1]:
                for _ in range(2):  # TorchScript optimises a graph at its second call (~20 ms)
                    with torch.inference_mode():
                        self._forward(
                            torch.zeros(1, cfg.window, size, cfg.n_features),
                            torch.ones(1, cfg.window, size, dtype=torch.bool),
                        )
        self._warm_up()

    def _warm_up(self) -> None:
        """Two steps of a made-up crowd through `step`, then forget them. A process's first
        ORCA-evidence call (the second step) loads numba's compiled code, about 0.4 s: it fell
        on the second real step, and a restarted Stage I held a lockstep run for most of a
        second before its first answer."""
        robot = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
        ids = np.arange(3)
        pos = np.array([[2.0, 0.0], [0.0, 2.0], [-2.0, 1.0]])
        vel = np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])
        dt = self.net.cfg.dt
        for k in range(2):
            self.step(robot, Observation(k * dt, ids, pos + k * dt * vel, vel))
        self.reset()

    def reset(self) -> None:
        self.history.reset()

    def _forward(self, feats: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """P(cooperative) per agent; a traced graph per padded size (half the eager time here)."""
        if not self.trace:
            return self.net.probs(feats, mask)
        n = feats.shape[2]
        size = next((b for b in AGENT_BUCKETS if b >= n), n)
        if size > n:
            feats = torch.nn.functional.pad(feats, (0, 0, 0, size - n))
            mask = torch.nn.functional.pad(mask, (0, size - n), value=False)
        fn = self._traced.get(size)
        if fn is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # tracer notes about fixed-size unpacking: intended
                traced = torch.jit.trace(ProbsOf(self.net).eval(), (feats, mask), check_trace=False)
                # freeze + optimize_for_inference fold and fuse the small ops (~10 % here)
                fn = torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))
            self._traced[size] = fn
        return fn(feats, mask)[:, :n]

    def observe(self, robot: RobotState, obs: Observation) -> None:
        """Update the histories only: an observation nobody waits an answer for."""
        self.history.update(robot, obs)

    def step(self, robot: RobotState, obs: Observation) -> np.ndarray:
        """Update the histories with this observation; P(cooperative) in `obs.ids` order."""
        self.history.update(robot, obs)
        if len(obs) == 0:
            return np.zeros(0)
        win = self.history.window(obs.ids, robot)
        with torch.inference_mode():
            p = self._forward(torch.from_numpy(win.feats[None]), torch.from_numpy(win.mask[None]))
        return p[0, 1:].numpy().astype(float)


class ProbsOf(torch.nn.Module):
    """The probability head as a module, so it can be traced."""

    def __init__(self, net: coop_model.CoopTransformer) -> None:
        super().__init__()
        self.net = net

    def forward(self, feats: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.net.probs(feats, mask)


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
