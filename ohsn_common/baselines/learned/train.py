"""`ohsn train dsrnn|gstrl`: PPO on unicycle commands in our simulator.

DS-RNN uses sb3-contrib's RecurrentPPO (the node LSTM); GST-RL plain PPO.
Read top to bottom: envs -> algorithm -> learn with periodic validation ->
export the best validation policy (plain torch) -> model card.
"""

from __future__ import annotations

import csv
import json
import time
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from ohsn_common import paths
from ohsn_common.baselines.learned.config import NavEnvConfig, NavTrainConfig
from ohsn_common.baselines.learned.network import NavPolicyNet, save, sb3_extractor_class
from ohsn_common.errors import OhsnError
from ohsn_common.rl import (
    card_curve,
    card_seed_line,
    make_callback,
    progress_columns,
    subproc_envs,
    summarize_outcomes,
)

if TYPE_CHECKING:
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
    from stable_baselines3.common.vec_env import VecEnv

D_MODEL, HEADS, PI, LSTM = 64, 4, [64], 64


def evaluate(net: NavPolicyNet, cfg: NavEnvConfig, seed: int, episodes: int) -> dict[str, Any]:
    from ohsn_common.baselines.learned.env import NavEnv

    env = NavEnv(cfg, episode_seed=seed)
    outcomes: dict[str, Counter[str]] = {}
    for si, name in enumerate(cfg.scenarios):
        outcomes[name] = Counter()
        for i in range(episodes):
            obs, _ = env.reset(options={"scenario": si, "episode": i})
            state = net.initial_state()
            done = False
            while not done:
                with torch.inference_mode():
                    a, state = net({k: torch.from_numpy(v[None]) for k, v in obs.items()}, state)
                obs, _, done, _, info = env.step(a[0].numpy())
            outcomes[name][info["outcome"]] += 1
    return summarize_outcomes(outcomes, episodes)


