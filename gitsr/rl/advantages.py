"""Advantage estimation of on-policy learners: generalized advantage estimation over collected rollouts, and the
running normalisation of value targets."""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = ["gae", "ValueNorm"]


def gae(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray, continues: np.ndarray, gamma: float,
        lam: float, valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""Generalized advantage estimation (Schulman et al., 2016, "High-Dimensional Continuous Control Using
    Generalized Advantage Estimation").

    ``delta_t = r_t + gamma * V'_t - V_t`` and ``A_t = delta_t + gamma * lam * c_t * A_{t+1}``, with ``V'_t`` the
    value of what follows step ``t`` (``0`` where nothing does: a termination, a CAV gone from the scene; the
    value of the last observation where an episode was truncated or the rollout ends) and ``c_t`` whether the
    same trajectory goes on at ``t + 1`` (not where an episode ended or a CAV left; ``A_T`` past the last step
    is 0 whatever ``c`` says there). The returns (the critic's targets) are ``A + V``. A step that is not
    ``valid`` (nothing is known of what followed it: its env's worker died) has advantage 0, and the step
    before it, which continues into it, bootstraps from its value.

    Args:
        rewards, values, next_values: ``(T, ...)``, time first; any trailing shape (envs, CAVs).
        continues: ``(T, ...)``, true where step ``t + 1`` continues step ``t``'s trajectory.
        gamma: discount. lam: the estimator's ``lambda`` (``0``: one-step TD errors, ``1``: Monte Carlo).
        valid: ``(T, ...)`` (broadcast), default every step.

    Shapes:
        - **output:** ``(advantages, returns)``, both ``(T, ...)``.
    """
    if not (0.0 <= gamma <= 1.0 and 0.0 <= lam <= 1.0):
        raise ValueError(f"gamma and lambda must be in [0, 1], got {gamma}, {lam}")
    rewards, values = np.asarray(rewards, np.float64), np.asarray(values, np.float64)
    deltas = rewards + gamma * np.asarray(next_values, np.float64) - values
    decay = gamma * lam * np.asarray(continues, np.float64)
    if valid is not None:
        valid = np.broadcast_to(np.asarray(valid, bool), deltas.shape)
        deltas, decay = np.where(valid, deltas, 0.0), np.where(valid, decay, 0.0)
    advantages = np.empty_like(deltas)
    running = np.zeros(deltas.shape[1:])
    for t in range(deltas.shape[0] - 1, -1, -1):
        running = deltas[t] + decay[t] * running
        advantages[t] = running
    return advantages.astype(np.float32), (advantages + values).astype(np.float32)


class ValueNorm(torch.nn.Module):
    r"""Running normalisation of value targets (MAPPO's "value normalisation", Yu et al., 2022): the critic
    learns ``(R - mean) / std`` and its outputs are mapped back with :meth:`denormalize`, so that the value loss
    and the value clip have one scale whatever the reward's.

    ``mean`` and ``mean of squares`` are exponential averages (``beta``) of each update's targets, debiased
    as Adam's moments are; they are buffers, saved in checkpoints.

    Args:
        beta: (default ``0.99999``, MAPPO's).
        min_var: the smallest variance (default ``1e-2``, MAPPO's): before the targets have spread, a tiny
            variance would blow the normalised targets up.
        eps: the smallest debiasing term (default ``1e-5``): the moments of no update yet are 0, not 0 / 0.
    """

    mean: torch.Tensor
    mean_sq: torch.Tensor
    debias: torch.Tensor

    def __init__(self, beta: float = 0.99999, min_var: float = 1e-2, eps: float = 1e-5) -> None:
        super().__init__()
        if not 0.0 < beta < 1.0:
            raise ValueError(f"beta must be in (0, 1), got {beta}")
        if not (math.isfinite(min_var) and min_var > 0) or not (math.isfinite(eps) and eps > 0):
            raise ValueError(f"min_var and eps must be finite and > 0, got {min_var}, {eps}")
        self.beta, self.min_var, self.eps = beta, min_var, eps
        self.register_buffer("mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean_sq", torch.zeros((), dtype=torch.float64))
        self.register_buffer("debias", torch.zeros((), dtype=torch.float64))

    def stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        debias = self.debias.clamp(min=self.eps)
        mean, mean_sq = self.mean / debias, self.mean_sq / debias
        return mean, (mean_sq - mean ** 2).clamp(min=self.min_var).sqrt()

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Fold the targets ``x`` (any shape, at least one value) into the running moments."""
        x = x.detach().double()
        self.mean.mul_(self.beta).add_((1 - self.beta) * x.mean())
        self.mean_sq.mul_(self.beta).add_((1 - self.beta) * (x ** 2).mean())
        self.debias.mul_(self.beta).add_(1 - self.beta)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, std = self.stats()
        return ((x.double() - mean) / std).to(x.dtype)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, std = self.stats()
        return (x.double() * std + mean).to(x.dtype)
