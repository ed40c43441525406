"""How good the made-up parts are: recorded ETH/UCY people turned into a tracker's output
(noise added; for detections, ids dropped, order shuffled, some missed), through the
velocity estimator (ids kept, as leg_tracker gives) and the nearest-neighbour tracker
(PoseArray, no ids). Reports the velocity RMS error against the recording's own velocity
(central differences of the clean positions) and the id-switch rate (a person's track id
changing between two of their detections, per detection).

    python -m ohsn_common.ros2.track_eval [FILE.txt ...] [--noise 0.05] [--miss 0.05]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ohsn_common.association import NearestNeighbourTracker, VelocityEstimator
from ohsn_common.sim.scenarios import ethucy_dir

FRAME_PERIOD_S = 0.04  # ETH/UCY: seconds per frame id (ids step by 10: 0.4 s between rows)


def load(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, person, pos, true velocity) per row, sorted by time."""
    data = np.loadtxt(path, ndmin=2)
    t, pid, pos = data[:, 0] * FRAME_PERIOD_S, data[:, 1].astype(np.int64), data[:, 2:4]
    order = np.lexsort((t, pid))
    t, pid, pos = t[order], pid[order], pos[order]
    vel = np.zeros_like(pos)
    for p in np.unique(pid):
        rows = np.flatnonzero(pid == p)
        if len(rows) > 1:
            vel[rows] = np.gradient(pos[rows], t[rows], axis=0)
    back = np.argsort(t, kind="stable")
    return t[back], pid[back], pos[back], vel[back]


def evaluate(path: Path, noise_m: float = 0.05, miss: float = 0.05, seed: int = 0) -> dict:
    t, pid, pos, vel = load(path)
    rng = np.random.default_rng(seed)
    noisy = pos + rng.normal(0.0, noise_m, pos.shape)
    seen = rng.random(len(t)) >= miss
    est, nn = VelocityEstimator(), NearestNeighbourTracker()
    err_est, err_nn, err_fd = [], [], []
    last_track: dict[int, int] = {}
    last_fd: dict[int, tuple[float, np.ndarray]] = {}
    switches = matched = 0
    for tk in np.unique(t):
        rows = np.flatnonzero((t == tk) & seen)
        rows = rng.permutation(rows)  # a detector's order says nothing
        v_est = est.update(float(tk), pid[rows], noisy[rows])
        ids, v_nn = nn.step(float(tk), noisy[rows])
        for j, r in enumerate(rows.tolist()):
            p = int(pid[r])
            prev = last_fd.get(p)
            if prev is not None:  # the naive alternative: one finite difference
                err_fd.append(((noisy[r] - prev[1]) / (tk - prev[0])) - vel[r])
                err_est.append(v_est[j] - vel[r])
                err_nn.append(v_nn[j] - vel[r])
                matched += 1
                switches += int(last_track[p] != int(ids[j]))
            last_fd[p] = (float(tk), noisy[r])
            last_track[p] = int(ids[j])

    def rms(e: list) -> float:
        return float(np.sqrt(np.mean(np.sum(np.square(e), axis=1)))) if e else float("nan")

    return {
        "scene": path.stem,
        "detections": int(seen.sum()),
        "vel_rms_finite_diff": rms(err_fd),
        "vel_rms_estimator": rms(err_est),
        "vel_rms_nn_tracker": rms(err_nn),
        "id_switch_rate": switches / max(matched, 1),
    }


def main(argv: list[str] | None = None) -> int:
    from ohsn_common.sim.scenarios import SETS

    p = argparse.ArgumentParser(prog="python -m ohsn_common.ros2.track_eval", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("files", nargs="*", type=Path, help="ETH/UCY .txt (default: realcrowds)")
    p.add_argument("--noise", type=float, default=0.05, help="position noise sigma, m")
    p.add_argument("--miss", type=float, default=0.05, help="probability a person is missed")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    files = a.files or [ethucy_dir() / f for f, _ in SETS["realcrowds"]]
    print("| scene | detections | vel RMS, finite diff (m/s) | vel RMS, estimator (ids) | "
          "vel RMS, NN tracker (no ids) | id switches / detection |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for f in files:
        r = evaluate(f, a.noise, a.miss, a.seed)
        print(f"| {r['scene']} | {r['detections']} | {r['vel_rms_finite_diff']:.3f} | "
              f"{r['vel_rms_estimator']:.3f} | {r['vel_rms_nn_tracker']:.3f} | "
              f"{r['id_switch_rate']:.4f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
