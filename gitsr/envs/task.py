"""What every gitsr driving task shares: the gymnasium API over SUMO, with the task's rules as hooks.

A task (one file, e.g. ``highway_offramp.py``) is a configuration (:mod:`gitsr.envs.config`: its fields
beside the shared ones) and a subclass of :class:`SumoTask` that builds its road and answers the hooks:
its routes and random departures, where each vehicle may start, how its CAVs are steered, when a CAV is
done (exit, failure), its reward terms and its render caption. Everything else is here: the SUMO session
(libsumo, or TraCI), loading and seeding, the CAVs' action semantics, collisions and arrivals, the one bulk
state read per step, the observation, the metrics, rendering, copies refused. Status changes belong to the
:class:`~gitsr.envs.tracker.CavTracker`, rewards to :mod:`gitsr.envs.rewards`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gitsr.envs.actions import (LANE_CHANGE, LAT_KEEP, LAT_LEFT, LAT_RIGHT, LON_DECELERATE, N_ACTIONS, N_LAT, N_LON,
                                 compose)
from gitsr.envs.masking import action_mask
from gitsr.envs.network import VEHICLE_LENGTH
from gitsr.envs.observation import SceneGeometry, SceneObservation, VehicleState
from gitsr.envs.config import CAV_SAFETY_MODES, OWNED_SUMO_OPTIONS, TaskConfig
from gitsr.envs.rewards import Reward, Term
from gitsr.envs.sumo import Departure, open_session
from gitsr.envs.tracker import ABSENT, DRIVING, EXITED, LEFT_END, CavStatus, CavTracker

PROGRESS_UNIT = 100.0  #: m: the progress shaping's potential is minus the distance to the goal in these units

__all__ = ["SumoTask", "CavStatus", "CAV_SAFETY_MODES", "OWNED_SUMO_OPTIONS", "sumo_lane_index"]


class SumoTask(gym.Env):
    """The shared machinery of a multi-CAV task on SUMO; see the module docstring.

    ``SumoTask(config=None, **fields)``: the task's configuration (its :attr:`Config`), or its fields as
    keywords, or a configuration with some fields replaced; checked as a whole first
    (:meth:`gitsr.envs.config.TaskConfig.from_kwargs`: an unknown field is refused naming the known ones).
    ``env.config`` is the configuration; the constructor's signature lists every field with its default.

    A task sets :attr:`Config` and builds its road in :meth:`_build`, which sets ``self.network`` (with
    ``net_file``, ``v_max``, ``length``), ``self._vtypes`` (the vehicle-type file), ``self.n_cav_types``,
    ``self._cav_vtype`` (per CAV: its type code ``1..n_cav_types``), ``self._rows`` (lane id -> observation
    row) and ``self.reward`` (its :class:`~gitsr.envs.rewards.Reward`), and returns the scene geometry.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}
    #: the task's configuration class
    Config: type[TaskConfig] = TaskConfig

    # set by the task in _build (see the class docstring)
    network: Any
    _vtypes: Path
    n_cav_types: int
    _cav_vtype: tuple[int, ...]
    _rows: dict[str, int]
    reward: Reward
    #: the rows' lanes on which ``_outcome`` is asked too (it always is on a lane that is no row)
    _outcome_lanes: frozenset[str] = frozenset()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.__signature__ = cls.Config.signature()  # type: ignore[attr-defined]

    def __init__(self, config: TaskConfig | None = None, **fields: Any) -> None:
        super().__init__()
        self.config = self.Config.from_kwargs(fields, base=config)  # all checked before anything is built
        self._session: Any = None
        self._closed = False
        self._setup(self._build())

    # ------------------------------------------------------------------ the configuration, as attributes
    @property
    def n_cavs(self) -> int:
        return self.config.n_cavs

    @property
    def n_hdvs(self) -> int:
        return self.config.n_hdvs

    @property
    def n_vehicles(self) -> int:
        return self.config.n_cavs + self.config.n_hdvs

    @property
    def step_length(self) -> float:
        return self.config.step_length

    @property
    def max_episode_steps(self) -> int:
        return self.config.max_episode_steps

    @property
    def cav_control(self) -> str:
        return self.config.cav_control

    @property
    def cav_safety(self) -> str:
        return self.config.cav_safety

    @property
    def sumo_backend(self) -> str:
        return self.config.sumo_backend

    @property
    def render_mode(self) -> str | None:  # type: ignore[override]
        return self.config.render_mode

    @property
    def masks_actions(self) -> bool:
        return self.config.action_mask

    @property
    def reward_weights(self) -> dict[str, float]:
        """Term name -> weight (``info["reward_<name>"]`` holds each term, weighted or not)."""
        return self.reward.weights

    # ------------------------------------------------------------------ set-up
    def _build(self) -> SceneGeometry:
        """The task's road, vehicle types, lane rows and reward (see the class docstring)."""
        raise NotImplementedError

    def _setup(self, geometry: SceneGeometry) -> None:
        """After the subclass has its road: the observation, the spaces, the slots."""
        self.geometry = geometry
        self.observation = SceneObservation(geometry, self.n_vehicles, self.n_cav_types)
        self.observation_space = self.observation.space
        extra: dict[str, spaces.Space] = {}  # the observation keeps its keys and values; these are more keys
        if self.masks_actions:
            extra["action_mask"] = spaces.Box(0, 1, (self.n_cavs, N_ACTIONS), np.int8)
        if self.config.route_observation:
            extra["route"] = spaces.Box(0.0, 1.0, (self.n_cavs, 2), np.float32)
        if extra:
            self.observation_space = spaces.Dict({**self.observation.space.spaces, **extra})
        self.action_space = spaces.MultiDiscrete(np.full(self.n_cavs, N_ACTIONS, np.int64))
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self.step_length}
        self._renderer = self._make_renderer() if self.render_mode == "rgb_array" else None
        self._ids = [f"cav{i}" for i in range(self.n_cavs)] + [f"hdv{j}" for j in range(self.n_hdvs)]
        self._slot = {vid: k for k, vid in enumerate(self._ids)}
        self._vtype = np.array(list(self._cav_vtype) + [self.n_cav_types + 1] * self.n_hdvs, np.int64)
        self._mask: np.ndarray | None = None  # the action mask of the current observation, where computed
        self._lane_cache: dict[str, tuple[Any, int, int]] = {}  # _lane_facts
        self.tracker = CavTracker(self.n_cavs)
        # every task's route and progress shaping (TaskConfig.w_route, w_progress): reported always, summed only
        # with a weight
        shaping = {"route": self.config.w_route, "progress": self.config.w_progress}
        self.reward = Reward([*self.reward.terms, Term("route"), Term("progress")],
                             {**self.reward.weights, **{k: w for k, w in shaping.items() if w}})
        self._potential = np.zeros(self.n_cavs)  # each CAV's route potential after the last step
        self._progress = np.zeros(self.n_cavs)  # and its progress potential
        self._progress_on_road = np.zeros(self.n_cavs, bool)  # which CAVs were on the road then
        self._reset_task()  # so that load_scenario works before any reset too (the benchmarks' bare loops)
        self._needs_reset = True

    @property
    def _status(self) -> np.ndarray:
        """Each CAV's :class:`CavStatus` code (the tracker's)."""
        return self.tracker.status

    def __deepcopy__(self, memo):
        raise TypeError(self._no_copy())

    def __reduce_ex__(self, protocol):
        raise TypeError(self._no_copy())

    def _no_copy(self) -> str:
        return (f"{type(self).__name__} cannot be copied or pickled: it drives a live SUMO simulation (this "
                "process's libsumo, or a TraCI connection), which a copy would share. Create another env from the "
                "same arguments instead (in this process with sumo_backend='traci' or 'auto', or in another one, "
                "e.g. gymnasium.vector.AsyncVectorEnv with a factory function).")

    # ------------------------------------------------------------------ the task's hooks
    def _draw_departures(self) -> list[Departure]:
        """The random scenario: every vehicle (HDVs first) draws a departure time on the step grid in
        ``[0, depart_window]``, then a lane of the road (``_start_lane`` maps it to the task's own)."""
        rng = self.np_random
        n_slots = int(round(self.config.depart_window / self.step_length)) + 1
        deps = []
        for kind, n in (("hdv", self.n_hdvs), ("cav", self.n_cavs)):
            for i in range(n):
                time = float(rng.integers(n_slots)) * self.step_length
                lane = int(rng.integers(self.network.n_lanes))
                deps.append(Departure(kind, i, time=time, lane=self._start_lane(kind, i, lane)))
        return deps

    def _start_lane(self, kind: str, index: int, lane: int) -> int:
        """The departure lane of a drawn vehicle (default: the drawn lane of the road)."""
        return lane

    def _check_departure(self, dep: Departure) -> None:
        """Task-specific checks of a hand-made departure (its lane, its position)."""

    def _add_routes(self) -> None:
        raise NotImplementedError

    def _add_vehicle(self, dep: Departure) -> None:
        raise NotImplementedError

    def _steer(self, i: int, vid: str, lane: int | None, edge: Any) -> None:
        """After CAV ``i``'s action was applied: the task's routing (e.g. onto a ramp); ``lane`` is SUMO's
        index of the lane it was on before the action (``None`` inside a junction, where ``edge`` is). The one
        hook that acts (on SUMO's routes); the others only answer."""

    def _lane_edge(self, lane_id: str) -> Any:
        """The road edge a lane id belongs to, or ``None`` inside a junction (no lane change there)."""
        raise NotImplementedError

    def _outcome(self, i: int, vid: str, lane_id: str) -> int | None:
        """Whether driving CAV ``i``, now on ``lane_id``, is done there: ``EXITED`` (e.g. on its own ramp),
        ``LEFT_END`` (e.g. at the end of the acceleration lane) or ``None`` (it drives on). A CAV that is done
        is taken out of the simulation. Asked where ``lane_id`` is no row of ``self._rows``, or one of
        ``self._outcome_lanes`` (each step's question costs: the rows are where CAVs drive on).

        Every other lane a vehicle is on must be a row of ``self._rows``. A row is not SUMO's lane index (the
        merge task's row 0 is the ramp side), but on every edge the rows of its lanes must be consecutive in
        SUMO's order (``row = first_row(edge) + lane index``), so that one lane to the left is one row up: the
        action mask finds a change's neighbours by row."""
        return None

    def _arrival_outcome(self, i: int) -> int:
        """The status of driving CAV ``i`` that left SUMO by its route's end (default: failed)."""
        return LEFT_END

    def _milestone_due(self, dep: Departure) -> bool:
        """Whether a CAV departing so has the task's milestone to reach (the merge task: a ramp CAV on the
        ramp has a merge to make); default: no task milestone."""
        return False

    def _reaches_milestone(self, i: int, row: int) -> bool:
        """Whether CAV ``i``, due its milestone, reached it by being in observation row ``row`` now."""
        return False

    def _route_need(self, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """For each CAV ``(lanes it still has to cross to its goal lane, m left to where it must be in it)``,
        ``(n_cavs,)`` each (read for CAVs on the road only): the route shaping's potential
        (:meth:`route_potential`). ``rows``: the observation rows to judge the CAVs in, ``(n_cavs,)`` (default
        where they are; the route mask asks about the row of a lane change). Default none: no lane to cross."""
        return np.zeros(self.n_cavs), np.full(self.n_cavs, np.inf)

    def route_potential(self) -> np.ndarray:
        """Each CAV's route potential ``Phi`` now, ``(n_cavs,)``: ``-lanes * clip(1 - d / route_horizon, 0, 1)`` on
        the road (:meth:`_route_need`), 0 off it (not yet departed, or done)."""
        lanes, dist = self._route_need()
        weight = np.clip(1.0 - np.asarray(dist, np.float64) / self.config.route_horizon, 0.0, 1.0)
        return np.where(self._state.present[:self.n_cavs], -np.asarray(lanes, np.float64) * weight, 0.0)

    def _route_shaping(self) -> list[float]:
        """``route_gamma * Phi(s') - Phi(s)`` for each CAV over the step just made (``R_route``)."""
        now = self.route_potential()
        shaped = self.config.route_gamma * now - self._potential
        self._potential = now
        return shaped.tolist()

    def _goal_distance(self) -> np.ndarray:
        """Metres each CAV still has to drive to where it succeeds, ``(n_cavs,)`` (read for CAVs on the road
        only): the progress shaping's potential (:meth:`progress_potential`)."""
        raise NotImplementedError

    def progress_potential(self) -> np.ndarray:
        """Each CAV's progress potential ``Phi`` now, ``(n_cavs,)``: ``-max(d, 0) / 100`` on the road
        (:meth:`_goal_distance`), 0 off it (not yet departed, or done)."""
        present = self._state.present[:self.n_cavs]
        if not present.any():
            return np.zeros(self.n_cavs)
        dist = np.maximum(np.asarray(self._goal_distance(), np.float64), 0.0)
        return np.where(present, -dist / PROGRESS_UNIT, 0.0)

    def _progress_shaping(self) -> list[float]:
        """``route_gamma * Phi(s') - Phi(s)`` for each CAV over the step just made (``R_progress``), 0 for a CAV
        that was not on the road before it: its term starts where it entered, so the jump of its potential from 0
        at its departure (its whole route) is no one's reward, not even the team's."""
        now = self.progress_potential()
        shaped = np.where(self._progress_on_road, self.config.route_gamma * now - self._progress, 0.0)
        self._progress = now
        self._progress_on_road = self._state.present[:self.n_cavs].copy()
        return shaped.tolist()

    def _cav_terms(self) -> dict[str, list[float]]:
        """Each CAV's raw value of each of the task's reward terms in this step (:mod:`gitsr.envs.rewards`)."""
        raise NotImplementedError

    def _n_lanes_at(self, edge: Any) -> int:
        """Lanes a CAV may change among on ``edge`` (SUMO lane indices ``0 .. n - 1``)."""
        return self.geometry.n_lanes

    def _change_target(self, i: int, lat: int) -> int | None:
        """SUMO's index of the lane the lateral part ``lat`` takes CAV ``i`` to, or ``None`` where no lane
        change is made (keep lane; inside a junction; no such lane on the edge). The one place a lateral
        action becomes a lane: from SUMO's own lane index of the CAV, never from its observation row."""
        change = LANE_CHANGE[lat]
        if not change:
            return None
        edge, index, n_lanes = self._lane_facts(self._lane_id[i])
        if edge is None:
            return None
        target = index + change
        return target if 0 <= target < n_lanes else None

    def _lane_facts(self, lane_id: str) -> tuple[Any, int, int]:
        """``(edge, SUMO lane index, lanes a CAV may change among there)`` of a lane (``edge`` ``None`` inside a
        junction), from the hooks ``_lane_edge`` and ``_n_lanes_at``; kept per lane id, a road's lanes being few."""
        facts = self._lane_cache.get(lane_id)
        if facts is None:
            edge = self._lane_edge(lane_id)
            facts = (edge, sumo_lane_index(lane_id), self._n_lanes_at(edge)) if edge is not None else (None, -1, 0)
            self._lane_cache[lane_id] = facts
        return facts

    def _caption(self) -> str:
        raise NotImplementedError

    def _colour(self, k: int):
        raise NotImplementedError

    # ------------------------------------------------------------------ gymnasium API
    def _sumo_options(self, seed: int) -> list[str]:
        ours = {
            "--net-file": str(self.network.net_file),
            "--additional-files": str(self._vtypes),
            "--step-length": repr(self.step_length),
            "--seed": str(seed),
            "--begin": "0",
            "--collision.action": "remove",
            "--collision.mingap-factor": "0",  # only physical contact counts
            "--collision.check-junctions": "true",
            "--time-to-teleport": "-1",  # a stuck vehicle stays stuck, it does not jump ahead
            "--no-step-log": "true",
            "--no-warnings": "true",
        }
        return [item for pair in ours.items() for item in pair] + list(self.config.sumo_args)

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if self._closed:
            raise RuntimeError("this env is closed; create a new one")
        options = dict(options or {})
        departures = options.pop("departures", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; known: ['departures']")
        if departures is None:
            departures, self._awaited = self._draw_departures(), {}
        else:  # a hand-made vehicle SUMO cannot insert at its time (its place not free) is said so
            departures = self._check_departures(departures)
            self._awaited = {f"{d.kind}{d.index}": d for d in departures}
        self._needs_reset = True
        self._reset_task()
        self.load_scenario(self._sumo_options(int(self.np_random.integers(0, 2**31 - 1))), departures)

        self.tracker.start([d.index for d in departures if d.kind == "cav"],
                           [d.index for d in departures if d.kind == "cav" and self._milestone_due(d)])
        self._lane_id = [""] * self.n_vehicles
        self._state = VehicleState.empty(self.n_vehicles)
        self._state.vtype[:] = self._vtype
        self._y = np.zeros(self.n_vehicles)  # lateral position, for rendering only
        self._crashes: list[tuple[float, float]] = []
        self._t = 0
        self._return = 0.0
        self._speed_sum = 0.0
        self._cav_steps = 0
        sumo = self.sumo
        for _ in range(int(np.ceil((self.config.depart_window + 60.0) / self.step_length))):
            sumo.simulationStep()
            self._after_sumo_step()
            if (self._status == DRIVING).any():
                break
        else:
            raise RuntimeError("no CAV could enter the road within the departure window + 60 s")
        self._needs_reset = False
        self._potential = self.route_potential()
        self._progress = self.progress_potential()
        self._progress_on_road = self._state.present[:self.n_cavs].copy()
        return self._observe(), {"cav_status": self._status.copy(), "time": sumo.simulation.getTime()}

    def draw_scenario(self, seed: int) -> tuple[list[str], list[Departure]]:
        """What ``reset(seed=seed)`` loads: SUMO's options (with the ``--seed`` drawn from the episode
        seed) and the random departures. With :meth:`load_scenario`, for tools that run the same
        episodes on SUMO alone (``benchmarks/env_step.py``)."""
        from gymnasium.utils import seeding

        self.np_random, _ = seeding.np_random(seed)  # as gymnasium's reset(seed=seed) does
        departures = self._draw_departures()
        return self._sumo_options(int(self.np_random.integers(0, 2**31 - 1))), departures

    def load_scenario(self, options: list[str], departures: list[Departure]) -> None:
        """Open the env's SUMO session (:func:`gitsr.envs.sumo.open_session`: by ``sumo_backend``), load SUMO
        with ``options`` and add the task's routes and the ``departures``; the env's own per-step state is not
        touched (``reset`` does that)."""
        self._session = open_session(self, self.sumo_backend, self._session)
        self._session.load(options)
        self._add_routes()
        for dep in departures:
            self._add_vehicle(dep)

    def _reset_task(self) -> None:
        """Per-episode state of the task, set before the vehicles are added (``_add_vehicle`` may note each)."""

    def step(self, action) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("call reset() before step(): the episode is over or was never started")
        action = self._check_action(action)
        shielded = None
        if self.cav_control == "agent":
            if self.cav_safety == "shield":
                shielded = self._shield(action)
                action = shielded[0].tolist()
            self._apply(action)
        sumo = self.sumo
        sumo.simulationStep()
        self._after_sumo_step()
        self._t += 1

        tracker, state, n = self.tracker, self._state, self.n_cavs
        present = state.present[:n].tolist()
        raw = {**self._cav_terms(), "route": self._route_shaping(), "progress": self._progress_shaping()}
        terms, reward, cav_reward = self.reward(raw, present, tracker.n_collisions)
        self._return += reward
        n_present = sum(present)
        self._speed_sum += terms["speed"] * self.network.v_max * n_present
        self._cav_steps += n_present

        terminated = tracker.all_done
        truncated = not terminated and self._t >= self.max_episode_steps
        info = {**{f"reward_{name}": value for name, value in terms.items()},
                "collisions": tracker.n_collisions, "cav_status": tracker.status.copy(),
                "time": sumo.simulation.getTime(), "cav_reward": cav_reward, "route_potential": self._potential.copy(),
                "progress_potential": self._progress.copy()}
        if shielded is not None:
            info["executed_action"], info["shield_replaced"] = shielded
        if terminated or truncated:
            self._needs_reset = True
            info["metrics"] = self.episode_metrics()
        return self._observe(), float(reward), terminated, truncated, info

    def _shield(self, action: list[int], hdv_cut_in: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``cav_safety="shield"``: the joint action made safe (executed actions, which were replaced). A CAV
        whose back is still in the junction it just left changes no lane here: the change would leave its back
        in the old lane, unseen there (the state puts a vehicle in the row of its front). ``hdv_cut_in``: rule
        2c's HDVs, the env's ``shield_hdv_cut_in`` unless given (a diagnosis asking what another rule would do;
        reads SUMO, changes nothing)."""
        from gitsr.envs.shield import shield

        can_change = self._can_change()
        mask = None if self._mask is None else self._mask.copy()  # the observation's, for this state
        sumo, length = self.sumo, self._state.length
        for i in np.flatnonzero(can_change[:, LAT_LEFT] | can_change[:, LAT_RIGHT]):
            if sumo.vehicle.getLanePosition(self._ids[i]) < length[i]:
                can_change[i, [LAT_LEFT, LAT_RIGHT]] = False
                if mask is not None:  # as action_mask's rule 1 for this can_change
                    mask[i, [compose(lat, lon) for lat in (LAT_LEFT, LAT_RIGHT) for lon in range(N_LON)]] = 0
        return shield(self._state, self.n_cavs, action, can_change, self.step_length, self.config.accel, self.config.decel,
                      self.network.v_max, mask=mask,
                      hdv_cut_in=self.config.shield_hdv_cut_in if hdv_cut_in is None else hdv_cut_in,
                      follower_gap=self.config.follower_gap)

    def _observe(self) -> dict[str, np.ndarray]:
        obs = self.observation(self._state)
        self._mask = None  # the mask of this state, where computed: the shield reuses it
        if self.masks_actions:
            obs["action_mask"] = self.allowed_actions()
            self._mask = obs["action_mask"].copy()  # the caller's array may be changed in place
        if self.config.route_observation:
            obs["route"] = self.route_observation()
        return obs

    def route_observation(self) -> np.ndarray:
        """``(n_cavs, 2)`` float32, the observation's ``route`` (``route_observation=True``): per CAV on the road
        the lanes still to cross to its goal lane over ``max(n_lanes - 1, 1)`` (the most there can be) and the
        distance left to the task's point of no return over ``road_length`` (:meth:`_route_need`: the CAV's diverge;
        the end of the acceleration lane, for every CAV), each clipped to ``[0, 1]``; zeros off the road."""
        lanes, dist = self._route_need()
        out = np.stack([np.asarray(lanes, np.float64) / max(self.network.n_lanes - 1, 1),
                        np.asarray(dist, np.float64) / self.config.road_length], axis=1)
        out = np.clip(np.nan_to_num(out, posinf=1.0), 0.0, 1.0)  # no lane to cross: an infinite distance
        out[~self._state.present[:self.n_cavs]] = 0.0
        return out.astype(np.float32)

    def allowed_actions(self) -> np.ndarray:
        """``(n_cavs, 9)`` int8: which actions each CAV may take now (:func:`gitsr.envs.masking.action_mask`:
        lane changes that exist, gaps that are safe; keep lane and decelerate is always allowed)."""
        cfg = self.config
        mask = action_mask(self._state, self.n_cavs, self._can_change(), self.step_length, cfg.accel, cfg.decel,
                           self.network.v_max, cfg.follower_gap)
        if cfg.route_mask:
            self._mask_route(mask)
        if cfg.route_commit > 0:
            self._commit_route(mask)
        return mask

    def _mask_route(self, mask: np.ndarray) -> None:
        """``route_mask=True``, in place: a CAV on the road within ``route_horizon`` of where it must be in its goal
        lane may not make a lane change that adds a lane to cross to it (:meth:`_route_need` for the row of the
        change), as SUMO's strategic lane changing does not. Keep lane is never masked here."""
        n, state = self.n_cavs, self._state
        lanes, dist = self._route_need()
        near = state.present[:n] & (np.asarray(dist, np.float64) < self.config.route_horizon)
        rows = state.lane[:n].astype(np.int64)
        for lat in (LAT_LEFT, LAT_RIGHT):
            after, _ = self._route_need(rows + LANE_CHANGE[lat])
            away = near & (np.asarray(after) > np.asarray(lanes))
            columns = np.array([compose(lat, lon) for lon in range(N_LON)])
            mask[np.ix_(np.flatnonzero(away), columns)] = 0

    def route_toward(self) -> np.ndarray:
        """``(n_cavs, 3)`` bool by lateral part: whether a lane change that way takes a lane away from those the CAV
        still has to cross to its goal lane (:meth:`_route_need`); keep lane never does, nor a change to a row right
        of row 0, which does not exist."""
        rows = self._state.lane[:self.n_cavs].astype(np.int64)
        lanes = np.asarray(self._route_need()[0], np.float64)
        toward = np.zeros((self.n_cavs, N_LAT), bool)
        for lat in (LAT_LEFT, LAT_RIGHT):
            after, _ = self._route_need(rows + LANE_CHANGE[lat])
            toward[:, lat] = (np.asarray(after) < lanes) & (rows + LANE_CHANGE[lat] >= 0)
        return toward

    def _commit_route(self, mask: np.ndarray) -> None:
        """``route_commit > 0``, in place: a CAV on the road with ``L > 0`` lanes to cross, less than
        ``L * route_commit`` before where it must be in its goal lane, and a change allowed that takes a lane away
        (:meth:`_route_need` for the row of the change) may only make such a change or keep its lane and
        decelerate, which stays allowed (the mask's invariant: some action is always allowed, and that one is
        safe)."""
        n, state = self.n_cavs, self._state
        lanes, dist = (np.asarray(a, np.float64) for a in self._route_need())
        toward = self.route_toward()
        columns = np.array([[compose(lat, lon) for lon in range(N_LON)] for lat in range(N_LAT)])  # (lat, lon)
        allowed_toward = (mask[:, columns] > 0).any(axis=2) & toward  # (n, lat)
        commit = (state.present[:n] & (lanes > 0) & np.isfinite(dist) & (dist >= 0)
                  & (dist < lanes * self.config.route_commit) & allowed_toward.any(axis=1))
        keep_decel = compose(LAT_KEEP, LON_DECELERATE)
        for i in np.flatnonzero(commit):
            for lat in range(N_LAT):
                if not toward[i, lat]:
                    mask[i, [a for a in columns[lat] if a != keep_decel]] = 0

    def _can_change(self) -> np.ndarray:
        """``(n_cavs, 3)`` bool by lateral part: whether it leads to a lane the env would change to (keep: always)."""
        can_change = np.zeros((self.n_cavs, N_LAT), bool)
        can_change[:, LAT_KEEP] = True
        for i in np.flatnonzero(self._status == DRIVING):
            for lat, change in LANE_CHANGE.items():
                if change:
                    can_change[i, lat] = self._change_target(int(i), lat) is not None
        return can_change

    def episode_metrics(self) -> dict[str, float]:
        """The paper's four metrics of the episode so far."""
        return {
            "success_rate": float(np.mean(self._status[self._status != ABSENT] == EXITED)),
            "collisions": float(self.tracker.collisions),
            "mean_speed": self._speed_sum / self._cav_steps if self._cav_steps else 0.0,
            "return": float(self._return),
        }

    def render(self) -> np.ndarray | None:
        """A top-down RGB frame ``(height, width, 3)`` of the current step (``render_mode="rgb_array"``)."""
        if self._renderer is None:
            gym.logger.warn("render() needs render_mode='rgb_array'")
            return None
        state = self._state
        vehicles = [(state.x[k], self._y[k], state.length[k], self._colour(int(k))) for k in np.flatnonzero(state.present)]
        return self._renderer.frame(vehicles, self._crashes, self._caption())

    @property
    def renderer(self):
        """The :class:`~gitsr.envs.rendering.TopDownRenderer` of ``render_mode="rgb_array"`` (else ``None``)."""
        return self._renderer

    def _make_renderer(self):
        import sumolib

        from gitsr.envs.rendering import TopDownRenderer

        net = sumolib.net.readNet(str(self.network.net_file), withInternal=True)
        shapes = tuple(tuple(lane.getShape()) for edge in net.getEdges(withInternal=True) for lane in edge.getLanes())
        return TopDownRenderer(lane_shapes=shapes)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._needs_reset = True
        if self._session is not None:
            self._session.close()
            self._session = None

    # ------------------------------------------------------------------ scenario
    def _check_departures(self, departures) -> list[Departure]:
        """A hand-made scenario, checked against the env (``Departure`` checked its own numbers)."""
        seen = set()
        out: list[Departure] = []
        for dep in departures:
            if not isinstance(dep, Departure):
                raise ValueError(f"departures must be Departure objects, got {dep!r}")
            limit = {"cav": self.n_cavs, "hdv": self.n_hdvs}[dep.kind]
            if not dep.index < limit:
                raise ValueError(f"{dep.kind} index {dep.index} out of range 0..{limit - 1}")
            if (dep.kind, dep.index) in seen:
                raise ValueError(f"two departures for {dep.kind}{dep.index}")
            if dep.speed is not None and dep.speed > self.network.v_max:
                raise ValueError(f"{dep}: speed must be at most v_max={self.network.v_max}")
            self._check_departure(dep)
            for other in out:  # SUMO could never insert both: it would delay one (closer ones: see _warn_delayed)
                if self._overlap(dep, other):
                    raise ValueError(f"{dep} and {other} overlap: they depart in the same step in one lane less than "
                                     f"a vehicle length ({VEHICLE_LENGTH:g} m) apart; give one another x or time")
            seen.add((dep.kind, dep.index))
            out.append(dep)
        if not any(dep.kind == "cav" for dep in out):
            raise ValueError("a scenario needs at least one CAV departure")
        return out

    def _overlap(self, a: Departure, b: Departure) -> bool:
        same_step = self._insertion_step(a.time) == self._insertion_step(b.time)
        return same_step and a.lane == b.lane and abs(self._front_x(a) - self._front_x(b)) < VEHICLE_LENGTH

    def _insertion_step(self, time: float) -> int:
        """The step SUMO inserts a departure of ``time`` in: the first whose time is at or after it."""
        return math.ceil(time / self.step_length - 1e-9)

    def _front_x(self, dep: Departure) -> float:
        """Where a departure puts the vehicle's front along the road (default: its back at the road start)."""
        return dep.x if dep.x is not None else VEHICLE_LENGTH

    def _depart_speed(self, dep: Departure) -> float:
        return dep.speed if dep.speed is not None else (
            self.config.cav_depart_speed if dep.kind == "cav" else self.config.hdv_depart_speed)

    # ------------------------------------------------------------------ per step
    def _check_action(self, action) -> list[int]:
        a = np.asarray(action)
        if a.shape != (self.n_cavs,):
            raise ValueError(f"action must have shape ({self.n_cavs},), one value per CAV; got shape {a.shape}")
        integers = a.dtype.kind in "iu"
        if not integers:
            if a.dtype.kind != "f" or not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
                raise ValueError(f"actions must be integers in 0..{N_ACTIONS - 1}, got {action!r}")
        values = a.tolist()
        if min(values) < 0 or max(values) > N_ACTIONS - 1:
            raise ValueError(f"actions must be integers in 0..{N_ACTIONS - 1}, got {values}")
        return values if integers else [int(v) for v in values]

    def _apply(self, action: list[int]) -> None:
        """Each driving CAV's action: a lane change within the step (none inside a junction or off
        the road), and its speed changed by ``accel``/``decel`` times the step, within ``[0, v_max]``."""
        vehicle = self.sumo.vehicle
        v_max, step, lane_ids, ids = self.network.v_max, self.step_length, self._lane_id, self._ids
        dv = (self.config.accel * step, 0.0, -self.config.decel * step)
        speeds, status = self._state.v.tolist(), self._status.tolist()
        for i, a in enumerate(action):
            if status[i] != DRIVING:
                continue  # absent CAVs ignore their actions
            vid = ids[i]
            lat, lon = divmod(a, N_LON)  # gitsr.envs.actions.split
            if lat != LAT_KEEP:
                target = self._change_target(i, lat)
                if target is not None:
                    vehicle.changeLane(vid, target, step)
            vehicle.setSpeed(vid, min(max(speeds[i] + dv[lon], 0.0), v_max))
            edge, index, _ = self._lane_facts(lane_ids[i])
            self._steer(i, vid, index if edge is not None else None, edge)

    def _after_sumo_step(self) -> None:
        """The step's collisions, arrivals and departures (to the tracker) and the bulk state read."""
        sumo, session, tracker = self.sumo, self._session, self.tracker
        status, slot, C = tracker.status, self._slot, self.n_cavs
        tracker.begin()
        collisions, arrived, departed = session.events()
        # collisions first: with --collision.action remove a crashed vehicle is also "arrived"
        crashed: set[str] = set()
        for col in collisions:
            crashed.update((col.collider, col.victim))
            hit = [slot[v] for v in (col.collider, col.victim) if v in slot and slot[v] < C]
            if hit:
                tracker.collide(hit)
                both = [slot[v] for v in (col.collider, col.victim) if v in slot]
                self._crashes.append((float(self._state.x[both].mean()), float(self._y[both].mean())))
        for vid in arrived:
            k = slot[vid]
            if k < C and status[k] == DRIVING:
                tracker.finish(k, self._arrival_outcome(k))
        for vid in departed:
            self._awaited.pop(vid, None)
            if vid in crashed:  # inserted and removed in one step: it never drove (its CAV stays collided)
                continue
            session.subscribe(vid)
            k = slot[vid]
            if k < C:
                tracker.depart(k)
                if self.cav_control == "agent":
                    speed_mode, lane_change_mode = CAV_SAFETY_MODES[self.cav_safety]
                    sumo.vehicle.setLaneChangeMode(vid, lane_change_mode)
                    sumo.vehicle.setSpeedMode(vid, speed_mode)

        if self._awaited:
            self._warn_delayed(sumo.simulation.getTime())
        lane_ids, rows, watched, v_max = self._lane_id, self._rows, self._outcome_lanes, self.network.v_max
        slots, xs, ys, vs, lanes = [], [], [], [], []
        results, (POS, SPEED, LANE) = session.read()
        for vid, res in results.items():
            k = slot[vid]
            lane_id = res[LANE]
            row = rows.get(lane_id)
            if k < C:
                outcome = self._outcome(k, vid, lane_id) if row is None or lane_id in watched else None
                if outcome is not None:  # done where it is: off the road
                    tracker.finish(k, outcome)
                    self._remove(vid)
                    continue
                if row is not None and tracker.milestone_due(k) and self._reaches_milestone(k, row):
                    tracker.reach_milestone(k)
            if row is None:
                raise RuntimeError(f"{vid} is on lane {lane_id!r}, which is no lane of {type(self).__name__}'s road "
                                   "(nor a CAV's goal)")
            pos, speed = res[POS], res[SPEED]
            slots.append(k)
            xs.append(pos[0])
            ys.append(pos[1])
            vs.append(speed if speed < v_max else v_max)  # the observation promises v <= v_max
            lanes.append(row)
            lane_ids[k] = lane_id
        state, index = self._state, np.array(slots, np.intp)  # one index array for the six writes
        state.present[:] = False
        state.present[index] = True
        state.x[index] = xs
        self._y[index] = ys
        state.v[index] = vs
        state.lane[index] = lanes

    @property
    def sumo(self) -> Any:
        """The API of the simulation this env drives: the ``libsumo`` module or a TraCI connection (the same
        domains: ``.vehicle``, ``.simulation``, ``.route``, ...); tasks and tests call SUMO through it."""
        if self._session is None or self._session.api is None:
            raise RuntimeError("this env has no SUMO simulation: call reset() first")
        return self._session.api

    def _warn_delayed(self, now: float) -> None:
        """Warn once of each hand-made departure SUMO has not inserted a step after its time."""
        import warnings

        for vid, dep in list(self._awaited.items()):
            if now > dep.time + self.step_length + 1e-9:
                del self._awaited[vid]
                warnings.warn(f"SUMO delayed {vid}'s departure ({dep}): at t={now:g} s it is not on the road yet, its "
                              "place being taken or too close to another vehicle", RuntimeWarning, stacklevel=2)

    def _remove(self, vid: str) -> None:
        """Take a done vehicle out of the simulation (and of the bulk read: SUMO's next step would fail)."""
        self.sumo.vehicle.unsubscribe(vid)
        self.sumo.vehicle.remove(vid)


def sumo_lane_index(lane_id: str) -> int:
    """SUMO's index of a lane from its id (``<edge>_<index>``; 0 is the rightmost lane of its edge)."""
    return int(lane_id.rsplit("_", 1)[1])


def cache_folder(network_cache: str | os.PathLike | None) -> Path:
    from gitsr.envs.sumo import default_cache_root

    return Path(network_cache) if network_cache is not None else default_cache_root()

