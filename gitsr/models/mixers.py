"""Value-factorisation mixers: each CAV's chosen-action Q-value in, the team's Q-value out.

A mixer reads the per-CAV values ``q`` ``(B, C)`` (of the CAVs present: ``obs["agent_mask"]``) and,
where it needs one, the scene of the same observation; it is monotonic in every CAV's value, so that each
CAV's greedy action is the team's greedy joint action (the decentralised policy of QMIX).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["VDNMixer", "QMixer", "scene_summary", "masked_mean_max"]


def masked_mean_max(x: Tensor, present: Tensor) -> tuple[Tensor, Tensor]:
    """The mean and the max over dim 1 of the rows of ``x`` ``(B, N, D)`` where ``present`` ``(B, N)``, each
    ``(B, D)``; zeros where no row is present."""
    present = present.bool().unsqueeze(-1)
    count = present.sum(1).clamp(min=1)
    mean = x.masked_fill(~present, 0.0).sum(1) / count
    top = x.masked_fill(~present, -torch.inf).max(1).values
    return mean, torch.where(torch.isfinite(top), top, 0.0)


def scene_summary(obs: dict[str, Tensor]) -> Tensor:
    """``(B, 2 F)``: the mean and the max of the present vehicles' feature rows (``features``,
    ``vehicle_mask``): a fixed-width scene state for any number of vehicles (zeros where none is present)."""
    return torch.cat(masked_mean_max(obs["features"].float(), obs["vehicle_mask"]), dim=-1)


class VDNMixer(nn.Module):
    r"""VDN (Sunehag et al., 2018, "Value-Decomposition Networks For Cooperative Multi-Agent Learning"):
    :math:`Q_{tot} = \sum_i m_i Q_i`, the sum over the present CAVs. No parameters, no scene.

    Shapes:
        - **input:** ``q`` ``(B, C)``, ``obs`` with ``agent_mask`` ``(B, C)``
        - **output:** ``(B,)``
    """

    obs_keys = ("agent_mask",)

    def forward(self, q: Tensor, obs: dict[str, Tensor]) -> Tensor:
        return (q * obs["agent_mask"].to(q.dtype)).sum(-1)


class QMixer(nn.Module):
    r"""QMIX (Rashid et al., 2018, "QMIX: Monotonic Value Function Factorisation for Deep Multi-Agent
    Reinforcement Learning"), for any number of CAVs.

    :math:`Q_{tot} = |w_2(s)|^\top \mathrm{elu}\big(\sum_i |W_1(s, x_i)|\, m_i Q_i + b_1(s)\big) + b_2(s)`:
    hypernetworks over the scene state ``s`` (:func:`scene_summary`: the mean and max of the present
    vehicles' features) give the mixing weights, made non-negative by ``abs``, so :math:`Q_{tot}` is
    monotonic in every :math:`Q_i`. The first layer's weights of CAV ``i`` also read its own feature row
    :math:`x_i` (CAV slots come first), so one mixer serves any number of CAVs (the paper's has one weight
    row per agent index). Absent CAVs (``m_i = 0``) contribute nothing.

    Args:
        embed_dim: width of the mixing layer (default ``32``).
        hidden_dim: hidden width of the hypernetworks (default ``64``).

    Shapes:
        - **input:** ``q`` ``(B, C)``, ``obs`` with ``features`` ``(B, N, F)``, ``vehicle_mask`` ``(B, N)``,
          ``agent_mask`` ``(B, C)``
        - **output:** ``(B,)``
    """

    obs_keys = ("features", "vehicle_mask", "agent_mask")

    def __init__(self, embed_dim: int = 32, hidden_dim: int = 64) -> None:
        super().__init__()
        if embed_dim < 1 or hidden_dim < 1:
            raise ValueError(f"embed_dim and hidden_dim must be positive, got {embed_dim}, {hidden_dim}")
        self.w1 = nn.Sequential(nn.LazyLinear(hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, embed_dim))
        self.b1 = nn.LazyLinear(embed_dim)
        self.w2 = nn.Sequential(nn.LazyLinear(hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, embed_dim))
        self.b2 = nn.Sequential(nn.LazyLinear(hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, 1))

    def forward(self, q: Tensor, obs: dict[str, Tensor]) -> Tensor:
        state = scene_summary(obs).to(q.dtype)  # (B, S)
        n = q.shape[1]
        own = obs["features"][:, :n].to(q.dtype)  # (B, C, F): each CAV's own row
        w1 = self.w1(torch.cat([state.unsqueeze(1).expand(-1, n, -1), own], dim=-1)).abs()  # (B, C, E)
        present = obs["agent_mask"].to(q.dtype)
        hidden = F.elu((w1 * (q * present).unsqueeze(-1)).sum(1) + self.b1(state))  # (B, E)
        return (self.w2(state).abs() * hidden).sum(-1) + self.b2(state).squeeze(-1)
