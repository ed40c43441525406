"""Stage I: masking, permutation equivariance, selector modes, histories, weights, golden output."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ohsn_common.coop import model as coop_model
from ohsn_common.coop.config import CoopModelConfig
from ohsn_common.coop.features import TrackHistory, min_robot_distance
from ohsn_common.coop.infer import CoopEstimator
from ohsn_common.coop.metrics import classifier_metrics, roc_auc
from ohsn_common.errors import WeightsError
from ohsn_common.state import Observation, RobotState

CFG = CoopModelConfig()
GOLDEN = Path(__file__).parent / "golden" / "coop_golden.json"


def random_scene(n_people=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    feats = torch.randn(1, CFG.window, n_people + 1, CFG.n_features, generator=g) * 0.5
    feats[..., 8] = 0.0
    feats[:, :, 0, 8] = 1.0
    mask = torch.rand(1, CFG.window, n_people + 1, generator=g) > 0.2
    mask[:, :, 0] = True
    feats[~mask] = 0.0
    return feats, mask


def net(seed=0):
    torch.manual_seed(seed)
    m = coop_model.CoopTransformer(CFG)
    m.eval()
    return m


def test_padded_person_changes_nothing():
    m = net()
    feats, mask = random_scene(4)
    base = m.probs(feats, mask)
    pad_f = torch.cat([feats, torch.randn(1, CFG.window, 2, CFG.n_features) * 0], dim=2)
    pad_m = torch.cat([mask, torch.zeros(1, CFG.window, 2, dtype=torch.bool)], dim=2)
    padded = m.probs(pad_f, pad_m)
    torch.testing.assert_close(padded[:, :5], base, rtol=0, atol=1e-6)


def test_permuting_people_permutes_outputs():
    m = net()
    feats, mask = random_scene(6, seed=3)
    perm = torch.tensor([0, 4, 2, 6, 1, 5, 3])  # the robot stays agent 0
    a = m.probs(feats, mask)
    b = m.probs(feats[:, :, perm], mask[:, :, perm])
    torch.testing.assert_close(b, a[:, perm], rtol=0, atol=1e-5)


def test_selector_samples_in_training_and_is_deterministic_at_inference():
    sel = coop_model.EdgeSelector(CFG)
    adj = torch.rand(3, 6, 6)
    sel.train()
    s1, s2 = sel(adj), sel(adj)
    assert not torch.allclose(s1, s2)  # Gumbel noise
    sel.eval()
    torch.testing.assert_close(sel(adj), sel(adj))
    # Stronger geometric adjacency -> more likely edge (gain > 0 at init).
    e = sel(torch.tensor([[[0.9, 0.01], [0.01, 0.9]]]))
    assert e[0, 0, 0] > e[0, 0, 1]
    # No edge to an unobserved agent, whatever the noise.
    sel.train()
    assert float(sel(torch.zeros(1, 2, 2)).max()) == 0.0


def test_gradients_flow_through_the_selector():
    m = net()
    m.train()
    feats, mask = random_scene(3)
    m(feats, mask)[:, 1:, 1].sum().backward()
    assert all(s.gain.grad is not None and s.gain.grad.abs() > 0 for s in m.selectors)


def test_history_keeps_occluded_tracks_and_forgets_stale_ones():
    h = TrackHistory(CFG)
    robot = RobotState(0, 0, 0, 0, 0)
    for k in range(5):
        ids = [1, 2] if k != 2 else [2]  # person 1 hidden at step 2
        pos = np.array([[2.0 + 0.1 * k, 0.0], [0.0, 3.0]])[[0, 1] if k != 2 else [1]]
        h.update(robot, Observation(k * 0.25, np.array(ids), pos, np.zeros((len(ids), 2))))
    w = h.window(np.array([1, 2]), robot)
    L = CFG.window
    assert w.mask[L - 5 :, 1].tolist() == [True, True, False, True, True]  # the gap stays a gap
    assert w.mask[: L - 5].sum() == 0  # before the first sighting: nothing
    np.testing.assert_allclose(min_robot_distance(w), [2.0, 3.0], atol=1e-5)
    for k in range(5, 5 + L):  # person 1 never seen again: dropped after a whole window
        h.update(
            robot, Observation(k * 0.25, np.array([2]), np.array([[0.0, 3.0]]), np.zeros((1, 2)))
        )
    assert 1 not in h._tracks and 2 in h._tracks


def test_features_are_in_the_robot_frame():
    h = TrackHistory(CFG)
    robot = RobotState(1.0, 1.0, np.pi / 2, 0.0, 0.0)  # facing +y
    h.update(robot, Observation(0.0, np.array([7]), np.array([[1.0, 3.0]]), np.array([[0.0, 1.0]])))
    f = h.window(np.array([7]), robot).feats[-1, 1]
    np.testing.assert_allclose(f[0:2] * 5, [2.0, 0.0], atol=1e-6)  # 2 m straight ahead
    np.testing.assert_allclose(f[2:4], [1.0, 0.0], atol=1e-6)  # walking ahead, away


def test_missing_and_corrupt_weights_name_the_file_and_the_fix(tmp_path):
    with pytest.raises(WeightsError, match=r"nope\.pt.*ohsn train coop"):
        coop_model.load(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError, match=r"bad\.pt.*corrupt.*ohsn train coop"):
        coop_model.load(bad)
    wrong = tmp_path / "wrong.pt"
    torch.save(
        {"format": "ohsn.coop/1", "config": CFG.to_dict(), "state": {"x": torch.zeros(1)}}, wrong
    )
    with pytest.raises(WeightsError, match="incompatible"):
        coop_model.load(wrong)


def test_metrics_on_known_values():
    y = np.array([0, 0, 1, 1])
    assert roc_auc(y, np.array([0.1, 0.4, 0.35, 0.8])) == pytest.approx(0.75)
    assert roc_auc(y, np.array([0.5, 0.5, 0.5, 0.5])) == pytest.approx(0.5)
    m = classifier_metrics(y, np.array([0.1, 0.6, 0.7, 0.8]))
    assert m["confusion"] == {"tp": 2, "fp": 1, "tn": 1, "fn": 0}
    assert m["balanced_accuracy"] == pytest.approx(0.75)
    assert m["f1"] == pytest.approx(0.8)


def golden_input():
    rng = np.random.default_rng(42)
    h_est = TrackHistory(CFG)
    robot = RobotState(0.0, 0.0, 0.3, 0.8, 0.1)
    obs = []
    for k in range(CFG.window):
        pos = np.array([[2.0 - 0.2 * k, 0.5], [0.0, 3.0 - 0.1 * k], [4.0, -1.0 + 0.05 * k]])
        vel = np.array([[-0.8, 0.0], [0.0, -0.4], [0.0, 0.2]])
        obs.append(
            Observation(k * 0.25, np.array([3, 8, 11]), pos + rng.normal(0, 0.01, pos.shape), vel)
        )
    return robot, obs, h_est


def test_golden_output_of_shipped_weights():
    if not coop_model.DEFAULT_WEIGHTS.exists():
        pytest.fail(
            f"shipped weights missing: {coop_model.DEFAULT_WEIGHTS} (run `ohsn train coop`)"
        )
    torch.set_num_threads(1)
    est = CoopEstimator()
    robot, obs, _ = golden_input()
    p = None
    for o in obs:
        p = est.step(robot, o)
    expected = json.loads(GOLDEN.read_text())
    assert expected["weights_sha256"] == coop_model.sha256_of(coop_model.DEFAULT_WEIGHTS), (
        "shipped weights changed: regenerate tests/golden/coop_golden.json with "
        "`python -m tests.make_golden` and review the change"
    )
    np.testing.assert_allclose(p, expected["probs"], atol=1e-5)
    assert np.all((p > 0) & (p < 1))


@pytest.mark.parametrize("row", [3, 8, 16, 17, 21])
def test_own_softmax_matches_torch_on_short_and_long_rows(row):
    x = torch.randn(5, 4, 7, row) * 4
    x[..., 0] = coop_model.NEG  # masked keys, as InterAttention writes them
    torch.testing.assert_close(coop_model.softmax_last(x), torch.softmax(x, dim=-1))


def test_orca_evidence_tells_a_yielding_person_from_one_who_ignores_the_robot():
    """The evidence feature: a person walking straight at the robot is explained worse by ORCA
    with the robot among their neighbours (negative evidence, step after step); a cooperative
    one, who made room for the robot, is not."""
    from ohsn_common.coop.config import CoopModelConfig
    from ohsn_common.coop.features import FEATURES, TrackHistory
    from ohsn_common.sim.world import World
    from ohsn_common.state import Command
    from tests.helpers import hand_episode

    k = FEATURES.index("orca_evidence")
    totals = {}
    for coop in (True, False):
        # Head-on: the robot creeps east towards the person walking west along the same line.
        ep = hand_episode((-2.0, 0.0, 0.0), (6.0, 0.0), [(4.5, 0.05)], [(-8.0, 0.05)],
                          cooperative=[coop])  # fmt: skip
        world = World(ep)
        hist = TrackHistory(CoopModelConfig())
        total = 0.0
        for _ in range(12):
            if world.done:
                break
            obs = world.observe()
            hist.update(world.robot, obs)
            if len(obs):
                total += float(hist.window(obs.ids, world.robot).feats[-1, 1, k])
            world.step(Command(0.3, 0.0))
        totals[coop] = total
    assert totals[False] < -0.3
    assert totals[True] > totals[False] + 0.3
