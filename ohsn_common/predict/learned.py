"""`learned`: a trajectory network trained on simulator episodes and recorded ETH/UCY people.

Per person, in their own frame (origin at them, x along their velocity): the
last 2 s of their own track (with gaps where they were occluded), their
velocity, their P(cooperative), and the nearest neighbours (other people
and the robot, flagged) with relative positions and velocities. A small
attention network (GST-RL's predictor is the anchor) pools the neighbours
and outputs the person's displacements for the next `steps` steps. The
history is what lets it infer where someone is heading (turning, slowing),
which constant velocity cannot. One code path builds the features for
training and on-line, so the two cannot drift apart.
"""

from __future__ import annotations

import hashlib
import math
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ohsn_common import paths
from ohsn_common.errors import WeightsError, short_reason
from ohsn_common.predict.base import Prediction, growing_sigma
from ohsn_common.state import Observation, RobotState

WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "trajectory_predictor.pt"


@dataclass(frozen=True)
class PredictorNetConfig:
    history: int = 8  # L observed steps (2 s at 0.25 s)
    steps: int = 24  # predicted steps (6 s)
    neighbours: int = 8  # nearest others (robot included) the network attends to
    neighbour_range: float = 6.0  # m
    width: int = 64
    dt: float = 0.25

    @property
    def own_features(self) -> int:
        return 3 * self.history + 3  # history (x, y, observed) + velocity + P(cooperative)


NB_FEATURES = 5  # relative x, y, vx, vy, is_robot


class TrajectoryNet(nn.Module):
    def __init__(self, cfg: PredictorNetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        self.own = nn.Sequential(
            nn.Linear(cfg.own_features, w), nn.ReLU(), nn.Linear(w, w), nn.ReLU()
        )
        self.nb = nn.Sequential(nn.Linear(NB_FEATURES, w), nn.ReLU(), nn.Linear(w, w), nn.ReLU())
        self.q = nn.Linear(w, w)
        self.k = nn.Linear(w, w)
        self.v = nn.Linear(w, w)
        self.head = nn.Sequential(
            nn.Linear(2 * w, 2 * w), nn.ReLU(), nn.Linear(2 * w, 2 * cfg.steps)
        )

    def forward(self, own: torch.Tensor, nb: torch.Tensor, nb_mask: torch.Tensor) -> torch.Tensor:
        """own (B, F), nb (B, K, 5), nb_mask (B, K) -> displacements (B, steps, 2), own frame."""
        e = self.own(own)
        n = self.nb(nb)
        score = (self.q(e)[:, None, :] * self.k(n)).sum(-1) / math.sqrt(e.shape[-1])
        score = score.masked_fill(~nb_mask, -1e9)
        att = torch.softmax(score, dim=-1) * nb_mask.any(-1, keepdim=True)
        pooled = (att[..., None] * self.v(n)).sum(1)
        out = self.head(torch.cat([e, pooled], -1))
        return out.view(-1, self.cfg.steps, 2).cumsum(1)  # per-step moves summed: smooth paths


def frames(vel: np.ndarray, hist_xy: np.ndarray, hist_ok: np.ndarray) -> np.ndarray:
    """(n, 2, 2) rotations into each person's frame: x along their velocity (else their recent
    displacement, else the world x axis)."""
    n = vel.shape[0]
    d = vel.copy()
    slow = np.hypot(*d.T) < 0.1
    if slow.any():
        first = np.argmax(hist_ok, axis=1)  # oldest observed step
        disp = -hist_xy[np.arange(n), first]  # from there to now (history is relative to now)
        d[slow] = disp[slow]
    norm = np.hypot(*d.T)
    c = np.where(norm > 0.05, d[:, 0] / np.maximum(norm, 1e-9), 1.0)
    s = np.where(norm > 0.05, d[:, 1] / np.maximum(norm, 1e-9), 0.0)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], 1)  # rows: x', y' axes


