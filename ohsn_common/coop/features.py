"""Per-track history and the model's input window, shared by data generation and inference.

One code path turns what the robot has observed (its own odometry and the
tracks it saw, with gaps where people were occluded) into the tensors the
Transformer reads, so training windows and on-line windows cannot drift apart.

Window layout for N agents (agent 0 is the robot, 1..M the tracked people),
L steps (slot L-1 is now), everything in the robot's *current* frame:

    feats (L, N, F)   float32, zero where unobserved
    mask  (L, N)      bool, observed

(The adjacency A_t is computed inside the model from the position features.)
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ohsn_common.coop.config import CoopModelConfig
from ohsn_common.coop.detector import step_evidence
from ohsn_common.sim.config import OrcaConfig
from ohsn_common.state import Observation, RobotState

FEATURES = (
    "x",  # position relative to the robot now (m / 5)
    "y",
    "vx",  # velocity (m/s)
    "vy",
    "dx_same_t",  # position relative to the robot at the same step (m / 5)
    "dy_same_t",
    "dvx_same_t",  # velocity relative to the robot at the same step (m/s)
    "dvy_same_t",
    "is_robot",
    # How the person moves relative to the robot, the evidence of yielding:
    "dvx",  # velocity change since the previous step (m/s), robot frame
    "dvy",
    "t_closest",  # time to closest approach with the robot at current velocities (s / 5, capped)
    "d_closest",  # distance at closest approach (m / 5)
    "ux",  # the velocity change that would avoid the robot (velocity-obstacle projection, m/s)
    "uy",
    "on_course",  # 1 when the closest approach is within 5 s and 0.9 m: a yielder must react
    "orca_evidence",  # m/s: how much better ORCA with the robot explains this step (detector.py)
)
EVIDENCE_CAP = 2.0  # m/s
ORCA = OrcaConfig()  # the crowd model the evidence replays (the simulator's settings)
HUMAN_RADIUS = 0.3  # m
POS_SCALE = 5.0
VO_HORIZON_S = 5.0  # look-ahead of the velocity-obstacle features
VO_RADIUS_M = 0.9  # combined radius of the velocity-obstacle features


@dataclass
class Window:
    ids: np.ndarray  # (M,) the people of this window, in the caller's order
    feats: np.ndarray
    mask: np.ndarray


class TrackHistory:
    """The last L steps of the robot and of every track; forgets tracks unseen for L steps."""

    def __init__(self, cfg: CoopModelConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        L = self.cfg.window
        self._robot: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=L)
        # Per track: (step, position, velocity, ORCA evidence of yielding at that step).
        self._tracks: dict[int, deque[tuple[int, np.ndarray, np.ndarray, float]]] = {}
        self._prev: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.step = -1

    def _evidence(self, k: int, robot: RobotState, obs: Observation) -> np.ndarray:
        """Per person now, how much better ORCA with the robot explains their new velocity
        than ORCA without it, from what was observed one step ago (0 if not seen then)."""
        prev = self._prev
        if prev is None or prev[0] != k - 1 or len(obs) == 0:
            return np.zeros(len(obs))
        _, ids0, pos0, vel0 = prev
        col = {int(i): j for j, i in enumerate(ids0)}
        pos = np.vstack([pos0, self._robot[-2][1][None]]) if len(self._robot) > 1 else pos0
        vel = np.vstack([vel0, self._robot[-2][2][None]]) if len(self._robot) > 1 else vel0
        has_robot = len(self._robot) > 1
        nxt = np.zeros((pos.shape[0], 2))
        seen = np.zeros(pos.shape[0], dtype=np.bool_)
        for i, v in zip(obs.ids.tolist(), obs.vel):
            j = col.get(int(i))
            if j is not None:
                nxt[j], seen[j] = v, True
        oc = ORCA
        ev = step_evidence(np.ascontiguousarray(pos, dtype=float),
                           np.ascontiguousarray(vel, dtype=float), has_robot, nxt, seen,
                           HUMAN_RADIUS + oc.safety_space, oc.neighbor_dist, oc.max_neighbors,
                           oc.time_horizon, self.cfg.dt)  # fmt: skip
        return np.array([ev[col[i]] if i in col else 0.0 for i in obs.ids.tolist()])

    def update(self, robot: RobotState, obs: Observation) -> None:
        k = round(obs.t / self.cfg.dt)
        if k <= self.step:
            k = self.step + 1  # a repeated or non-increasing stamp still advances one step
        self.step = k
        self._robot.append((k, robot.position, robot.velocity))
        evidence = self._evidence(k, robot, obs)
        for i, p, v, e in zip(obs.ids, obs.pos, obs.vel, evidence):
            q = self._tracks.get(int(i))
            if q is None:
                q = self._tracks[int(i)] = deque(maxlen=self.cfg.window)
            q.append((k, np.asarray(p, float), np.asarray(v, float), float(e)))
        self._prev = (k, np.asarray(obs.ids), np.asarray(obs.pos, float),
                      np.asarray(obs.vel, float))  # fmt: skip
        oldest = k - self.cfg.window + 1
        for i in [i for i, q in self._tracks.items() if q[-1][0] < oldest]:
            del self._tracks[i]

    def window(self, ids: np.ndarray, robot: RobotState) -> Window:
        """The window for `ids` (normally the tracks seen now), ending at the latest step."""
        cfg = self.cfg
        L = cfg.window
        n = len(ids) + 1
        first = self.step - L + 1
        pos = np.zeros((L, n, 2))
        vel = np.zeros((L, n, 2))
        evid = np.zeros((L, n))
        mask = np.zeros((L, n), dtype=bool)
        for k, p, v in self._robot:
            if k >= first:
                pos[k - first, 0], vel[k - first, 0], mask[k - first, 0] = p, v, True
        for a, i in enumerate(ids, start=1):
            for k, p, v, e in self._tracks.get(int(i), ()):
                if k >= first:
                    pos[k - first, a], vel[k - first, a], mask[k - first, a] = p, v, True
                    evid[k - first, a] = e
        return Window(np.asarray(ids), encode(pos, vel, mask, robot, evid), mask)


def encode(
    pos: np.ndarray,
    vel: np.ndarray,
    mask: np.ndarray,
    robot: RobotState,
    evidence: np.ndarray | None = None,
) -> np.ndarray:
    """Raw world-frame histories -> features in the robot's current frame."""
    L, n, _ = pos.shape
    c, s = math.cos(-robot.theta), math.sin(-robot.theta)
    rot = np.array([[c, -s], [s, c]])
    origin = robot.position
    # Robot's own position and velocity at each step (fall back to now where it is missing).
    rp = np.where(mask[:, :1, None], pos[:, :1], origin)
    rv = np.where(mask[:, :1, None], vel[:, :1], robot.velocity)
    feats = np.zeros((L, n, len(FEATURES)), dtype=np.float32)
    feats[..., 0:2] = ((pos - origin) @ rot.T) / POS_SCALE
    feats[..., 2:4] = vel @ rot.T
    feats[..., 4:6] = ((pos - rp) @ rot.T) / POS_SCALE
    feats[..., 6:8] = (vel - rv) @ rot.T
    feats[:, 0, 8] = 1.0
    prev_ok = mask[1:] & mask[:-1]
    feats[1:, :, 9:11] = np.where(prev_ok[..., None], (vel[1:] - vel[:-1]) @ rot.T, 0.0)
    rel_p = pos - rp  # person relative to the robot, world frame
    rel_v = vel - rv
    vv = np.maximum((rel_v**2).sum(-1), 1e-9)
    t_ca = np.clip(-(rel_p * rel_v).sum(-1) / vv, 0.0, VO_HORIZON_S)
    d_ca = np.linalg.norm(rel_p + rel_v * t_ca[..., None], axis=-1)
    feats[..., 11] = t_ca / VO_HORIZON_S
    feats[..., 12] = d_ca / POS_SCALE
    feats[..., 13:15] = vo_projection(-rel_p, rel_v) @ rot.T
    feats[..., 15] = ((t_ca > 0) & (t_ca < VO_HORIZON_S) & (d_ca < VO_RADIUS_M)).astype(np.float32)
    if evidence is not None:
        feats[..., 16] = np.clip(evidence, -EVIDENCE_CAP, EVIDENCE_CAP)
    feats[:, 0, 9:] = 0.0
    feats[~mask] = 0.0
    return feats


