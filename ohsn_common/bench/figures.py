"""Figures for people: success rates with confidence intervals, and episode trajectories."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ohsn_common.interfaces.episode import Trace
from ohsn_common.maps.route import signed_area
from ohsn_common.sim.scenarios import Episode

COOP_COLOR = "#2ca02c"
NONCOOP_COLOR = "#d62728"
ROBOT_COLOR = "#1f77b4"


def plot_success_rates(rows: list[dict[str, Any]], path: Path) -> None:
    """Grouped bars: SR per method and scenario, with the 95 % Wilson interval."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    width = 0.8 / max(len(methods), 1)
    fig, ax = plt.subplots(figsize=(max(5, 1.6 * len(scenarios) + 0.5 * len(methods)), 3.5))
    for k, m in enumerate(methods):
        xs, ys, lo, hi = [], [], [], []
        for j, s in enumerate(scenarios):
            r = next((r for r in rows if r["method"] == m and r["scenario"] == s), None)
            if r is None:
                continue
            xs.append(j + (k - (len(methods) - 1) / 2) * width)
            ys.append(100 * r["sr"])
            # Clamped: at 0 % or 100 % the interval's end and the rate may differ in the last
            # bit, and matplotlib refuses a negative error bar (a 100 % cell crashed ohsn bench).
            lo.append(max(0.0, 100 * (r["sr"] - r["sr_ci95"][0])))
            hi.append(max(0.0, 100 * (r["sr_ci95"][1] - r["sr"])))
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=3, label=m)
    ax.set_xticks(range(len(scenarios)), scenarios)
    ax.set_ylabel("success rate % (95 % CI)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8, ncol=min(4, len(methods)))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _xy(p: np.ndarray) -> tuple[float, float]:
    """A point as matplotlib's positions are typed (it takes arrays too)."""
    return float(p[0]), float(p[1])


def _draw_walls(ax: Any, episode: Episode) -> None:
    """Solid obstacles filled, every wall segment drawn (nothing in the open plane)."""
    walls = episode.walls
    for poly in walls.polygons:
        if poly.shape[0] >= 3 and signed_area(poly) > 0:  # clockwise = a border: not filled
            ax.add_patch(plt.Polygon(poly, closed=True, color="0.55", alpha=0.6, lw=0))
    for x0, y0, x1, y1 in walls.segments:
        ax.plot([x0, x1], [y0, y1], "-", color="0.2", lw=2, solid_capstyle="butt")


def render_episode(
    episode: Episode, trace: Trace, cooperative: np.ndarray, title: str, path: Path
) -> None:
    """The paper's Fig. 3 style: robot path with time stamps, humans coloured by cooperation."""
    sc = episode.scenario
    robot = np.array(trace.robot)
    humans = np.array(trace.humans)  # (T, n, 2)
    present = np.array(trace.present)
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    _draw_walls(ax, episode)
    for j in range(humans.shape[1]):
        color = COOP_COLOR if cooperative[j] else NONCOOP_COLOR
        pts = np.where(present[:, j, None], humans[:, j], np.nan)
        ax.plot(pts[:, 0], pts[:, 1], "-", color=color, alpha=0.35, lw=1)
        last = np.flatnonzero(present[:, j])
        if last.size:
            k = last[-1]
            ax.add_patch(plt.Circle(humans[k, j], sc.humans.radius, color=color, alpha=0.6))
    ax.plot(robot[:, 0], robot[:, 1], "-", color=ROBOT_COLOR, lw=2, label="robot")
    stamp_every = max(1, round(2.0 / sc.dt))  # a time stamp every 2 s
    for k in range(0, len(trace.t), stamp_every):
        ax.annotate(
            f"{trace.t[k]:.0f}s",
            _xy(robot[k]),
            fontsize=7,
            color=ROBOT_COLOR,
            xytext=(3, 3),
            textcoords="offset points",
        )
    ax.add_patch(plt.Circle(_xy(robot[-1]), sc.robot.radius, color=ROBOT_COLOR, alpha=0.8))
    ax.add_patch(
        plt.Circle(
            _xy(robot[-1]), sc.sensor.range, fill=False, ls="--", color=ROBOT_COLOR, alpha=0.4
        )
    )
    plan = next((p for p in reversed(trace.plans) if p is not None), None)
    if plan is not None:
        ax.plot(plan[:, 0], plan[:, 1], ".-", color="orange", lw=1, label="last MPC plan")
    ax.plot(*episode.goal, "*", ms=16, color="gold", mec="k", label="goal")
    ax.plot(*episode.robot_start[:2], "s", color=ROBOT_COLOR, label="start")
    ax.plot([], [], "o", color=COOP_COLOR, label="cooperative")
    ax.plot([], [], "o", color=NONCOOP_COLOR, label="non-cooperative")
    lim = max(sc.spawn.circle_radius, float(np.nanmax(np.abs(robot[:, :2])))) + 1
    segs = episode.walls.segments
    if segs.shape[0]:  # among walls: frame the map (and whoever strays outside it)
        pts = np.vstack([segs.reshape(-1, 2), robot[:, :2], episode.goal[None, :]])
        lo, hi = pts.min(axis=0) - 0.5, pts.max(axis=0) + 0.5
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    elif sc.humans_source == "recorded":
        allp = humans[present]
        lo, hi = allp.min(axis=0) - 1, allp.max(axis=0) + 1
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    else:
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=7)
    ax.grid(alpha=0.2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