def read_history(run_dir: Path) -> list[dict[str, Any]]:
    """The validation log of an earlier (interrupted) run, numbers parsed back."""
    with open(run_dir / "log.csv", newline="") as fh:
        return [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _number(text: str) -> int | float:
    try:
        return int(text)
    except ValueError:
        return float(text)


def best_of(history: list[dict[str, Any]], scenarios: tuple[str, ...]) -> dict[str, Any]:
    h = max(history, key=lambda r: r["val_sr_mean"])
    best: dict[str, Any] = {"sr_mean": h["val_sr_mean"], "steps": int(h["steps"])}
    for s in scenarios:
        sr, cr = h[f"val_sr_{s}"], h[f"val_cr_{s}"]
        best[s] = {"sr": sr, "cr": cr, "or": max(0.0, 1.0 - sr - cr)}
    return best


def latest_checkpoint(run_dir: Path) -> Path:
    zips = sorted(run_dir.glob("ppo_*.zip"), key=lambda p: int(p.stem.split("_")[1]))
    if not zips or not (run_dir / "log.csv").exists():
        raise OhsnError(f"{run_dir} has no checkpoint (ppo_<steps>.zip) and log.csv to resume from")
    return zips[-1]


def train(
    algo: str,
    cfg: NavEnvConfig,
    tcfg: NavTrainConfig,
    out: Path,
    command: str,
    resume: Path | None = None,
) -> dict[str, Any]:
    """Train with PPO; `resume` continues an interrupted run from its last checkpoint.

    A resumed run keeps its folder, validation history and best policy, and its
    wall-clock budget counts the time the earlier part took.
    """
    from ohsn_common.baselines.learned.env import NavEnv
    from ohsn_common.progress import progress as progress_bar

    torch.manual_seed(tcfg.seed)
    torch.set_num_threads(1)
    checkpoint = latest_checkpoint(resume) if resume else None
    run_dir = resume or paths.runs(algo, time.strftime("%Y%m%d-%H%M%S"))  # one folder per run
    run_dir.mkdir(parents=True, exist_ok=True)
    history: list[dict[str, Any]] = read_history(run_dir) if resume else []
    best: dict[str, Any] = best_of(history, cfg.scenarios) if history else {}
    t0 = time.perf_counter() - (history[-1]["wall_s"] if history else 0.0)
    venv = subproc_envs(
        lambda seed: NavEnv(cfg, episode_seed=seed), tcfg.train_episode_seed, tcfg.n_envs
    )
    if checkpoint is not None:
        model = load_checkpoint(algo, checkpoint, venv)
    else:
        model = new_model(algo, tcfg, venv)

    def current() -> NavPolicyNet:
        return NavPolicyNet.from_sb3(model, algo, D_MODEL, HEADS, PI).eval()

    def export_best() -> None:
        save(current(), run_dir / "best.pt", {})

    with progress_bar(*progress_columns(algo)) as progress:
        bar = progress.add_task(
            algo, total=tcfg.total_steps, completed=model.num_timesteps, info=""
        )
        cb = make_callback(
            eval_every=tcfg.eval_every, time_budget_s=tcfg.time_budget_s, t0=t0, run_dir=run_dir,
            scenarios=cfg.scenarios, evaluate=lambda: evaluate(current(), cfg, tcfg.val_seed, tcfg.eval_episodes),
            export_best=export_best, save_checkpoint=lambda n: model.save(run_dir / f"ppo_{n}.zip"),
            progress=progress, bar=bar, history=history, best=best, first_eval=model.num_timesteps + tcfg.eval_every,
        )  # fmt: skip
        model.learn(total_timesteps=max(0, tcfg.total_steps - model.num_timesteps), callback=cb,
                    reset_num_timesteps=checkpoint is None)  # fmt: skip
    venv.close()
    if not best:
        best.update(
            evaluate(current(), cfg, tcfg.val_seed, tcfg.eval_episodes), steps=model.num_timesteps
        )
        export_best()
    info = {
        "command": command, "algo": algo, "env": {"scenarios": cfg.scenarios, "graph": asdict(cfg.graph),
                                                  "reward": cfg.reward.to_dict(), "predictions": cfg.prediction_steps},
        "train": asdict(tcfg), "steps_done": int(model.num_timesteps), "wall_s": time.perf_counter() - t0,
        "best": best, "history": history, "resumed_from": str(checkpoint) if checkpoint else None,
    }  # fmt: skip
    ship(algo, run_dir, out, info)
    return info


def new_model(algo: str, tcfg: NavTrainConfig, venv: VecEnv) -> OnPolicyAlgorithm:
    """DS-RNN: RecurrentPPO (the node LSTM, a critic LSTM of its own); GST-RL: PPO with one
    extractor shared by the policy and value heads."""
    from stable_baselines3 import PPO

    kwargs: dict[str, Any] = {
        "features_extractor_class": sb3_extractor_class(),
        "features_extractor_kwargs": {"algo": algo, "d": D_MODEL, "heads": HEADS},
        "net_arch": {"pi": PI, "vf": [64]},
        "activation_fn": torch.nn.ReLU,
    }
    common: dict[str, Any] = dict(learning_rate=tcfg.lr, n_steps=tcfg.n_steps, batch_size=tcfg.batch_size, n_epochs=tcfg.n_epochs,
                  gamma=tcfg.gamma, gae_lambda=tcfg.gae_lambda, ent_coef=tcfg.ent_coef, clip_range=tcfg.clip_range,
                  seed=tcfg.seed, verbose=0, device="cpu")  # fmt: skip
    if algo == "dsrnn":
        from sb3_contrib import RecurrentPPO

        kwargs |= {
            "lstm_hidden_size": LSTM,
            "n_lstm_layers": 1,
            "shared_lstm": False,
            "enable_critic_lstm": True,
        }
        return RecurrentPPO("MultiInputLstmPolicy", venv, policy_kwargs=kwargs, **common)
    kwargs |= {"share_features_extractor": True}
    return PPO("MultiInputPolicy", venv, policy_kwargs=kwargs, **common)


def ship(algo: str, run_dir: Path, out: Path, info: dict[str, Any]) -> None:
    """The run's best policy to `out`, with its settings (.json), curve (.png) and model card."""
    from ohsn_common.baselines.learned.network import load

    net = load(algo, run_dir / "best.pt")
    save(net, out, {"card": {"command": info["command"], "best_steps": info["best"]["steps"]}})
    if (run_dir / "learning_curve.png").exists():
        out.with_name(f"{algo}_learning_curve.png").write_bytes(
            (run_dir / "learning_curve.png").read_bytes()
        )
    out.with_suffix(".json").write_text(json.dumps(info, indent=2, default=str))
    write_model_card(out.with_suffix(".md"), info)


def load_checkpoint(algo: str, path: Path, venv: VecEnv) -> OnPolicyAlgorithm:
    algo_cls: type[OnPolicyAlgorithm]
    if algo == "dsrnn":
        from sb3_contrib import RecurrentPPO

        algo_cls = RecurrentPPO
    else:
        from stable_baselines3 import PPO

        algo_cls = PPO
    model = algo_cls.load(path, env=venv, device="cpu")
    print(f"resuming from {path} at step {model.num_timesteps}")
    return model


TITLES = {
    "dsrnn": "DS-RNN (structural RNN, RecurrentPPO)",
    "gstrl": "GST-RL (attention graph, PPO)",
}


def write_model_card(path: Path, info: dict[str, Any]) -> None:
    b, sc, algo = info["best"], info["env"]["scenarios"], info["algo"]
    lines = [
        f"# {TITLES[algo]} — model card",
        "",
        f"- command: `{info['command']}`",
        card_seed_line(info["train"]),
        f"- budget: {info['steps_done']} environment steps ({info['train']['n_envs']} envs) in "
        f"{info['wall_s'] / 60:.1f} min; the originals trained 10–20 M steps on many cores",
        *(
            [
                f"- resumed from `{info['resumed_from']}` after an interruption (history and budget carried over)"
            ]
            if info.get("resumed_from")
            else []
        ),
        f"- exported policy: the best validation checkpoint (step {b['steps']}), deterministic mean action",
        f"- observation: visible people only (no cooperation flags); predictions: "
        f"{'constant velocity, ' + str(info['env']['predictions']) + ' steps' if info['env']['predictions'] else 'none'}",
        f"- reward: {json.dumps(info['env']['reward'])}",
        "",
        "## Best validation result",
        "",
        "| scenario | SR | CR | OR |",
        "|---|---|---|---|",
    ]
    lines += [f"| {s} | {b[s]['sr']:.3f} | {b[s]['cr']:.3f} | {b[s]['or']:.3f} |" for s in sc]
    lines += card_curve(info, f"{algo}_learning_curve.png")
    path.write_text("\n".join(lines) + "\n")
