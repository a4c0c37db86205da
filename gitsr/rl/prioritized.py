"""Prioritized experience replay (Schaul et al., 2016), proportional, on a sum tree."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from gymnasium import spaces

from gitsr.rl.replay import ReplayBuffer

__all__ = ["SumTree", "PrioritizedReplayBuffer"]


class SumTree:
    """Priorities in the leaves of a binary tree whose nodes hold the sums below them.

    Sampling (``find``) and updating are O(log N) per item, vectorized over a batch with NumPy.

    Args:
        capacity: leaves.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.depth = max(int(np.ceil(np.log2(max(self.capacity, 2)))), 1)
        self.leaves = 1 << self.depth
        self.tree = np.zeros(2 * self.leaves, np.float64)  # node k's children: 2k, 2k + 1; the root is 1

    @property
    def total(self) -> float:
        return float(self.tree[1])

    def update(self, index: np.ndarray, priority: np.ndarray) -> None:
        node = np.asarray(index, np.int64) + self.leaves
        self.tree[node] = priority  # a repeated index keeps its last priority
        node = np.unique(node // 2)
        while node[0] >= 1:
            self.tree[node] = self.tree[2 * node] + self.tree[2 * node + 1]
            if node[0] == 1:
                break
            node = np.unique(node // 2)

    def get(self, index: np.ndarray) -> np.ndarray:
        return self.tree[np.asarray(index, np.int64) + self.leaves]

    def find(self, mass: np.ndarray) -> np.ndarray:
        """For each ``mass`` in ``[0, total)``, the leaf where the cumulative sum passes it."""
        node = np.ones(len(mass), np.int64)
        mass = np.asarray(mass, np.float64).copy()
        for _ in range(self.depth):
            left = 2 * node
            go_right = mass >= self.tree[left]
            mass = np.where(go_right, mass - self.tree[left], mass)
            node = np.where(go_right, left + 1, left)
        return np.minimum(node - self.leaves, self.capacity - 1)


class PrioritizedReplayBuffer(ReplayBuffer):
    """A :class:`ReplayBuffer` that samples transition ``i`` with probability ``p_i^alpha / sum_k p_k^alpha``.

    New transitions get the largest priority seen so far, so each is sampled at least once
    soon. A batch also carries ``indices`` and ``weights``, the importance-sampling weights
    ``(N P(i))^-beta`` divided by the batch's largest (so at most 1), which the loss multiplies
    in; :meth:`update_priorities` sets ``p_i = |TD error_i| + eps``.

    Args:
        capacity, observation_space, keys, n_agents, seed, store_discount, per_agent_reward: as
            :class:`ReplayBuffer`.
        alpha: how much the priorities count (default ``0.6``; ``0`` is uniform).
        eps: added to every priority, so none is zero (default ``1e-3``).
    """

    def __init__(self, capacity: int, observation_space: spaces.Dict, keys: Sequence[str], n_agents: int,
                 seed: int | None = None, store_discount: bool = False, per_agent_reward: bool = False,
                 alpha: float = 0.6, eps: float = 1e-3) -> None:
        super().__init__(capacity, observation_space, keys, n_agents, seed, store_discount, per_agent_reward)
        if alpha < 0 or eps <= 0:
            raise ValueError(f"need alpha >= 0 and eps > 0, got alpha={alpha}, eps={eps}")
        self.alpha, self.eps = float(alpha), float(eps)
        self.tree = SumTree(self.capacity)
        self.max_priority = 1.0
        self.beta = 0.4  # set by the datamodule's schedule

    def add(self, obs: dict, action: np.ndarray, reward, next_obs: dict, terminated: bool,
            discount: float | None = None) -> None:
        i = self.pos
        super().add(obs, action, reward, next_obs, terminated, discount)
        self.tree.update(np.array([i]), np.array([self.max_priority ** self.alpha]))

    def sample(self, batch_size: int) -> dict:
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        total = self.tree.total
        # stratified: one draw in each of batch_size equal slices of the total priority mass
        mass = (np.arange(batch_size) + self.rng.random(batch_size)) * (total / batch_size)
        idx = self.tree.find(np.minimum(mass, np.nextafter(total, 0)))
        p = self.tree.get(idx) / total
        weights = (self.size * p) ** -self.beta
        weights /= weights.max()
        batch = self._gather(idx)
        batch["indices"] = torch.from_numpy(idx)
        batch["weights"] = torch.from_numpy(weights.astype(np.float32))
        return batch

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        priority = np.abs(np.asarray(td_errors, np.float64)) + self.eps
        self.max_priority = max(self.max_priority, float(priority.max()))
        self.tree.update(np.asarray(indices), priority ** self.alpha)
