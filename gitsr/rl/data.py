"""Experience from the env: a replay datamodule whose dataset plays one episode per epoch."""

from __future__ import annotations

import math
from typing import Any, Callable, Iterator

import gymnasium as gym
import lightning as L
import numpy as np
from torch.utils.data import DataLoader, IterableDataset

from gitsr.rl.collector import TRAIN_SEED_OFFSET, Collector, LinearEpsilon
from gitsr.rl.prioritized import PrioritizedReplayBuffer
from gitsr.rl.replay import ReplayBuffer

__all__ = ["ReplayDataModule", "EpisodeStream", "PriorityFeedback", "TRAIN_SEED_OFFSET", "check_learner_on_env"]


def _widths(space: Any, keys: tuple[str, ...]) -> str:
    """``"agent_grid (4, 3, 51), ..."``: the shapes of the observation keys a network reads."""
    return ", ".join(f"{k} {tuple(space[k].shape)}" for k in keys)


def check_learner_on_env(module, env, env_id: str, per_cav_reward: bool) -> None:
    """Fail early, with the env's or the network's own message, if ``module`` cannot train on ``env``.

    The env is built (its arguments are checked; SUMO is not started) and the network runs once on an
    all-zero observation of the env's space (the learner's ``materialize``: eval mode, no gradients; lazy
    layers take the env's widths here).
    """
    import torch

    space: Any = env.observation_space
    config: Any = getattr(env.unwrapped, "config", None)
    gamma = getattr(module, "gamma", None)
    shaped = [k for k in ("w_route", "w_progress") if getattr(config, k, 0)]
    if shaped and gamma is not None and not math.isclose(config.route_gamma, gamma):
        # the shaping is potential-based, and leaves the optimal policy alone, only with the learner's discount
        raise ValueError(f"data.env_kwargs.route_gamma ({config.route_gamma}) must be the learner's gamma ({gamma}) "
                         f"for the shaping ({', '.join(shaped)}) to be potential-based: set "
                         f"data.env_kwargs.route_gamma: {gamma}")
    if per_cav_reward and getattr(module, "team_reward_only", False):
        raise ValueError(f"{type(module).__name__} learns from the team reward: set data.per_cav_reward: false")
    missing = [k for k in module.obs_keys if k not in space.spaces]
    if "action_mask" in missing and getattr(module, "action_masking", False):
        raise ValueError(f"model.action_masking needs the env's action masks, which {env_id} gives only "
                         "when built with action_mask=True: set data.env_kwargs.action_mask: true")
    if missing:
        raise ValueError(f"the network reads observation keys {missing} that {env_id} does not have "
                         f"(it has {sorted(space.spaces)})")
    obs = {k: torch.zeros((1, *space[k].shape), dtype=torch.from_numpy(np.zeros(0, space[k].dtype)).dtype)
           for k in module.obs_keys}
    try:
        module.materialize(obs)
    except AssertionError as exc:  # torch's lazy layers: weights loaded from a checkpoint of other widths
        raise ValueError(f"the network's input widths differ from those of the env's observations "
                         f"({_widths(space, module.obs_keys)}): {exc}") from None


class PriorityFeedback(L.Callback):
    """After each update, the prioritized buffer's new priorities from the loss output: the training step's
    ``td_errors`` for the batch's ``indices``. A :class:`ReplayDataModule` with ``prioritized=True`` adds it to
    its trainer; the learner only returns its TD errors."""

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx: int) -> None:
        if "indices" not in batch:
            return
        if not isinstance(outputs, dict) or "td_errors" not in outputs:
            raise RuntimeError(f"prioritized replay needs the TD errors of each update: {type(pl_module).__name__}."
                               "training_step must return {'loss': ..., 'td_errors': (B,)}")
        trainer.datamodule.update_priorities(batch["indices"], outputs["td_errors"])


