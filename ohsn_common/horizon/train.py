"""`ohsn train horizon`: PPO (stable-baselines3) for the horizon policy, with evaluation.

Read top to bottom: vectorised environments -> PPO with the graph-attention
extractor -> learn, evaluating on validation episodes every `eval_every`
steps (CSV log, checkpoint, learning-curve PNG) -> export the best policy as
plain torch weights + model card.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from ohsn_common import paths
from ohsn_common.horizon.config import HorizonEnvConfig, HorizonTrainConfig
from ohsn_common.horizon.network import HorizonPolicyNet, save, sb3_extractor_class
from ohsn_common.rl import (
    card_curve,
    card_seed_line,
    make_callback,
    progress_columns,
    subproc_envs,
    summarize_outcomes,
)

if TYPE_CHECKING:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv

D_MODEL, HEADS, PI = 64, 4, [64]


def evaluate_policy(
    net: HorizonPolicyNet, env_cfg: HorizonEnvConfig, seed: int, episodes: int
) -> dict[str, Any]:
    """Deterministic episodes on validation seeds, through the same env the policy trained in."""
    from ohsn_common.horizon.env import HorizonEnv

    env = HorizonEnv(env_cfg, episode_seed=seed)
    outcomes: dict[str, Counter[str]] = {}
    horizons: dict[str, dict[str, float]] = {}
    for si, name in enumerate(env_cfg.scenarios):
        outcomes[name] = Counter()
        chosen: list[int] = []
        for i in range(episodes):
            obs, _ = env.reset(options={"scenario": si, "episode": i})
            done = False
            while not done:
                with torch.inference_mode():
                    logits = net(
                        *(torch.from_numpy(obs[k][None]) for k in ("robot", "peds", "mask"))
                    )
                obs, _, done, _, info = env.step(int(torch.argmax(logits[0])))
                chosen.append(info["horizon"])
            outcomes[name][info["outcome"]] += 1
        horizons[name] = {"horizon_mean": float(np.mean(chosen))}
    return summarize_outcomes(outcomes, episodes, horizons)


def train(
    env_cfg: HorizonEnvConfig, tcfg: HorizonTrainConfig, out: Path, command: str
) -> dict[str, Any]:
    from ohsn_common.horizon.env import HorizonEnv

    torch.manual_seed(tcfg.seed)
    torch.set_num_threads(1)
    # One folder per run: concurrent runs never share files.
    run_dir = paths.runs("horizon", time.strftime("%Y%m%d-%H%M%S"))
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    venv = subproc_envs(
        lambda seed: HorizonEnv(env_cfg, episode_seed=seed), tcfg.train_episode_seed, tcfg.n_envs
    )
    model = _ppo(venv, tcfg)
    history: list[dict[str, Any]] = []
    best: dict[str, Any] = {}

    def current() -> HorizonPolicyNet:
        return HorizonPolicyNet.from_sb3(model, D_MODEL, HEADS, PI).eval()

    def export_best() -> None:
        save(current(), run_dir / "best.pt", {"graph": asdict(env_cfg.graph)})

    _learn(model, env_cfg, tcfg, run_dir, t0, history, best, current, export_best)
    venv.close()

    if not best:  # never evaluated (tiny run): evaluate the final policy
        best.update(
            evaluate_policy(current(), env_cfg, tcfg.val_seed, tcfg.eval_episodes),
            steps=model.num_timesteps,
        )
        export_best()
    model.save(run_dir / f"ppo_{model.num_timesteps}.zip")
    info = {
        "command": command,
        "env": _env_record(env_cfg),
        "train": asdict(tcfg),
        "steps_done": int(model.num_timesteps),
        "wall_s": time.perf_counter() - t0,
        "best": best,
        "history": history,
    }
    return finish(run_dir, env_cfg, tcfg, out, info)


def _policy_kwargs() -> dict[str, Any]:
    """The network PPO trains, and that a checkpoint is loaded back into."""
    return {
        "features_extractor_class": sb3_extractor_class(),
        "features_extractor_kwargs": {"d": D_MODEL, "heads": HEADS},
        "net_arch": {"pi": PI, "vf": [64]},
        "activation_fn": torch.nn.ReLU,
        "share_features_extractor": True,
    }


def _ppo(venv: VecEnv, tcfg: HorizonTrainConfig) -> PPO:
    """PPO with the graph-attention extractor shared by the policy and value heads."""
    from stable_baselines3 import PPO

    return PPO(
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
        policy_kwargs=_policy_kwargs(),
        verbose=0,
        device="cpu",
    )


def _learn(
    model: PPO,
    env_cfg: HorizonEnvConfig,
    tcfg: HorizonTrainConfig,
    run_dir: Path,
    t0: float,
    history: list[dict[str, Any]],
    best: dict[str, Any],
    current: Callable[[], HorizonPolicyNet],
    export_best: Callable[[], None],
) -> None:
    """PPO's steps with a progress bar, validating every eval_every steps (rl.make_callback:
    appends to `history`, keeps `best`, exports it) within the wall-clock budget."""
    from ohsn_common.progress import progress as progress_bar

    with progress_bar(*progress_columns("PPO")) as progress:
        bar = progress.add_task("ppo", total=tcfg.total_steps, info="")
        cb = make_callback(
            eval_every=tcfg.eval_every, time_budget_s=tcfg.time_budget_s, t0=t0, run_dir=run_dir,
            scenarios=env_cfg.scenarios,
            evaluate=lambda: evaluate_policy(current(), env_cfg, tcfg.val_seed, tcfg.eval_episodes),
            export_best=export_best, save_checkpoint=lambda n: model.save(run_dir / f"ppo_{n}.zip"),
            progress=progress, bar=bar, history=history, best=best,
        )  # fmt: skip
        model.learn(total_timesteps=tcfg.total_steps, callback=cb)


def _env_record(env_cfg: HorizonEnvConfig) -> dict[str, Any]:
    """What the training record (and the model card) says of the environment."""
    return {
        "scenarios": env_cfg.scenarios,
        "coop": env_cfg.coop,
        "graph": asdict(env_cfg.graph),
        "reward": env_cfg.reward.to_dict(),
    }


def load_checkpoint(path: Path) -> HorizonPolicyNet:
    from stable_baselines3 import PPO

    model = PPO.load(path, custom_objects={"policy_kwargs": _policy_kwargs()}, device="cpu")
    return HorizonPolicyNet.from_sb3(model, D_MODEL, HEADS, PI).eval()


def final_selection(
    run_dir: Path, env_cfg: HorizonEnvConfig, tcfg: HorizonTrainConfig, history, steps_done: int
):
    """Re-evaluate the best in-run checkpoints and the last one on fresh validation episodes."""
    ranked = [h["steps"] for h in sorted(history, key=lambda h: -h["val_sr_mean"])][
        : tcfg.final_candidates
    ]
    candidates = list(dict.fromkeys([*ranked, steps_done]))
    table = []
    for step in candidates:
        path = run_dir / f"ppo_{step}.zip"
        if not path.exists():
            continue
        res = evaluate_policy(
            load_checkpoint(path), env_cfg, tcfg.final_val_seed, tcfg.final_eval_episodes
        )
        table.append({"steps": step, **res})
        print(f"final selection: step {step}: mean SR {res['sr_mean']:.3f}", flush=True)
    chosen = max(table, key=lambda r: r["sr_mean"])
    return load_checkpoint(run_dir / f"ppo_{chosen['steps']}.zip"), chosen, table


def finish(
    run_dir: Path,
    env_cfg: HorizonEnvConfig,
    tcfg: HorizonTrainConfig,
    out: Path,
    info: dict[str, Any],
):
    """Choose the checkpoint to ship, export it, write the model card (also `--finish RUN_DIR`)."""
    net, chosen, table = final_selection(
        run_dir, env_cfg, tcfg, info["history"], info["steps_done"]
    )
    info["selection"] = {
        "seed": tcfg.final_val_seed,
        "episodes": tcfg.final_eval_episodes,
        "table": table,
    }
    info["best"] = chosen
    command = info["command"]
    save(
        net,
        out,
        {
            "graph": asdict(env_cfg.graph),
            "card": {"command": command, "best_steps": chosen["steps"]},
        },
    )
    if (run_dir / "learning_curve.png").exists():
        out.with_name("horizon_learning_curve.png").write_bytes(
            (run_dir / "learning_curve.png").read_bytes()
        )
    (run_dir / "info.json").write_text(json.dumps(info, indent=2, default=str))
    out.with_suffix(".json").write_text(json.dumps(info, indent=2, default=str))
    write_model_card(out.with_suffix(".md"), info)
    return info


def write_model_card(path: Path, info: dict[str, Any]) -> None:
    b = info["best"]
    sc = info["env"]["scenarios"]
    lines = [
        "# Stage II horizon policy (PPO) — model card",
        "",
        f"- command: `{info['command']}`",
        card_seed_line(info["train"]),
        f"- steps: {info['steps_done']} of {info['train']['total_steps']} planned, {info['train']['n_envs']} envs, "
        f"wall {info['wall_s'] / 60:.1f} min; exported policy: checkpoint of step {b['steps']}, the best of the "
        f"final selection below",
        f"- cooperation input: {info['env']['coop']}; scenarios {', '.join(sc)}",
        *(
            [f"- final selection re-run on the finished run with `{info['finish_command']}`"]
            if info.get("finish_command")
            else []
        ),
        f"- reward weights: {json.dumps(info['env']['reward'])}",
        "",
        "## Chosen checkpoint (final validation)",
        "",
        "| scenario | SR | CR | OR | mean h |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {s} | {b[s]['sr']:.3f} | {b[s]['cr']:.3f} | {b[s]['or']:.3f} | {b[s]['horizon_mean']:.2f} |"
        for s in sc
    ]
    sel = info.get("selection")
    if sel:
        lines += ["", f"## Final selection ({sel['episodes']} fresh validation episodes per scenario, seed {sel['seed']})",
                  "", "| checkpoint step | mean SR | " + " | ".join(f"SR {s}" for s in sc) + " |",
                  "|" + "---|" * (2 + len(sc))]  # fmt: skip
        lines += [f"| {r['steps']} | {r['sr_mean']:.3f} | " + " | ".join(f"{r[s]['sr']:.2f}" for s in sc) + " |"
                  for r in sel["table"]]  # fmt: skip
    lines += card_curve(info, "horizon_learning_curve.png", with_horizon=True)
    path.write_text("\n".join(lines) + "\n")


def finish_run(run_dir: Path, out: Path, command: str) -> dict[str, Any]:
    """`ohsn train horizon --finish RUN_DIR`: redo the final selection of a finished run."""
    from ohsn_common.errors import OhsnError

    if not list(run_dir.glob("ppo_*.zip")):
        raise OhsnError(f"{run_dir}: no PPO checkpoints (ppo_<step>.zip)")
    record = run_dir / "info.json"
    if record.exists():
        try:
            info = json.loads(record.read_text())
        except (OSError, ValueError) as exc:
            raise OhsnError(f"{record}: unreadable training record ({exc})") from None
    else:  # stopped before it wrote its record: rebuild it from the log and today's config
        info = record_from_log(run_dir)
    cfg = info["train"]
    tcfg = HorizonTrainConfig(
        **{k: v for k, v in cfg.items() if k in HorizonTrainConfig.__dataclass_fields__}
    )
    info["finish_command"] = command
    return finish(run_dir, HorizonEnvConfig(), tcfg, out, info)


def record_from_log(run_dir: Path) -> dict[str, Any]:
    """The training record of a run that was stopped (killed, out of time) before `finish`.

    The validation rows of log.csv are the history; the environment and PPO
    settings are today's defaults, which is what the run used unless the
    code changed since (the model card says the record was rebuilt).
    """
    import csv

    from ohsn_common.errors import OhsnError

    try:
        with open(run_dir / "log.csv", newline="") as fh:
            rows = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]
    except (OSError, ValueError) as exc:
        raise OhsnError(
            f"{run_dir}: no usable log.csv to rebuild the record from ({exc})"
        ) from None
    if not rows:
        raise OhsnError(f"{run_dir}/log.csv: no validation rows")
    for row in rows:
        row["steps"] = int(row["steps"])
    steps = sorted(int(p.stem.split("_")[1]) for p in run_dir.glob("ppo_*.zip"))
    env_cfg, tcfg = HorizonEnvConfig(), HorizonTrainConfig()
    return {
        "command": f"ohsn train horizon (stopped at step {steps[-1]}; record rebuilt from its log.csv)",
        "env": _env_record(env_cfg),
        "train": asdict(tcfg),
        "steps_done": steps[-1],
        "wall_s": rows[-1]["wall_s"],
        "best": max(rows, key=lambda r: r["val_sr_mean"]),
        "history": rows,
    }
