"""`ohsn train horizon`: PPO (stable-baselines3) for the horizon policy, with evaluation.

Read top to bottom: vectorised environments -> PPO with the graph-attention
extractor -> learn, evaluating on validation episodes every `eval_every`
steps (CSV log, checkpoint, learning-curve PNG) -> export the best policy as
plain torch weights + model card.
"""

from __future__ import annotations

import csv
import json
import time
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ohsn_common.horizon.config import HorizonEnvConfig, HorizonTrainConfig
from ohsn_common.horizon.network import HorizonPolicyNet, save, sb3_extractor_class

RUN_DIR = Path("runs") / "horizon"
D_MODEL, HEADS, PI = 64, 4, [64]


def make_env_fn(env_cfg: HorizonEnvConfig, episode_seed: int, rank: int):
    def _init():
        import torch as _torch

        _torch.set_num_threads(1)
        from ohsn_common.horizon.env import HorizonEnv

        env = HorizonEnv(env_cfg, episode_seed=episode_seed + 100_000 * rank)
        env.reset(seed=episode_seed + rank)
        return env

    return _init


def evaluate_policy(
    net: HorizonPolicyNet, env_cfg: HorizonEnvConfig, seed: int, episodes: int
) -> dict[str, Any]:
    """Deterministic episodes on validation seeds, through the same env the policy trained in."""
    from ohsn_common.horizon.env import HorizonEnv

    env = HorizonEnv(env_cfg, episode_seed=seed)
    out: dict[str, Any] = {}
    for si, name in enumerate(env_cfg.scenarios):
        outcomes: Counter[str] = Counter()
        horizons: list[int] = []
        for i in range(episodes):
            obs, _ = env.reset(options={"scenario": si, "episode": i})
            done = False
            while not done:
                with torch.inference_mode():
                    logits = net(
                        *(torch.from_numpy(obs[k][None]) for k in ("robot", "peds", "mask"))
                    )
                obs, _, done, _, info = env.step(int(torch.argmax(logits[0])))
                horizons.append(info["horizon"])
            outcomes[info["outcome"]] += 1
        out[name] = {"sr": outcomes["success"] / episodes, "cr": outcomes["collision"] / episodes,
                     "or": outcomes["timeout"] / episodes, "horizon_mean": float(np.mean(horizons))}  # fmt: skip
    out["sr_mean"] = float(np.mean([out[n]["sr"] for n in env_cfg.scenarios]))
    return out


