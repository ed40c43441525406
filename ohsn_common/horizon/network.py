"""The horizon policy network: attention of the robot node over the pedestrian nodes.

As in the DS-RNN / GST-RL family: embed the robot node and every pedestrian
node, let the robot attend over the visible people (masked), concatenate the
robot embedding with the attended context. PPO (stable-baselines3) adds its
MLP heads on top; for deployment the trained pieces are copied into
`HorizonPolicyNet`, a plain torch module that needs no SB3.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypedDict

import torch
from torch import nn

from ohsn_common import paths
from ohsn_common.errors import WeightsError, short_reason
from ohsn_common.interfaces.graph_encoder import GraphAttentionEncoder


def sb3_extractor_class():
    """The SB3 features extractor wrapping the encoder (imported lazily: SB3 is a train extra)."""
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class GraphExtractor(BaseFeaturesExtractor):
        def __init__(self, observation_space, d: int = 64, heads: int = 4) -> None:
            enc = GraphAttentionEncoder(
                observation_space["robot"].shape[0], observation_space["peds"].shape[1], d, heads
            )
            super().__init__(observation_space, features_dim=enc.out_dim)
            self.encoder = enc

        def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
            return self.encoder(obs["robot"], obs["peds"], obs["mask"])

    return GraphExtractor


class HorizonNetMeta(TypedDict):
    """The network's shape, saved beside its weights."""

    robot_dim: int
    ped_dim: int
    h_max: int
    d: int
    heads: int
    pi: list[int]


class HorizonPolicyNet(nn.Module):
    """Encoder + PPO's policy MLP + action logits; argmax is the horizon index (h - 1)."""

    def __init__(
        self, robot_dim: int, ped_dim: int, h_max: int, d: int, heads: int, pi: list[int]
    ) -> None:
        super().__init__()
        self.encoder = GraphAttentionEncoder(robot_dim, ped_dim, d, heads)
        layers: list[nn.Module] = []
        last = self.encoder.out_dim
        for width in pi:
            layers += [nn.Linear(last, width), nn.ReLU()]
            last = width
        self.pi = nn.Sequential(*layers)
        self.action = nn.Linear(last, h_max)
        # Plain ints: torch's weights_only loader refuses numpy scalars (gym's Discrete.n is one).
        self.meta: HorizonNetMeta = {
            "robot_dim": int(robot_dim),
            "ped_dim": int(ped_dim),
            "h_max": int(h_max),
            "d": int(d),
            "heads": int(heads),
            "pi": [int(w) for w in pi],
        }

    def forward(self, robot, peds, mask) -> torch.Tensor:
        return self.action(self.pi(self.encoder(robot, peds, mask)))

    @classmethod
    def from_sb3(cls, model, d: int, heads: int, pi: list[int]) -> HorizonPolicyNet:
        space = model.observation_space
        net = cls(
            space["robot"].shape[0], space["peds"].shape[1], model.action_space.n, d, heads, pi
        )
        pol = model.policy
        net.encoder.load_state_dict(pol.pi_features_extractor.encoder.state_dict())
        net.pi.load_state_dict(pol.mlp_extractor.policy_net.state_dict())
        net.action.load_state_dict(pol.action_net.state_dict())
        return net


WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "horizon_policy.pt"
REGENERATE = "ohsn train horizon"


def save(net: HorizonPolicyNet, path: Path, extra: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {"format": "ohsn.horizon/1", "meta": net.meta, "state": net.state_dict(), **extra}, path
    )


def load(path: Path | None = None) -> tuple[HorizonPolicyNet, dict[str, Any]]:
    path = Path(path or paths.shipped(WEIGHTS))
    if not path.exists():
        raise WeightsError(
            f"horizon policy weights not found: {path}. Regenerate them with `{REGENERATE}`."
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        if payload.get("format") != "ohsn.horizon/1":
            raise ValueError("not an ohsn.horizon/1 checkpoint")
        m = payload["meta"]
        net = HorizonPolicyNet(
            m["robot_dim"], m["ped_dim"], m["h_max"], m["d"], m["heads"], list(m["pi"])
        )
        net.load_state_dict(payload["state"])
    except Exception as exc:
        raise WeightsError(
            f"horizon policy weights at {path} are corrupt or incompatible ({short_reason(exc)}). "
            f"Regenerate them with `{REGENERATE}`."
        ) from None
    net.eval()
    return net, payload