class EpisodeStream(IterableDataset):
    """One training episode per iteration: the collector steps the envs epsilon-greedily and a sampled
    batch is yielded every ``train_every`` env steps (one update each).

    Lightning takes one pass over it as one epoch, so an epoch is one episode and
    ``trainer.max_epochs`` counts training episodes. With ``num_envs > 1`` the envs' episodes overlap: an
    epoch ends when the next episode (in the order they end, envs in index order within a step) is over,
    and an episode that ended in the same step as another is the whole of the next epoch. Every transition
    counts as one env step for ``train_every`` and epsilon, as with one env.
    """

    def __init__(self, datamodule: "ReplayDataModule") -> None:
        self.dm = datamodule

    def __iter__(self) -> Iterator[dict]:
        dm = self.dm
        dm.warm_up()
        collector, every = dm.collector, dm.train_every
        policy = dm.module.act_batch
        steps = collector.env_steps
        for _ in collector.until_episode_end(policy, dm.store):
            for _ in range(collector.env_steps // every - steps // every):
                yield dm.sample()
            steps = collector.env_steps
        dm.episodes += 1
        dm.last_episode = collector.take_episode()


class ReplayDataModule(L.LightningDataModule):
    """The experience source of DQN training: the env (in this process), the replay buffer and
    the exploration schedule.

    Before the first training episode ``warmup_steps`` transitions of uniformly random actions
    fill the buffer (paper: 20000). Then every step picks, for each CAV independently, a random
    action with probability ``epsilon`` and the greedy one otherwise; ``epsilon`` falls linearly
    from ``epsilon_start`` to ``epsilon_end`` over ``epsilon_decay_steps`` training env steps.

    The env-step and episode counts and the generators are checkpointed, so a resumed run
    continues the epsilon schedule. The buffer itself is not (up to 1e6 transitions): a
    resumed run first refills ``warmup_steps`` random transitions, which do not move the
    schedule.

    Args:
        env_id: a registered gymnasium id (default ``"gitsr/HighwayOffRamp-v0"``).
        env_kwargs: keyword arguments of the env.
        batch_size: transitions per update (default ``32``).
        buffer_size: replay capacity (default ``1_000_000``).
        warmup_steps: random transitions before training (default ``20000``).
        epsilon_start: (default ``0.99``).
        epsilon_end: (default ``0.001``).
        epsilon_decay_steps: (default ``40000``).
        train_every: env steps per update (default ``1``).
        num_envs: envs collecting experience (default ``1``: in this process). With more, each
            runs in its own worker process (libsumo: one simulation per process), all are
            stepped together and acted for in one batched forward; updates per env step, the
            epsilon schedule and the episode seeds are as with one env, and a run is
            reproducible for a given ``num_envs``. A worker that dies is restarted (with a
            warning); its episode is lost. At most :data:`gitsr.rl.workers.MAX_ENVS_PER_CPU` per CPU core.
        n_step: steps per return (default ``1``). With more, each stored transition carries
            ``r_t + gamma r_{t+1} + ... + gamma^{m-1} r_{t+m-1}`` and ``gamma^m`` (``m = n_step``, fewer
            at an episode's end; :class:`gitsr.rl.nstep.NStepWindow`), with ``gamma`` the model's.
        prioritized: proportional prioritized replay (default ``False``; :class:`gitsr.rl.prioritized.
            PrioritizedReplayBuffer`, a sum tree: O(log N) sampling): priority ``|TD error| + eps`` per
            transition (the mean over its present CAVs), sampling ``p^alpha``, importance weights in the loss.
        alpha: (default ``0.6``). beta_start: the weights' exponent at the start, annealed linearly to 1
            over ``beta_steps`` training env steps (defaults ``0.4``, ``100_000``).
        per_cav_reward: store each CAV's own reward (the env's ``info["cav_reward"]``) instead of the
            shared one, so that CAV ``i``'s TD target uses its own reward (default ``False``: the
            paper's shared reward). The logged return stays the env's shared one.
        store_executed: store the actions that ran where the env's safety layer replaced the policy's
            (``info["executed_action"]``, with ``cav_safety="shield"``; default ``True``): the TD targets are
            then of the transitions that happened. ``False`` stores the policy's choices.
        seed: seeds the episodes (drawn in ``[2**30, 2**31)``), exploration and sampling.
    """

    def __init__(self, env_id: str = "gitsr/HighwayOffRamp-v0", env_kwargs: dict[str, Any] | None = None,
                 batch_size: int = 32, buffer_size: int = 1_000_000, warmup_steps: int = 20_000,
                 epsilon_start: float = 0.99, epsilon_end: float = 0.001, epsilon_decay_steps: int = 40_000,
                 train_every: int = 1, num_envs: int = 1, n_step: int = 1, prioritized: bool = False,
                 alpha: float = 0.6, beta_start: float = 0.4, beta_steps: int = 100_000, per_cav_reward: bool = False,
                 store_executed: bool = True, seed: int = 0) -> None:
        super().__init__()
        for name, value in (("batch_size", batch_size), ("buffer_size", buffer_size), ("train_every", train_every),
                            ("epsilon_decay_steps", epsilon_decay_steps), ("num_envs", num_envs),
                            ("n_step", n_step)):
            if value < 1:
                raise ValueError(f"{name} must be at least 1, got {value}")
        if num_envs > 1:
            from gitsr.rl.workers import check_num_envs

            check_num_envs(num_envs)  # here, before any run folder or worker process is made
        if prioritized and not (alpha >= 0 and 0 <= beta_start <= 1 and beta_steps >= 1):
            raise ValueError(f"prioritized replay needs alpha >= 0, 0 <= beta_start <= 1 and beta_steps >= 1, got "
                             f"{alpha}, {beta_start}, {beta_steps}")
        if buffer_size < batch_size:
            raise ValueError(f"buffer_size ({buffer_size}) must hold at least one batch (batch_size={batch_size})")
        if warmup_steps < 0:
            raise ValueError(f"warmup_steps must be non-negative, got {warmup_steps}")
        exploration = LinearEpsilon(epsilon_start, epsilon_end, epsilon_decay_steps)
        self.save_hyperparameters()
        self.env_id, self.env_kwargs = env_id, dict(env_kwargs or {})
        self.batch_size, self.buffer_size, self.warmup_steps = batch_size, buffer_size, warmup_steps
        self.epsilon_start, self.epsilon_end, self.epsilon_decay_steps = epsilon_start, epsilon_end, epsilon_decay_steps
        self.train_every, self.seed, self.num_envs, self.n_step = train_every, seed, num_envs, n_step
        self.prioritized, self.alpha, self.beta_start, self.beta_steps = prioritized, alpha, beta_start, beta_steps
        self.per_cav_reward = per_cav_reward
        # the envs, exploration and n-step windows (gamma, the learner's, is set in setup)
        self.collector = Collector(env_id, env_kwargs, num_envs=num_envs, exploration=exploration, n_step=n_step,
                                   gamma=None, per_cav_reward=per_cav_reward,
                                   store_executed=store_executed, seed=seed)
        self.buffer: Any = None  # a ReplayBuffer, built in setup() once the network's keys are known
        self.episodes = 0
        self.last_episode: dict[str, float] = {}
        self.warmup_progress: Callable[[int, int], None] | None = None  # (done, total), e.g. a progress bar

    # the collector's, here for the callbacks and tests that read them off the datamodule
    @property
    def env(self) -> Any:
        return self.collector.env

    @env.setter
    def env(self, env: Any) -> None:
        self.collector.env = env

    @property
    def env_steps(self) -> int:
        """Training env steps (not warm-up): the epsilon schedule's clock."""
        return self.collector.env_steps

    @env_steps.setter
    def env_steps(self, value: int) -> None:
        self.collector.env_steps = value

    @property
    def rng(self) -> np.random.Generator:
        return self.collector.rng

    @property
    def epsilon(self) -> float:
        return self.collector.epsilon

    def next_episode_seed(self) -> int:
        return self.collector.next_episode_seed()

    @property
    def module(self) -> Any:
        """The learner being trained (it acts for the env; :class:`gitsr.rl.learner.Learner`)."""
        if self.trainer is None:
            raise RuntimeError("the datamodule is not attached to a Trainer")
        return self.trainer.lightning_module

    def make_env(self) -> gym.Env:
        """The training env (built once; SUMO itself starts on its first reset)."""
        return self.collector.make_env()

    def check_model(self, module) -> None:
        """Fail early, with the env's or the network's own message, if ``module`` cannot train on this env
        (:func:`check_learner_on_env`); an on-policy learner is refused: it needs a
        :class:`gitsr.rl.RolloutDataModule`."""
        if getattr(module, "on_policy", False):
            raise ValueError(f"{type(module).__name__} learns on-policy, not from a replay buffer: set "
                             "data.class_path: gitsr.rl.RolloutDataModule")
        check_learner_on_env(module, self.make_env(), self.env_id, self.per_cav_reward)

    def setup(self, stage: str) -> None:
        self.check_model(self.module)  # also when built in Python, not by gitsr fit
        trainer: Any = self.trainer
        if self.prioritized and not any(isinstance(c, PriorityFeedback) for c in trainer.callbacks):
            trainer.callbacks.append(PriorityFeedback())  # the sampler's priorities from each loss output
        if self.buffer is None:
            keys = self.module.obs_keys
            args = dict(capacity=self.buffer_size, observation_space=self.env.observation_space, keys=keys,
                        n_agents=self.env.action_space.shape[0], seed=self.seed, store_discount=self.n_step > 1,
                        per_agent_reward=self.per_cav_reward)
            self.buffer = (PrioritizedReplayBuffer(**args, alpha=self.alpha) if self.prioritized
                           else ReplayBuffer(**args))
        self.collector.gamma = self.module.gamma
        self.collector.start()  # with num_envs > 1 the workers

    @property
    def beta(self) -> float:
        """Prioritized replay's importance-sampling exponent: ``beta_start`` to 1 over ``beta_steps`` env steps."""
        frac = min(self.env_steps / self.beta_steps, 1.0)
        return self.beta_start + frac * (1.0 - self.beta_start)

    def sample(self) -> dict:
        """A training batch (with prioritized replay: at the current ``beta``)."""
        if self.prioritized:
            self.buffer.beta = self.beta
        return self.buffer.sample(self.batch_size)

    def update_priorities(self, indices, td_errors) -> None:
        """Prioritized replay: the sampled transitions' new priorities, from their TD errors."""
        self.buffer.update_priorities(np.asarray(indices.cpu()), np.asarray(td_errors.detach().cpu()))

    def reward_of(self, reward: float, info: dict):
        """What is stored as a transition's reward: the env's shared one, or each CAV's own
        (``info["cav_reward"]``) with ``per_cav_reward``."""
        return self.collector.reward_of(reward, info)

    def store(self, i: int, obs, action, reward, next_obs, terminated: bool, truncated: bool,
              discount: float | None = None) -> None:
        """A transition (n-step already, from the collector) of env ``i`` into the buffer."""
        if discount is None:
            self.buffer.add(obs, action, reward, next_obs, terminated)
        else:
            self.buffer.add(obs, action, reward, next_obs, terminated, discount=discount)

    def warm_up(self) -> None:
        """Fill the buffer to ``warmup_steps`` with uniformly random actions (which do not move the epsilon
        schedule); then every env starts a training episode. Nothing when the buffer is already warm."""
        buffer, collector = self.buffer, self.collector
        target = min(self.warmup_steps, buffer.capacity)
        if len(buffer) >= target:
            return
        report = self.warmup_progress
        done = len(buffer)
        for _ in collector.collect(collector.random_policy, self.store, count=False):
            if report is not None and len(buffer) // 250 > done // 250:
                report(len(buffer), target)
            done = len(buffer)
            if done >= target:
                break
        if report is not None:
            report(target, target)
        collector.restart_episodes()

    def train_dataloader(self) -> DataLoader:
        # batch_size=None: the stream yields whole batches; num_workers=0: libsumo is one simulation per process
        return DataLoader(EpisodeStream(self), batch_size=None, num_workers=0)

    def state_dict(self) -> dict[str, Any]:
        return {**self.collector.state_dict(), "episodes": self.episodes}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.collector.load_state_dict(state)
        self.episodes = int(state["episodes"])

    def teardown(self, stage: str) -> None:
        self.collector.close()
