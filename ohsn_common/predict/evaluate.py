"""`ohsn eval predict`: ADE / FDE of each predictor at 1, 2 and 4 s, on fresh simulator episodes
and on recorded ETH/UCY scenes, against constant velocity.

Every predictor sees the same observations in the same order (so the stateful
ones build their histories), at every step; it is scored at every other step
on the people it sees whose true future is known for the whole look-ahead.
In simulation P(cooperative) is the true flag (this measures prediction,
not Stage I) and the robot's plan is the path it then really drove; in a
recorded scene nobody reacts to a robot. The recorded scenes are scored on
their last `test_share` of time, which a learned predictor never trained on.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ohsn_common.cluster import ON_THIS_HOST, Runner
from ohsn_common.predict.data import LogJob, TrackLog, recorded_log, simulated_logs
from ohsn_common.sim.config import Scenario

LOOKAHEADS_S = (1.0, 2.0, 4.0)
STRIDE = 2


def score_log(log: TrackLog, predictor, steps: int) -> np.ndarray:
    """Per scored person-sample, the displacement error at each step 1..steps: (m, steps)."""
    predictor.reset(None)
    errs = []
    for k, (robot, obs) in enumerate(zip(log.robot, log.obs)):
        plan = log.robot_path(k, steps)
        p_coop = log.coop[k].astype(float)
        pred = predictor.predict(robot, obs, p_coop, plan, steps)
        if k % STRIDE or len(obs) == 0:
            continue
        truth, ok = log.future(k, obs.ids, steps)
        if ok.any():
            d = np.hypot(*(pred.pos[ok, 1:] - truth[ok, 1:]).transpose(2, 0, 1))
            errs.append(d)
    return np.concatenate(errs) if errs else np.zeros((0, steps))


def summary(err: np.ndarray, dt: float) -> dict[str, Any]:
    out: dict[str, Any] = {"samples": int(err.shape[0])}
    if err.shape[0] == 0:
        return out
    for t in LOOKAHEADS_S:
        k = round(t / dt)
        out[f"ade_{t:g}s"] = float(err[:, :k].mean())
        out[f"fde_{t:g}s"] = float(err[:, k - 1].mean())
    out["rmse_by_step"] = [float(x) for x in np.sqrt((err**2).mean(axis=0))]
    return out


def eval_predict(
    sim: list[Scenario],
    real: list[Scenario],
    predictors: dict[str, Any],
    seed: int,
    episodes: int,
    test_share: float,
    figure: Path | None,
    runner: Runner = ON_THIS_HOST,
) -> dict[str, Any]:
    steps = round(max(LOOKAHEADS_S) / (sim[0].dt if sim else real[0].dt))
    res: dict[str, Any] = {"seed": seed, "episodes": episodes, "test_share": test_share,
                           "lookahead_steps": steps, "sim": {}, "real": {}}  # fmt: skip
    logs: list[tuple[str, str, TrackLog]] = []
    jobs = [LogJob(sc, seed, i) for sc in sim for i in range(episodes)]
    for job, log in zip(jobs, simulated_logs(jobs, runner, "simulating"), strict=True):
        logs.append(("sim", job.scenario.name, log))
    for sc in real:
        logs.append(("real", sc.name, recorded_log(sc, 1.0 - test_share, 1.0)))
    for group, name, kind_logs in _groups(logs):
        for pname, make in predictors.items():
            err = np.concatenate([score_log(log, make(), steps) for log in kind_logs])
            res[group].setdefault(name, {})[pname] = summary(err, kind_logs[0].dt)
    for group in ("sim", "real"):
        if res[group]:
            res[group]["all"] = _pooled(res[group])
    if figure is not None:
        plot(res, figure)
        res["figure"] = str(figure)
    return res


def _groups(logs):
    seen: dict[tuple[str, str], list[TrackLog]] = {}
    for group, name, log in logs:
        seen.setdefault((group, name), []).append(log)
    return [(g, n, ls) for (g, n), ls in seen.items()]


def _pooled(by_scene: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Sample-weighted mean of each metric over the scenes."""
    out: dict[str, Any] = {}
    for pname in {p for scene in by_scene.values() for p in scene}:
        rows = [s[pname] for s in by_scene.values() if pname in s and s[pname]["samples"]]
        total = sum(r["samples"] for r in rows)
        if not total:
            continue
        agg: dict[str, Any] = {"samples": total}
        for key in rows[0]:
            if key.startswith(("ade", "fde")):
                agg[key] = sum(r[key] * r["samples"] for r in rows) / total
        rmse = np.array([r["rmse_by_step"] for r in rows])
        w = np.array([r["samples"] for r in rows])[:, None]
        agg["rmse_by_step"] = [float(x) for x in np.sqrt((rmse**2 * w).sum(0) / w.sum())]
        out[pname] = agg
    return out


