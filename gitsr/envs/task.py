"""What every gitsr driving task shares: the gymnasium API over SUMO, with the task's rules as hooks.

A task (one file, e.g. ``highway_offramp.py``) subclasses :class:`SumoTask` and gives its
road, routes, random departures, where each vehicle may start, how its CAVs are steered, what
ends a CAV (exit, failure), its reward terms and its render caption. Everything else is
here: the SUMO session (libsumo, or TraCI), loading and seeding, the CAVs' action semantics, collisions and
arrivals, the one bulk state read per step, the observation, the reward as a weighted sum of
named terms, the metrics, rendering, copies refused.
"""

from __future__ import annotations

import math
import os
from enum import IntEnum
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gitsr.envs.arguments import COUNT, NON_NEGATIVE, POSITIVE, REAL, Number
from gitsr.envs.actions import LANE_CHANGE, LAT_KEEP, LAT_LEFT, LAT_RIGHT, N_ACTIONS, N_LAT, N_LON, compose, split
from gitsr.envs.masking import action_mask
from gitsr.envs.network import VEHICLE_LENGTH
from gitsr.envs.observation import SceneGeometry, SceneObservation, VehicleState
from gitsr.envs.sumo import BACKENDS, Departure, open_session

__all__ = ["SumoTask", "CavStatus", "CAV_SAFETY_MODES", "OWNED_SUMO_OPTIONS", "COMMON_NUMBERS", "sumo_lane_index"]

# SUMO options the env sets itself (with their short forms): the metrics, the collision rules and the
# scenario depend on them, so ``sumo_args`` may not change them
OWNED_SUMO_OPTIONS = frozenset({
    "--net-file", "-n", "--additional-files", "-a", "--route-files", "-r", "--configuration-file", "-c",
    "--step-length", "--seed", "--random", "--begin", "-b", "--end", "-e",
    "--collision.action", "--collision.mingap-factor", "--collision.check-junctions", "--time-to-teleport",
})


#: ``cav_safety`` -> (SUMO speed mode, lane-change mode) of agent-driven CAVs. "off": the agent's commands
#: are executed as given (speed mode 0: no safe-speed, acceleration or right-of-way checks; lane-change
#: mode 0: no lane change of SUMO's own and requested changes made regardless of others). "sumo": the
#: commands are executed only as far as SUMO's safety rules allow (speed mode 31: safe speed, bounded
#: acceleration and deceleration, right of way; lane-change mode 512: SUMO still makes no lane change of its
#: own, and a requested change waits until it respects the other drivers' speed and braking gaps).
#: "shield": SUMO's modes as for "off", and the joint action is made safe first by
#: :func:`gitsr.envs.shield.shield` (the executed actions are in ``info["executed_action"]``).
CAV_SAFETY_MODES = {"off": (0, 0), "sumo": (31, 512), "shield": (0, 0)}


class CavStatus(IntEnum):
    """Codes of ``info["cav_status"]``."""

    PENDING = 0  #: not yet on the road
    DRIVING = 1  #: on the road
    EXITED = 2  #: reached its goal (its ramp, the road's end): success
    COLLIDED = 3  #: removed after a collision
    LEFT_END = 4  #: failed otherwise: drove off the road's end having missed its ramp, or could not merge
    ABSENT = 5  #: not in this episode's hand-made scenario (not counted in the metrics)


# CavStatus codes as plain ints for the per-step NumPy work: comparing an array with an IntEnum member costs
# NumPy several failed attribute look-ups on the enum class (about 20 us a step of 200, measured)
PENDING, DRIVING, EXITED, COLLIDED, LEFT_END, ABSENT = (int(s) for s in CavStatus)

#: What each numeric argument every task has may be (a task's ``NUMBERS`` adds its own): checked, all in one
#: place, first thing in the task's constructor. The bounds past "finite and positive" keep an episode
#: finite: SUMO's time resolution is 1 ms, and ``reset`` steps through the whole departure window.
COMMON_NUMBERS: dict[str, Number] = {
    "n_cavs": Number(low=1, integer=True), "n_hdvs": COUNT,
    "v_max": POSITIVE, "step_length": Number(low=0.001, high=60.0),
    "hdv_depart_speed": NON_NEGATIVE, "cav_depart_speed": NON_NEGATIVE,
    "depart_window": Number(low=0.0, high=3600.0),
    "accel": POSITIVE, "decel": POSITIVE, "perception_range": POSITIVE,
    "grid_cells": Number(low=3, high=2001, integer=True),
    "w_speed": REAL, "w_collision": REAL,
    "max_episode_steps": Number(low=1, integer=True),
}


