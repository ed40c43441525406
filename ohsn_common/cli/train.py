"""`ohsn train coop|horizon|predict|dsrnn|gstrl`: train a model, write its weights + model card."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ohsn_common import paths
from ohsn_common.cli.common import add_runner_args, positive_int, runner_of
from ohsn_common.errors import OhsnError

if TYPE_CHECKING:
    from ohsn_common.cli.common import Subparsers


def cmd_train(args: argparse.Namespace) -> int:
    command = (
        " ".join(["ohsn", *sys.argv[1:]])
        if sys.argv[0].endswith("ohsn")
        else f"ohsn train {args.what}"
    )
    if args.resume and args.what not in ("dsrnn", "gstrl"):
        raise OhsnError("--resume is for dsrnn and gstrl (the horizon policy has --finish)")
    trainers = {
        "coop": _train_coop,
        "horizon": _train_horizon,
        "predict": _train_predict,
        "dsrnn": _train_nav,
        "gstrl": _train_nav,
    }
    if args.what not in trainers:
        raise OhsnError(f"unknown training target {args.what!r}")
    if args.cluster and args.what not in ("coop", "predict"):
        raise OhsnError(
            f"--cluster runs the data step of `ohsn train coop|predict`; {args.what} trains with "
            "PPO on one host (docs/cluster.md says why)"
        )
    return trainers[args.what](args, command)


def _train_coop(args: argparse.Namespace, command: str) -> int:
    from ohsn_common.coop import model as coop_model
    from ohsn_common.coop.config import CoopDataConfig, CoopModelConfig, CoopTrainConfig
    from ohsn_common.coop.train import train

    dcfg = CoopDataConfig()
    if args.episodes:
        dcfg = dataclasses.replace(dcfg, episodes_per_scenario=args.episodes)
    tcfg = CoopTrainConfig(seed=args.seed)
    if args.epochs:
        tcfg = dataclasses.replace(tcfg, epochs=args.epochs)
    out = args.out or paths.ship_path(coop_model.DEFAULT_WEIGHTS)
    info = train(dcfg, CoopModelConfig(), tcfg, out, command, runner_of(args))
    near = info["test"]["by_distance"]["near (< 1.5 m)"]
    print(
        f"wrote {out} and {out.with_suffix('.md')} in {info['wall_s'] / 60:.1f} min; test near: "
        f"balanced acc {near['balanced_accuracy']:.3f}, ROC-AUC {near['roc_auc']:.3f}"
    )
    return 0


def _train_horizon(args: argparse.Namespace, command: str) -> int:
    from ohsn_common.horizon.config import HorizonEnvConfig, HorizonTrainConfig
    from ohsn_common.horizon.network import WEIGHTS
    from ohsn_common.horizon.train import train as train_horizon

    out = args.out or paths.ship_path(WEIGHTS)
    if args.finish:
        from ohsn_common.horizon.train import finish_run

        info = finish_run(args.finish, out, command)
        print(f"wrote {out} and {out.with_suffix('.md')}: checkpoint {info['best']['steps']}, "
              f"mean validation SR {info['best']['sr_mean']:.3f}")  # fmt: skip
        return 0
    tcfg = HorizonTrainConfig(seed=args.seed)
    if args.steps:
        tcfg = dataclasses.replace(
            tcfg, total_steps=args.steps, eval_every=min(tcfg.eval_every, args.steps)
        )
    info = train_horizon(HorizonEnvConfig(), tcfg, out, command)
    b = info["best"]
    print(
        f"wrote {out} and {out.with_suffix('.md')} in {info['wall_s'] / 60:.1f} min; best validation "
        f"mean SR {b['sr_mean']:.3f} at step {b['steps']}"
    )
    return 0


def _train_predict(args: argparse.Namespace, command: str) -> int:
    from ohsn_common.predict.learned import WEIGHTS as PRED_WEIGHTS
    from ohsn_common.predict.train import PredictTrainConfig
    from ohsn_common.predict.train import train as train_predict

    pcfg = PredictTrainConfig(seed=args.seed)
    if args.episodes:
        pcfg = dataclasses.replace(pcfg, sim_episodes=args.episodes)
    if args.epochs:
        pcfg = dataclasses.replace(pcfg, epochs=args.epochs)
    out = args.out or paths.ship_path(PRED_WEIGHTS)
    info = train_predict(pcfg, out, command, runner_of(args))
    print(f"wrote {out} and {out.with_suffix('.md')} in {info['wall_s'] / 60:.1f} min; "
          f"validation ADE {info['val_ade_m']:.3f} m (constant velocity "
          f"{info['val_cv_ade_m']:.3f} m)")  # fmt: skip
    return 0


def _train_nav(args: argparse.Namespace, command: str) -> int:
    """dsrnn or gstrl."""
    from ohsn_common.baselines.learned.config import NavTrainConfig, env_config
    from ohsn_common.baselines.learned.network import weights_path
    from ohsn_common.baselines.learned.train import train as train_nav

    ncfg = NavTrainConfig(seed=args.seed)
    if args.steps:
        ncfg = dataclasses.replace(
            ncfg, total_steps=args.steps, eval_every=min(ncfg.eval_every, args.steps)
        )
    if args.budget_min:
        ncfg = dataclasses.replace(ncfg, time_budget_s=60 * args.budget_min)
    out = args.out or paths.ship_path(weights_path(args.what))
    info = train_nav(args.what, env_config(args.what), ncfg, out, command, resume=args.resume)
    b = info["best"]
    print(
        f"wrote {out} and {out.with_suffix('.md')} in {info['wall_s'] / 60:.1f} min "
        f"({info['steps_done']} steps); best validation mean SR {b['sr_mean']:.3f} at step {b['steps']}"
    )
    return 0


def add_train(sub: Subparsers) -> None:
    t = sub.add_parser("train", help="train a model and write its weights + model card")
    t.add_argument("what", choices=["coop", "horizon", "dsrnn", "gstrl", "predict"])
    t.add_argument("--budget-min", type=float, help="wall-clock budget in minutes (dsrnn, gstrl)")
    t.add_argument(
        "--finish",
        type=Path,
        metavar="RUN_DIR",
        help="horizon: redo the final checkpoint selection of a run",
    )
    t.add_argument(
        "--resume",
        type=Path,
        metavar="RUN_DIR",
        help="dsrnn, gstrl: continue an interrupted run from its last checkpoint",
    )
    t.add_argument("--steps", type=positive_int, help="environment steps (horizon)")
    t.add_argument("--episodes", type=positive_int, help="episodes per scenario (data)")
    t.add_argument("--epochs", type=positive_int)
    t.add_argument("--seed", type=int, default=0, help="training seed")
    t.add_argument("--out", type=Path, help="weights path (default: the shipped weights)")
    add_runner_args(t)  # the simulated data of coop and predict
    t.set_defaults(func=cmd_train)