def train(
    env_cfg: HorizonEnvConfig, tcfg: HorizonTrainConfig, out: Path, command: str
) -> dict[str, Any]:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import SubprocVecEnv

    torch.manual_seed(tcfg.seed)
    torch.set_num_threads(1)
    RUN_DIR.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    venv = SubprocVecEnv(
        [make_env_fn(env_cfg, tcfg.train_episode_seed, r) for r in range(tcfg.n_envs)],
        start_method="fork",
    )
    model = PPO(
        "MultiInputPolicy",
        venv,
        learning_rate=tcfg.lr,
        n_steps=tcfg.n_steps,
        batch_size=tcfg.batch_size,
        n_epochs=tcfg.n_epochs,
        gamma=tcfg.gamma,
        gae_lambda=tcfg.gae_lambda,
        ent_coef=tcfg.ent_coef,
        clip_range=tcfg.clip_range,
        seed=tcfg.seed,
        policy_kwargs={
            "features_extractor_class": sb3_extractor_class(),
            "features_extractor_kwargs": {"d": D_MODEL, "heads": HEADS},
            "net_arch": {"pi": PI, "vf": [64]},
            "activation_fn": torch.nn.ReLU,
            "share_features_extractor": True,
        },
        verbose=0,
        device="cpu",
    )
    log_path = RUN_DIR / "log.csv"
    history: list[dict[str, Any]] = []
    best = {"sr_mean": -1.0}

    class Monitor(BaseCallback):
        """Progress bar, episode statistics, periodic validation, checkpoints, time budget."""

        def __init__(self, progress: Progress, bar) -> None:
            super().__init__()
            self.progress, self.bar = progress, bar
            self.next_eval = tcfg.eval_every
            self.outcomes: Counter[str] = Counter()
            self.horizons: list[int] = []

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                self.horizons.append(info["horizon"])
                if done:
                    self.outcomes[info["outcome"]] += 1
            n = self.num_timesteps
            eps = sum(self.outcomes.values())
            sr = self.outcomes["success"] / eps if eps else 0.0
            self.progress.update(self.bar, completed=n, info=f"train SR {sr:.2f} over {eps} eps")
            if n >= self.next_eval:
                self.next_eval += tcfg.eval_every
                self._evaluate(n, sr)
            return time.perf_counter() - t0 < tcfg.time_budget_s

        def _evaluate(self, n: int, train_sr: float) -> None:
            net = HorizonPolicyNet.from_sb3(model, D_MODEL, HEADS, PI).eval()
            res = evaluate_policy(net, env_cfg, tcfg.val_seed, tcfg.eval_episodes)
            row = {"steps": n, "wall_s": round(time.perf_counter() - t0, 1), "train_sr": train_sr,
                   "train_h_mean": float(np.mean(self.horizons)) if self.horizons else None,
                   "val_sr_mean": res["sr_mean"],
                   **{f"val_sr_{s}": res[s]["sr"] for s in env_cfg.scenarios},
                   **{f"val_h_{s}": res[s]["horizon_mean"] for s in env_cfg.scenarios}}  # fmt: skip
            history.append(row)
            with open(log_path, "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(row))
                w.writeheader()
                w.writerows(history)
            model.save(RUN_DIR / f"ppo_{n}.zip")
            if res["sr_mean"] > best["sr_mean"]:
                best.update(res, steps=n)
                save(net, RUN_DIR / "best.pt", {"graph": asdict(env_cfg.graph)})
            self.progress.console.print(
                f"step {n}: val SR {res['sr_mean']:.3f} "
                + " ".join(
                    f"{s} {res[s]['sr']:.2f} (h {res[s]['horizon_mean']:.1f})"
                    for s in env_cfg.scenarios
                )
                + f"; train SR {train_sr:.2f}"
            )
            self.outcomes.clear()
            self.horizons.clear()
            plot_curve(history, env_cfg.scenarios, RUN_DIR / "learning_curve.png")

    cols = (
        TextColumn("PPO"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
    )
    with Progress(*cols) as progress:
        bar = progress.add_task("ppo", total=tcfg.total_steps, info="")
        model.learn(total_timesteps=tcfg.total_steps, callback=Monitor(progress, bar))
    venv.close()

    if best["sr_mean"] < 0:  # never evaluated (tiny run): evaluate the final policy
        net = HorizonPolicyNet.from_sb3(model, D_MODEL, HEADS, PI).eval()
        best.update(
            evaluate_policy(net, env_cfg, tcfg.val_seed, tcfg.eval_episodes),
            steps=model.num_timesteps,
        )
        save(net, RUN_DIR / "best.pt", {"graph": asdict(env_cfg.graph)})
    from ohsn_common.horizon.network import load

    net, _ = load(RUN_DIR / "best.pt")
    info = {
        "command": command,
        "env": {
            "scenarios": env_cfg.scenarios,
            "coop": env_cfg.coop,
            "graph": asdict(env_cfg.graph),
            "reward": env_cfg.reward.to_dict(),
        },
        "train": asdict(tcfg),
        "steps_done": int(model.num_timesteps),
        "wall_s": time.perf_counter() - t0,
        "best": best,
        "history": history,
    }
    save(
        net,
        out,
        {"graph": asdict(env_cfg.graph), "card": {"command": command, "best_steps": best["steps"]}},
    )
    if (RUN_DIR / "learning_curve.png").exists():
        out.with_name("horizon_learning_curve.png").write_bytes(
            (RUN_DIR / "learning_curve.png").read_bytes()
        )
    out.with_suffix(".json").write_text(json.dumps(info, indent=2, default=str))
    write_model_card(out.with_suffix(".md"), info)
    return info


def plot_curve(history: list[dict[str, Any]], scenarios, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [h["steps"] for h in history]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    for s in scenarios:
        ax[0].plot(steps, [100 * h[f"val_sr_{s}"] for h in history], "o-", label=s)
        ax[1].plot(steps, [h[f"val_h_{s}"] for h in history], "o-", label=s)
    ax[0].plot(steps, [100 * h["val_sr_mean"] for h in history], "k--", label="mean")
    ax[0].set_ylabel("validation SR %")
    ax[1].set_ylabel("mean chosen horizon")
    for a in ax:
        a.set_xlabel("environment steps")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_model_card(path: Path, info: dict[str, Any]) -> None:
    b = info["best"]
    sc = info["env"]["scenarios"]
    lines = [
        "# Stage II horizon policy (PPO) — model card",
        "",
        f"- command: `{info['command']}`",
        f"- seed: {info['train']['seed']}; training episodes from seed {info['train']['train_episode_seed']}, "
        f"validation seed {info['train']['val_seed']} ({info['train']['eval_episodes']} episodes per scenario); "
        "benchmarks use seed 0",
        f"- steps: {info['steps_done']} of {info['train']['total_steps']} planned, {info['train']['n_envs']} envs, "
        f"wall {info['wall_s'] / 60:.1f} min; exported policy: the best validation checkpoint (step {b['steps']})",
        f"- cooperation input: {info['env']['coop']}; scenarios {', '.join(sc)}",
        f"- reward weights: {json.dumps(info['env']['reward'])}",
        "",
        "## Best validation result",
        "",
        "| scenario | SR | CR | OR | mean h |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {s} | {b[s]['sr']:.3f} | {b[s]['cr']:.3f} | {b[s]['or']:.3f} | {b[s]['horizon_mean']:.2f} |"
        for s in sc
    ]
    lines += ["", "## Validation curve", "", "![learning curve](horizon_learning_curve.png)", "",
              "| steps | wall s | train SR | val SR mean | " + " | ".join(f"val SR {s}" for s in sc)
              + " | " + " | ".join(f"mean h {s}" for s in sc) + " |",
              "|" + "---|" * (4 + 2 * len(sc))]  # fmt: skip
    for h in info["history"]:
        lines.append(
            f"| {h['steps']} | {h['wall_s']} | {h['train_sr']:.2f} | {h['val_sr_mean']:.3f} | "
            + " | ".join(f"{h[f'val_sr_{s}']:.2f}" for s in sc)
            + " | "
            + " | ".join(f"{h[f'val_h_{s}']:.1f}" for s in sc)
            + " |"
        )
    path.write_text("\n".join(lines) + "\n")
