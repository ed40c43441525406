"""`ohsn train predict`: the `learned` trajectory predictor, on simulator episodes and ETH/UCY.

Data: fresh simulator episodes of the three crowds (a mix of robot
behaviours so that cooperative people meet robots that move differently),
and the first `recorded_train` share of each ETH/UCY scene's time (the next
`recorded_val` validates; `ohsn eval predict` scores the last 20 %, which
training never sees). Every observed person with a fully known future is a
sample. P(cooperative) is the true flag blurred towards 0.5 by a random
amount, so the network learns that a higher probability means more
yielding rather than trusting a hard label Stage I never gives.
Loss: mean displacement error (ADE) over the predicted steps.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ohsn_common.cluster import ON_THIS_HOST, Runner
from ohsn_common.predict import learned
from ohsn_common.predict.data import LogJob, TrackLog, recorded_log, simulated_logs
from ohsn_common.progress import progress as progress_bar
from ohsn_common.sim.config import Scenario


@dataclass(frozen=True)
class PredictTrainConfig:
    sim_scenarios: tuple[str, ...] = ("low", "mid", "high")
    sim_episodes: int = 150  # per scenario, training
    sim_val_episodes: int = 20  # per scenario, validation (another seed)
    data_seed: int = 3000  # never the benchmark seed 0 or the development seeds
    val_seed: int = 3500
    recorded: str = "realcrowds"  # the recorded scenes (a set or a comma list); "" for none
    recorded_train: float = 0.7  # share of each scene's time (from its start) to train on
    recorded_val: float = 0.1  # the next share validates; the last 20 % is left for evaluation
    stride: int = 2  # every stride-th step of a log is a sample time
    epochs: int = 40
    patience: int = 5
    batch_size: int = 256
    lr: float = 2e-3
    seed: int = 0
    threads: int = 2
    time_budget_s: float = 14 * 60


def samples_from_log(
    log: TrackLog, cfg: learned.PredictorNetConfig, stride: int, rng: np.random.Generator
) -> list[tuple[np.ndarray, ...]]:
    """(own, nb, mask, target) arrays of every person with a known future at sample times."""
    hist = learned.PositionHistory(cfg.history, cfg.dt)
    out: list[tuple[np.ndarray, ...]] = []
    for k, (robot, obs) in enumerate(zip(log.robot, log.obs)):
        hist.remember(obs)
        if k % stride or len(obs) == 0:
            continue
        truth, ok = log.future(k, obs.ids, cfg.steps)
        if not ok.any():
            continue
        xy, seen = hist.window(obs)
        blur = rng.uniform(0.0, 0.5, len(obs))
        p = np.where(log.coop[k], 1.0 - blur, blur)
        own, nb, mask, rot = learned.features(
            cfg, obs.pos, obs.vel, xy, seen, p, robot.position, robot.velocity
        )
        rel = truth[:, 1:] - obs.pos[:, None, :]
        target = np.einsum("nij,nkj->nki", rot, rel).astype(np.float32)
        out.append((own[ok], nb[ok], mask[ok], target[ok]))
    return out


def _stack(parts: list[tuple[np.ndarray, ...]]) -> tuple[np.ndarray, ...]:
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(4))


def build_data(
    tcfg: PredictTrainConfig, ncfg: learned.PredictorNetConfig, runner: Runner = ON_THIS_HOST
):
    from ohsn_common.sim.scenarios import load_scenario, load_scenarios

    rng = np.random.default_rng(tcfg.seed)
    train: list[tuple[np.ndarray, ...]] = []
    val: list[tuple[np.ndarray, ...]] = []
    sims: list[Scenario] = [load_scenario(s) for s in tcfg.sim_scenarios]
    # Every other episode is driven by the ORCA robot, the rest by a wandering one.
    jobs = [LogJob(sc, seed, i, "orca" if i % 2 == 0 else "wander")
            for seed, n in ((tcfg.data_seed, tcfg.sim_episodes), (tcfg.val_seed, tcfg.sim_val_episodes))
            for sc in sims for i in range(n)]  # fmt: skip
    n_train = len(sims) * tcfg.sim_episodes
    # The episodes are simulated anywhere; the samples are drawn here, in order, from one rng.
    for k, log in enumerate(simulated_logs(jobs, runner, "predictor data")):
        (train if k < n_train else val).extend(samples_from_log(log, ncfg, tcfg.stride, rng))
    real = load_scenarios(tcfg.recorded) if tcfg.recorded else []
    a, b = tcfg.recorded_train, tcfg.recorded_train + tcfg.recorded_val
    for sc in real:
        train.extend(samples_from_log(recorded_log(sc, 0.0, a), ncfg, tcfg.stride, rng))
        val.extend(samples_from_log(recorded_log(sc, a, b), ncfg, tcfg.stride, rng))
    return _stack(train), _stack(val), [sc.name for sc in real]


def ade(net: learned.TrajectoryNet, data: tuple[np.ndarray, ...]) -> tuple[float, np.ndarray]:
    """Mean displacement error and RMS error per step on a data set."""
    own, nb, mask, target = (torch.from_numpy(x) for x in data)
    errs = []
    with torch.no_grad():
        for s in range(0, own.shape[0], 4096):
            d = net(own[s : s + 4096], nb[s : s + 4096], mask[s : s + 4096])
            errs.append(torch.linalg.norm(d - target[s : s + 4096], dim=-1))
    e = torch.cat(errs)
    return float(e.mean()), torch.sqrt((e**2).mean(0)).numpy()


def cv_ade(data: tuple[np.ndarray, ...], cfg: learned.PredictorNetConfig) -> float:
    """Constant velocity on the same samples, for the model card."""
    own, target = data[0], data[3]
    v = own[:, 3 * cfg.history : 3 * cfg.history + 2]  # velocity in the person's frame
    t = cfg.dt * np.arange(1, cfg.steps + 1)
    pred = t[None, :, None] * v[:, None, :]
    return float(np.linalg.norm(pred - target, axis=-1).mean())


def train(
    tcfg: PredictTrainConfig, out: Path, command: str, runner: Runner = ON_THIS_HOST
) -> dict[str, Any]:
    from ohsn_common.predict.evaluate import rate_fit

    t0 = time.perf_counter()
    torch.manual_seed(tcfg.seed)
    torch.set_num_threads(tcfg.threads)
    ncfg = learned.PredictorNetConfig()
    tr, va, real_names = build_data(tcfg, ncfg, runner)
    net = learned.TrajectoryNet(ncfg)
    opt = torch.optim.Adam(net.parameters(), lr=tcfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=tcfg.epochs)
    rng = np.random.default_rng(tcfg.seed)
    tensors = [torch.from_numpy(x) for x in tr]
    best, best_state, bad, history = float("inf"), None, 0, []
    with progress_bar() as bar:
        task = bar.add_task("epochs", total=tcfg.epochs)
        for epoch in range(tcfg.epochs):
            net.train()
            perm = torch.from_numpy(rng.permutation(tensors[0].shape[0]))
            losses = []
            for s in range(0, perm.shape[0], tcfg.batch_size):
                idx = perm[s : s + tcfg.batch_size]
                own, nb, mask, target = (x[idx] for x in tensors)
                loss = torch.linalg.norm(net(own, nb, mask) - target, dim=-1).mean()
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
                opt.step()
                losses.append(loss.item())
            sched.step()
            net.eval()
            val_ade, _ = ade(net, va)
            history.append({"epoch": epoch + 1, "train_ade": float(np.mean(losses)),
                            "val_ade": val_ade})  # fmt: skip
            if val_ade < best - 1e-4:
                best, bad = val_ade, 0
                best_state = {k: v.clone() for k, v in net.state_dict().items()}
            else:
                bad += 1
            bar.update(task, advance=1)
            bar.console.print(f"epoch {epoch + 1}: train ADE {np.mean(losses):.3f} m, "
                              f"val ADE {val_ade:.3f} m{' (best)' if bad == 0 else ''}")  # fmt: skip
            if bad >= tcfg.patience or time.perf_counter() - t0 > tcfg.time_budget_s:
                break
    assert best_state is not None
    net.load_state_dict(best_state)
    net.eval()
    val_ade, rmse = ade(net, va)
    sigma0, rate = rate_fit(list(rmse), ncfg.dt)
    info = {
        "command": command,
        "train": asdict(tcfg),
        "net": asdict(ncfg),
        "recorded_scenes": real_names,
        "samples": {"train": int(tr[0].shape[0]), "val": int(va[0].shape[0])},
        "history": history,
        "val_ade_m": val_ade,
        "val_cv_ade_m": cv_ade(va, ncfg),
        "val_rmse_by_step_m": [float(x) for x in rmse],
        "sigma0_m": sigma0,
        "sigma_rate_m_per_s": rate,
        "wall_s": time.perf_counter() - t0,
    }
    info["sha256"] = learned.save(net, out, {k: info[k] for k in ("sigma0_m", "sigma_rate_m_per_s",
                                                                    "command", "val_ade_m")})  # fmt: skip
    write_model_card(out.with_suffix(".md"), info)
    out.with_suffix(".json").write_text(json.dumps(info, indent=2))
    return info


def write_model_card(path: Path, info: dict[str, Any]) -> None:
    t = info["train"]
    lines = [
        "# Trajectory predictor (`learned`) — model card",
        "",
        f"- command: `{info['command']}`",
        f"- weights: `{path.with_suffix('.pt').name}` (sha256 {info['sha256'][:16]}…)",
        f"- network: {json.dumps(info['net'])}",
        f"- training seed {t['seed']}; simulator episodes: seed {t['data_seed']}, "
        f"{t['sim_episodes']} per scenario of {', '.join(t['sim_scenarios'])} (validation: seed "
        f"{t['val_seed']}, {t['sim_val_episodes']} each); recorded scenes "
        f"{', '.join(info['recorded_scenes']) or 'none'}: first {t['recorded_train']:.0%} of each "
        f"scene's time to train, next {t['recorded_val']:.0%} to validate, the last 20 % left for "
        "`ohsn eval predict`",
        f"- samples: {info['samples']['train']} train, {info['samples']['val']} validation",
        f"- validation ADE over 6 s: {info['val_ade_m']:.3f} m (constant velocity on the same "
        f"samples: {info['val_cv_ade_m']:.3f} m)",
        f"- error growth used as the prediction's sigma: {info['sigma0_m']:.3f} m + "
        f"{info['sigma_rate_m_per_s']:.3f} m/s × t",
        f"- wall time {info['wall_s'] / 60:.1f} min ({t['threads']} threads)",
        "",
        "Held-out evaluation (fresh simulator seed, last 20 % of each recorded scene): "
        "`ohsn eval predict`, reported in docs/results.md.",
        "",
    ]
    path.write_text("\n".join(lines))
