"""n-step returns: one env's stream of transitions turned into n-step transitions."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

__all__ = ["NStepWindow"]


class NStepWindow:
    """The last ``n`` steps of one env's episode; emits ``(obs, action, R, next_obs, terminated, discount)``.

    ``R = r_t + gamma r_{t+1} + ... + gamma^{m-1} r_{t+m-1}`` and ``discount = gamma^m``, with
    ``m = n``, or fewer when the episode ends inside the window: then every remaining step is
    emitted with the episode's last observation. After a termination there is no bootstrap
    (``terminated`` is passed on); after a truncation the target bootstraps from the last
    observation with ``gamma^m``. A CAV that leaves inside the window (exit, collision) is absent
    from ``next_obs``, so it bootstraps nothing, as in the 1-step case.

    Args:
        n: steps per return (``n >= 1``).
        gamma: the discount.
    """

    def __init__(self, n: int, gamma: float) -> None:
        if n < 1:
            raise ValueError(f"n must be at least 1, got {n}")
        self.n, self.gamma = n, float(gamma)
        self.window: deque[tuple[Any, Any, Any]] = deque()

    def clear(self) -> None:
        """A new episode starts (the previous one's last steps, if any, are dropped)."""
        self.window.clear()

    def push(self, obs, action, reward, next_obs, terminated: bool, truncated: bool) -> list[tuple]:
        # a scalar (the shared reward) or one reward per CAV
        self.window.append((obs, action, float(reward) if np.ndim(reward) == 0 else np.asarray(reward, np.float64)))
        if terminated or truncated:
            return [self._emit(next_obs, terminated) for _ in range(len(self.window))]
        if len(self.window) == self.n:
            return [self._emit(next_obs, False)]
        return []

    def _emit(self, next_obs, terminated: bool) -> tuple:
        ret, discount = 0.0, 1.0
        for _, _, r in self.window:
            ret += discount * r
            discount *= self.gamma
        obs, action, _ = self.window.popleft()
        return obs, action, ret, next_obs, terminated, discount
