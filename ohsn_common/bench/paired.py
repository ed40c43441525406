"""Efficiency against the ORCA robot, paired: the same episodes, where both reached the goal.

A method that succeeds where ORCA fails has harder episodes in its mean time; comparing on
the episodes both finish removes that (the issue's 13.6 s vs 11.1 s). The ratio of mean
times (and of mean path lengths) with a 95 % bootstrap interval over those episodes
(fixed seed: the same records give the same interval).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ohsn_common.sim.metrics import EpisodeRecord

REFERENCE = "orca"
RESAMPLES = 2000


def _ratio_ci(a: np.ndarray, b: np.ndarray) -> list[float]:
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(a), (RESAMPLES, len(a)))
    r = a[idx].mean(axis=1) / b[idx].mean(axis=1)
    return [float(np.percentile(r, 2.5)), float(np.percentile(r, 97.5))]


def versus(records: list[EpisodeRecord], reference: list[EpisodeRecord]) -> dict[str, Any] | None:
    """{episodes, time_ratio, time_ci95, path_ratio, path_ci95} on the episodes both finished
    (None when there are none)."""
    ref = {r.index: r for r in reference if r.outcome == "success"}
    both = [(r, ref[r.index]) for r in records if r.outcome == "success" and r.index in ref]
    if not both:
        return None
    t = np.array([[r.time_s, o.time_s] for r, o in both])
    p = np.array([[r.path_length_m, o.path_length_m] for r, o in both])
    return {
        "reference": REFERENCE,
        "episodes": len(both),
        "time_ratio": float(t[:, 0].mean() / t[:, 1].mean()),
        "time_ci95": _ratio_ci(t[:, 0], t[:, 1]),
        "path_ratio": float(p[:, 0].mean() / p[:, 1].mean()),
        "path_ci95": _ratio_ci(p[:, 0], p[:, 1]),
    }