def features(
    cfg: PredictorNetConfig,
    pos: np.ndarray,  # (n, 2) now
    vel: np.ndarray,  # (n, 2)
    hist_xy: np.ndarray,  # (n, L, 2) past positions relative to now (world axes), oldest first
    hist_ok: np.ndarray,  # (n, L) observed
    p_coop: np.ndarray,  # (n,)
    robot_pos: np.ndarray,  # (2,)
    robot_vel: np.ndarray,  # (2,)
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """own (n, F), nb (n, K, 5), nb_mask (n, K), rot (n, 2, 2) for every person at once."""
    n = pos.shape[0]
    rot = frames(vel, hist_xy, hist_ok)
    h = np.einsum("nij,nlj->nli", rot, hist_xy) * hist_ok[..., None]
    v = np.einsum("nij,nj->ni", rot, vel)
    own = np.concatenate(
        [h.reshape(n, -1), hist_ok.astype(float), v, np.clip(p_coop, 0, 1)[:, None]], axis=1
    )
    others_p = np.vstack([pos, robot_pos[None]])
    others_v = np.vstack([vel, robot_vel[None]])
    rel_p = others_p[None, :, :] - pos[:, None, :]  # (n, n+1, 2)
    rel_v = others_v[None, :, :] - vel[:, None, :]
    dist = np.hypot(rel_p[..., 0], rel_p[..., 1])
    dist[np.arange(n), np.arange(n)] = np.inf  # not one's own neighbour
    dist[dist > cfg.neighbour_range] = np.inf
    k = cfg.neighbours
    order = np.argsort(dist, axis=1)[:, :k]
    nb = np.zeros((n, k, NB_FEATURES))
    mask = np.zeros((n, k), dtype=bool)
    if order.shape[1]:
        rows = np.arange(n)[:, None]
        sel_p = np.einsum("nij,nkj->nki", rot, rel_p[rows, order])
        sel_v = np.einsum("nij,nkj->nki", rot, rel_v[rows, order])
        m = np.isfinite(dist[rows, order])
        kk = order.shape[1]
        nb[:, :kk, 0:2] = np.where(m[..., None], sel_p, 0.0)
        nb[:, :kk, 2:4] = np.where(m[..., None], sel_v, 0.0)
        nb[:, :kk, 4] = (order == n) & m
        mask[:, :kk] = m
    return own.astype(np.float32), nb.astype(np.float32), mask, rot


def save(net: TrajectoryNet, path: Path, meta: dict[str, Any]) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"config": asdict(net.cfg), "state": net.state_dict(), "meta": meta}, path)
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load(path: Path | None = None) -> tuple[TrajectoryNet, dict[str, Any]]:
    path = path or paths.shipped(WEIGHTS)
    if not path.exists():
        raise WeightsError(f"{path}: no trajectory-predictor weights; train them with "
                           "`ohsn train predict`")  # fmt: skip
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        net = TrajectoryNet(PredictorNetConfig(**blob["config"]))
        net.load_state_dict(blob["state"])
    except Exception as exc:  # corrupt or foreign file: say which and how to fix
        raise WeightsError(f"{path}: unreadable trajectory-predictor weights "
                           f"({short_reason(exc)}); retrain with `ohsn train predict`") from None  # fmt: skip
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net, blob.get("meta", {})


class PositionHistory:
    """Each track's last L positions on the control grid (gaps where unseen); forgets tracks
    unseen for L steps. Training and on-line prediction keep their histories with this."""

    def __init__(self, length: int, dt: float) -> None:
        self.length = length
        self.dt = dt
        self._hist: dict[int, deque[tuple[int, np.ndarray]]] = {}
        self._k = -1
        self._last_t = -math.inf

    def remember(self, obs: Observation) -> None:
        if obs.t < self._last_t:  # time ran backwards: a new episode
            self._hist.clear()
            self._k = -1
        self._last_t = obs.t
        k = round(obs.t / self.dt)
        self._k = k if k > self._k else self._k + 1
        for i, p in zip(obs.ids.tolist(), obs.pos):
            q = self._hist.get(i)
            if q is None:
                q = self._hist[i] = deque(maxlen=self.length)
            q.append((self._k, np.asarray(p, float)))
        oldest = self._k - self.length + 1
        for i in [i for i, q in self._hist.items() if q[-1][0] < oldest]:
            del self._hist[i]

    def window(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """(n, L, 2) past positions relative to now, oldest first, and (n, L) observed."""
        n, L = len(obs), self.length
        xy = np.zeros((n, L, 2))
        ok = np.zeros((n, L), dtype=bool)
        first = self._k - L + 1
        for a, (i, now) in enumerate(zip(obs.ids.tolist(), obs.pos)):
            for k, p in self._hist.get(i, ()):
                if k >= first:
                    xy[a, k - first] = p - now
                    ok[a, k - first] = True
        return xy, ok


class LearnedPredictor:
    name = "learned"
    uses_truth = False

    def __init__(self, dt: float = 0.25, weights: Path | None = None) -> None:
        self.net, meta = load(weights)
        self.cfg = self.net.cfg
        if abs(self.cfg.dt - dt) > 1e-9:
            raise WeightsError(f"trajectory predictor was trained at dt {self.cfg.dt}, not {dt}")
        self.dt = dt
        # Error growth measured on validation data at training time (model card).
        self.sigma0 = float(meta.get("sigma0_m", 0.05))
        self.sigma_rate = float(meta.get("sigma_rate_m_per_s", 0.3))
        self.reset()

    def reset(self, truth=None) -> None:
        self.history = PositionHistory(self.cfg.history, self.dt)

    def predict(
        self,
        robot: RobotState,
        obs: Observation,
        p_coop: np.ndarray,
        robot_plan: np.ndarray | None,
        steps: int,
    ) -> Prediction:
        self.history.remember(obs)
        n = len(obs)
        sig = growing_sigma(n, steps, self.dt, self.sigma0, self.sigma_rate)
        if n == 0:
            return Prediction(np.zeros((0, steps + 1, 2)), sig, self.dt)
        xy, ok = self.history.window(obs)
        own, nb, mask, rot = features(
            self.cfg, obs.pos, obs.vel, xy, ok, p_coop, robot.position, robot.velocity
        )
        with torch.inference_mode():
            d = self.net(torch.from_numpy(own), torch.from_numpy(nb), torch.from_numpy(mask))
        disp = np.einsum("nji,nkj->nki", rot, d.numpy().astype(float))  # back to world axes
        pos = np.empty((n, self.cfg.steps + 1, 2))
        pos[:, 0] = obs.pos
        pos[:, 1:] = obs.pos[:, None, :] + disp
        out = Prediction(pos, growing_sigma(n, self.cfg.steps, self.dt, self.sigma0,
                                            self.sigma_rate), self.dt)  # fmt: skip
        return out.head(steps) if steps != self.cfg.steps else out
