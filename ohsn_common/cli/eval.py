"""`ohsn eval coop|predict`: a trained model on fresh episodes."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from ohsn_common import paths
from ohsn_common.cli.common import (
    add_runner_args,
    add_scenarios_arg,
    note,
    positive_int,
    print_json,
    runner_of,
    scenarios_of,
)
from ohsn_common.errors import OhsnError

if TYPE_CHECKING:
    from ohsn_common.cli.common import Subparsers


def cmd_eval(args: argparse.Namespace) -> int:
    if args.what == "predict":
        return cmd_eval_predict(args)
    args.scenarios = args.scenarios or "low,mid,high"
    from ohsn_common.coop.evaluate import eval_coop, format_eval

    fig = args.figure or paths.out("coop_reliability.png")
    res = eval_coop(args.seed, args.episodes, scenarios_of(args), args.weights, fig,
                    runner_of(args), detector=args.detector)  # fmt: skip
    if args.json:
        print_json(res)
    else:
        print(format_eval(res))
        print(f"reliability diagram: {res.get('figure')}")
    return 0


def cmd_eval_predict(args: argparse.Namespace) -> int:
    from ohsn_common.predict.evaluate import eval_predict, format_predict
    from ohsn_common.predict.registry import make_predictor

    if not args.scenarios:
        from ohsn_common.errors import ConfigError
        from ohsn_common.sim.scenarios import ethucy_dir

        try:
            ethucy_dir()
            args.scenarios = "low,mid,high,realcrowds"
        except ConfigError:
            note("no ETH/UCY data found: simulator scenes only")
            args.scenarios = "low,mid,high"
    scenarios = scenarios_of(args)
    sim = [sc for sc in scenarios if sc.humans_source != "recorded"]
    real = [sc for sc in scenarios if sc.humans_source == "recorded"]
    names = [p.strip() for p in (args.predictors or "cv,social,learned").split(",") if p.strip()]
    from ohsn_common.predict.learned import WEIGHTS as PRED_WEIGHTS

    if not args.predictors and not paths.shipped(PRED_WEIGHTS).exists():
        note(f"no {PRED_WEIGHTS.name} (train it with `ohsn train predict`): cv and social only")
        names.remove("learned")
    if "future" in names:
        raise OhsnError("the `future` oracle is the truth itself; evaluate cv, social, learned")
    ref = sim[0] if sim else real[0]
    makers = {n: (lambda n=n: make_predictor(n, ref)) for n in names}
    fig = args.figure or paths.out("predict.png")
    res = eval_predict(
        sim, real, makers, args.seed, args.episodes, args.test_share, fig, runner_of(args)
    )
    if args.docs:
        from ohsn_common.bench.harness import machine_info
        from ohsn_common.predict.evaluate import write_prediction_md

        note(f"wrote {write_prediction_md(res, machine_info()['command'], args.docs)}")
    if args.json:
        print_json(res)
    else:
        print(format_predict(res))
        note(f"figure: {res.get('figure')}")
    return 0


def add_eval(sub: Subparsers) -> None:
    e = sub.add_parser("eval", help="evaluate a trained model on fresh episodes")
    e.add_argument("what", choices=["coop", "predict"])
    e.add_argument("--seed", type=int, default=2000, help="episode seed (not the training seed)")
    e.add_argument("--episodes", type=positive_int, default=100, help="per scenario")
    add_scenarios_arg(e, default="")
    e.add_argument("--predictors", help="predict: comma list (default cv,social,learned)")
    e.add_argument("--docs", type=Path, help="predict: also write DOCS/prediction.md + figure")
    e.add_argument("--detector", action="store_true",
                   help="coop: also score the model-based detector on the same windows")  # fmt: skip
    e.add_argument(
        "--test-share", type=float, default=0.2, help="predict: recorded scenes' held-out last part"
    )
    e.add_argument("--weights", type=Path)
    e.add_argument(
        "--figure", type=Path, help="coop: out/coop_reliability.png; predict: out/predict.png"
    )
    e.add_argument("--json", action="store_true")
    add_runner_args(e)
    e.set_defaults(func=cmd_eval)
