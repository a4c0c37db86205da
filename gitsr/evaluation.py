"""Evaluate a policy on the off-ramp env: the paper's four metrics, mean and spread over episodes."""

from __future__ import annotations

from typing import Any, Callable, Iterable

import numpy as np

__all__ = ["RandomPolicy", "KeepPolicy", "GreedyPolicy", "run_episodes", "summarize", "evaluate_reference",
           "evaluate_checkpoint", "METRICS"]

METRICS = ("success_rate", "collisions", "mean_speed", "return")

Policy = Callable[[dict[str, np.ndarray]], np.ndarray]


class RandomPolicy:
    """Uniformly random actions for every CAV, from its own seeded generator."""

    def __init__(self, n_cavs: int, seed: int | None = None) -> None:
        self.n_cavs = n_cavs
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.rng.integers(0, 9, self.n_cavs)


class KeepPolicy:
    """Keep lane, keep speed. With ``cav_control="sumo"`` the env ignores actions: this fills the slot."""

    def __init__(self, n_cavs: int) -> None:
        self.action = np.full(n_cavs, 4)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.action


class GreedyPolicy:
    """The greedy policy of a trained :class:`gitsr.rl.MADQN` (no exploration)."""

    def __init__(self, module) -> None:
        self.module = module.eval()
        self.rng = np.random.default_rng(0)  # unused at epsilon 0; act() wants one

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.module.act(obs, 0.0, self.rng)


def run_episodes(env, policy: Policy, seeds: Iterable[int]) -> list[dict[str, float]]:
    """One episode per seed; returns each episode's ``info["metrics"]``."""
    results = []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        steps = 0
        while True:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            steps += 1
            if terminated or truncated:
                results.append(dict(info["metrics"], steps=steps, truncated=truncated))
                break
    return results


def summarize(per_episode: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Mean, standard deviation, min and max of each metric over episodes."""
    out = {}
    for name in METRICS:
        values = np.array([m[name] for m in per_episode], dtype=float)
        out[name] = {"mean": float(values.mean()), "std": float(values.std()),
                     "min": float(values.min()), "max": float(values.max())}
    return out


def evaluate_reference(policy: str, episodes: int, seed: int, env_kwargs: dict[str, Any] | None = None) -> dict:
    """Evaluate a reference policy: ``"random"`` or ``"sumo"`` (SUMO drives the CAVs to their exits).

    Episode ``k`` runs on seed ``seed + k``; the random policy draws from its own generator seeded
    with ``seed``, so the same arguments give the same figures.
    """
    from gitsr.envs import HighwayOffRampEnv

    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    env_kwargs = dict(env_kwargs or {})
    if policy == "sumo":
        env_kwargs["cav_control"] = "sumo"
    elif policy != "random":
        raise ValueError(f"unknown reference policy {policy!r}; choose 'random' or 'sumo'")
    env = HighwayOffRampEnv(**env_kwargs)
    try:
        act = RandomPolicy(env.n_cavs, seed) if policy == "random" else KeepPolicy(env.n_cavs)
        per_episode = run_episodes(env, act, range(seed, seed + episodes))
    finally:
        env.close()
    return {"policy": policy, "episodes": episodes, "seed": seed, "metrics": summarize(per_episode),
            "per_episode": per_episode}


def evaluate_checkpoint(path: str, episodes: int, seed: int) -> dict:
    """Evaluate the greedy policy of a ``gitsr fit`` checkpoint on the env it was trained on.

    Seeds ``seed .. seed + episodes - 1`` must stay below ``2**30``: training episodes are
    seeded from ``[2**30, 2**31)``, so evaluation never replays a training episode.
    """
    from pathlib import Path

    import gymnasium as gym
    import torch

    import gitsr
    from gitsr.rl import MADQN
    from gitsr.rl.data import TRAIN_SEED_OFFSET

    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if not 0 <= seed or seed + episodes > TRAIN_SEED_OFFSET:
        raise ValueError(f"evaluation seeds must lie in [0, 2**30): training episodes use [2**30, 2**31)")
    if not Path(path).is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    data = checkpoint.get("datamodule_hyper_parameters") or {}
    module = MADQN.load_from_checkpoint(path, map_location="cpu")
    env = gym.make(data.get("env_id", gitsr.ENV_ID), **(data.get("env_kwargs") or {}))
    try:
        per_episode = run_episodes(env, GreedyPolicy(module), range(seed, seed + episodes))
    finally:
        env.close()
    return {"policy": f"checkpoint:{path}", "episodes": episodes, "seed": seed, "metrics": summarize(per_episode),
            "per_episode": per_episode}
