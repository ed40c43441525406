"""`ohsn eval coop`: Stage I on freshly simulated episodes of a seed training never used."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ohsn_common.cluster import ON_THIS_HOST, Runner
from ohsn_common.coop import model as coop_model
from ohsn_common.coop.config import CoopDataConfig
from ohsn_common.coop.dataset import generate
from ohsn_common.coop.train import evaluate, predict
from ohsn_common.errors import OhsnError
from ohsn_common.sim.config import Scenario


def eval_coop(
    seed: int,
    episodes: int,
    scenarios: list[Scenario],
    weights: Path | None,
    figure: Path | None,
    runner: Runner = ON_THIS_HOST,
    detector: bool = False,
) -> dict[str, Any]:
    net = coop_model.load(weights)
    if seed == CoopDataConfig().seed:
        raise OhsnError(f"seed {seed} is the training data seed; evaluate on a fresh one")
    # Recorded scenes: only the end of each scene's time, which Stage I never trained on.
    held_out = (CoopDataConfig().recorded_span[1] + 0.1, 1.0)
    scenarios = [
        dataclasses.replace(sc, recorded=dataclasses.replace(sc.recorded, span=held_out))
        if sc.humans_source == "recorded"
        else sc
        for sc in scenarios
    ]
    names = tuple(sc.name for sc in scenarios)
    dcfg = dataclasses.replace(
        CoopDataConfig(), seed=seed, episodes_per_scenario=episodes, scenarios=names,
        recorded_episodes=episodes,
    )  # fmt: skip
    scenes = generate(dcfg, net.cfg, runner, label="fresh episodes", scenarios=scenarios)
    probs = predict(net, scenes)
    res = evaluate(scenes, probs, names)
    if detector:
        res["detector_vs_stage1"] = detector_comparison(scenes, probs)
    res["seed"] = seed
    res["episodes_per_scenario"] = episodes
    if figure is not None:
        reliability_figure(res, figure)
        res["figure"] = str(figure)
    return res


def detector_comparison(scenes, probs: np.ndarray) -> dict[str, Any]:
    """ROC-AUC of Stage I and of the model-based detector on the same windows, by distance."""
    from ohsn_common.coop.detector import detector_scores
    from ohsn_common.coop.metrics import roc_auc
    from ohsn_common.coop.train import DIST_BINS

    score = detector_scores(scenes.feats, scenes.mask)
    valid = scenes.labels >= 0
    y, p, d, q = scenes.labels[valid], probs[valid], scenes.min_dist[valid], score[valid]
    out: dict[str, Any] = {}
    for name, lo, hi in (("all", 0.0, np.inf), *DIST_BINS):
        sel = (d >= lo) & (d < hi)
        out[name] = {"n": int(sel.sum()), "stage1_auc": roc_auc(y[sel], p[sel]),
                     "detector_auc": roc_auc(y[sel], q[sel])}  # fmt: skip
    return out


def reliability_figure(res: dict[str, Any], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for name, m in [("all", res["overall"]), *res["by_distance"].items()]:
        tab = m["reliability"]
        axes[0].plot(
            [t["mean_p"] for t in tab],
            [t["frac_coop"] for t in tab],
            "o-",
            label=f"{name} (ECE {m['ece']:.3f})",
        )
    axes[0].plot([0, 1], [0, 1], "k--", lw=1)
    axes[0].set_xlabel("predicted P(cooperative)")
    axes[0].set_ylabel("observed share cooperative")
    axes[0].set_title("reliability")
    axes[0].legend(fontsize=7)
    tab = res["overall"]["reliability"]
    axes[1].bar([(t["lo"] + t["hi"]) / 2 for t in tab], [t["n"] for t in tab], width=0.09)
    axes[1].set_xlabel("predicted P(cooperative)")
    axes[1].set_ylabel("person-windows")
    axes[1].set_yscale("log")
    axes[1].set_title(f"fresh episodes, seed {res['seed']}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def format_eval(res: dict[str, Any]) -> str:
    def f(x):
        return "—" if x is None else f"{x:.3f}"

    lines = ["| subset | n | coop share | acc | bal. acc | ROC-AUC | F1 | ECE | confusion tp/fp/tn/fn |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    rows = [("all", res["overall"]), *res["by_distance"].items()]
    for name, sc in res["by_scenario"].items():
        rows += [(f"{name}: all", sc["all"]), (f"{name}: near < 1.5 m", sc["near"])]
    for name, m in rows:
        c = m["confusion"]
        lines.append(
            f"| {name} | {m['n']} | {f(m['coop_share'])} | {f(m['accuracy'])} | {f(m['balanced_accuracy'])} "
            f"| {f(m['roc_auc'])} | {f(m['f1'])} | {f(m['ece'])} | {c['tp']}/{c['fp']}/{c['tn']}/{c['fn']} |"
        )
    if "detector_vs_stage1" in res:
        lines += ["", "| distance | windows | Stage I ROC-AUC | model-based detector ROC-AUC |",
                  "|---|---|---|---|"]  # fmt: skip
        for name, m in res["detector_vs_stage1"].items():
            lines.append(f"| {name} | {m['n']} | {f(m['stage1_auc'])} | {f(m['detector_auc'])} |")
    return "\n".join(lines) + "\n"
