"""`ohsn train coop`: generate (or load) labelled windows, train the Transformer, ship it.

Read top to bottom: data -> model -> epochs (train, validate, early stop,
checkpoint) -> test metrics -> weights + model card.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from ohsn_common import paths
from ohsn_common.cluster import ON_THIS_HOST, Runner
from ohsn_common.coop import model as coop_model
from ohsn_common.coop.config import CoopDataConfig, CoopModelConfig, CoopTrainConfig
from ohsn_common.coop.dataset import Scenes, load_or_generate, scenario_list, split
from ohsn_common.coop.metrics import classifier_metrics
from ohsn_common.progress import progress as progress_bar

DIST_BINS = (
    ("near (< 1.5 m)", 0.0, 1.5),
    ("mid (1.5-3 m)", 1.5, 3.0),
    ("far (> 3 m)", 3.0, np.inf),
)


def batches(scenes: Scenes, size: int, rng: np.random.Generator | None):
    order = rng.permutation(len(scenes)) if rng is not None else np.arange(len(scenes))
    for start in range(0, len(order), size):
        rows = np.sort(order[start : start + size])
        labels = scenes.labels[rows]
        n = int((labels >= 0).sum(axis=1).max()) + 1  # trim padding to this batch's widest scene
        yield (
            torch.from_numpy(scenes.feats[rows, :, :n].astype(np.float32)),
            torch.from_numpy(scenes.mask[rows, :, :n]),
            torch.from_numpy(labels[:, : n - 1].astype(np.int64)),
            rows,
        )


def predict(net: coop_model.CoopTransformer, scenes: Scenes, size: int = 256) -> np.ndarray:
    """P(cooperative) for every person slot (S, A-1); padding slots are NaN."""
    out = np.full(scenes.labels.shape, np.nan, np.float32)
    net.eval()
    with torch.no_grad():
        for feats, mask, labels, rows in batches(scenes, size, None):
            p = net.probs(feats, mask)[:, 1:].numpy()
            n = p.shape[1]
            out[rows, :n] = np.where(labels.numpy() >= 0, p, np.nan)
    return out


def evaluate(scenes: Scenes, probs: np.ndarray, scenario_names: tuple[str, ...]) -> dict[str, Any]:
    valid = scenes.labels >= 0
    y, p, d = scenes.labels[valid], probs[valid], scenes.min_dist[valid]
    scen = np.broadcast_to(scenes.scenario[:, None], scenes.labels.shape)[valid]
    res: dict[str, Any] = {
        "overall": classifier_metrics(y, p),
        "by_distance": {},
        "by_scenario": {},
    }
    for name, lo, hi in DIST_BINS:
        sel = (d >= lo) & (d < hi)
        res["by_distance"][name] = classifier_metrics(y[sel], p[sel])
    for si, name in enumerate(scenario_names):
        sel = scen == si
        res["by_scenario"][name] = {
            "all": classifier_metrics(y[sel], p[sel]),
            "near": classifier_metrics(y[sel & (d < 1.5)], p[sel & (d < 1.5)]),
        }
    return res


def loss_of(net, feats, mask, labels) -> torch.Tensor:
    logits = net(feats, mask)[:, 1:]
    valid = labels >= 0
    return F.cross_entropy(logits[valid], labels[valid])  # eq 4, averaged over labelled people


def train(
    dcfg: CoopDataConfig,
    mcfg: CoopModelConfig,
    tcfg: CoopTrainConfig,
    out: Path,
    command: str,
    runner: Runner = ON_THIS_HOST,
) -> dict[str, Any]:
    torch.manual_seed(tcfg.seed)
    torch.set_num_threads(tcfg.threads)
    rng = np.random.default_rng(tcfg.seed)
    t_start = time.perf_counter()

    scenes = load_or_generate(dcfg, mcfg, runner)  # the data step: on a cluster if asked
    train_set, val_set, test_set = split(scenes, dcfg)
    net = coop_model.CoopTransformer(mcfg)
    ckpt = paths.cache("coop", "coop_best.pt")
    history, best = fit(net, train_set, val_set, tcfg, rng, ckpt, t_start)

    net = coop_model.load(ckpt)
    names = tuple(sc.name for sc in scenario_list(dcfg))
    test = evaluate(test_set, predict(net, test_set), names)
    wall = time.perf_counter() - t_start
    info = {
        "command": command,
        "data": asdict(dcfg),
        "model": mcfg.to_dict(),
        "train": asdict(tcfg),
        "sizes": {
            "scenes": len(scenes),
            "train": len(train_set),
            "val": len(val_set),
            "test": len(test_set),
            "labelled_people_train": int((train_set.labels >= 0).sum()),
        },
        "history": history,
        "best_val_loss": best,
        "wall_s": wall,
        "test": test,
    }
    sha = coop_model.save(
        net, out, {"card": {k: info[k] for k in ("command", "sizes", "best_val_loss")}}
    )
    info["sha256"] = sha
    write_model_card(out.with_suffix(".md"), info)
    out.with_suffix(".json").write_text(json.dumps(info, indent=2))
    return info


def fit(
    net: coop_model.CoopTransformer,
    train_set: Scenes,
    val_set: Scenes,
    tcfg: CoopTrainConfig,
    rng: np.random.Generator,
    ckpt: Path,
    t_start: float,
) -> tuple[list[dict[str, float]], float]:
    """Epochs until the validation loss stops improving (patience) or the time budget ends;
    the best epoch's weights are saved to `ckpt`. Returns the history and the best loss."""
    opt = torch.optim.AdamW(net.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=tcfg.epochs)
    history: list[dict[str, float]] = []
    best, bad_epochs = float("inf"), 0

    cols = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
    )
    with progress_bar(*cols) as progress:
        ep_bar = progress.add_task("epochs", total=tcfg.epochs, info="")
        for epoch in range(tcfg.epochs):
            losses = train_epoch(net, opt, train_set, tcfg.batch_size, rng, progress, epoch)
            sched.step()
            val_loss = validation_loss(net, val_set)
            vp = predict(net, val_set)
            near = (val_set.labels >= 0) & (val_set.min_dist < 1.5)
            auc = classifier_metrics(val_set.labels[near], vp[near])["roc_auc"] or float("nan")
            history.append({"epoch": epoch + 1, "train_loss": float(np.mean(losses)), "val_loss": val_loss,
                            "val_near_auc": auc})  # fmt: skip
            improved = val_loss < best - 1e-4
            if improved:
                best, bad_epochs = val_loss, 0
                coop_model.save(net, ckpt, {})
            else:
                bad_epochs += 1
            progress.update(ep_bar, advance=1, info=f"val loss {val_loss:.4f} near AUC {auc:.3f}"
                            + (" *" if improved else ""))  # fmt: skip
            # One plain line per epoch as well: a log file gets no live bar.
            progress.console.print(
                f"epoch {epoch + 1}: train loss {np.mean(losses):.4f}, val loss {val_loss:.4f}, "
                f"val near AUC {auc:.3f}{' (best)' if improved else ''}"
            )
            out_of_time = time.perf_counter() - t_start > tcfg.time_budget_s
            if bad_epochs >= tcfg.patience or out_of_time:
                break
    return history, best


