"""Target-network updaters: after each update, a hard copy every N updates or a soft (Polyak) step."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["HardUpdate", "SoftUpdate", "hard_copy"]


def hard_copy(online: nn.Module, target: nn.Module) -> None:
    """``target <- online``, every parameter and buffer."""
    target.load_state_dict(online.state_dict())


class HardUpdate:
    """``target <- online`` after every ``every``-th update (counted by the trainer's ``global_step``).

    Args:
        every: updates between copies (at least 1).
    """

    def __init__(self, every: int) -> None:
        if every < 1:
            raise ValueError(f"target_sync_every must be at least 1, got {every}")
        self.every = every

    def __call__(self, online: nn.Module, target: nn.Module, step: int) -> None:
        if step % self.every == 0:
            hard_copy(online, target)


class SoftUpdate:
    """``target <- tau * online + (1 - tau) * target`` after every update, parameter by parameter (buffers
    copied).

    Args:
        tau: in ``(0, 1]``.
    """

    def __init__(self, tau: float) -> None:
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {tau}")
        self.tau = tau

    @torch.no_grad()
    def __call__(self, online: nn.Module, target: nn.Module, step: int) -> None:
        params = dict(online.named_parameters())
        for name, p in target.named_parameters():
            p.lerp_(params[name], self.tau)
        for (_, b_t), (_, b_o) in zip(target.named_buffers(), online.named_buffers()):
            b_t.copy_(b_o)
