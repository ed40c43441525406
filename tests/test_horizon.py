"""Stage II: reward terms, graph observation, the env checker, a PPO smoke run that learns."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from ohsn_common.horizon import reward as R
from ohsn_common.horizon.config import HorizonEnvConfig, RewardConfig
from ohsn_common.horizon.network import HorizonPolicyNet, sb3_extractor_class
from ohsn_common.interfaces.graph import ROBOT_FEATURES, GraphConfig, GraphObservation, ped_features
from ohsn_common.interfaces.graph_encoder import GraphAttentionEncoder
from ohsn_common.sim.config import RobotConfig
from ohsn_common.state import Observation, RobotState

RC = RewardConfig()


def test_terminal_reward():
    assert R.terminal(RC, "success") == 10.0
    assert R.terminal(RC, "collision") == R.terminal(RC, "timeout") == -20.0
    assert R.terminal(RC, "running") == 0.0


def test_potential_reward_pays_progress():
    assert R.potential(RC, 5.0, 4.75) == pytest.approx(0.25 * RC.potential)
    assert R.potential(RC, 5.0, 5.25) == pytest.approx(-0.25 * RC.potential)


def test_kinematic_reward_penalises_turning_and_reversing():
    assert R.kinematic(RC, 1.0, 0.0) == 0.0
    assert R.kinematic(RC, 0.5, 2.0) == pytest.approx(-RC.turn * 4)
    assert R.kinematic(RC, -0.4, 0.0) == pytest.approx(-RC.backward * 0.4)


def test_horizon_reward_is_zero_at_h_max():
    assert R.horizon(RC, 10, 10) == 0.0
    assert R.horizon(RC, 1, 10) == pytest.approx(-9 * RC.horizon)


def test_social_reward_branches_on_the_noncooperative_share():
    # Three non-cooperative of four: rho = 0.75 > 0.5 -> the "high" branch.
    p = np.array([0.0, 0.0, 0.0, 1.0])
    rho = R.noncoop_share(p)
    assert rho == pytest.approx(0.75)
    assert R.social(RC, 8, rho) == pytest.approx(RC.high_scale * 8**RC.high_exponent * 0.75)
    # Mostly cooperative -> the "low" branch with (1 - rho).
    rho = R.noncoop_share(np.array([1.0, 1.0, 0.0]))
    assert R.social(RC, 4, rho) == pytest.approx(RC.low_scale * 4**RC.low_exponent * (2 / 3))
    assert R.social(RC, 4, R.noncoop_share(np.zeros(0))) == 0.0  # nobody in view
    # With the measured signs a long horizon pays among non-cooperative people and costs
    # among cooperative ones.
    assert R.social(RC, 10, 1.0) > R.social(RC, 2, 1.0) >= 0
    assert R.social(RC, 10, 0.0) < R.social(RC, 2, 0.0) <= 0


def test_total_is_the_sum_of_terms():
    t = R.step_reward(RC, "success", 1.0, 0.2, 0.5, 1.0, 3, 10, np.array([0.2]))
    assert t.total == pytest.approx(t.terminal + t.potential + t.kinematic + t.horizon + t.social)


def obs_of(ids, pos, vel, t=0.0):
    return Observation(
        t, np.array(ids), np.array(pos, float).reshape(-1, 2), np.array(vel, float).reshape(-1, 2)
    )


def test_graph_observation_frames_masks_and_robot_frame():
    g = GraphObservation(GraphConfig(max_peds=4, frames=2), RobotConfig(), 10)
    robot = RobotState(0.0, 0.0, math.pi / 2, 0.5, 0.0)  # facing +y
    o1 = g.build(
        robot,
        np.array([0.0, 10.0]),
        obs_of([7, 9], [[0, 2], [3, 0]], [[0, 0], [0, 0]]),
        np.array([1.0, 0.0]),
    )
    assert o1["robot"].shape == (ROBOT_FEATURES,)
    assert o1["peds"].shape == (4, ped_features(g.cfg))
    assert o1["mask"].tolist() == [1, 1, 0, 0]
    np.testing.assert_allclose(o1["robot"][2:4], [1.0, 0.0], atol=1e-6)  # goal 10 m straight ahead
    np.testing.assert_allclose(o1["peds"][0, 0:2], [0.4, 0.0], atol=1e-6)  # nearest first, ahead
    assert o1["peds"][0, 4] == 1.0 and o1["peds"][0, 10] == 0.0  # c; no previous frame yet
    o2 = g.build(
        robot, np.array([0.0, 10.0]), obs_of([9], [[3, 0.5]], [[0, 0]], 0.25), np.array([0.3])
    )
    assert o2["mask"].tolist() == [1, 0, 0, 0]
    assert o2["peds"][0, 10] == 1.0  # person 9 was seen in the previous frame
    np.testing.assert_allclose(o2["peds"][0, 5:7] * 5, [0.0, -3.0], atol=1e-6)  # where it was


def test_policy_is_invariant_to_the_order_of_people():
    torch.manual_seed(0)
    net = HorizonPolicyNet(ROBOT_FEATURES, 11, 10, 32, 4, [32]).eval()
    robot = torch.randn(1, ROBOT_FEATURES)
    peds = torch.randn(1, 6, 11)
    mask = torch.tensor([[1, 1, 1, 0, 1, 0]], dtype=torch.float32)
    perm = torch.tensor([4, 2, 5, 0, 3, 1])
    a = net(robot, peds, mask)
    b = net(robot, peds[:, perm], mask[:, perm])
    torch.testing.assert_close(a, b, rtol=0, atol=1e-5)
    # Masked-out people are ignored whatever their features.
    peds2 = peds.clone()
    peds2[0, 3] = 99.0
    torch.testing.assert_close(net(robot, peds2, mask), a, rtol=0, atol=1e-6)
    # Nobody visible is a valid input.
    assert torch.isfinite(net(robot, peds, torch.zeros(1, 6))).all()


def test_env_passes_gymnasium_checker():
    from gymnasium.utils.env_checker import check_env

    from ohsn_common.horizon.env import HorizonEnv

    env = HorizonEnv(HorizonEnvConfig(coop="oracle"), episode_seed=9)
    check_env(env, skip_render_check=True)
    env.reset(seed=0)
    _obs, r, _term, trunc, info = env.step(9)
    assert info["horizon"] == 10 and np.isfinite(r) and not trunc


class ToyHorizonEnv(gym.Env):
    """Same spaces as HorizonEnv; the right horizon is 1 when the first person is a yielder, else 10."""

    def __init__(self):
        self.observation_space = spaces.Dict({
            "robot": spaces.Box(-np.inf, np.inf, (ROBOT_FEATURES,), np.float32),
            "peds": spaces.Box(-np.inf, np.inf, (4, 11), np.float32),
            "mask": spaces.Box(0.0, 1.0, (4,), np.float32),
        })  # fmt: skip
        self.action_space = spaces.Discrete(10)

    def _obs(self):
        peds = self.np_random.normal(size=(4, 11)).astype(np.float32)
        self.coop = bool(self.np_random.random() < 0.5)
        peds[:, 4] = float(self.coop)
        return {
            "robot": np.zeros(ROBOT_FEATURES, np.float32),
            "peds": peds,
            "mask": np.ones(4, np.float32),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        want = 0 if self.coop else 9
        r = 1.0 - abs(int(action) - want) / 9
        self.t += 1
        return self._obs(), r, self.t >= 16, False, {}


def mean_reward(model, env, n=200):
    obs, _ = env.reset(seed=123)
    total = 0.0
    for _ in range(n):
        a, _ = model.predict(obs, deterministic=True)
        obs, r, done, _, _ = env.step(a)
        total += r
        if done:
            obs, _ = env.reset()
    return total / n


def test_ppo_smoke_run_improves_on_a_toy_variant():
    from stable_baselines3 import PPO

    torch.manual_seed(0)
    env = ToyHorizonEnv()
    model = PPO(
        "MultiInputPolicy", env, n_steps=256, batch_size=64, learning_rate=1e-3, seed=0, verbose=0,
        policy_kwargs={"features_extractor_class": sb3_extractor_class(),
                       "features_extractor_kwargs": {"d": 32, "heads": 4},
                       "net_arch": {"pi": [64], "vf": [64]}, "activation_fn": torch.nn.ReLU},
    )  # fmt: skip
    before = mean_reward(model, ToyHorizonEnv())
    model.learn(6000)
    after = mean_reward(model, ToyHorizonEnv())
    assert after > before + 0.15 and after > 0.8
    # The exported plain-torch policy acts exactly like SB3's deterministic policy.
    net = HorizonPolicyNet.from_sb3(model, 32, 4, [64]).eval()
    obs, _ = ToyHorizonEnv().reset(seed=5)
    a, _ = model.predict(obs, deterministic=True)
    with torch.no_grad():
        logits = net(*(torch.from_numpy(obs[k][None]) for k in ("robot", "peds", "mask")))
    assert int(torch.argmax(logits)) == int(a)


def test_encoder_output_width():
    enc = GraphAttentionEncoder(ROBOT_FEATURES, 11, 32, 4)
    assert enc(torch.zeros(2, ROBOT_FEATURES), torch.zeros(2, 5, 11), torch.ones(2, 5)).shape == (
        2,
        64,
    )


def test_a_stopped_run_is_finished_from_its_log(tmp_path):
    """A run killed before its record: `--finish` rebuilds the record from log.csv."""
    import pytest

    from ohsn_common.errors import OhsnError
    from ohsn_common.horizon.train import finish_run, record_from_log

    with pytest.raises(OhsnError, match="no PPO checkpoints"):
        finish_run(tmp_path, tmp_path / "out.pt", "ohsn train horizon --finish x")
    (tmp_path / "ppo_100.zip").write_bytes(b"")
    (tmp_path / "ppo_200.zip").write_bytes(b"")
    with pytest.raises(OhsnError, match=r"no usable log\.csv"):
        record_from_log(tmp_path)
    cols = "steps,wall_s,train_sr,val_sr_mean,val_sr_low"
    (tmp_path / "log.csv").write_text(f"{cols}\n100,5.0,0.5,0.6,0.6\n200,9.5,0.7,0.8,0.8\n")
    info = record_from_log(tmp_path)
    assert info["steps_done"] == 200 and info["wall_s"] == 9.5
    assert info["best"]["steps"] == 200 and [h["steps"] for h in info["history"]] == [100, 200]
    assert "stopped at step 200" in info["command"]