def train_epoch(
    net: coop_model.CoopTransformer,
    opt: torch.optim.Optimizer,
    train_set: Scenes,
    batch_size: int,
    rng: np.random.Generator,
    progress: Progress,
    epoch: int,
) -> list[float]:
    """One pass over the training scenes in a random order; the batch losses."""
    net.train()
    n_batches = (len(train_set) + batch_size - 1) // batch_size
    b_bar = progress.add_task(f"epoch {epoch + 1}", total=n_batches, info="")
    losses = []
    for feats, mask, labels, _ in batches(train_set, batch_size, rng):
        loss = loss_of(net, feats, mask, labels)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        losses.append(loss.item())
        progress.update(b_bar, advance=1, info=f"loss {np.mean(losses[-50:]):.4f}")
    progress.remove_task(b_bar)
    return losses


def validation_loss(net, scenes: Scenes) -> float:
    net.eval()
    total, count = 0.0, 0
    with torch.no_grad():
        for feats, mask, labels, _ in batches(scenes, 256, None):
            n = int((labels >= 0).sum())
            total += float(loss_of(net, feats, mask, labels)) * n
            count += n
    return total / max(count, 1)


def _fmt(x) -> str:
    return "—" if x is None else f"{x:.3f}"


def write_model_card(path: Path, info: dict[str, Any]) -> None:
    t = info["test"]
    lines = [
        "# Stage I cooperation Transformer — model card",
        "",
        f"- command: `{info['command']}`",
        f"- weights: `{path.with_suffix('.pt').name}` (sha256 {info['sha256'][:16]}…)",
        f"- training seed: {info['train']['seed']}; data seed: {info['data']['seed']} "
        f"(benchmarks use seed 0, development 100)",
        f"- data: {info['data']['episodes_per_scenario']} episodes × {', '.join(info['data']['scenarios'])}, "
        f"and {info['data']['recorded_episodes']} episodes in each recorded scene of "
        f"`{info['data']['recorded'] or 'none'}` (everyone non-cooperative; episodes start in the first "
        f"{100 * info['data']['recorded_span'][1]:.0f} % of a scene's time), "
        f"robot behaviours {', '.join(info['data']['behaviours'])}, every {info['data']['stride']}nd step; "
        f"{info['sizes']['scenes']} scenes ({info['sizes']['train']} train / {info['sizes']['val']} val / "
        f"{info['sizes']['test']} test, split by episode), "
        f"{info['sizes']['labelled_people_train']} labelled person-windows in train",
        f"- model: L = {info['model']['window']}, d = {info['model']['d_model']}, {info['model']['heads']} heads, "
        f"{info['model']['layers']} layers (spatial InterAttention + temporal), T_c = {info['model']['temperature']}",
        f"- training: {len(info['history'])} epochs (early stopping on validation loss, patience "
        f"{info['train']['patience']}), best validation loss {info['best_val_loss']:.4f}, wall {info['wall_s'] / 60:.1f} min",
        "",
        "## Test split (held-out episodes of the training seed)",
        "",
        "| subset | n | coop share | accuracy | balanced acc. | ROC-AUC | F1 | ECE | mean P |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [("all", t["overall"]), *list(t["by_distance"].items())]
    for name, sc in t["by_scenario"].items():
        rows += [(f"{name}: all", sc["all"]), (f"{name}: near (< 1.5 m)", sc["near"])]
    for name, m in rows:
        lines.append(
            f"| {name} | {m['n']} | {_fmt(m['coop_share'])} | {_fmt(m['accuracy'])} | {_fmt(m['balanced_accuracy'])} "
            f"| {_fmt(m['roc_auc'])} | {_fmt(m['f1'])} | {_fmt(m['ece'])} | {_fmt(m['mean_p'])} |"
        )
    lines += [
        "",
        "Fresh-episode figures (a seed training never saw) come from `ohsn eval coop --seed S`.",
        "",
        "## Learning curve",
        "",
        "| epoch | train loss | val loss | val near AUC |",
        "|---|---|---|---|",
    ]
    lines += [f"| {h['epoch']} | {h['train_loss']:.4f} | {h['val_loss']:.4f} | {h['val_near_auc']:.3f} |"
              for h in info["history"]]  # fmt: skip
    path.write_text("\n".join(lines) + "\n")
