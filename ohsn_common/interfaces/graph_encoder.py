"""The graph-attention encoder of the robot and pedestrian nodes, shared by the horizon policy
and the learned baselines (torch)."""

from __future__ import annotations

import math

import torch
from torch import nn

NEG = -1e9


class GraphAttentionEncoder(nn.Module):
    def __init__(self, robot_dim: int, ped_dim: int, d: int = 64, heads: int = 4) -> None:
        super().__init__()
        self.robot = nn.Sequential(nn.Linear(robot_dim, d), nn.ReLU(), nn.Linear(d, d), nn.ReLU())
        self.ped = nn.Sequential(nn.Linear(ped_dim, d), nn.ReLU(), nn.Linear(d, d), nn.ReLU())
        self.heads = heads
        self.dk = d // heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.out_dim = 2 * d

    def forward(self, robot: torch.Tensor, peds: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b, n, _ = peds.shape
        r = self.robot(robot)  # (B, d)
        p = self.ped(peds)  # (B, N, d)
        q = self.q(r).view(b, self.heads, 1, self.dk)
        k, v = self.kv(p).view(b, n, 2, self.heads, self.dk).permute(2, 0, 3, 1, 4)
        scores = (q @ k.transpose(-1, -2)) / math.sqrt(self.dk)  # (B, H, 1, N)
        visible = mask > 0.5
        scores = scores.masked_fill(~visible[:, None, None, :], NEG)
        att = torch.softmax(scores, dim=-1) * visible[:, None, None, :].to(scores.dtype)
        ctx = (att @ v).reshape(b, -1)  # nobody visible -> zero context
        return torch.cat([r, ctx], dim=-1)
