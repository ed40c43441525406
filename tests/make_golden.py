"""Regenerate the golden outputs of the shipped weights: `python -m tests.make_golden [coop|nav]`.

Run it only after retraining on purpose; review the diff of tests/golden/.
"""

import json
import sys

import torch

from ohsn_common.coop import model as coop_model
from ohsn_common.coop.infer import CoopEstimator
from tests.test_coop import GOLDEN, golden_input


def coop() -> None:
    torch.set_num_threads(1)
    est = CoopEstimator()
    robot, obs, _ = golden_input()
    for o in obs:
        p = est.step(robot, o)
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps({"weights_sha256": coop_model.sha256_of(coop_model.DEFAULT_WEIGHTS),
                                  "probs": [float(x) for x in p]}, indent=2) + "\n")  # fmt: skip
    print(f"wrote {GOLDEN}: {p}")


def nav() -> None:
    from ohsn_common.baselines.learned import network as nav_net
    from tests.test_learned import GOLDEN as NAV_GOLDEN
    from tests.test_learned import golden_obs

    torch.set_num_threads(1)
    out = {}
    for algo in ("dsrnn", "gstrl"):
        net = nav_net.load(algo)
        o = {k: torch.from_numpy(v) for k, v in golden_obs().items() if k in net.meta["obs_keys"]}
        a, _ = net(o, net.initial_state())
        out[algo] = [float(x) for x in a[0]]
    NAV_GOLDEN.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {NAV_GOLDEN}: {out}")


if __name__ == "__main__":
    which = sys.argv[1:] or ["coop", "nav"]
    for name in which:
        {"coop": coop, "nav": nav}[name]()