class SumoTask(gym.Env):
    """The shared machinery of a multi-CAV task on SUMO; see the module docstring.

    The common arguments (each task's docstring gives them with its own): ``n_cavs``,
    ``n_hdvs``, ``v_max``, ``step_length``, ``hdv_depart_speed``, ``cav_depart_speed``,
    ``depart_window``, ``accel``, ``decel``, ``perception_range``, ``grid_cells``, ``w_speed``,
    ``w_collision``, ``max_episode_steps``, ``cav_control``, ``cav_safety``, ``action_mask``,
    ``sumo_args``, ``render_mode``.

    A subclass sets, before calling :meth:`_setup`: ``self.network`` (with ``net_file``,
    ``v_max``, ``length``), ``self._vtypes`` (the vehicle-type file), ``self.n_cav_types``,
    ``self._cav_vtype`` (per CAV: its type code ``1..n_cav_types``), and the reward weights
    ``self.reward_weights`` (term name -> weight; ``info["reward_<name>"]`` holds each term).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}
    #: the task's numeric arguments and what each may be (:mod:`gitsr.envs.arguments`)
    NUMBERS: dict[str, Number] = COMMON_NUMBERS

    # set by the task before _setup (see the class docstring)
    network: Any
    _vtypes: Path
    n_cav_types: int
    _cav_vtype: tuple[int, ...]
    reward_weights: dict[str, float]

    # ------------------------------------------------------------------ set-up
    def _common_args(self, n_cavs, n_hdvs, v_max, step_length, hdv_depart_speed, cav_depart_speed, depart_window,
                     accel, decel, max_episode_steps, cav_control, sumo_args, render_mode, grid_cells,
                     cav_safety: str = "off", action_mask: bool = False, sumo_backend: str = "auto") -> None:
        # the numbers were checked by the task's check_numbers(self.NUMBERS, ...); what remains relates them
        for name, speed in (("hdv_depart_speed", hdv_depart_speed), ("cav_depart_speed", cav_depart_speed)):
            if speed > v_max:
                raise ValueError(f"{name} must be at most v_max={v_max}, got {speed}")
        if grid_cells % 2 == 0:
            raise ValueError(f"grid_cells must be odd, got {grid_cells}")
        if cav_control not in ("agent", "sumo"):
            raise ValueError(f"cav_control must be 'agent' or 'sumo', got {cav_control!r}")
        if cav_safety not in CAV_SAFETY_MODES:
            raise ValueError(f"cav_safety must be one of {sorted(CAV_SAFETY_MODES)}, got {cav_safety!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported; supported: {self.metadata['render_modes']}")
        if isinstance(sumo_args, str):
            raise ValueError(f"sumo_args must be a list of options, not one string: {sumo_args!r}")
        owned = sorted({str(a).split("=", 1)[0] for a in sumo_args} & OWNED_SUMO_OPTIONS)
        if owned:
            raise ValueError(f"sumo_args may not set {owned}: the env sets these itself (its metrics, collision "
                             "rules and scenario depend on them); use the env's own arguments (e.g. step_length)")
        self.n_cavs, self.n_hdvs = int(n_cavs), int(n_hdvs)
        self.n_vehicles = self.n_cavs + self.n_hdvs
        self.step_length = float(step_length)
        self.hdv_depart_speed, self.cav_depart_speed = float(hdv_depart_speed), float(cav_depart_speed)
        self.depart_window = float(depart_window)
        self.accel, self.decel = float(accel), float(decel)
        self.max_episode_steps = int(max_episode_steps)
        self.cav_control, self.cav_safety = cav_control, cav_safety
        if not isinstance(action_mask, bool):
            raise ValueError(f"action_mask must be true or false, got {action_mask!r}")
        self.masks_actions = action_mask
        self.sumo_args = tuple(str(a) for a in sumo_args)
        self.render_mode = render_mode
        if sumo_backend not in BACKENDS:
            raise ValueError(f"sumo_backend must be one of {list(BACKENDS)}, got {sumo_backend!r}")
        self.sumo_backend = sumo_backend
        self._session: Any = None
        self._closed = False

    def _setup(self, geometry: SceneGeometry) -> None:
        """After the subclass has its road: the observation, the spaces, the slots."""
        self.geometry = geometry
        self.observation = SceneObservation(geometry, self.n_vehicles, self.n_cav_types)
        self.observation_space = self.observation.space
        if self.masks_actions:  # the observation keeps its keys and values; the mask is one more key
            self.observation_space = spaces.Dict({**self.observation.space.spaces,
                                                  "action_mask": spaces.Box(0, 1, (self.n_cavs, N_ACTIONS), np.int8)})
        self.action_space = spaces.MultiDiscrete(np.full(self.n_cavs, N_ACTIONS, np.int64))
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self.step_length}
        self._renderer = self._make_renderer() if self.render_mode == "rgb_array" else None
        self._ids = [f"cav{i}" for i in range(self.n_cavs)] + [f"hdv{j}" for j in range(self.n_hdvs)]
        self._slot = {vid: k for k, vid in enumerate(self._ids)}
        self._vtype = np.array(list(self._cav_vtype) + [self.n_cav_types + 1] * self.n_hdvs, np.int64)
        self._mask: np.ndarray | None = None  # the action mask of the current observation, where computed
        self._reset_task()  # so that load_scenario works before any reset too (the benchmarks' bare loops)
        self._needs_reset = True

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
        n_slots = int(round(self.depart_window / self.step_length)) + 1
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
        index of the lane it was on before the action (``None`` inside a junction, where ``edge`` is)."""

    def _lane_edge(self, lane_id: str) -> Any:
        """The road edge a lane id belongs to, or ``None`` inside a junction (no lane change there)."""
        raise NotImplementedError

    def _lane_row(self, k: int, vid: str, lane_id: str) -> int | None:
        """The observation row of vehicle slot ``k`` on ``lane_id``, or ``None`` once it is done
        (the hook then sets its status and removes it from the simulation).

        A row is not SUMO's lane index (the merge task's row 0 is the ramp side), but on every edge the
        rows of its lanes must be consecutive in SUMO's order (``row = first_row(edge) + lane index``), so
        that one lane to the left is one row up: the action mask finds a change's neighbours by row."""
        raise NotImplementedError

    def _n_lanes_at(self, edge: Any) -> int:
        """Lanes a CAV may change among on ``edge`` (SUMO lane indices ``0 .. n - 1``)."""
        return self.geometry.n_lanes

    def _change_target(self, i: int, lat: int) -> int | None:
        """SUMO's index of the lane the lateral part ``lat`` takes CAV ``i`` to, or ``None`` where no lane
        change is made (keep lane; inside a junction; no such lane on the edge). The one place a lateral
        action becomes a lane: from SUMO's own lane index of the CAV, never from its observation row."""
        change = LANE_CHANGE[lat]
        lane_id = self._lane_id[i]
        edge = self._lane_edge(lane_id)
        if not change or edge is None:
            return None
        target = sumo_lane_index(lane_id) + change
        return target if 0 <= target < self._n_lanes_at(edge) else None

    def _on_arrival(self, i: int) -> None:
        """CAV ``i`` arrived (left SUMO by its route's end) while driving."""
        self._status[i] = LEFT_END

    def _reward_terms(self, n_collisions: int) -> dict[str, float]:
        raise NotImplementedError

    def _cav_reward_terms(self, collided: np.ndarray) -> dict[str, np.ndarray] | None:
        """Each CAV's own reward terms ``(n_cavs,)`` by name (``collided``: collisions each CAV was in this
        step), for ``info["cav_reward"]``; ``None``: the task has no per-CAV rewards."""
        return None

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
        return [item for pair in ours.items() for item in pair] + list(self.sumo_args)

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

        C = self.n_cavs
        self._status = np.full(C, ABSENT, np.int64)
        self._status[[d.index for d in departures if d.kind == "cav"]] = PENDING
        self._lane_id = [""] * self.n_vehicles
        self._state = VehicleState.empty(self.n_vehicles)
        self._state.vtype[:] = self._vtype
        self._y = np.zeros(self.n_vehicles)  # lateral position, for rendering only
        self._crashes: list[tuple[float, float]] = []
        self._t = 0
        self._return = 0.0
        self._collisions = 0
        self._speed_sum = 0.0
        self._cav_steps = 0
        sumo = self.sumo
        for _ in range(int(np.ceil((self.depart_window + 60.0) / self.step_length))):
            sumo.simulationStep()
            self._after_sumo_step()
            if (self._status == DRIVING).any():
                break
        else:
            raise RuntimeError("no CAV could enter the road within the departure window + 60 s")
        self._needs_reset = False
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
        n_collisions = self._after_sumo_step()
        self._t += 1

        state = self._state
        terms = self._reward_terms(n_collisions)
        reward = 0.0  # 0.0 + w1 t1 + w2 t2 + ... is w1 t1 + w2 t2 + ... to the last bit
        for name, weight in self.reward_weights.items():
            reward += weight * terms[name]
        self._return += reward
        n_present = int(np.count_nonzero(state.present[: self.n_cavs]))
        self._speed_sum += terms["speed"] * self.network.v_max * n_present
        self._cav_steps += n_present

        terminated = bool(self._status.min() >= EXITED)  # every CAV done or absent
        truncated = not terminated and self._t >= self.max_episode_steps
        info = {**{f"reward_{name}": value for name, value in terms.items()},
                "collisions": n_collisions, "cav_status": self._status.copy(),
                "time": sumo.simulation.getTime()}
        cav_terms = self._cav_reward_terms(self._collided)
        if cav_terms is not None:
            cav_reward = np.zeros(self.n_cavs)
            for name, weight in self.reward_weights.items():
                cav_reward += weight * cav_terms[name]
            info["cav_reward"] = cav_reward
        if shielded is not None:
            info["executed_action"], info["shield_replaced"] = shielded
        if terminated or truncated:
            self._needs_reset = True
            info["metrics"] = self.episode_metrics()
        return self._observe(), float(reward), terminated, truncated, info

    def _shield(self, action: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """``cav_safety="shield"``: the joint action made safe (executed actions, which were replaced). A CAV
        whose back is still in the junction it just left changes no lane here: the change would leave its back
        in the old lane, unseen there (the state puts a vehicle in the row of its front)."""
        from gitsr.envs.shield import shield

        can_change = self._can_change()
        mask = None if self._mask is None else self._mask.copy()  # the observation's, for this state
        sumo, length = self.sumo, self._state.length
        for i in np.flatnonzero(can_change[:, LAT_LEFT] | can_change[:, LAT_RIGHT]):
            if sumo.vehicle.getLanePosition(self._ids[i]) < length[i]:
                can_change[i, [LAT_LEFT, LAT_RIGHT]] = False
                if mask is not None:  # as action_mask's rule 1 for this can_change
                    mask[i, [compose(lat, lon) for lat in (LAT_LEFT, LAT_RIGHT) for lon in range(N_LON)]] = 0
        return shield(self._state, self.n_cavs, action, can_change, self.step_length, self.accel, self.decel,
                      self.network.v_max, mask=mask)

    def _observe(self) -> dict[str, np.ndarray]:
        obs = self.observation(self._state)
        self._mask = None  # the mask of this state, where computed: the shield reuses it
        if self.masks_actions:
            obs["action_mask"] = self.allowed_actions()
            self._mask = obs["action_mask"].copy()  # the caller's array may be changed in place
        return obs

    def allowed_actions(self) -> np.ndarray:
        """``(n_cavs, 9)`` int8: which actions each CAV may take now (:func:`gitsr.envs.masking.action_mask`:
        lane changes that exist, gaps that are safe; keep lane and decelerate is always allowed)."""
        return action_mask(self._state, self.n_cavs, self._can_change(), self.step_length, self.accel, self.decel,
                           self.network.v_max)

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
            "collisions": float(self._collisions),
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
            self.cav_depart_speed if dep.kind == "cav" else self.hdv_depart_speed)

    # ------------------------------------------------------------------ per step
    def _check_action(self, action) -> list[int]:
        a = np.asarray(action)
        if a.shape != (self.n_cavs,):
            raise ValueError(f"action must have shape ({self.n_cavs},), one value per CAV; got shape {a.shape}")
        if a.dtype.kind not in "iu":
            if a.dtype.kind != "f" or not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
                raise ValueError(f"actions must be integers in 0..{N_ACTIONS - 1}, got {action!r}")
        a = a.tolist()
        if min(a) < 0 or max(a) > N_ACTIONS - 1:
            raise ValueError(f"actions must be integers in 0..{N_ACTIONS - 1}, got {a}")
        return [int(v) for v in a]

    def _apply(self, action: list[int]) -> None:
        """Each driving CAV's action: a lane change within the step (none inside a junction or off
        the road), and its speed changed by ``accel``/``decel`` times the step, within ``[0, v_max]``."""
        sumo = self.sumo
        state, status, v_max = self._state, self._status, self.network.v_max
        dv = (self.accel * self.step_length, 0.0, -self.decel * self.step_length)
        speeds = state.v.tolist()
        for i, a in enumerate(action):
            if status[i] != DRIVING:
                continue  # absent CAVs ignore their actions
            vid = self._ids[i]
            lat, lon = split(a)
            target = self._change_target(i, lat)
            if target is not None:
                sumo.vehicle.changeLane(vid, target, self.step_length)
            sumo.vehicle.setSpeed(vid, min(max(speeds[i] + dv[lon], 0.0), v_max))
            lane_id = self._lane_id[i]
            edge = self._lane_edge(lane_id)
            self._steer(i, vid, sumo_lane_index(lane_id) if edge is not None else None, edge)

    def _after_sumo_step(self) -> int:
        """Collisions, arrivals, departures and the bulk state read; returns CAV collisions."""
        sumo, session = self.sumo, self._session
        status, slot, C = self._status, self._slot, self.n_cavs
        n_collisions = 0
        self._collided = np.zeros(C, np.int64)
        collisions, arrived, departed = session.events()
        # collisions first: with --collision.action remove a crashed vehicle is also "arrived"
        for col in collisions:
            hit = [slot[v] for v in (col.collider, col.victim) if v in slot and slot[v] < C]
            if hit:
                n_collisions += 1
                status[hit] = COLLIDED
                self._collided[hit] += 1
                both = [slot[v] for v in (col.collider, col.victim) if v in slot]
                self._crashes.append((float(self._state.x[both].mean()), float(self._y[both].mean())))
        self._collisions += n_collisions
        for vid in arrived:
            k = slot[vid]
            if k < C and status[k] == DRIVING:
                self._on_arrival(k)
        for vid in departed:
            self._awaited.pop(vid, None)
            session.subscribe(vid)
            k = slot[vid]
            if k < C:
                status[k] = DRIVING
                if self.cav_control == "agent":
                    speed_mode, lane_change_mode = CAV_SAFETY_MODES[self.cav_safety]
                    sumo.vehicle.setLaneChangeMode(vid, lane_change_mode)
                    sumo.vehicle.setSpeedMode(vid, speed_mode)

        if self._awaited:
            self._warn_delayed(sumo.simulation.getTime())
        lane_ids = self._lane_id
        slots, xs, ys, vs, lanes = [], [], [], [], []
        for vid, (pos, speed, lane_id) in session.read().items():
            k = slot[vid]
            lane = self._lane_row(k, vid, lane_id)
            if lane is None:
                continue
            slots.append(k)
            xs.append(pos[0])
            ys.append(pos[1])
            vs.append(speed)
            lanes.append(lane)
            lane_ids[k] = lane_id
        state = self._state
        state.present[:] = False
        state.present[slots] = True
        state.x[slots] = xs
        self._y[slots] = ys
        state.v[slots] = np.minimum(vs, self.network.v_max)
        state.lane[slots] = lanes
        return n_collisions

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

