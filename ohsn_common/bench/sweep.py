"""`ohsn sweep-horizon`: success against a fixed MPC horizon, per scenario (the paper's Fig. 1)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from ohsn_common.bench.harness import group, machine_info, make_tasks, run_tasks
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.metrics import summarize


def sweep_horizon(
    horizons: list[int],
    scenarios: list[Scenario],
    episodes: int,
    seed: int,
    workers: int,
    out: Path,
    variant: str = "",
) -> dict[str, Any]:
    names = [f"mpc-h{h}{variant}" for h in horizons]
    records = run_tasks(make_tasks(names, scenarios, episodes, seed), workers, label="sweep")
    cells = group(records)
    rows = []
    for sc in scenarios:
        for h, name in zip(horizons, names):
            s = summarize(cells[(name, sc.name)])
            s["horizon"] = h
            rows.append(s)
    best = {}
    for sc in scenarios:
        mine = [r for r in rows if r["scenario"] == sc.name]
        top = max(mine, key=lambda r: (r["sr"], -r["cr"]))
        best[sc.name] = top["horizon"]
    by_h = {h: sum(r["sr"] for r in rows if r["horizon"] == h) / len(scenarios) for h in horizons}
    overall = max(horizons, key=lambda h: (by_h[h], -h))
    result = {
        "meta": machine_info() | {"seed": seed},
        "best_horizon": best,
        "best_single_horizon": {
            "horizon": overall,
            "mean_sr": by_h[overall],
            "variant": variant or "stage1",
        },
        "results": rows,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps(result, indent=2))
    plot_sweep(rows, scenarios, out / "sweep.png")
    return result


def plot_sweep(rows: list[dict[str, Any]], scenarios: list[Scenario], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for sc in scenarios:
        mine = sorted((r for r in rows if r["scenario"] == sc.name), key=lambda r: r["horizon"])
        hs = [r["horizon"] for r in mine]
        sr = [100 * r["sr"] for r in mine]
        lo = [100 * (r["sr"] - r["sr_ci95"][0]) for r in mine]
        hi = [100 * (r["sr_ci95"][1] - r["sr"]) for r in mine]
        axes[0].errorbar(hs, sr, yerr=[lo, hi], marker="o", capsize=3, label=sc.name)
        axes[1].plot(hs, [100 * r["cr"] for r in mine], marker="o", label=f"{sc.name} CR")
        axes[1].plot(hs, [100 * r["or"] for r in mine], marker="x", ls="--", label=f"{sc.name} OR")
    axes[0].set_xlabel("fixed MPC horizon h")
    axes[0].set_ylabel("success rate % (95 % CI)")
    axes[0].legend()
    axes[0].grid(alpha=0.3)
    axes[1].set_xlabel("fixed MPC horizon h")
    axes[1].set_ylabel("collision / timeout rate %")
    axes[1].legend(fontsize=7, ncol=2)
    axes[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def format_sweep(result: dict[str, Any]) -> str:
    lines = ["| scenario | h | SR % (95 % CI) | CR % | OR % | ANT s |", "|---|---|---|---|---|---|"]
    for r in result["results"]:
        lo, hi = r["sr_ci95"]
        ant = "—" if r["ant_s"] is None else f"{r['ant_s']:.2f}"
        lines.append(
            f"| {r['scenario']} | {r['horizon']} | {100 * r['sr']:.1f} ({100 * lo:.1f}–{100 * hi:.1f}) "
            f"| {100 * r['cr']:.1f} | {100 * r['or']:.1f} | {ant} |"
        )
    best = ", ".join(f"{k}: h = {v}" for k, v in result["best_horizon"].items())
    one = result["best_single_horizon"]
    return "\n".join(lines) + (
        f"\n\nbest fixed horizon by SR: {best}; best single horizon over all scenarios: "
        f"h = {one['horizon']} (mean SR {100 * one['mean_sr']:.1f} %)\n"
    )
