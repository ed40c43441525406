"""Stage I configuration: model shape, data generation and training, in one place."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class CoopModelConfig:
    window: int = 8  # L: observed steps per window (2 s at 0.25 s)
    dt: float = 0.25  # s between window steps
    n_features: int = 17  # see features.FEATURES
    d_model: int = 48
    heads: int = 4
    layers: int = 2  # each layer = spatial InterAttention block + temporal attention block
    ffn: int = 96
    dropout: float = 0.1
    adjacency_scale: float = 3.0  # m: A_ij = exp(-(d_ij / scale)^2) from observed geometry
    epsilon: float = 1e-6  # the stability constant of log(A + eps) (eq 1)
    temperature: float = 0.5  # T_c of the Gumbel-Softmax selector (eq 1)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class CoopDataConfig:
    """Labelled windows from simulator episodes with a mix of robot behaviours."""

    scenarios: tuple[str, ...] = ("low", "mid", "high")
    episodes_per_scenario: int = 600
    # Recorded people (all non-cooperative: they ignore the robot) so that Stage I is calibrated
    # on people unlike the simulated crowd; episodes start in the first `recorded_span` of each
    # scene (the rest is left for evaluation). "" for none (or when the data is absent).
    recorded: str = "realcrowds"
    recorded_episodes: int = 150  # per recorded scene
    recorded_span: tuple[float, float] = (0.0, 0.7)
    behaviours: tuple[str, ...] = ("orca", "sf", "mpc", "wander")
    seed: int = 1000  # episode seeds; benchmarks use 0 and development 100, never this
    stride: int = 2  # keep every stride-th step of an episode as a scene
    split: tuple[float, float] = (0.8, 0.1)  # train, validation share of episodes (rest: test)


@dataclass(frozen=True)
class CoopTrainConfig:
    """One training run, `ohsn train coop`.

    epochs/patience: early stopping on validation loss; the best epoch is kept.
    """

    epochs: int = 30
    patience: int = 5
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    threads: int = 2
    time_budget_s: float = 17 * 60  # stop (keeping the best epoch) before the 20-minute limit
