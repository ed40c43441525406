"""Configuration of the learned baselines: observation, reward (DS-RNN / GST-RL family), PPO."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from ohsn_common.interfaces.graph import GraphConfig


@dataclass(frozen=True)
class NavRewardConfig:
    """CrowdNav / DS-RNN-family reward on unicycle actions (+ GST-RL's predicted intrusion)."""

    success: float = 10.0
    collision: float = -20.0
    timeout: float = 0.0  # DS-RNN pays nothing for a timeout; the episode just ends
    discomfort_dist: float = 0.25  # m of surface distance
    discomfort_factor: float = 10.0  # r += (d - 0.25) * factor * dt when closer
    potential: float = 2.0  # per metre of progress towards the goal
    spin: float = 0.05  # per (rad/s)^2
    backward: float = 0.5  # per m/s of reversing
    predicted_intrusion: bool = False  # GST-RL: penalise standing in predicted positions
    prediction_steps: int = 5  # constant-velocity predictions, 5 steps of 0.25 s

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class NavEnvConfig:
    algo: str  # dsrnn | gstrl
    scenarios: tuple[str, ...] = ("low", "mid", "high")
    graph: GraphConfig = field(default_factory=GraphConfig)
    reward: NavRewardConfig = field(default_factory=NavRewardConfig)

    @property
    def prediction_steps(self) -> int:
        return self.reward.prediction_steps if self.algo == "gstrl" else 0


@dataclass(frozen=True)
class NavTrainConfig:
    total_steps: int = 6_000_000
    n_envs: int = 4
    n_steps: int = 256
    batch_size: int = 512
    n_epochs: int = 4
    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    ent_coef: float = 0.0
    clip_range: float = 0.2
    seed: int = 0
    train_episode_seed: int = 7000
    val_seed: int = 300
    eval_every: int = 200_000
    eval_episodes: int = 30
    time_budget_s: float = 110 * 60


def env_config(algo: str) -> NavEnvConfig:
    if algo == "gstrl":
        return NavEnvConfig("gstrl", reward=NavRewardConfig(predicted_intrusion=True))
    if algo == "dsrnn":
        return NavEnvConfig("dsrnn")
    raise ValueError(f"unknown learned baseline {algo!r}")
