"""A preallocated ring buffer of fixed-shape observation arrays."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from gymnasium import spaces

__all__ = ["ReplayBuffer"]


class ReplayBuffer:
    """Uniform-sampling replay of ``(obs, action, reward, next_obs, terminated)``.

    Arrays for every stored key are allocated once (``np.zeros``: pages are only
    touched as the buffer fills, so a 1e6 capacity costs memory in proportion to
    what is stored). Only the observation keys a network reads are kept.

    Args:
        capacity: transitions kept; the oldest are overwritten.
        observation_space: the env's ``Dict`` space (shapes and dtypes).
        keys: observation keys to store.
        n_agents: actions per transition.
        seed: seed of the sampling generator.
        store_discount: also keep each transition's bootstrap discount (``discount``, e.g.
            ``gamma^m`` of an m-step return) and return it in batches (default ``False``).
        per_agent_reward: rewards are ``(n_agents,)``, one per CAV, instead of one shared scalar
            (default ``False``).
    """

    def __init__(self, capacity: int, observation_space: spaces.Dict, keys: Sequence[str], n_agents: int,
                 seed: int | None = None, store_discount: bool = False, per_agent_reward: bool = False) -> None:
        if capacity < 1:
            raise ValueError(f"buffer capacity must be positive, got {capacity}")
        unknown = [k for k in keys if k not in observation_space.spaces]
        if unknown:
            raise KeyError(f"observation keys {unknown} are not in the env's observation space "
                           f"{sorted(observation_space.spaces)}")
        self.capacity, self.keys = int(capacity), tuple(keys)

        def alloc(key):
            space = observation_space[key]
            return np.zeros((self.capacity, *space.shape), space.dtype)

        self.obs = {k: alloc(k) for k in self.keys}
        self.next_obs = {k: alloc(k) for k in self.keys}
        self.action = np.zeros((self.capacity, n_agents), np.int64)
        self.reward = np.zeros((self.capacity, n_agents) if per_agent_reward else self.capacity, np.float32)
        self.terminated = np.zeros(self.capacity, bool)
        self.discount = np.zeros(self.capacity, np.float32) if store_discount else None
        self.pos = 0
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, obs: dict, action: np.ndarray, reward, next_obs: dict, terminated: bool,
            discount: float | None = None) -> None:
        i = self.pos
        for k in self.keys:
            self.obs[k][i] = obs[k]
            self.next_obs[k][i] = next_obs[k]
        self.action[i] = action
        self.reward[i] = reward
        self.terminated[i] = terminated
        if self.discount is not None:
            if discount is None:
                raise ValueError("this buffer stores discounts: add(..., discount=...)")
            self.discount[i] = discount
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> dict:
        """A batch of torch tensors: ``obs`` and ``next_obs`` dicts, ``action``, ``reward``, ``terminated``."""
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        return self._gather(self.rng.integers(0, self.size, batch_size))

    def _gather(self, idx: np.ndarray) -> dict:
        batch = {
            "obs": {k: torch.from_numpy(self.obs[k][idx]) for k in self.keys},
            "next_obs": {k: torch.from_numpy(self.next_obs[k][idx]) for k in self.keys},
            "action": torch.from_numpy(self.action[idx]),
            "reward": torch.from_numpy(self.reward[idx]),
            "terminated": torch.from_numpy(self.terminated[idx]),
        }
        if self.discount is not None:
            batch["discount"] = torch.from_numpy(self.discount[idx])
        return batch
