"""Table I metrics (docs/design.md §3) from per-episode records.

Rates are fractions in machine output; the printed table multiplies by 100.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

# "collision" is a person touched; "wall_collision" a wall (worlds with walls only).
OUTCOMES = ("success", "collision", "wall_collision", "timeout")


@dataclass
class EpisodeRecord:
    """What one episode leaves behind; enough to recompute every metric."""

    method: str
    scenario: str
    seed: int
    index: int
    outcome: str  # success | collision | timeout
    time_s: float
    path_length_m: float
    steps: int
    intrusion_steps: int  # steps ending with robot-human surface distance < discomfort
    frozen_steps: int  # steps ending with speed < frozen_speed away from the goal
    # Smallest robot-human surface distance, swept over steps; None when nobody was ever in
    # view (the number would only say how far away the crowd stayed).
    min_separation_m: float | None
    human_collisions: int  # human-human contacts (simulator sanity)
    horizons: list[int] = field(default_factory=list)  # MPC horizon per step, if any
    solve_ms: list[float] = field(default_factory=list)  # controller time per step
    fallbacks: int = 0  # controller steps that fell back (solver failure)
    noncoop_share: list[float] = field(
        default_factory=list
    )  # per step: true share of non-cooperative
    # people among those visible (NaN when nobody is), kept for methods that choose a horizon
    crowdnav_outcome: str = ""  # the CrowdNav rule: contacts at step instants, timeout at T - 1 s
    crowdnav_time_s: float = 0.0
    fair_start_draws: int = 1  # draws the fair-start rule needed for this episode
    # Worlds with walls (docs/buildings.md); in the open plane l is the straight line.
    shortest_path_m: float = 0.0  # l of SPL: the robot disc's shortest path start -> goal
    shortest_time_s: float = 0.0  # l / v_max: the time ratio's denominator
    personal_steps: int = 0  # steps ending with robot-human surface distance < personal_space_dist
    human_wall_contacts: int = 0  # person-wall contacts (simulator sanity, like human_collisions)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial rate; sensible at 0 % and 100 %."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _mean(xs: list[float]) -> float | None:
    return float(np.mean(xs)) if xs else None


def summarize(records: list[EpisodeRecord]) -> dict[str, Any]:
    """Aggregate metrics of one (method, scenario) cell."""
    n = len(records)
    if n == 0:
        raise ValueError("no episodes to summarize")
    counts = Counter(r.outcome for r in records)
    succ = [r for r in records if r.outcome == "success"]
    total_steps = sum(r.steps for r in records)
    lo, hi = wilson_interval(counts["success"], n)
    out: dict[str, Any] = {
        "method": records[0].method,
        "scenario": records[0].scenario,
        "episodes": n,
        "seed": records[0].seed,
        "sr": counts["success"] / n,
        "cr": counts["collision"] / n,
        "wall_cr": counts["wall_collision"] / n,
        "or": counts["timeout"] / n,
        "sr_ci95": [lo, hi],
        "ant_s": _mean([r.time_s for r in succ]),
        "atl_m": _mean([r.path_length_m for r in succ]),
        # AIR: mean over episodes of the share of steps in discomfort.
        "air": float(np.mean([r.intrusion_steps / max(r.steps, 1) for r in records])),
        "frozen": sum(r.frozen_steps for r in records) / max(total_steps, 1),
        "min_separation_m": _min_sep(records),
        # Contacts in the first 2 s: a fair start makes these ~0 for the unmoving robot
        # (`stay`), so for any method they are the harness's share of its collisions.
        "cr_first_2s": sum(r.outcome == "collision" and r.time_s <= 2.0 + 1e-9 for r in records)
        / n,
        "human_collisions_per_episode": sum(r.human_collisions for r in records) / n,
        "fallback_rate": sum(r.fallbacks for r in records) / max(total_steps, 1),
    }
    out.update(path_metrics(records))
    cn = Counter(r.crowdnav_outcome for r in records)
    lo_c, hi_c = wilson_interval(cn["success"], n)
    out["crowdnav"] = {
        "sr": cn["success"] / n,
        "cr": cn["collision"] / n,
        "or": cn["timeout"] / n,
        "sr_ci95": [lo_c, hi_c],
    }
    horizons = [h for r in records for h in r.horizons]
    if horizons:
        hist = Counter(horizons)
        out["horizon_mean"] = float(np.mean(horizons))
        out["horizon_hist"] = {str(k): hist[k] for k in sorted(hist)}
    solve = [s for r in records for s in r.solve_ms]
    if solve:
        arr = np.asarray(solve)
        out["solve_ms"] = {
            "median": float(np.median(arr)),
            "p99": float(np.percentile(arr, 99)),
            "max": float(arr.max()),
        }
    return out


def path_metrics(records: list[EpisodeRecord]) -> dict[str, Any]:
    """SPL, time ratio, stalled time, personal-space compliance, wall CR (docs/buildings.md).

    SPL (Anderson et al. 2018) = mean of S_i l_i / max(p_i, l_i); time ratio = mean over
    successes of T_i / (l_i / v_max); stalled time = the `frozen` steps in seconds, mean
    per episode; personal-space compliance = mean over episodes of the share of steps NOT
    ending within personal_space_dist (surface to surface) of a person.
    """
    n = len(records)
    spl = [
        (r.outcome == "success") * r.shortest_path_m / max(r.path_length_m, r.shortest_path_m)
        if r.shortest_path_m > 0
        else 0.0
        for r in records
    ]
    ratios = [
        r.time_s / r.shortest_time_s
        for r in records
        if r.outcome == "success" and r.shortest_time_s > 0
    ]
    stalled = [r.frozen_steps * r.time_s / r.steps if r.steps else 0.0 for r in records]
    comply = [1.0 - r.personal_steps / max(r.steps, 1) for r in records]
    walls = sum(r.outcome == "wall_collision" for r in records)
    return {
        "spl": float(np.mean(spl)),
        "spl_ci95": mean_ci(spl),
        "time_ratio": _mean(ratios),
        "stalled_s": float(np.mean(stalled)),
        "personal_space": float(np.mean(comply)),
        "personal_space_ci95": mean_ci(comply),
        "wall_cr_ci95": list(wilson_interval(walls, n)),
        "human_wall_contacts_per_episode": sum(r.human_wall_contacts for r in records) / n,
    }


def mean_ci(xs: list[float], z: float = 1.96) -> list[float]:
    """Normal-approximation 95 % interval of the mean of values in [0, 1], clipped to [0, 1]."""
    if len(xs) < 2:
        return [float(xs[0]), float(xs[0])] if xs else [0.0, 0.0]
    m, se = float(np.mean(xs)), float(np.std(xs, ddof=1)) / math.sqrt(len(xs))
    return [max(0.0, m - z * se), min(1.0, m + z * se)]


def _min_sep(records: list[EpisodeRecord]) -> dict[str, Any]:
    seps = [r.min_separation_m for r in records if r.min_separation_m is not None]
    if not seps:
        return {"mean": None, "min": None, "episodes": 0}
    return {"mean": float(np.mean(seps)), "min": float(np.min(seps)), "episodes": len(seps)}


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f}"


def _num(x: float | None, fmt: str = "{:.2f}") -> str:
    return "—" if x is None else fmt.format(x)


def _vs_orca(row: dict[str, Any]) -> str:
    """Time and path ratios to the ORCA robot on the episodes both finished (bench/paired.py)."""
    v = row.get("vs_orca")
    if not v:
        return "–"
    return f"{v['time_ratio']:.2f} / {v['path_ratio']:.2f} ({v['episodes']})"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """Table I layout, one row per (method, scenario), in the paper's units."""
    head = (
        "| method | scenario | episodes | SR % (95 % CI) | CR % | OR % | SR / CR % CrowdNav rule "
        "| CR ≤ 2 s % | ANT s | ATL m | AIR % | min sep m (episodes) | frozen % | horizon "
        "| ANT / ATL ÷ ORCA (both finish) |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        lo, hi = r["sr_ci95"]
        cn = r.get("crowdnav", {})
        sep = r["min_separation_m"]
        lines.append(
            f"| {r['method']} | {r['scenario']} | {r['episodes']} "
            f"| {_pct(r['sr'])} ({100 * lo:.1f}–{100 * hi:.1f}) | {_pct(r['cr'])} | {_pct(r['or'])} "
            f"| {_pct(cn.get('sr'))} / {_pct(cn.get('cr'))} | {_pct(r.get('cr_first_2s'))} "
            f"| {_num(r['ant_s'])} | {_num(r['atl_m'])} | {_pct(r['air'])} "
            f"| {_num(sep['mean'])} ({sep['episodes']}) | {_pct(r['frozen'])} "
            f"| {_num(r.get('horizon_mean'), '{:.1f}')} | {_vs_orca(r)} |"
        )
    return head + "\n".join(lines) + "\n"


METRICS_FOOTNOTE = """\
How each column is computed (per method and scenario, over its episodes; docs/design.md §2–3):
- **SR / CR / OR**: share of episodes that end in success (robot centre within 0.3 m of the goal),
  collision (robot–human centre distance below r_r + r_h at any instant of a step: the swept rule,
  primary) or timeout (t ≥ 50 s). 95 % CI: Wilson score interval.
- **CrowdNav rule**: the same episodes scored as CrowdNav does: contact only at step instants, and
  timeout at t ≥ 49 s (time limit − 1 s, checked first). After a swept contact that no step
  instant saw, the episode runs on for this rule only; every other column uses the swept rule.
- **CR ≤ 2 s**: collisions in the first 2 s. Starts are fair (nobody reaches an unmoving robot in
  2 s), so these are ~0 for `stay`, the robot that never moves.
- **ANT / ATL**: mean time (s) and path length (m) of the successful episodes.
- **AIR**: mean over episodes of the share of steps ending with the robot's surface within 0.25 m
  of a person's surface.
- **min sep**: mean over episodes of the smallest robot–human surface distance (swept), over the
  episodes in which someone was in view (their count in brackets).
- **frozen**: share of all steps with |v| < 0.05 m/s more than 1 m from the goal.
- **horizon**: mean MPC horizon chosen (MPC methods).
- **÷ ORCA**: mean navigation time and path length over the mean of the ORCA robot's, on the
  episodes both reached the goal (their count in brackets; results.json has 95 % bootstrap
  intervals): efficiency without the bias of harder episodes that only one of them finishes.
"""
