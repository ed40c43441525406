"""Learned baselines: observation and reward construction, recurrent reset, golden actions."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ohsn_common.baselines.learned import network as nav_net
from ohsn_common.baselines.learned.config import NavRewardConfig, env_config
from ohsn_common.baselines.learned.env import (
    NavObservation,
    action_to_command,
    nav_reward,
    predicted_intrusion,
)
from ohsn_common.baselines.learned.policy import LearnedNavPolicy
from ohsn_common.sim.config import RobotConfig
from ohsn_common.sim.scenarios import BUILTIN
from ohsn_common.sim.world import StepInfo
from ohsn_common.state import Command, Observation, RobotState

GOLDEN = Path(__file__).parent / "golden" / "nav_golden.json"
RC = RobotConfig()


def step(collision=False, success=False, timeout=False):
    return StepInfo(1.0, collision, success, timeout, 1.0, 0)


def test_action_mapping_covers_the_robot_limits():
    assert action_to_command(np.array([-1, -1]), RC) == Command(RC.v_min, -RC.omega_max)
    assert action_to_command(np.array([1, 1]), RC) == Command(RC.v_max, RC.omega_max)
    assert action_to_command(np.array([5, 0]), RC).v == RC.v_max  # clipped


def test_reward_terms():
    cfg = NavRewardConfig()
    c = Command(0.5, 0.0)
    assert nav_reward(cfg, step(collision=True), 5, 4, c, -0.1, 0.25, None) == cfg.collision
    assert nav_reward(cfg, step(success=True), 5, 4, c, 1.0, 0.25, None) == cfg.success
    assert nav_reward(cfg, step(), 5.0, 4.75, c, 1.0, 0.25, None) == pytest.approx(
        cfg.potential * 0.25
    )
    disc = nav_reward(cfg, step(), 5.0, 5.0, c, 0.15, 0.25, None)
    assert disc == pytest.approx((0.15 - 0.25) * cfg.discomfort_factor * 0.25)
    spin_back = nav_reward(cfg, step(), 5.0, 5.0, Command(-0.4, 2.0), 1.0, 0.25, None)
    assert spin_back == pytest.approx(-cfg.spin * 4.0 - cfg.backward * 0.4)
    assert nav_reward(cfg, step(), 5, 5, c, 1.0, 0.25, 1) == pytest.approx(
        cfg.collision / 2
    )  # GST-RL
    assert nav_reward(cfg, step(), 5, 5, c, 1.0, 0.25, 3) == pytest.approx(cfg.collision / 8)


def test_observation_has_no_cooperation_and_gst_predictions_are_constant_velocity():
    cfg = env_config("gstrl")
    b = NavObservation(cfg, RC, 0.25)
    robot = RobotState(0, 0, 0, 0.5, 0)  # facing +x at 0.5 m/s
    obs = Observation(0.0, np.array([4]), np.array([[2.0, 0.0]]), np.array([[-1.0, 0.0]]))
    o = b.build(robot, np.array([8.0, 0.0]), obs)
    assert o["peds"][0, 4] == 0.0  # c slot is empty: the learned baselines never see cooperation
    pred = o["pred"][0].reshape(5, 2) * cfg.graph.pos_scale
    np.testing.assert_allclose(pred[:, 0], 2.0 - 0.25 * np.arange(1, 6), atol=1e-6)
    # The person reaches the robot's disc (0.6 m) at step 6: not within 5 steps ...
    assert predicted_intrusion(o, 5, cfg.graph.pos_scale, 0.6) is None
    close = Observation(0.0, np.array([4]), np.array([[1.0, 0.0]]), np.array([[-1.0, 0.0]]))
    o2 = NavObservation(cfg, RC, 0.25).build(robot, np.array([8.0, 0.0]), close)
    assert (
        predicted_intrusion(o2, 5, cfg.graph.pos_scale, 0.6) == 2
    )  # ... but from 1 m it is, at step 2
    assert "pred" not in NavObservation(env_config("dsrnn"), RC, 0.25).build(
        robot, np.zeros(2), obs
    )


def tiny_net(algo):
    torch.manual_seed(0)
    meta = {"algo": algo, "robot_dim": 10, "ped_dim": 11 + (10 if algo == "gstrl" else 0), "d": 16, "heads": 4,
            "pi": [16], "lstm": 8 if algo == "dsrnn" else 0, "obs_keys": []}  # fmt: skip
    return nav_net.NavPolicyNet(meta).eval()


def test_recurrent_state_resets_at_episode_boundaries():
    sc = BUILTIN["mid"]
    pol = LearnedNavPolicy("dsrnn", sc, net=tiny_net("dsrnn"))
    robot = RobotState(0, 0, 0, 0, 0)
    obs = Observation(0.0, np.array([1]), np.array([[2.0, 1.0]]), np.zeros((1, 2)))
    goal = np.array([5.0, 0.0])
    first = pol.act(robot, goal, obs)
    second = pol.act(robot, goal, obs)
    assert not torch.equal(pol.state[0], torch.zeros_like(pol.state[0]))
    assert first != second  # the LSTM carried state between steps
    pol.reset()
    assert torch.equal(pol.state[0], torch.zeros_like(pol.state[0]))
    assert pol.act(robot, goal, obs) == first  # a new episode starts exactly like the first


def test_gst_encoder_ignores_masked_people_and_handles_nobody():
    net = tiny_net("gstrl")
    obs = {"robot": torch.randn(1, 10), "peds": torch.randn(1, 4, 11), "pred": torch.randn(1, 4, 10),
           "mask": torch.tensor([[1.0, 1.0, 0.0, 0.0]])}  # fmt: skip
    a, _ = net(obs)
    obs2 = dict(obs, peds=obs["peds"].clone())
    obs2["peds"][0, 3] = 50.0
    torch.testing.assert_close(net(obs2)[0], a)
    empty = dict(obs, mask=torch.zeros(1, 4))
    assert torch.isfinite(net(empty)[0]).all()


def golden_obs():
    rng = np.random.default_rng(3)
    return {"robot": rng.normal(size=(1, 10)).astype(np.float32),
            "peds": rng.normal(size=(1, 20, 11)).astype(np.float32) * 0.3,
            "pred": rng.normal(size=(1, 20, 10)).astype(np.float32) * 0.3,
            "mask": (np.arange(20) < 6).astype(np.float32)[None]}  # fmt: skip


@pytest.mark.parametrize("algo", ["dsrnn", "gstrl"])
def test_golden_action_of_shipped_weights(algo):
    path = nav_net.weights_path(algo)
    if not path.exists():
        pytest.fail(f"shipped weights missing: {path} (run `ohsn train {algo}`)")
    torch.set_num_threads(1)
    net = nav_net.load(algo)
    o = {k: torch.from_numpy(v) for k, v in golden_obs().items() if k in net.meta["obs_keys"]}
    a, _ = net(o, net.initial_state())
    expected = json.loads(GOLDEN.read_text())[algo]
    np.testing.assert_allclose(a[0].numpy(), expected, atol=1e-5)


def test_resume_reads_the_interrupted_runs_history_and_best(tmp_path):
    from ohsn_common.baselines.learned.train import best_of, latest_checkpoint, read_history
    from ohsn_common.errors import OhsnError

    with pytest.raises(OhsnError, match="no checkpoint"):
        latest_checkpoint(tmp_path)
    head = "steps,wall_s,train_sr,val_sr_mean,val_sr_low,val_sr_high,val_cr_low,val_cr_high"
    rows = ["200000,600.5,0.1,0.25,0.2,0.3,0.7,0.6", "400000,1200.0,0.2,0.5,0.4,0.6,0.5,0.3",
            "600000,1800.2,0.3,0.45,0.5,0.4,0.4,0.5"]  # fmt: skip
    (tmp_path / "log.csv").write_text("\n".join([head, *rows]) + "\n")
    for n in (200000, 400000, 1000000):
        (tmp_path / f"ppo_{n}.zip").touch()
    assert latest_checkpoint(tmp_path).name == "ppo_1000000.zip"  # numeric, not lexical order
    history = read_history(tmp_path)
    assert [h["steps"] for h in history] == [200000, 400000, 600000] and history[-1][
        "wall_s"
    ] == 1800.2
    best = best_of(history, ("low", "high"))
    assert best["steps"] == 400000 and best["sr_mean"] == 0.5
    assert best["high"] == {"sr": 0.6, "cr": 0.3, "or": pytest.approx(0.1)}
