"""When the MPC stops trusting its inputs: ages after which Stage I / II outputs are replaced
by conservative defaults and tracks / odometry stop the robot (docs/protocol.md, Fallbacks)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FallbackConfig:
    coop_max_age_s: float = 0.5
    horizon_max_age_s: float = 0.5
    periods_to_stop: int = 3  # tracks / odometry older than this many control periods: stop
    period_s: float = 0.25

    def __post_init__(self) -> None:
        if min(self.coop_max_age_s, self.horizon_max_age_s, self.period_s) <= 0:
            raise ValueError("coop_max_age_s, horizon_max_age_s and period_s must be positive")
        if self.periods_to_stop < 1:
            raise ValueError("periods_to_stop must be >= 1")

    @property
    def tracks_max_age_s(self) -> float:
        return self.periods_to_stop * self.period_s
