"""Experience of on-policy learners: rollouts of the current policy, their advantages, and minibatches over them."""

from __future__ import annotations

import math
from typing import Any, Callable, Iterator

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset

from gitsr.rl.advantages import gae
from gitsr.rl.collector import Collector
from gitsr.rl.data import check_learner_on_env

__all__ = ["RolloutDataModule", "RolloutStream", "Rollout", "NO_UPDATE"]

#: the batch after a rollout's last minibatch: the learner skips it (see :class:`RolloutStream`)
NO_UPDATE: dict = {"no_update": True}


class Rollout:
    """``steps`` lockstep steps of ``n_envs`` envs: what the policy saw and did, and what followed.

    Per step ``t`` and env ``n``: the observation's keys, each CAV's action, log-probability and value (the
    critic's output, on its own scale), the reward (shared, or each CAV's with ``per_cav_reward``), whether the
    episode terminated or was truncated there, on truncation the critic's output for the last observation (what
    each CAV's return bootstraps from) and which CAVs are in it (``bootstrap_present``: only those bootstrap),
    and whether the step is ``valid`` (its outcome came: not where the env's worker died).
    """

    def __init__(self, steps: int, n_envs: int, per_cav_reward: bool = False) -> None:
        self.steps, self.n_envs, self.per_cav_reward, self.t = steps, n_envs, per_cav_reward, 0
        self.obs: dict[str, np.ndarray] = {}
        self.arrays: dict[str, np.ndarray] = {}

    def _allocate(self, obs: dict[str, np.ndarray], keys: tuple[str, ...], n_cavs: int) -> None:
        T, N, C = self.steps, self.n_envs, n_cavs
        self.obs = {k: np.zeros((T, *obs[k].shape), obs[k].dtype) for k in keys}
        self.arrays = {"action": np.zeros((T, N, C), np.int64), "log_prob": np.zeros((T, N, C), np.float32),
                       "value": np.zeros((T, N, C), np.float32), "bootstrap": np.zeros((T, N, C), np.float32),
                       "bootstrap_present": np.zeros((T, N, C), bool),
                       "reward": np.zeros((T, N, C) if self.per_cav_reward else (T, N), np.float32),
                       "terminated": np.zeros((T, N), bool), "done": np.zeros((T, N), bool),
                       "truncated": np.zeros((T, N), bool), "valid": np.zeros((T, N), bool)}

    def add_policy(self, obs: dict[str, np.ndarray], keys: tuple[str, ...], action: np.ndarray,
                   log_prob: np.ndarray, value: np.ndarray) -> None:
        """Step ``t``'s observations ``(N, ...)`` and what the policy did ``(N, C)``. Until its outcome is added,
        each env's step is not valid and ends its episode (what a worker that died leaves)."""
        if not self.obs:
            self._allocate(obs, keys, action.shape[-1])
        t, a = self.t, self.arrays
        for k in keys:
            self.obs[k][t] = obs[k]
        a["action"][t], a["log_prob"][t], a["value"][t] = action, log_prob, value
        a["bootstrap"][t], a["bootstrap_present"][t] = 0.0, False
        a["reward"][t], a["terminated"][t], a["done"][t], a["truncated"][t] = 0.0, False, True, False
        a["valid"][t] = False

    def add_outcome(self, n: int, reward, terminated: bool, truncated: bool) -> None:
        """What followed step ``t`` in env ``n``."""
        t, a = self.t, self.arrays
        a["reward"][t, n] = reward
        a["terminated"][t, n], a["truncated"][t, n] = terminated, truncated and not terminated
        a["done"][t, n] = terminated or truncated
        a["valid"][t, n] = True

    @property
    def full(self) -> bool:
        return self.t >= self.steps

    def advantages(self, last_values: np.ndarray, last_present: np.ndarray, gamma: float, lam: float,
                   to_value: Callable[[np.ndarray], np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """GAE per CAV (:func:`gitsr.rl.advantages.gae`), ``(T, N, C)`` advantages and returns.

        CAV ``i``'s trajectory goes on from step ``t`` to ``t + 1`` where its episode did not end and it is
        still in the scene at ``t + 1``; what follows its last step is worth the value of the next observation
        where it is still there (the rollout's end, a truncation), else nothing (a termination, or the CAV
        left the scene: it exited or crashed). A step that is not valid is out (advantage 0), and the step
        before it bootstraps from its value. ``to_value`` maps the critic's stored outputs (and
        ``last_values``) to values (the learner's value normalisation undone); default as they are.
        """
        a = self.arrays
        to_value = to_value or (lambda x: x)
        values, bootstrap = to_value(a["value"]), to_value(a["bootstrap"])
        present = self.obs["agent_mask"].astype(bool)  # (T, N, C)
        next_present = np.concatenate([present[1:], last_present[None].astype(bool)])
        next_values = np.concatenate([values[1:], to_value(last_values)[None]])
        done = a["done"][..., None]  # (T, N, 1)
        truncated = a["truncated"][..., None]
        # where an episode ended, the next row is the next episode's: a truncation bootstraps from its own value
        # (masked after to_value: a normalised 0 is not a value of 0)
        bootstraps = truncated & a["bootstrap_present"]
        next_values = np.where(done, np.where(bootstraps, bootstrap, 0.0), np.where(next_present, next_values, 0.0))
        continues = ~done & next_present
        reward = a["reward"]
        if reward.ndim == 2:  # the team reward, the same for every CAV
            reward = np.broadcast_to(reward[..., None], present.shape)
        return gae(reward, values, next_values, continues, gamma, lam, valid=a["valid"][..., None])


class RolloutStream(IterableDataset):
    """One training episode per iteration, as :class:`gitsr.rl.data.EpisodeStream`: the collector steps the
    envs with actions sampled from the learner's policy; whenever the rollout is full its minibatches are
    yielded (``epochs`` passes, one update each) and a new rollout begins. An epoch (one episode) may hold
    no update or several.

    Lightning fetches the next batch before it trains on the current one: after a rollout's last minibatch
    comes :data:`NO_UPDATE` (a batch the learner skips: its ``training_step`` returns ``None``), so that the
    next rollout is collected only once the last update is made, by the policy it made. (Lightning counts
    that skipped batch in ``global_step``; no parameter moves.)
    """

    def __init__(self, datamodule: "RolloutDataModule") -> None:
        self.dm = datamodule

    def __iter__(self) -> Iterator[dict]:
        dm = self.dm
        collector = dm.collector
        for _ in collector.until_episode_end(dm.policy, dm.store):
            dm.rollout.t += 1
            if dm.rollout.full:
                yield from dm.minibatches()
                yield NO_UPDATE
        dm.episodes += 1
        dm.last_episode = collector.take_episode()


class RolloutDataModule(L.LightningDataModule):
    """The experience source of on-policy learners (:class:`gitsr.rl.MAPPO`): rollouts of the current policy.

    The collector (:class:`gitsr.rl.collector.Collector`: the envs, their episodes and seeds) steps the envs
    with actions the learner samples (``sample_batch``: its exploration is its own policy) until
    ``rollout_steps`` transitions (of all envs together) are in; then the advantages and returns (GAE with the
    learner's ``gamma`` and ``gae_lambda``) are computed per CAV, and ``epochs`` passes over the rollout in
    shuffled minibatches of ``minibatch_size`` transitions (each a step of one env, every CAV in it) are
    yielded, one update each; the rollout is then dropped. An epoch of the trainer is one training episode, as
    with :class:`gitsr.rl.ReplayDataModule`, so ``trainer.max_epochs`` counts episodes for every learner.

    The env-step and episode counts and the generators are checkpointed; a rollout under way is not: a resumed
    run starts a new one.

    Args:
        env_id: a registered gymnasium id (default ``"gitsr/HighwayOffRamp-v0"``).
        env_kwargs: keyword arguments of the env.
        rollout_steps: transitions per rollout, of all envs together (default ``2048``); a multiple of
            ``num_envs``.
        epochs: passes over each rollout (default ``4``).
        minibatch_size: transitions per update (default ``256``).
        num_envs: envs collecting experience (default ``1``; more run in worker processes, as
            :class:`gitsr.rl.ReplayDataModule`'s).
        per_cav_reward: each CAV's own reward (``info["cav_reward"]``) in its advantages, instead of the shared
            one (default ``False``).
        seed: seeds the episodes, the policy's samples and the minibatches' order.
    """

    def __init__(self, env_id: str = "gitsr/HighwayOffRamp-v0", env_kwargs: dict[str, Any] | None = None,
                 rollout_steps: int = 2048, epochs: int = 4, minibatch_size: int = 256, num_envs: int = 1,
                 per_cav_reward: bool = False, seed: int = 0) -> None:
        super().__init__()
        for name, value in (("rollout_steps", rollout_steps), ("epochs", epochs), ("minibatch_size", minibatch_size),
                            ("num_envs", num_envs)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer of at least 1, got {value!r}")
        if rollout_steps % num_envs:
            raise ValueError(f"rollout_steps ({rollout_steps}) must be a multiple of num_envs ({num_envs})")
        if minibatch_size > rollout_steps:
            raise ValueError(f"minibatch_size ({minibatch_size}) must be at most rollout_steps ({rollout_steps})")
        if num_envs > 1:
            from gitsr.rl.workers import check_num_envs

            check_num_envs(num_envs)
        self.save_hyperparameters()
        self.env_id, self.env_kwargs = env_id, dict(env_kwargs or {})
        self.rollout_steps, self.epochs, self.minibatch_size = rollout_steps, epochs, minibatch_size
        self.num_envs, self.per_cav_reward, self.seed = num_envs, per_cav_reward, seed
        self.collector = Collector(env_id, env_kwargs, num_envs=num_envs, exploration=None,
                                   per_cav_reward=per_cav_reward, seed=seed)
        self.rollout = Rollout(rollout_steps // num_envs, num_envs, per_cav_reward)
        self.shuffle_rng = np.random.default_rng([seed, 2])
        self.episodes = 0
        self.last_episode: dict[str, float] = {}
        self.warmup_progress = None  # no warm-up (the progress bar asks)
        self._keys: tuple[str, ...] = ()

    @property
    def module(self) -> Any:
        if self.trainer is None:
            raise RuntimeError("the datamodule is not attached to a Trainer")
        return self.trainer.lightning_module

    @property
    def env(self) -> Any:
        return self.collector.env

    @property
    def env_steps(self) -> int:
        return self.collector.env_steps

    def make_env(self) -> Any:
        return self.collector.make_env()

    def check_model(self, module) -> None:
        """As :meth:`gitsr.rl.ReplayDataModule.check_model`, for an on-policy learner (``sample_batch``, ``values``,
        ``value_of``, ``gamma``, ``gae_lambda``)."""
        missing = [m for m in ("sample_batch", "values", "value_of", "gamma", "gae_lambda") if not hasattr(module, m)]
        if not getattr(module, "on_policy", False) or missing:
            raise ValueError(f"{type(module).__name__} does not learn on-policy (it lacks "
                             f"{missing or ['on_policy']}): a replay learner takes data.class_path: "
                             "gitsr.rl.ReplayDataModule")
        check_learner_on_env(module, self.make_env(), self.env_id, self.per_cav_reward)

    def setup(self, stage: str) -> None:
        self.check_model(self.module)
        self._keys = tuple(self.module.obs_keys)
        self.rollout.t = 0  # a new fit: nothing of an earlier one's rollout links into its episodes
        self.rollout.obs = {}  # allocated anew for this learner's observation keys
        self.collector.start()

    def policy(self, obs: dict[str, np.ndarray], epsilon: float, rng: np.random.Generator) -> np.ndarray:
        """The collector's policy: the learner's sampled actions, recorded into the rollout with their
        log-probabilities and values."""
        action, log_prob, critic = self.module.sample_batch(obs, rng)
        self.rollout.add_policy(obs, self._keys, action, log_prob, critic)
        return action

    def store(self, i: int, obs, action, reward, next_obs, terminated: bool, truncated: bool,
              discount: float | None = None) -> None:
        rollout = self.rollout
        rollout.add_outcome(i, reward, terminated, truncated)
        if truncated and not terminated:  # the return goes on past the episode's end: bootstrap it (present CAVs)
            present = next_obs["agent_mask"].astype(bool)
            value = self.module.values({k: next_obs[k][None] for k in self._keys})[0]
            rollout.arrays["bootstrap"][rollout.t, i] = np.where(present, value, 0.0)
            rollout.arrays["bootstrap_present"][rollout.t, i] = present

    def minibatches(self) -> Iterator[dict]:
        """The full rollout's advantages, then ``epochs`` shuffled passes of minibatches; the rollout is reset
        (also where the passes are cut short). Each minibatch: ``obs``, ``action``, ``log_prob``, ``value`` (the
        critic's outputs when acting), ``advantage``, ``return`` ``(B, C)`` and ``valid`` ``(B,)``."""
        rollout, collector, module = self.rollout, self.collector, self.module
        try:
            yield from self._minibatches(rollout, collector, module)
        finally:
            rollout.t = 0

    def _minibatches(self, rollout: Rollout, collector: Collector, module: Any) -> Iterator[dict]:
        last = {k: np.stack([o[k] for o in collector.obs]) for k in self._keys}
        advantages, returns = rollout.advantages(module.values(last), last["agent_mask"], module.gamma,
                                                 module.gae_lambda, to_value=module.value_of)
        size = rollout.steps * rollout.n_envs
        flat_obs = {k: v.reshape(size, *v.shape[2:]) for k, v in rollout.obs.items()}
        a = rollout.arrays
        flat = {"action": a["action"].reshape(size, -1), "log_prob": a["log_prob"].reshape(size, -1),
                "value": a["value"].reshape(size, -1), "advantage": advantages.reshape(size, -1),
                "return": returns.reshape(size, -1), "valid": a["valid"].reshape(size)}
        batches = math.ceil(size / self.minibatch_size)
        for _ in range(self.epochs):
            order = self.shuffle_rng.permutation(size)
            for b in range(batches):
                idx = order[b * self.minibatch_size:(b + 1) * self.minibatch_size]
                yield {"obs": {k: torch.from_numpy(v[idx]) for k, v in flat_obs.items()},
                       **{k: torch.from_numpy(v[idx]) for k, v in flat.items()}}

    def train_dataloader(self) -> DataLoader:
        return DataLoader(RolloutStream(self), batch_size=None, num_workers=0)

    def state_dict(self) -> dict[str, Any]:
        return {**self.collector.state_dict(), "episodes": self.episodes,
                "shuffle_rng": self.shuffle_rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.collector.load_state_dict(state)
        self.episodes = int(state["episodes"])
        self.shuffle_rng.bit_generator.state = state["shuffle_rng"]

    def teardown(self, stage: str) -> None:
        self.rollout.t = 0
        self.collector.close()
