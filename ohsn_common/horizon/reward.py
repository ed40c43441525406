"""The reward of eqs 7–12, term by term (pure functions, tested on hand-built transitions)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ohsn_common.horizon.config import RewardConfig


@dataclass(frozen=True)
class RewardTerms:
    terminal: float
    potential: float
    kinematic: float
    horizon: float
    social: float

    @property
    def total(self) -> float:  # eq 7
        return self.terminal + self.potential + self.kinematic + self.horizon + self.social


def terminal(cfg: RewardConfig, outcome: str) -> float:  # eq 10
    if outcome == "success":
        return cfg.success
    if outcome in ("collision", "wall_collision", "timeout"):
        return cfg.failure
    return 0.0


def potential(cfg: RewardConfig, dist_before: float, dist_after: float) -> float:  # eq 11
    return -cfg.potential * (dist_after - dist_before)


def kinematic(cfg: RewardConfig, v: float, omega: float) -> float:  # eq 12
    return -cfg.turn * omega**2 - cfg.backward * max(0.0, -v)


def horizon(cfg: RewardConfig, h: int, h_max: int) -> float:  # eq 8
    return -cfg.horizon * (h_max - h)


def noncoop_share(p_coop: np.ndarray) -> float | None:
    """rho_no-coop: expected share of non-cooperative people in view (None if nobody is)."""
    return None if p_coop.size == 0 else float(np.mean(1.0 - p_coop))


def social(cfg: RewardConfig, h: int, rho: float | None) -> float:  # eq 9
    if rho is None:
        return 0.0
    if rho > 0.5:
        return cfg.high_scale * h**cfg.high_exponent * rho
    return cfg.low_scale * h**cfg.low_exponent * (1.0 - rho)


def step_reward(
    cfg: RewardConfig,
    outcome: str,
    dist_before: float,
    dist_after: float,
    v: float,
    omega: float,
    h: int,
    h_max: int,
    p_coop: np.ndarray,
) -> RewardTerms:
    return RewardTerms(
        terminal(cfg, outcome),
        potential(cfg, dist_before, dist_after),
        kinematic(cfg, v, omega),
        horizon(cfg, h, h_max),
        social(cfg, h, noncoop_share(p_coop)),
    )
