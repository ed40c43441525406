"""Stage II configuration: observation graph, reward weights (eqs 7–12), PPO training.

The paper leaves every weight of eqs 7–12 open; these are ours (see the
sensitivity runs in the model card / closing note before changing them).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from ohsn_common.interfaces.graph import GraphConfig
from ohsn_common.predict.registry import DEFAULT_PREDICTOR


@dataclass(frozen=True)
class RewardConfig:
    success: float = 10.0  # eq 10
    failure: float = -20.0  # collision or timeout (eq 10)
    potential: float = 1.0  # lambda_pot (eq 11), per metre of progress
    turn: float = 0.01  # lambda_r (eq 12), per (rad/s)^2
    backward: float = 0.1  # lambda_v (eq 12), per m/s of reversing
    horizon: float = 0.001  # lambda_h (eq 8), per step of horizon below h_max
    # Eq 9's signs are the paper's idea (long horizons cost among non-cooperative people); with
    # foresight we measured the opposite (docs/horizon_sweep.md): among non-cooperative crowds
    # success rises with the look-ahead, among cooperative ones long horizons only slow the
    # robot (navigation time +15 % from h = 6 to 10 at the same success). The signs follow that.
    high_scale: float = 0.002  # lambda_high (eq 9): mostly non-cooperative -> long horizons pay
    high_exponent: float = 1.0  # eta_high
    low_scale: float = -0.002  # lambda_low (eq 9): mostly cooperative -> long horizons cost
    low_exponent: float = 0.5  # eta_low

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class HorizonEnvConfig:
    scenarios: tuple[str, ...] = ("low", "mid", "high")
    coop: str = "stage1"  # where c comes from: stage1 | oracle | none
    graph: GraphConfig = field(default_factory=lambda: GraphConfig(context=True))
    predictor: str = DEFAULT_PREDICTOR  # Stage III as `ours` runs it
    foresight: bool = True
    reward: RewardConfig = field(default_factory=RewardConfig)


@dataclass(frozen=True)
class HorizonTrainConfig:
    """`ohsn train horizon`: PPO (stable-baselines3) over vectorised environments."""

    total_steps: int = 1_200_000
    n_envs: int = 4  # subprocess environments (each with its own Stage I + MPC)
    n_steps: int = 256  # rollout length per environment
    batch_size: int = 256
    n_epochs: int = 5
    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    ent_coef: float = 0.01
    clip_range: float = 0.2
    seed: int = 0
    train_episode_seed: int = 5000  # episodes the policy trains on (never the benchmark seed 0)
    val_seed: int = 200  # validation episodes for periodic evaluation
    eval_every: int = 50_000  # environment steps
    eval_episodes: int = 30  # per scenario
    # 30 episodes a scenario is a noisy yardstick (±9 points): at the end the best few
    # checkpoints (and the last) are evaluated again on more, fresh validation episodes.
    final_candidates: int = 4
    final_eval_episodes: int = 100  # per scenario
    final_val_seed: int = 250
    time_budget_s: float = 85 * 60
