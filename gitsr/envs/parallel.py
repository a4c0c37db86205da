"""PettingZoo ``ParallelEnv`` views of the gitsr task envs: one agent per CAV."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from gitsr.envs.actions import KEEP
from gitsr.envs.config import OffRampConfig
from gitsr.envs.highway_offramp import CavStatus, HighwayOffRampEnv

__all__ = ["CavParallelEnv", "HighwayOffRampParallelEnv", "PER_AGENT_KEYS", "agent_name"]

#: observation keys with one row per CAV (the agent gets its own row); the others are shared
PER_AGENT_KEYS = ("agent_grid", "scene_ego", "action_mask", "route")


def agent_name(i: int) -> str:
    """The agent of CAV ``i``: ``"cav_<i>"``, the ``<group>_<index>`` form by which TorchRL's
    ``PettingZooWrapper`` puts all CAVs in one group (``"cav"``)."""
    return f"cav_{i}"


def _row(space: spaces.Space, i: int) -> spaces.Space:
    """The space of row ``i`` of a per-CAV key."""
    if isinstance(space, spaces.MultiBinary):  # action_mask (n_cavs, 9) -> (9,), PettingZoo's action mask
        row = space.shape[1:]
        # MultiBinary(9), not MultiBinary((9,)): TorchRL converts a MultiBinary of an int n only
        return spaces.MultiBinary(row[0]) if len(row) == 1 else spaces.Box(0, 1, row, np.int8)
    assert isinstance(space, spaces.Box)
    return spaces.Box(space.low[i], space.high[i], dtype=space.dtype)


class CavParallelEnv(ParallelEnv):
    """A gitsr task env (one ``MultiDiscrete`` action per CAV) as a PettingZoo ``ParallelEnv``.

    **Agents** ``"cav_0" .. "cav_{n-1}"`` (``possible_agents``, fixed; :func:`agent_name`).
    ``agents`` holds the CAVs still in the episode: those not yet departed or on the road. A
    CAV that exits by its ramp, collides or leaves by the road's end is *terminated* in that
    step and leaves ``agents``; at the time limit every remaining agent is *truncated*. CAVs
    absent from a hand-made scenario are never agents.

    **Observation** of agent ``i``: a ``Dict`` with its own rows of the per-CAV arrays
    (``agent_grid`` ``(n_lanes, grid_cells)``, ``scene_ego`` ``(2,)``), every shared array of
    the env (``scene_grid``, ``features``, ``adjacency``, ``vehicle_mask``, ``cav_mask``,
    ``agent_mask``) and ``agent_index`` = ``i``, its slot in ``features``/``adjacency``; from an
    env built with ``action_mask=True`` also its own ``action_mask`` ``(9,)`` int8 (1 = allowed),
    PettingZoo's convention for masked policies; from one built with ``route_observation=True`` its own
    ``route`` ``(2,)``.

    **Action** ``Discrete(9)``, the env's per-CAV action. ``step`` needs an action for every
    agent in ``agents``; actions of agents of ``possible_agents`` that have left (or never
    were agents) are accepted and ignored, as libraries that act for a fixed set of agents
    send them (TorchRL); any other name is refused (``ValueError``).

    **Reward**: the env's reward is a team reward (speed, collisions and intention summed
    over all CAVs); every agent in the step gets it.

    **Infos**: every agent's info has the same keys, each a Python scalar of a fixed type, at
    ``reset`` and at every ``step`` (libraries such as TorchRL build their specs from the
    reset's infos):

    - ``status`` (int): the agent's :class:`~gitsr.envs.CavStatus` code;
    - ``reward_<term>`` (float): each named term of the env's reward (those of its
      ``reward_weights``: ``reward_speed``, ``reward_collision`` and the task's own, e.g.
      ``reward_intention`` or ``reward_merge``); 0.0 at ``reset``;
    - ``metrics_<name>`` (float): the env's episode metrics so far (``metrics_success_rate``,
      ``metrics_collisions``, ``metrics_mean_speed``, ``metrics_return``); in the episode's
      last step they are the env's ``info["metrics"]``. Flat keys, no nested dict: a nested
      info is no tensor.

    **TorchRL** wraps it as it is, all CAVs in one group ``"cav"``::

        from torchrl.envs import PettingZooWrapper
        env = PettingZooWrapper(env=HighwayOffRampParallelEnv(), use_mask=True, done_on_any=False)
        data = env.rollout(10_000)  # to the episode's end

    ``use_mask=True``: agents leave during the episode (the group's ``"mask"`` says which are
    live; without it the wrapper refuses the step after the first exit). ``done_on_any=False``:
    the episode is done when every agent is (TorchRL's default for parallel envs ends it at
    the first CAV's exit). From an env built with ``action_mask=True`` the wrapper moves each
    agent's ``action_mask`` to the group's ``"action_mask"`` (bool, ``(n_cavs, 9)``) and masks
    its action spec with it, so ``rand_action`` and masked distributions keep to the allowed
    actions, with ``categorical_actions`` ``True`` (action indices) or ``False`` (one-hot).

    Args:
        env: the gymnasium env (e.g. a :class:`~gitsr.envs.HighwayOffRampEnv`): a
            :class:`~gitsr.envs.task.SumoTask` or one that has its ``reward_weights`` and
            ``episode_metrics()``.
    """

    metadata = {"name": "gitsr_cavs_v0", "render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(self, env: gym.Env) -> None:
        self.env: Any = env
        self.render_mode = getattr(env, "render_mode", None)
        wrapped: Any = env
        n = int(wrapped.action_space.shape[0])
        self.possible_agents = [agent_name(i) for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        shared = {k: s for k, s in wrapped.observation_space.spaces.items() if k not in PER_AGENT_KEYS}
        self._observation_spaces = {}
        for i, agent in enumerate(self.possible_agents):
            own = {k: _row(wrapped.observation_space[k], i) for k in PER_AGENT_KEYS if k in wrapped.observation_space.spaces}
            self._observation_spaces[agent] = spaces.Dict({**own, **shared, "agent_index": spaces.Discrete(n)})
        self._action_spaces = {a: spaces.Discrete(int(wrapped.action_space.nvec[i]))
                               for i, a in enumerate(self.possible_agents)}
        # the weighted terms only: a task may add unweighted ones to its info (the off-ramp's reward_success
        # with w_success=0), which a reset could not know of
        self._terms = tuple(f"reward_{name}" for name in env.unwrapped.reward_weights)  # type: ignore[attr-defined]

    def observation_space(self, agent: str) -> spaces.Dict:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_spaces[agent]

    def _split(self, obs: dict[str, np.ndarray], agents) -> dict[str, dict]:
        out = {}
        for agent in agents:
            i = self._index[agent]
            view = {k: (v[i].copy() if k in PER_AGENT_KEYS else v.copy()) for k, v in obs.items()}
            view["agent_index"] = i
            out[agent] = view
        return out

    def _infos(self, agents: list[str], status: np.ndarray, info: dict[str, Any]) -> dict[str, dict[str, Any]]:
        """Every agent's info, with the same keys and types at reset and at every step (see the class)."""
        terms = {k: float(info.get(k, 0.0)) for k in self._terms}
        metrics = info.get("metrics")
        if metrics is None:  # not the episode's end: the metrics so far
            metrics = self.env.unwrapped.episode_metrics()
        shared = {**terms, **{f"metrics_{k}": float(v) for k, v in metrics.items()}}
        return {a: {"status": int(status[self._index[a]]), **shared} for a in agents}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        known = {k: options.pop(k) for k in ("departures",) if k in options}
        if options:
            gym.logger.warn(f"{type(self).__name__}.reset: options {sorted(options)} are not the env's and are not "
                            "used; known: ['departures']")
        obs, info = self.env.reset(seed=seed, options=known or None)
        status = info["cav_status"]
        self.agents = [a for a in self.possible_agents if status[self._index[a]] <= CavStatus.DRIVING]
        return self._split(obs, self.agents), self._infos(self.agents, status, info)

    def step(self, actions: dict[str, int]):
        unknown = sorted(set(actions) - set(self.possible_agents))
        missing = sorted(set(self.agents) - set(actions))
        if unknown or missing:
            raise ValueError(f"step needs one action for each agent in env.agents {self.agents}; "
                             f"missing {missing}, unknown agents {unknown} (agents are {self.possible_agents})")
        joint = np.full(len(self.possible_agents), KEEP, np.int64)  # for CAVs that are not agents: ignored
        for agent in self.agents:  # the actions of agents that have left are ignored, their values too
            act, n_actions = actions[agent], int(self._action_spaces[agent].n)
            value = np.asarray(act)
            if value.shape != () or value.dtype.kind not in "iu" or not 0 <= int(value) < n_actions:
                raise ValueError(f"action of {agent} must be an integer in 0..{n_actions - 1}, got {act!r}")
            joint[self._index[agent]] = int(value)
        obs, reward, terminated, truncated, info = self.env.step(joint)
        status = info["cav_status"]
        agents = self.agents
        done = {a: bool(status[self._index[a]] >= CavStatus.EXITED) for a in agents}
        terminations = {a: done[a] or terminated for a in agents}
        truncations = {a: truncated and not done[a] for a in agents}
        rewards = {a: float(reward) for a in agents}
        infos = self._infos(agents, status, info)
        observations = self._split(obs, agents)
        self.agents = [a for a in agents if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def render(self):
        return self.env.render()

    def close(self) -> None:
        self.env.close()


class HighwayOffRampParallelEnv(CavParallelEnv):
    """The off-ramp task (:class:`~gitsr.envs.HighwayOffRampEnv`, same arguments and defaults)
    as a PettingZoo ``ParallelEnv``; see :class:`CavParallelEnv` for agents, observations,
    rewards, infos, episode ends and the TorchRL settings."""

    metadata = {**CavParallelEnv.metadata, "name": "gitsr_highway_offramp_v0"}

    def __init__(self, config: OffRampConfig | None = None, **kwargs: Any) -> None:
        super().__init__(HighwayOffRampEnv(config, **kwargs))


HighwayOffRampParallelEnv.__signature__ = OffRampConfig.signature()  # type: ignore[attr-defined]
