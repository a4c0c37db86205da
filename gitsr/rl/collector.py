"""The experience source of every learner: the envs, their episodes and seeds, exploration and n-step returns,
one loop for one env in this process or ``N`` in worker processes."""

from __future__ import annotations

import time
from typing import Any, Callable, Iterator

import numpy as np

from gitsr.rl.nstep import NStepWindow

__all__ = ["Collector", "LocalEnv", "LinearEpsilon", "TRAIN_SEED_OFFSET"]

# training episodes are seeded from [2**30, 2**31): evaluation seeds below 2**30 never repeat one
TRAIN_SEED_OFFSET = 2**30

#: ``policy(obs, epsilon, rng) -> actions``: ``obs`` the envs' observations stacked ``(N, ...)``, actions ``(N, C)``
Policy = Callable[[dict[str, np.ndarray], float, np.random.Generator], np.ndarray]
#: ``store(i, obs, action, reward, next_obs, terminated, truncated, discount)``: a transition of env ``i``
Store = Callable[..., None]


class LinearEpsilon:
    """Epsilon-greedy exploration's schedule: ``start`` to ``end`` linearly over ``decay_steps`` env steps.

    Args:
        start: (default ``0.99``). end: (default ``0.001``). decay_steps: (default ``40000``).
    """

    def __init__(self, start: float = 0.99, end: float = 0.001, decay_steps: int = 40_000) -> None:
        if not 0.0 <= end <= start <= 1.0:
            raise ValueError(f"need 0 <= epsilon_end <= epsilon_start <= 1, got {end}, {start}")
        if decay_steps < 1:
            raise ValueError(f"epsilon_decay_steps must be at least 1, got {decay_steps}")
        self.start, self.end, self.decay_steps = start, end, decay_steps

    def __call__(self, env_steps: int) -> float:
        frac = min(env_steps / self.decay_steps, 1.0)
        return self.start + frac * (self.end - self.start)


class LocalEnv:
    """One env in this process behind :class:`gitsr.rl.workers.EnvWorkers`' interface (``n``, ``reset(i, seed)``,
    ``step(actions) -> [result]``, ``close()``), so that the collector has one loop for both."""

    n = 1

    def __init__(self, env: Any) -> None:
        self.env = env

    def reset(self, i: int, seed: int) -> tuple[dict[str, np.ndarray], dict]:
        return self.env.reset(seed=seed)

    def step(self, actions: np.ndarray) -> list[tuple | None]:
        return [self.env.step(actions[0])]

    def close(self) -> None:
        self.env.close()


