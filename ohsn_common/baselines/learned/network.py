"""Networks of the learned baselines and their deployable (SB3-free) forms.

DS-RNN (Liu et al. 2021): spatial edges robot->person embedded and weighted
by attention at every step, the robot's temporal edge (its own state, and
each edge's previous frame), then a node LSTM over time. Here the LSTM is
sb3-contrib's RecurrentPPO policy LSTM; the original's per-edge RNNs are
replaced by the previous frame each edge carries (a documented simplification).

GST-RL (Liu et al. 2023): person-person self-attention, then robot->person
attention over current and predicted positions (constant-velocity, 5 steps:
an option of the original code), then an MLP; trained with plain PPO.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ohsn_common import paths
from ohsn_common.errors import WeightsError, short_reason
from ohsn_common.interfaces.graph_encoder import NEG, GraphAttentionEncoder

WEIGHTS_DIR = Path(__file__).resolve().parents[2] / "weights"


class GstEncoder(nn.Module):
    def __init__(self, robot_dim: int, ped_dim: int, d: int = 64, heads: int = 4) -> None:
        super().__init__()
        self.robot = nn.Sequential(nn.Linear(robot_dim, d), nn.ReLU(), nn.Linear(d, d), nn.ReLU())
        self.ped = nn.Sequential(nn.Linear(ped_dim, d), nn.ReLU(), nn.Linear(d, d))
        self.hh = nn.MultiheadAttention(d, heads, batch_first=True)
        self.norm = nn.LayerNorm(d)
        self.heads, self.dk = heads, d // heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.out_dim = 2 * d

    def forward(self, robot, peds, mask) -> torch.Tensor:
        b, n, _ = peds.shape
        visible = mask > 0.5
        p = self.ped(peds)
        # Person-person self-attention over the visible people. With nobody visible, slot 0 is
        # left unmasked so the softmax stays finite; the robot's attention ignores it anyway.
        pad = ~visible
        pad[~visible.any(dim=1), 0] = False
        hh, _ = self.hh(p, p, p, key_padding_mask=pad, need_weights=False)
        p = self.norm(p + hh)
        r = self.robot(robot)
        q = self.q(r).view(b, self.heads, 1, self.dk)
        k, v = self.kv(p).view(b, n, 2, self.heads, self.dk).permute(2, 0, 3, 1, 4)
        scores = (q @ k.transpose(-1, -2)) / math.sqrt(self.dk)
        scores = scores.masked_fill(~visible[:, None, None, :], NEG)
        att = torch.softmax(scores, dim=-1) * visible[:, None, None, :].to(scores.dtype)
        return torch.cat([r, (att @ v).reshape(b, -1)], dim=-1)


def encoder_for(
    algo: str, robot_dim: int, ped_dim: int, d: int, heads: int
) -> GstEncoder | GraphAttentionEncoder:
    return (
        GstEncoder(robot_dim, ped_dim, d, heads)
        if algo == "gstrl"
        else GraphAttentionEncoder(robot_dim, ped_dim, d, heads)
    )


def ped_tokens(obs: dict[str, torch.Tensor]) -> torch.Tensor:
    """Person features, with GST-RL's predictions appended when present."""
    return torch.cat([obs["peds"], obs["pred"]], dim=-1) if "pred" in obs else obs["peds"]


def sb3_extractor_class():
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class NavExtractor(BaseFeaturesExtractor):
        def __init__(self, observation_space, algo: str, d: int = 64, heads: int = 4) -> None:
            ped_dim = observation_space["peds"].shape[1] + (
                observation_space["pred"].shape[1] if "pred" in observation_space.spaces else 0
            )
            enc = encoder_for(algo, observation_space["robot"].shape[0], ped_dim, d, heads)
            super().__init__(observation_space, features_dim=enc.out_dim)
            self.encoder = enc

        def forward(self, obs):
            return self.encoder(obs["robot"], ped_tokens(obs), obs["mask"])

    return NavExtractor


class NavPolicyNet(nn.Module):
    """Deployable actor: encoder (+ LSTM for DS-RNN) + policy MLP + mean action (deterministic)."""

    def __init__(self, meta: dict[str, Any]) -> None:
        super().__init__()
        self.meta = meta
        self.encoder = encoder_for(
            meta["algo"], meta["robot_dim"], meta["ped_dim"], meta["d"], meta["heads"]
        )
        last = self.encoder.out_dim
        self.lstm = nn.LSTM(last, meta["lstm"], batch_first=False) if meta["lstm"] else None
        if self.lstm is not None:
            last = meta["lstm"]
        layers: list[nn.Module] = []
        for w in meta["pi"]:
            layers += [nn.Linear(last, w), nn.ReLU()]
            last = w
        self.pi = nn.Sequential(*layers)
        self.action = nn.Linear(last, 2)

    def initial_state(self, batch: int = 1):
        if self.lstm is None:
            return None
        z = torch.zeros(1, batch, self.meta["lstm"])
        return (z, z.clone())

    def forward(self, obs: dict[str, torch.Tensor], state=None):
        x = self.encoder(obs["robot"], ped_tokens(obs), obs["mask"])
        if self.lstm is not None:
            y, state = self.lstm(x[None], state)
            x = y[0]
        return torch.clamp(self.action(self.pi(x)), -1.0, 1.0), state

    @classmethod
    def from_sb3(cls, model, algo: str, d: int, heads: int, pi: list[int]) -> NavPolicyNet:
        space = model.observation_space
        ped_dim = space["peds"].shape[1] + (space["pred"].shape[1] if "pred" in space.spaces else 0)
        pol = model.policy
        lstm = int(pol.lstm_actor.hidden_size) if hasattr(pol, "lstm_actor") else 0
        meta = {"algo": algo, "robot_dim": int(space["robot"].shape[0]), "ped_dim": int(ped_dim), "d": int(d),
                "heads": int(heads), "pi": [int(w) for w in pi], "lstm": lstm,
                "obs_keys": sorted(space.spaces)}  # fmt: skip
        net = cls(meta)
        extractor = (
            pol.pi_features_extractor
            if hasattr(pol, "pi_features_extractor")
            else pol.features_extractor
        )
        net.encoder.load_state_dict(extractor.encoder.state_dict())
        if net.lstm is not None:
            net.lstm.load_state_dict(pol.lstm_actor.state_dict())
        net.pi.load_state_dict(pol.mlp_extractor.policy_net.state_dict())
        net.action.load_state_dict(pol.action_net.state_dict())
        return net


def weights_path(algo: str) -> Path:
    return WEIGHTS_DIR / f"{algo}_policy.pt"


def save(net: NavPolicyNet, path: Path, extra: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": "ohsn.nav/1", "meta": net.meta, "state": net.state_dict(), **extra}, path)


def load(algo: str, path: Path | None = None) -> NavPolicyNet:
    path = Path(path or paths.shipped(weights_path(algo)))
    fix = f"ohsn train {algo}"
    if not path.exists():
        raise WeightsError(f"{algo} weights not found: {path}. Regenerate them with `{fix}`.")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        if payload.get("format") != "ohsn.nav/1" or payload["meta"]["algo"] != algo:
            raise ValueError(f"not an ohsn.nav/1 {algo} checkpoint")
        net = NavPolicyNet(payload["meta"])
        net.load_state_dict(payload["state"])
    except Exception as exc:
        raise WeightsError(f"{algo} weights at {path} are corrupt or incompatible ({short_reason(exc)}). "
                           f"Regenerate them with `{fix}`.") from None  # fmt: skip
    net.eval().requires_grad_(False)  # an inference model: no autograd graph
    return net
