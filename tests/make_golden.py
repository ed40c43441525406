"""Regenerate the golden outputs of the shipped weights: `python -m tests.make_golden`.

Run it only after retraining on purpose; review the diff of tests/golden/.
"""

import json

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


if __name__ == "__main__":
    coop()