class Collector:
    """Steps ``num_envs`` envs in lockstep with a policy and hands every transition to a store.

    It owns the envs (``num_envs=1``: one in this process; more: :class:`gitsr.rl.workers.EnvWorkers`, one
    worker process each, as libsumo runs one simulation per process), their episodes (an env whose episode
    ended starts its next one, seeded from ``[2**30, 2**31)``, when it is next stepped), exploration (the
    ``epsilon`` its policy is called with, from the training env steps) and n-step returns
    (:class:`gitsr.rl.nstep.NStepWindow` per env, with ``n_step > 1``). What is stored, and when to stop, is
    its user's: :meth:`collect` yields after each lockstep step; an ended episode's metrics wait in
    :attr:`finished`.

    Args:
        env_id: a registered gymnasium id. env_kwargs: the env's arguments.
        num_envs: envs stepped together (default ``1``).
        exploration: the epsilon schedule (default :class:`LinearEpsilon`); ``None``: epsilon 0 (a learner that
            explores by sampling its own policy).
        n_step: steps per return (default ``1``). gamma: their discount (needed with ``n_step > 1`` by
            :meth:`start`; the learner's, which may be set after construction).
        per_cav_reward: store each CAV's own reward (``info["cav_reward"]``) instead of the shared one.
        store_executed: where a safety layer replaced actions (the env's ``info["executed_action"]``, with
            ``cav_safety="shield"``), store the actions that ran instead of the policy's (default ``False``). An
            off-policy learner wants them: its targets are of the transitions that happened. A learner whose
            loss uses the policy's probability of its own action (PPO) does not.
        seed: seeds the episode seeds and exploration.
    """

    def __init__(self, env_id: str, env_kwargs: dict[str, Any] | None = None, num_envs: int = 1,
                 exploration: LinearEpsilon | None = None, n_step: int = 1, gamma: float | None = None,
                 per_cav_reward: bool = False, store_executed: bool = False, seed: int = 0) -> None:
        if num_envs < 1 or n_step < 1:
            raise ValueError(f"num_envs and n_step must be at least 1, got {num_envs}, {n_step}")
        self.env_id, self.env_kwargs, self.num_envs = env_id, dict(env_kwargs or {}), num_envs
        self.exploration, self.n_step, self.gamma, self.per_cav_reward = exploration, n_step, gamma, per_cav_reward
        self.store_executed = store_executed
        self.env: Any = None  # built by make_env(): the spaces (and, with one env, the env itself)
        self.envs: Any = None  # LocalEnv or EnvWorkers, started by start()
        self.obs: list[dict] = []
        self.needs_reset: list[bool] = []
        self.episode_steps: list[int] = []
        self.windows: list[NStepWindow] = []
        self.finished: list[dict] = []  # metrics of episodes that ended, oldest first
        self.env_steps = 0  # training env steps (collect(..., count=True)): the epsilon schedule's clock
        self.rng = np.random.default_rng(seed)  # exploration
        self.seed_rng = np.random.default_rng([seed, 1])  # episode seeds

    @property
    def epsilon(self) -> float:
        return 0.0 if self.exploration is None else self.exploration(self.env_steps)

    def next_episode_seed(self) -> int:
        return int(self.seed_rng.integers(TRAIN_SEED_OFFSET, 2 * TRAIN_SEED_OFFSET))

    def make_env(self) -> Any:
        """The env (built once; SUMO starts on its first reset): its arguments checked, its spaces known."""
        if self.env is None:
            from gitsr.envs import make

            self.env = make(self.env_id, **self.env_kwargs)  # an unknown id or keyword: one line
        return self.env

    def start(self) -> None:
        """Start the envs (with ``num_envs > 1`` the workers; the spaces-only env is closed)."""
        if self.envs is not None:
            return
        if self.n_step > 1 and self.gamma is None:
            raise ValueError("n-step returns need the learner's gamma: set the collector's gamma before start()")
        env = self.make_env()
        if self.num_envs == 1:
            self.envs = LocalEnv(env)
        else:
            from gitsr.rl.workers import EnvWorkers

            env.close()
            self.envs = EnvWorkers(self.env_id, self.env_kwargs, self.num_envs)
        n = self.num_envs
        self.obs, self.needs_reset, self.episode_steps = [{}] * n, [True] * n, [0] * n
        gamma = self.gamma
        self.windows = [NStepWindow(self.n_step, gamma) for _ in range(n)] if self.n_step > 1 and gamma is not None else []

    def restart_episodes(self) -> None:
        """Every env starts a new episode when next stepped (after warm-up, after a resume)."""
        self.needs_reset = [True] * self.num_envs

    def random_policy(self, obs: dict[str, np.ndarray], epsilon: float, rng: np.random.Generator) -> np.ndarray:
        """Uniformly random actions (warm-up)."""
        nvec = self.make_env().action_space.nvec
        return rng.integers(0, nvec, (self.num_envs, len(nvec)))

    def reward_of(self, reward: float, info: dict):
        """What a transition stores as its reward: the shared one, or each CAV's own with ``per_cav_reward``."""
        if not self.per_cav_reward:
            return reward
        if "cav_reward" not in info:
            raise ValueError(f"data.per_cav_reward needs each CAV's own reward (info['cav_reward']), which "
                             f"{self.env_id} does not give")
        return info["cav_reward"]

    def _begin(self, i: int) -> None:
        self.obs[i], _ = self.envs.reset(i, self.next_episode_seed())
        self.needs_reset[i] = False
        self.episode_steps[i] = 0
        if self.windows:
            self.windows[i].clear()

    def begin_due_episodes(self) -> None:
        """Start the next episode of every env whose last one ended (done by :meth:`collect` before each step)."""
        for i, due in enumerate(self.needs_reset):
            if due:
                self._begin(i)

    def collect(self, policy: Policy, store: Store, count: bool = True) -> Iterator[int]:
        """Step every env once per iteration with ``policy``'s actions and ``store`` each transition (through
        its n-step window), then yield the number stored. ``count``: the steps are training steps (they move
        ``env_steps``, and ended episodes' metrics go to :attr:`finished`); warm-up's are not.

        An env whose worker died (restarted) loses its episode and starts a new one.
        """
        self.start()
        envs, obs, steps = self.envs, self.obs, self.episode_steps
        single = self.num_envs == 1
        while True:
            self.begin_due_episodes()
            epsilon = self.epsilon
            stacked = ({k: v[None] for k, v in obs[0].items()} if single else
                       {k: np.stack([o[k] for o in obs]) for k in obs[0]})
            actions = policy(stacked, epsilon, self.rng)
            stored = 0
            for i, result in enumerate(envs.step(actions)):
                if result is None:  # the worker died and was restarted
                    self.needs_reset[i] = True
                    continue
                next_obs, reward, terminated, truncated, info = result
                reward = self.reward_of(reward, info)
                action = actions[i]
                if self.store_executed and "executed_action" in info:
                    action = np.asarray(info["executed_action"], dtype=action.dtype)
                if self.windows:
                    for o, a, ret, nxt, term, discount in self.windows[i].push(obs[i], action, reward, next_obs,
                                                                               terminated, truncated):
                        store(i, o, a, ret, nxt, term, False, discount)
                        stored += 1
                else:
                    store(i, obs[i], action, reward, next_obs, terminated, truncated, None)
                    stored += 1
                steps[i] += 1
                if count:
                    self.env_steps += 1
                if terminated or truncated:
                    if count:
                        self.finished.append(dict(info["metrics"], epsilon=epsilon, episode_steps=float(steps[i]),
                                                  env_steps=float(self.env_steps)))
                    self.needs_reset[i] = True
                obs[i] = next_obs
            yield stored

    def until_episode_end(self, policy: Policy, store: Store) -> Iterator[int]:
        """:meth:`collect` (training steps) until an episode has ended; at once if one ended earlier and was not
        taken. Each ended episode gets ``env_steps_per_s``: of all envs together over the call it ended in
        (with one env: its own). Take it with :meth:`take_episode`."""
        if self.finished:
            return
        self.start()
        self.begin_due_episodes()  # the rate is of steps: resets come before the clock starts
        steps0, start = self.env_steps, time.perf_counter()
        for stored in self.collect(policy, store):
            yield stored
            if self.finished:
                break
        rate = (self.env_steps - steps0) / max(time.perf_counter() - start, 1e-9)
        for episode in self.finished:
            episode.setdefault("env_steps_per_s", rate)

    def take_episode(self) -> dict[str, float]:
        """The metrics of the oldest ended episode not yet taken."""
        return self.finished.pop(0)

    def close(self) -> None:
        if self.envs is not None:
            self.envs.close()
        elif self.env is not None:
            self.env.close()
        self.env = self.envs = None
        self.obs, self.needs_reset, self.episode_steps, self.finished = [], [], [], []

    def state_dict(self) -> dict[str, Any]:
        return {"env_steps": self.env_steps, "rng": self.rng.bit_generator.state,
                "seed_rng": self.seed_rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.env_steps = int(state["env_steps"])
        self.rng.bit_generator.state = state["rng"]
        self.seed_rng.bit_generator.state = state["seed_rng"]
