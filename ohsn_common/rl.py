"""What every PPO training run of OHSN shares (horizon policy, DS-RNN, GST-RL).

One callback: a progress bar with the training success rate, validation on
held-out episodes every `eval_every` steps (CSV log, checkpoint, best policy
exported, learning-curve PNG), and a wall-clock budget.
"""

from __future__ import annotations

import csv
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from rich.progress import ProgressColumn
    from stable_baselines3.common.vec_env import SubprocVecEnv


def seeded_env_fn(make_env: Callable[[int], Any], episode_seed: int, rank: int):
    """A SubprocVecEnv entry: worker `rank` gets its own episode stream and torch on one thread."""

    def _init():
        import torch

        torch.set_num_threads(1)
        env = make_env(episode_seed + 100_000 * rank)
        env.reset(seed=episode_seed + rank)
        return env

    return _init


def subproc_envs(make_env: Callable[[int], Any], episode_seed: int, n_envs: int) -> SubprocVecEnv:
    """`n_envs` forked workers, each with its own episode stream (seeded_env_fn)."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    return SubprocVecEnv(
        [seeded_env_fn(make_env, episode_seed, r) for r in range(n_envs)], start_method="fork"
    )


def progress_columns(label: str) -> tuple[ProgressColumn, ...]:
    """A training run's progress bar: label, bar, steps done of all, train SR, time."""
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    return (
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
    )


def make_callback(
    *,
    eval_every: int,
    time_budget_s: float,
    t0: float,
    run_dir: Path,
    scenarios: tuple[str, ...],
    evaluate: Callable[[], dict[str, Any]],
    export_best: Callable[[], None],
    save_checkpoint: Callable[[int], None],
    progress,
    bar,
    history: list[dict[str, Any]],
    best: dict[str, Any],
    first_eval: int | None = None,
):
    from stable_baselines3.common.callbacks import BaseCallback

    class PeriodicEvaluation(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = first_eval or eval_every
            self.outcomes: Counter[str] = Counter()
            self.horizons: list[int] = []

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                if "horizon" in info:
                    self.horizons.append(info["horizon"])
                if done:
                    self.outcomes[info["outcome"]] += 1
            n = self.num_timesteps
            eps = sum(self.outcomes.values())
            sr = self.outcomes["success"] / eps if eps else 0.0
            progress.update(bar, completed=n, info=f"train SR {sr:.2f} over {eps} eps")
            if n >= self.next_eval:
                self.next_eval += eval_every
                self._evaluate(n, sr)
            return time.perf_counter() - t0 < time_budget_s

        def _evaluate(self, n: int, train_sr: float) -> None:
            res = evaluate()
            row: dict[str, Any] = {"steps": n, "wall_s": round(time.perf_counter() - t0, 1), "train_sr": train_sr,
                                   "val_sr_mean": res["sr_mean"]}  # fmt: skip
            row |= {f"val_sr_{s}": res[s]["sr"] for s in scenarios}
            row |= {f"val_cr_{s}": res[s]["cr"] for s in scenarios}
            if "horizon_mean" in res[scenarios[0]]:
                row |= {f"val_h_{s}": res[s]["horizon_mean"] for s in scenarios}
            history.append(row)
            with open(run_dir / "log.csv", "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(row))
                w.writeheader()
                w.writerows(history)
            save_checkpoint(n)
            if res["sr_mean"] > best.get("sr_mean", -1.0):
                best.clear()
                best.update(res, steps=n)
                export_best()
            progress.console.print(
                f"step {n}: val SR {res['sr_mean']:.3f} "
                + " ".join(f"{s} {res[s]['sr']:.2f}" for s in scenarios)
                + f"; train SR {train_sr:.2f}"
            )
            self.outcomes.clear()
            self.horizons.clear()
            plot_curve(history, scenarios, run_dir / "learning_curve.png")

    return PeriodicEvaluation()


def plot_curve(history: list[dict[str, Any]], scenarios, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [h["steps"] for h in history]
    with_h = f"val_h_{scenarios[0]}" in history[0]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    for s in scenarios:
        ax[0].plot(steps, [100 * h[f"val_sr_{s}"] for h in history], "o-", label=s)
        key = f"val_h_{s}" if with_h else f"val_cr_{s}"
        ax[1].plot(steps, [h[key] if with_h else 100 * h[key] for h in history], "o-", label=s)
    ax[0].plot(steps, [100 * h["val_sr_mean"] for h in history], "k--", label="mean")
    ax[0].set_ylabel("validation SR %")
    ax[1].set_ylabel("mean chosen horizon" if with_h else "validation CR %")
    for a in ax:
        a.set_xlabel("environment steps")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def card_seed_line(train: dict[str, Any]) -> str:
    """The model cards' line on seeds: training, validation, and the benchmark's own."""
    return (f"- seed: {train['seed']}; training episodes from seed {train['train_episode_seed']}, "
            f"validation seed {train['val_seed']} ({train['eval_episodes']} episodes per scenario); "
            "benchmarks use seed 0")  # fmt: skip


def card_curve(info: dict[str, Any], image: str, with_horizon: bool = False) -> list[str]:
    """The model cards' validation curve: the picture, then a row per evaluation."""
    sc = info["env"]["scenarios"]
    header = "| steps | wall s | train SR | val SR mean | " + " | ".join(f"val SR {s}" for s in sc)
    if with_horizon:
        header += " | " + " | ".join(f"mean h {s}" for s in sc)
    columns = 4 + len(sc) * (2 if with_horizon else 1)
    lines = ["", "## Validation curve", "", f"![learning curve]({image})", "", header + " |",
             "|" + "---|" * columns]  # fmt: skip
    for h in info["history"]:
        row = f"| {h['steps']} | {h['wall_s']} | {h['train_sr']:.2f} | {h['val_sr_mean']:.3f} | "
        row += " | ".join(f"{h[f'val_sr_{s}']:.2f}" for s in sc)
        if with_horizon:
            row += " | " + " | ".join(f"{h[f'val_h_{s}']:.1f}" for s in sc)
        lines.append(row + " |")
    return lines


def summarize_outcomes(
    outcomes: dict[str, Counter[str]],
    episodes: int,
    extra: dict[str, dict[str, float]] | None = None,
):
    out: dict[str, Any] = {}
    for name, c in outcomes.items():
        out[name] = {
            "sr": c["success"] / episodes,
            "cr": c["collision"] / episodes,
            "or": c["timeout"] / episodes,
        }
        if extra and name in extra:
            out[name] |= extra[name]
    out["sr_mean"] = float(np.mean([out[n]["sr"] for n in outcomes]))
    return out