def vo_projection(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """RVO2's u for a person (self) and the robot (other): p = robot - person, v = person - robot.

    The smallest velocity change that takes the relative velocity out of the
    truncated velocity obstacle (cut-off circle or nearer leg).
    """
    r, tau = VO_RADIUS_M, VO_HORIZON_S
    dist2 = np.maximum((p**2).sum(-1), r * r + 1e-6)  # overlapping pairs: treat as touching
    w = v - p / tau
    wl2 = (w**2).sum(-1)
    dot1 = (w * p).sum(-1)
    wl = np.sqrt(np.maximum(wl2, 1e-12))
    u_cut = (r / tau - wl)[..., None] * (w / wl[..., None])
    leg = np.sqrt(dist2 - r * r)
    det = p[..., 0] * w[..., 1] - p[..., 1] * w[..., 0]
    left = np.stack([p[..., 0] * leg - p[..., 1] * r, p[..., 0] * r + p[..., 1] * leg], -1)
    right = -np.stack([p[..., 0] * leg + p[..., 1] * r, -p[..., 0] * r + p[..., 1] * leg], -1)
    direction = np.where((det > 0)[..., None], left, right) / dist2[..., None]
    u_leg = (v * direction).sum(-1)[..., None] * direction - v
    cut = (dot1 < 0) & (dot1**2 > r * r * wl2)
    return np.where(cut[..., None], u_cut, u_leg)


def min_robot_distance(window: Window) -> np.ndarray:
    """Per person, the closest observed centre distance to the robot in the window (m)."""
    rel = window.feats[..., 4:6] * POS_SCALE
    d = np.linalg.norm(rel, axis=-1)
    d = np.where(window.mask & window.mask[:, :1], d, np.inf)
    return d[:, 1:].min(axis=0)
