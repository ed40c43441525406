"""The spatio-temporal Transformer of the paper's section III-B (eqs 1–4).

Per layer: a spatial block (InterAttention among the agents of each time
step, weighted by the edges E_t that the Gumbel-Softmax selector samples from
log(A_t + eps), eq 1–3) and a temporal block (attention over the window for
each agent). Then temporal mean pooling over observed steps and an MLP with
softmax: P(cooperative) per person. The robot is an agent (flagged) because
cooperative people are recognised by how they react to it.

Masks make padding inert: a padded agent is never attended to and its edges
are zero, so adding one changes nobody's output; no positional encoding over
agents, so permuting people permutes the outputs.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from ohsn_common import paths
from ohsn_common.coop.config import CoopModelConfig
from ohsn_common.coop.features import POS_SCALE
from ohsn_common.errors import WeightsError, short_reason

NEG = -1e9  # finite "minus infinity": fully masked rows stay finite


class EdgeSelector(nn.Module):
    """Eq 1: E = Gumbel-Softmax(log(A + eps), T_c), with a learnable affine map of the logits.

    Binary per edge ({on, off}); training samples (soft, reparametrised),
    inference uses the noise-free probability, so it is deterministic.
    """

    def __init__(self, cfg: CoopModelConfig) -> None:
        super().__init__()
        self.eps = cfg.epsilon
        self.temperature = cfg.temperature
        self.gain = nn.Parameter(torch.tensor(1.0))
        self.bias = nn.Parameter(torch.tensor(2.0))

    def forward(self, adj: torch.Tensor) -> torch.Tensor:
        on = self.gain * torch.log(adj + self.eps) + self.bias
        if self.training:
            g = -torch.log(-torch.log(torch.rand_like(on).clamp(1e-9, 1 - 1e-9)))
            g_off = -torch.log(-torch.log(torch.rand_like(on).clamp(1e-9, 1 - 1e-9)))
            logit = (on + g - g_off) / self.temperature
        else:
            logit = on / self.temperature
        edges = torch.sigmoid(logit)  # the "on" entry of a two-way softmax
        return edges * (adj > 0).to(edges.dtype)  # no edge where either agent is unobserved


def softmax_last(x: torch.Tensor) -> torch.Tensor:
    """Softmax over the last axis. torch's CPU kernel is ~3x slower than this on short
    rows (the temporal attention's L = 8); on longer rows it is the faster one."""
    if x.shape[-1] > 16:
        return torch.softmax(x, dim=-1)
    e = (x - x.amax(dim=-1, keepdim=True)).exp()
    return e / e.sum(dim=-1, keepdim=True)


class InterAttention(nn.Module):
    """softmax(QKᵀ/√d_k) ⊙ E · V with multiple heads (eq 2); E=None gives plain attention."""

    def __init__(self, d: int, heads: int) -> None:
        super().__init__()
        self.h = heads
        self.dk = d // heads
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)

    def forward(
        self, x: torch.Tensor, key_mask: torch.Tensor, edges: torch.Tensor | None
    ) -> torch.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.h, self.dk).permute(2, 0, 3, 1, 4)
        scores = (q @ k.transpose(-1, -2)) / math.sqrt(self.dk)
        scores = scores.masked_fill(~key_mask[:, None, None, :], NEG)
        att = softmax_last(scores)
        if edges is not None:
            att = att * edges[:, None]
        return self.out((att @ v).transpose(1, 2).reshape(b, n, d))


class Block(nn.Module):
    """H = FFN(X + InterAttention(X W_Q, X W_K, X W_V, E)) (eq 3), with norms and residuals."""

    def __init__(self, cfg: CoopModelConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.att = InterAttention(d, cfg.heads)
        self.norm1 = nn.LayerNorm(d)
        self.ffn = nn.Sequential(nn.Linear(d, cfg.ffn), nn.GELU(), nn.Linear(cfg.ffn, d))
        self.norm2 = nn.LayerNorm(d)
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x, key_mask, edges=None):
        x = self.norm1(x + self.drop(self.att(x, key_mask, edges)))
        return self.norm2(x + self.drop(self.ffn(x)))


