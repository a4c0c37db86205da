"""Experience from the env: a replay datamodule whose dataset plays one episode per epoch."""

from __future__ import annotations

import time
from typing import Any, Callable, Iterator

import gymnasium as gym
import lightning as L
import numpy as np
from torch.utils.data import DataLoader, IterableDataset

from gitsr.rl.nstep import NStepWindow
from gitsr.rl.prioritized import PrioritizedReplayBuffer
from gitsr.rl.replay import ReplayBuffer

__all__ = ["ReplayDataModule", "EpisodeStream", "PriorityFeedback", "TRAIN_SEED_OFFSET"]

# training episodes are seeded from [2**30, 2**31): evaluation seeds below 2**30 never repeat one
TRAIN_SEED_OFFSET = 2**30


def _widths(space: Any, keys: tuple[str, ...]) -> str:
    """``"agent_grid (4, 3, 51), ..."``: the shapes of the observation keys a network reads."""
    return ", ".join(f"{k} {tuple(space[k].shape)}" for k in keys)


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
    """One training episode per iteration: steps the env epsilon-greedily and yields sampled batches.

    Lightning takes one pass over it as one epoch, so an epoch is one episode and
    ``trainer.max_epochs`` counts training episodes. A batch is yielded every
    ``train_every`` env steps (one update each).

    With ``num_envs > 1`` the envs run in worker processes, stepped in lockstep with one
    batched forward for all of them; their episodes overlap, so an epoch ends when the next
    episode (in the order they end, envs in index order within a step) is over, and an
    episode that ended in the same step as another is the whole of the next epoch. Every
    transition counts as one env step for ``train_every`` and epsilon, as with one env.
    """

    def __init__(self, datamodule: "ReplayDataModule") -> None:
        self.dm = datamodule

    def __iter__(self) -> Iterator[dict]:
        dm = self.dm
        dm.warm_up()
        if dm.num_envs > 1:
            yield from self._iter_workers()
            return
        module = dm.module
        env = dm.env
        obs, _ = env.reset(seed=dm.next_episode_seed())
        dm.new_episode(0)
        steps, start = 0, time.perf_counter()
        while True:
            epsilon = dm.epsilon
            action = module.act(obs, epsilon, dm.rng)
            next_obs, reward, terminated, truncated, info = env.step(action)
            dm.store(0, obs, action, dm.reward_of(reward, info), next_obs, terminated, truncated)
            dm.env_steps += 1
            steps += 1
            obs = next_obs
            if dm.env_steps % dm.train_every == 0:
                yield dm.sample()
            if terminated or truncated:
                break
        dm.episodes += 1
        dm.last_episode = dict(info["metrics"], epsilon=epsilon, episode_steps=float(steps),
                               env_steps=float(dm.env_steps),
                               env_steps_per_s=steps / max(time.perf_counter() - start, 1e-9))

    def _iter_workers(self) -> Iterator[dict]:
        dm = self.dm
        if not dm.finished:
            module = dm.module
            workers, obs, steps = dm.workers, dm.worker_obs, dm.worker_steps
            start_steps, start = dm.env_steps, time.perf_counter()
            while not dm.finished:
                epsilon = dm.epsilon
                stacked = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
                actions = module.act_batch(stacked, epsilon, dm.rng)
                updates = 0
                for i, result in enumerate(workers.step(actions)):
                    if result is None:  # the worker died and was restarted: its episode is lost
                        obs[i], _ = workers.reset(i, dm.next_episode_seed())
                        dm.new_episode(i)
                        steps[i] = 0
                        continue
                    next_obs, reward, terminated, truncated, info = result
                    dm.store(i, obs[i], actions[i], dm.reward_of(reward, info), next_obs, terminated, truncated)
                    dm.env_steps += 1
                    steps[i] += 1
                    updates += dm.env_steps % dm.train_every == 0
                    if terminated or truncated:
                        dm.finished.append(dict(info["metrics"], epsilon=epsilon, episode_steps=float(steps[i]),
                                                env_steps=float(dm.env_steps)))
                        next_obs, _ = workers.reset(i, dm.next_episode_seed())
                        dm.new_episode(i)
                        steps[i] = 0
                    obs[i] = next_obs
                for _ in range(updates):
                    yield dm.sample()
            rate = (dm.env_steps - start_steps) / max(time.perf_counter() - start, 1e-9)
            for episode in dm.finished:
                episode["env_steps_per_s"] = rate  # of all envs together, over the epoch
        dm.episodes += 1
        dm.last_episode = dm.finished.pop(0)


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
        seed: seeds the episodes (drawn in ``[2**30, 2**31)``), exploration and sampling.
    """

    def __init__(self, env_id: str = "gitsr/HighwayOffRamp-v0", env_kwargs: dict[str, Any] | None = None,
                 batch_size: int = 32, buffer_size: int = 1_000_000, warmup_steps: int = 20_000,
                 epsilon_start: float = 0.99, epsilon_end: float = 0.001, epsilon_decay_steps: int = 40_000,
                 train_every: int = 1, num_envs: int = 1, n_step: int = 1, prioritized: bool = False,
                 alpha: float = 0.6, beta_start: float = 0.4, beta_steps: int = 100_000, per_cav_reward: bool = False,
                 seed: int = 0) -> None:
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
        if not 0.0 <= epsilon_end <= epsilon_start <= 1.0:
            raise ValueError(f"need 0 <= epsilon_end <= epsilon_start <= 1, got {epsilon_end}, {epsilon_start}")
        self.save_hyperparameters()
        self.env_id, self.env_kwargs = env_id, dict(env_kwargs or {})
        self.batch_size, self.buffer_size, self.warmup_steps = batch_size, buffer_size, warmup_steps
        self.epsilon_start, self.epsilon_end, self.epsilon_decay_steps = epsilon_start, epsilon_end, epsilon_decay_steps
        self.train_every, self.seed, self.num_envs, self.n_step = train_every, seed, num_envs, n_step
        self.windows: list[NStepWindow] = []  # per env, with n_step > 1
        self.prioritized, self.alpha, self.beta_start, self.beta_steps = prioritized, alpha, beta_start, beta_steps
        self.per_cav_reward = per_cav_reward
        self.env: Any = None  # the gymnasium env, built by make_env()
        self.workers: Any = None  # EnvWorkers, with num_envs > 1
        self.worker_obs: list[dict] = []
        self.worker_steps: list[int] = []
        self.finished: list[dict] = []  # episodes over and not yet an epoch's (num_envs > 1)
        self.buffer: Any = None  # a ReplayBuffer, built in setup() once the network's keys are known
        self.env_steps = 0  # training env steps (not warm-up): the epsilon schedule's clock
        self.episodes = 0
        self.rng = np.random.default_rng(seed)  # exploration
        self.seed_rng = np.random.default_rng([seed, 1])  # episode seeds
        self.last_episode: dict[str, float] = {}
        self.warmup_progress: Callable[[int, int], None] | None = None  # (done, total), e.g. a progress bar

    @property
    def epsilon(self) -> float:
        frac = min(self.env_steps / self.epsilon_decay_steps, 1.0)
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)

    def next_episode_seed(self) -> int:
        return int(self.seed_rng.integers(TRAIN_SEED_OFFSET, 2 * TRAIN_SEED_OFFSET))

    @property
    def module(self) -> Any:
        """The learner being trained (it acts for the env; :class:`gitsr.rl.learner.Learner`)."""
        if self.trainer is None:
            raise RuntimeError("the datamodule is not attached to a Trainer")
        return self.trainer.lightning_module

    def make_env(self) -> gym.Env:
        """The training env (built once; SUMO itself starts on its first reset)."""
        if self.env is None:
            from gitsr.envs import make

            self.env = make(self.env_id, **self.env_kwargs)  # an unknown id or keyword: one line
        return self.env

    def check_model(self, module) -> None:
        """Fail early, with the env's or the network's own message, if ``module`` cannot train on this env.

        Builds the env (its arguments are checked; SUMO is not started) and runs the network once
        on an all-zero observation of the env's space (the learner's ``materialize``: eval mode, no
        gradients; lazy layers take the env's widths here).
        """
        import torch

        env = self.make_env()
        space: Any = env.observation_space
        if self.per_cav_reward and getattr(module, "team_reward_only", False):
            raise ValueError(f"{type(module).__name__} learns from the team reward: set data.per_cav_reward: false")
        missing = [k for k in module.obs_keys if k not in space.spaces]
        if "action_mask" in missing and getattr(module, "action_masking", False):
            raise ValueError(f"model.action_masking needs the env's action masks, which {self.env_id} gives only "
                             "when built with action_mask=True: set data.env_kwargs.action_mask: true")
        if missing:
            raise ValueError(f"the network reads observation keys {missing} that {self.env_id} does not have "
                             f"(it has {sorted(space.spaces)})")
        obs = {k: torch.zeros((1, *space[k].shape), dtype=torch.from_numpy(np.zeros(0, space[k].dtype)).dtype)
               for k in module.obs_keys}
        try:
            module.materialize(obs)
        except AssertionError as exc:  # torch's lazy layers: weights loaded from a checkpoint of other widths
            raise ValueError(f"the network's input widths differ from those of the env's observations "
                             f"({_widths(space, module.obs_keys)}): {exc}") from None

    def setup(self, stage: str) -> None:
        self.check_model(self.module)  # also when built in Python, not by gitsr fit
        trainer: Any = self.trainer
        if self.prioritized and not any(isinstance(c, PriorityFeedback) for c in trainer.callbacks):
            trainer.callbacks.append(PriorityFeedback())  # the sampler's priorities from each loss output
        if self.num_envs > 1 and self.workers is None:
            from gitsr.rl.workers import EnvWorkers

            self.env.close()  # spaces only: the workers run the simulations
            self.workers = EnvWorkers(self.env_id, self.env_kwargs, self.num_envs)
        if self.buffer is None:
            keys = self.module.obs_keys
            args = dict(capacity=self.buffer_size, observation_space=self.env.observation_space, keys=keys,
                        n_agents=self.env.action_space.shape[0], seed=self.seed, store_discount=self.n_step > 1,
                        per_agent_reward=self.per_cav_reward)
            self.buffer = (PrioritizedReplayBuffer(**args, alpha=self.alpha) if self.prioritized
                           else ReplayBuffer(**args))
        if not self.windows:
            self.windows = [NStepWindow(self.n_step, self.module.gamma) for _ in range(self.num_envs)]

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
        if not self.per_cav_reward:
            return reward
        if "cav_reward" not in info:
            raise ValueError(f"data.per_cav_reward needs each CAV's own reward (info['cav_reward']), which "
                             f"{self.env_id} does not give")
        return info["cav_reward"]

    def new_episode(self, i: int) -> None:
        """Env ``i`` starts an episode: its n-step window starts empty."""
        if self.windows:
            self.windows[i].clear()

    def store(self, i: int, obs, action, reward, next_obs, terminated: bool, truncated: bool) -> None:
        """A transition of env ``i`` into the buffer: as it is (``n_step=1``), or through its n-step window."""
        if self.n_step == 1:
            self.buffer.add(obs, action, reward, next_obs, terminated)
            return
        for o, a, ret, nxt, term, discount in self.windows[i].push(obs, action, reward, next_obs, terminated,
                                                                   truncated):
            self.buffer.add(o, a, ret, nxt, term, discount=discount)

    def warm_up(self) -> None:
        """Fill the buffer to ``warmup_steps`` with uniformly random actions."""
        if self.workers is not None:
            return self._warm_up_workers()
        env, buffer = self.env, self.buffer
        target = min(self.warmup_steps, buffer.capacity)
        report = self.warmup_progress if len(buffer) < target else None
        while len(buffer) < target:
            obs, _ = env.reset(seed=self.next_episode_seed())
            self.new_episode(0)
            done = False
            while not done and len(buffer) < target:
                action = self.rng.integers(0, env.action_space.nvec)
                next_obs, reward, terminated, truncated, info = env.step(action)
                self.store(0, obs, action, self.reward_of(reward, info), next_obs, terminated, truncated)
                obs, done = next_obs, terminated or truncated
                if report is not None and len(buffer) % 250 == 0:
                    report(len(buffer), target)
        if report is not None:
            report(target, target)

    def _warm_up_workers(self) -> None:
        """The same with every worker in lockstep; then every worker starts a training episode."""
        if self.worker_obs:
            return  # the training episodes are already under way
        workers, buffer = self.workers, self.buffer
        target = min(self.warmup_steps, buffer.capacity)
        report = self.warmup_progress if len(buffer) < target else None
        if len(buffer) < target:
            obs = [workers.reset(i, self.next_episode_seed())[0] for i in range(workers.n)]
            for i in range(workers.n):
                self.new_episode(i)
            nvec = self.env.action_space.nvec
            while len(buffer) < target:
                actions = self.rng.integers(0, nvec, (workers.n, len(nvec)))
                for i, result in enumerate(workers.step(actions)):
                    if result is None:
                        obs[i] = workers.reset(i, self.next_episode_seed())[0]
                        self.new_episode(i)
                        continue
                    next_obs, reward, terminated, truncated, info = result
                    if len(buffer) < target:
                        self.store(i, obs[i], actions[i], self.reward_of(reward, info), next_obs, terminated,
                                   truncated)
                        if report is not None and len(buffer) % 250 == 0:
                            report(len(buffer), target)
                    if terminated or truncated:
                        next_obs = workers.reset(i, self.next_episode_seed())[0]
                        self.new_episode(i)
                    obs[i] = next_obs
        if report is not None:
            report(target, target)
        self.worker_obs = [workers.reset(i, self.next_episode_seed())[0] for i in range(workers.n)]
        for i in range(workers.n):
            self.new_episode(i)
        self.worker_steps = [0] * workers.n

    def train_dataloader(self) -> DataLoader:
        # batch_size=None: the stream yields whole batches; num_workers=0: libsumo is one simulation per process
        return DataLoader(EpisodeStream(self), batch_size=None, num_workers=0)

    def state_dict(self) -> dict[str, Any]:
        return {"env_steps": self.env_steps, "episodes": self.episodes,
                "rng": self.rng.bit_generator.state, "seed_rng": self.seed_rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.env_steps, self.episodes = int(state["env_steps"]), int(state["episodes"])
        self.rng.bit_generator.state = state["rng"]
        self.seed_rng.bit_generator.state = state["seed_rng"]

    def teardown(self, stage: str) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
        if self.workers is not None:
            self.workers.close()
            self.workers = None
            self.worker_obs, self.worker_steps, self.finished = [], [], []