def plot(res: dict[str, Any], path: Path) -> None:
    groups = [g for g in ("sim", "real") if res[g]]
    fig, axes = plt.subplots(1, len(groups), figsize=(5.2 * len(groups), 3.6), squeeze=False)
    for ax, g in zip(axes[0], groups):
        for pname, m in res[g]["all"].items():
            r = m["rmse_by_step"]
            t = np.arange(1, len(r) + 1) * (4.0 / len(r))
            ax.plot(t, r, marker=".", label=f"{pname} (ADE 4 s {m['ade_4s']:.2f} m)")
        ax.set_title({"sim": "simulator (fresh episodes)", "real": "ETH/UCY (held-out time)"}[g])
        ax.set_xlabel("look-ahead (s)")
        ax.set_ylabel("RMS position error (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def format_predict(res: dict[str, Any]) -> str:
    cols = [f"{m} {t:g} s" for t in LOOKAHEADS_S for m in ("ADE", "FDE")]
    lines = ["| data | scene | predictor | samples | " + " | ".join(cols) + " |",
             "|---|---|---|---|" + "---|" * len(cols)]  # fmt: skip
    for g in ("sim", "real"):
        for scene, by_pred in res[g].items():
            for pname, m in by_pred.items():
                if not m.get("samples"):
                    continue
                vals = [m[f"{k}_{t:g}s"] for t in LOOKAHEADS_S for k in ("ade", "fde")]
                lines.append(f"| {g} | {scene} | {pname} | {m['samples']} | "
                             + " | ".join(f"{v:.3f}" for v in vals) + " |")  # fmt: skip
    return "\n".join(lines) + "\n"


def rate_fit(rmse_by_step: list[float], dt: float) -> tuple[float, float]:
    """sigma(t) ~ sigma0 + rate * t, least squares through the measured RMS errors."""
    t = dt * np.arange(1, len(rmse_by_step) + 1)
    a = np.vstack([np.ones_like(t), t]).T
    s0, rate = np.linalg.lstsq(a, np.asarray(rmse_by_step), rcond=None)[0]
    return float(max(s0, 0.0)), float(rate) if math.isfinite(rate) else 0.0


def write_prediction_md(res: dict[str, Any], command: str, docs: Path) -> Path:
    """docs/prediction.md: the table and figure of `ohsn eval predict`, with its command."""
    import shutil

    docs.mkdir(parents=True, exist_ok=True)
    if res.get("figure"):
        shutil.copy(res["figure"], docs / "prediction.png")
    lines = [
        "# Prediction: ADE / FDE against constant velocity",
        "",
        "Generated by the command below; do not edit by hand.",
        "",
        f"- command: `{command}`",
        f"- simulator: {res['episodes']} fresh episodes per scenario, seed {res['seed']} (an ORCA "
        "robot drives; P(cooperative) = the true flag, the robot's plan = the path it drove)",
        f"- recorded scenes: the last {res['test_share']:.0%} of each scene's time (the learned "
        "predictor never trained on it); everyone present is observed",
        "- ADE: mean displacement error over the look-ahead; FDE: error at its end (m).",
        "",
        format_predict(res),
        "![RMS error against look-ahead](prediction.png)",
        "",
    ]
    path = docs / "prediction.md"
    path.write_text("\n".join(lines) + "\n")
    return path