class CoopTransformer(nn.Module):
    def __init__(self, cfg: CoopModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.embed = nn.Sequential(nn.Linear(cfg.n_features, d), nn.GELU(), nn.Linear(d, d))
        self.time = nn.Parameter(torch.zeros(cfg.window, d))
        nn.init.normal_(self.time, std=0.1)
        self.selectors = nn.ModuleList(EdgeSelector(cfg) for _ in range(cfg.layers))
        self.spatial = nn.ModuleList(Block(cfg) for _ in range(cfg.layers))
        self.temporal = nn.ModuleList(Block(cfg) for _ in range(cfg.layers))
        self.head = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, 2))

    def adjacency(self, feats: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """A_t = exp(-(d_ij / scale)^2) among agents observed at step t, 1 on the diagonal."""
        p = feats[..., 0:2] * POS_SCALE
        d2 = ((p[..., :, None, :] - p[..., None, :, :]) ** 2).sum(-1)
        adj = torch.exp(-d2 / self.cfg.adjacency_scale**2)
        both = mask[..., :, None] & mask[..., None, :]
        return adj * both.to(adj.dtype)

    def forward(self, feats: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """feats (B, L, N, F), mask (B, L, N) bool -> logits (B, N, 2)."""
        b, L, n, _ = feats.shape
        x = self.embed(feats) + self.time[None, :, None, :]
        adj = self.adjacency(feats, mask)
        for sel, sp, tp in zip(self.selectors, self.spatial, self.temporal):
            edges = sel(adj.reshape(b * L, n, n))
            x = sp(x.reshape(b * L, n, -1), mask.reshape(b * L, n), edges).view(b, L, n, -1)
            xt = x.transpose(1, 2).reshape(b * n, L, -1)
            mt = mask.transpose(1, 2).reshape(b * n, L)
            x = tp(xt, mt).view(b, n, L, -1).transpose(1, 2)
        w = mask.to(x.dtype)[..., None]
        pooled = (x * w).sum(dim=1) / w.sum(dim=1).clamp(min=1.0)  # mean over observed steps
        return self.head(pooled)

    def probs(self, feats, mask) -> torch.Tensor:
        """P(cooperative) of every agent (B, N); agent 0 (the robot) is meaningless."""
        return F.softmax(self.forward(feats, mask), dim=-1)[..., 1]


# -- weights on disk ----------------------------------------------------------------

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "coop_transformer.pt"
REGENERATE = "ohsn train coop"


def sha256_of(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def save(model: CoopTransformer, path: Path, extra: dict[str, Any]) -> str:
    payload = {"format": "ohsn.coop/1", "config": model.cfg.to_dict(), "state": model.state_dict()}
    payload.update(extra)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, path)
    return sha256_of(path)


def load(path: Path | None = None) -> CoopTransformer:
    """Load shipped or trained weights; a clear error names the file and how to rebuild it."""
    path = Path(path or paths.shipped(DEFAULT_WEIGHTS))
    if not path.exists():
        raise WeightsError(
            f"Stage I weights not found: {path}. Regenerate them with `{REGENERATE}`."
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(payload, dict) or payload.get("format") != "ohsn.coop/1":
            raise ValueError("not an ohsn.coop/1 checkpoint")
        model = CoopTransformer(CoopModelConfig(**payload["config"]))
        model.load_state_dict(payload["state"])
    except Exception as exc:  # any unpickling/shape problem means the file is unusable
        raise WeightsError(
            f"Stage I weights at {path} are corrupt or incompatible ({short_reason(exc)}). "
            f"Regenerate them with `{REGENERATE}`."
        ) from None
    model.eval()
    return model
