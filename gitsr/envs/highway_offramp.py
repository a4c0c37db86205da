"""Gymnasium environment: CAVs leaving a SUMO highway by two off-ramps."""

from __future__ import annotations

import os
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import libsumo
import numpy as np
from gymnasium import spaces
from libsumo import constants as tc

from gitsr.envs.network import RoadNetwork, cached_network, default_cache_root, write_vtypes
from gitsr.envs.observation import ObservationBuilder, SceneGeometry, VehicleState, n_features, reward_terms

__all__ = ["HighwayOffRampEnv", "Departure", "CavStatus"]

_STATE_VARS = (tc.VAR_POSITION, tc.VAR_SPEED, tc.VAR_LANE_ID)  # the one bulk read per step

# SUMO options the env sets itself (with their short forms): the metrics, the collision rules and the
# scenario depend on them, so ``sumo_args`` may not change them
_OWNED_SUMO_OPTIONS = frozenset({
    "--net-file", "-n", "--additional-files", "-a", "--route-files", "-r", "--configuration-file", "-c",
    "--step-length", "--seed", "--random", "--begin", "-b", "--end", "-e",
    "--collision.action", "--collision.mingap-factor", "--collision.check-junctions", "--time-to-teleport",
})

# libsumo holds one simulation per process: the env that owns it, and whether it runs.
_owner: "weakref.ref[HighwayOffRampEnv] | None" = None
_sumo_running = False


class CavStatus:
    """Codes of ``info["cav_status"]``."""

    PENDING = 0  #: not yet on the road
    DRIVING = 1  #: on the main road
    EXITED = 2  #: left by its own ramp (success)
    COLLIDED = 3  #: removed after a collision
    LEFT_END = 4  #: drove off the end of the main road (missed its ramp: failure)
    ABSENT = 5  #: not in this episode's hand-made scenario (not counted in the metrics)


@dataclass(frozen=True)
class Departure:
    """One vehicle of a hand-made scenario, passed as ``reset(options={"departures": [...]})``.

    Args:
        kind: ``"cav"`` or ``"hdv"``.
        index: slot within its kind, ``0 .. n_cavs - 1`` or ``0 .. n_hdvs - 1``.
        time: departure time in seconds.
        lane: departure lane, 0 = rightmost.
        x: front-bumper position along the main road (default: the vehicle's back at the road start).
        speed: departure speed in m/s (default: the env's departure speed for the kind).
    """

    kind: str
    index: int
    time: float = 0.0
    lane: int = 0
    x: float | None = None
    speed: float | None = None


def _require_int(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")


class HighwayOffRampEnv(gym.Env):
    """Multi-vehicle off-ramp task of the GITSR paper on a SUMO highway (through libsumo).

    A straight main road of ``road_length`` metres with ``n_lanes`` lanes (lane 0 is the
    rightmost); a one-lane off-ramp leaves lane 0 at each position of ``exits`` (the
    diverge). ``n_hdvs`` human-driven vehicles (SUMO IDM car following, LC2013 lane
    changes) drive to the end of the main road; ``n_cavs`` connected automated vehicles
    are driven by the agent, CAV ``i`` having to leave by ramp ``cav_exits[i]``.

    **Action space** ``MultiDiscrete([9] * n_cavs)``: for CAV ``i``, ``a = 3 * lat + lon``
    with ``lat`` in {0: change left, 1: keep lane, 2: change right} and ``lon`` in
    {0: accelerate, 1: maintain speed, 2: decelerate}; so ``4`` keeps lane and speed.
    Accelerating adds ``accel * step_length`` to the speed, decelerating removes
    ``decel * step_length``, clipped to ``[0, v_max]``; a lane change happens within
    the step. SUMO's own safety checks are off for CAVs (speed mode 0, lane-change
    mode 0): the agent alone keeps them apart, and collisions happen. A lane change
    off the road (left from the leftmost lane, right from lane 0) or inside a
    junction is a no-op; actions of absent CAVs are ignored. An action of the wrong
    shape, type or value raises ``ValueError``.

    **Exits.** A CAV in lane 0 when it reaches its own diverge takes its ramp: it has
    succeeded and leaves the simulation. A CAV that reaches its diverge in another
    lane (or an exit-2 CAV passing exit 1 in any lane) carries on along the main road;
    one that drives off the road's end has failed. No CAV ever stalls at a diverge:
    the env re-routes each CAV every step to match its lane.

    **Observation space** ``Dict`` of fixed-shape arrays, padded to ``n_cavs + n_hdvs``
    vehicle slots (CAVs first, then HDVs) with validity masks; see
    :class:`gitsr.envs.observation.ObservationBuilder` for each key: ``agent_grid``
    ``(n_cavs, n_lanes, grid_cells)``, ``scene_grid`` ``(n_lanes, scene_cells)``,
    ``scene_ego`` ``(n_cavs, 2)``, ``features`` ``(n_vehicles, 4 + 2 n_lanes)``,
    ``adjacency`` ``(n_vehicles, n_vehicles)``, ``vehicle_mask`` and ``cav_mask``
    ``(n_vehicles,)``, ``agent_mask`` ``(n_cavs,)``. Everything is built from one bulk read of SUMO state per step
    (libsumo subscriptions).

    **Reward** ``w_speed * R_speed + w_collision * R_collision + w_intention * R_intention``
    (paper defaults 3, 9, 15): ``R_speed`` the mean ``v / v_max`` of present CAVs,
    ``R_collision`` minus the collisions involving a CAV in the step, ``R_intention``
    the sum of ``1 - I / intention_length`` over CAVs in lane 0 within
    ``intention_length`` metres before their own exit (``I`` the distance left). The
    terms are in ``info["reward_speed"]``, ``info["reward_collision"]`` and
    ``info["reward_intention"]`` every step.

    **Collisions** are detected by SUMO each step on physical contact only
    (``--collision.mingap-factor 0``), on lanes and in junctions; the vehicles
    involved are removed and a collided CAV is done.

    **Start.** ``reset`` loads a fresh simulation seeded from the episode seed (SUMO
    ``--seed`` too) and adds every vehicle: each draws a departure lane uniformly and a
    departure time uniformly on the step grid in ``[0, depart_window]``; HDVs depart at
    ``hdv_depart_speed``, CAVs at ``cav_depart_speed``, with their backs at the road
    start. The simulation then runs until the first CAV is on the road. A hand-made
    scenario replaces the draw: ``reset(options={"departures": [Departure(...), ...]})``.

    **Episode end.** *Terminated* when every CAV has departed and none is left on the
    road (each exited, collided or left by the road's end; CAVs missing from a hand-made
    scenario are ``ABSENT`` and not counted). *Truncated* after
    ``max_episode_steps`` steps (default 200 steps = 100 s). At the end ``info["metrics"]``
    holds ``success_rate`` (CAVs that left by their own ramp / CAVs in the episode), ``collisions``
    (collisions involving a CAV), ``mean_speed`` (m/s over all CAV steps) and
    ``return``. ``info["cav_status"]`` gives each CAV's :class:`CavStatus` every step.

    **libsumo** runs one simulation per process: resetting a second env while
    another one's simulation is open raises ``RuntimeError``; run further envs in other processes
    (e.g. ``gymnasium.vector.AsyncVectorEnv``). ``close`` is idempotent.

    Args:
        n_cavs: CAVs controlled by the agent (default ``4``).
        n_hdvs: human-driven vehicles (default ``10``).
        cav_exits: the exit (1-based) of each CAV (default: the CAVs split evenly over
            the exits in order, ``(1, 1, 2, 2)``).
        road_length: main-road length ``x_road`` in m (default ``400``).
        n_lanes: main-road lanes (default ``3``).
        exits: diverge positions in m (default ``(250, 370)``).
        v_max: speed limit in m/s (default ``25``).
        step_length: simulation step in s (default ``0.5``).
        hdv_depart_speed: m/s (default ``5``).
        cav_depart_speed: m/s (default ``10``).
        depart_window: departure times are drawn in ``[0, depart_window]`` s (default ``10``).
        accel: CAV acceleration of the accelerate action, m/s² (default ``3``).
        decel: CAV deceleration of the decelerate action, m/s² (default ``3``).
        perception_range: m ahead and behind a CAV it perceives (default ``50``).
        grid_cells: agent-centric grid columns, odd (default ``51``, cells of 2 m).
        intention_length: ``L_I``, reward area before each exit in m (default ``50``).
        w_speed: ``w1`` (default ``3``).
        w_collision: ``w2`` (default ``9``).
        w_intention: ``w3`` (default ``15``).
        max_episode_steps: truncation limit in steps (default ``200``).
        cav_control: ``"agent"`` (default), or ``"sumo"``: SUMO drives the CAVs along
            their exit routes with its own models and actions are ignored (the
            SUMO-native reference policy).
        network_cache: folder for built road networks (default
            ``$XDG_CACHE_HOME/gitsr/networks`` or ``~/.cache/gitsr/networks``; where that
            cannot be written, a folder in the temporary directory, with a warning).
        sumo_args: extra command-line options for SUMO (e.g. output files). Options the env
            sets itself (network, step length, seed, begin/end, collision and teleport rules)
            are refused with ``ValueError``.
        render_mode: ``None`` (default) or ``"rgb_array"``: :meth:`render` returns a top-down
            frame of the road (HDVs green, CAVs coloured by their exit, collisions marked).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        n_cavs: int = 4,
        n_hdvs: int = 10,
        cav_exits: Sequence[int] | None = None,
        road_length: float = 400.0,
        n_lanes: int = 3,
        exits: Sequence[float] = (250.0, 370.0),
        v_max: float = 25.0,
        step_length: float = 0.5,
        hdv_depart_speed: float = 5.0,
        cav_depart_speed: float = 10.0,
        depart_window: float = 10.0,
        accel: float = 3.0,
        decel: float = 3.0,
        perception_range: float = 50.0,
        grid_cells: int = 51,
        intention_length: float = 50.0,
        w_speed: float = 3.0,
        w_collision: float = 9.0,
        w_intention: float = 15.0,
        max_episode_steps: int = 200,
        cav_control: str = "agent",
        network_cache: str | os.PathLike | None = None,
        sumo_args: Sequence[str] = (),
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        for name, value in (("n_cavs", n_cavs), ("n_hdvs", n_hdvs), ("n_lanes", n_lanes), ("grid_cells", grid_cells),
                            ("max_episode_steps", max_episode_steps)):
            _require_int(name, value)
        exits = tuple(float(x) for x in exits)
        if not exits:
            raise ValueError("exits must give at least one off-ramp position, got none")
        if n_cavs < 1:
            raise ValueError(f"n_cavs must be at least 1, got {n_cavs}")
        if n_hdvs < 0:
            raise ValueError(f"n_hdvs must be non-negative, got {n_hdvs}")
        if cav_exits is None:
            cav_exits = [i * len(exits) // n_cavs + 1 for i in range(n_cavs)]
        for e in cav_exits:
            _require_int("cav_exits", e)
        cav_exits = tuple(int(e) for e in cav_exits)
        if len(cav_exits) != n_cavs or not all(1 <= e <= len(exits) for e in cav_exits):
            raise ValueError(f"cav_exits must give an exit in 1..{len(exits)} for each of the {n_cavs} CAVs, "
                             f"got {list(cav_exits)}")
        if cav_control not in ("agent", "sumo"):
            raise ValueError(f"cav_control must be 'agent' or 'sumo', got {cav_control!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported; supported: {self.metadata['render_modes']}")
        for name, value in (("step_length", step_length), ("v_max", v_max), ("accel", accel), ("decel", decel),
                            ("intention_length", intention_length), ("max_episode_steps", max_episode_steps)):
            if value <= 0:
                raise ValueError(f"{name} must be positive, got {value}")
        if depart_window < 0:
            raise ValueError(f"depart_window must be non-negative, got {depart_window}")
        if isinstance(sumo_args, str):
            raise ValueError(f"sumo_args must be a list of options, not one string: {sumo_args!r}")
        owned = sorted({str(a).split("=", 1)[0] for a in sumo_args} & _OWNED_SUMO_OPTIONS)
        if owned:
            raise ValueError(f"sumo_args may not set {owned}: the env sets these itself (its metrics, collision "
                             "rules and scenario depend on them); use the env's own arguments (e.g. step_length)")

        self.n_cavs, self.n_hdvs = int(n_cavs), int(n_hdvs)
        self.n_vehicles = self.n_cavs + self.n_hdvs
        self.cav_exits = cav_exits
        self.step_length = float(step_length)
        self.hdv_depart_speed, self.cav_depart_speed = float(hdv_depart_speed), float(cav_depart_speed)
        self.depart_window = float(depart_window)
        self.accel, self.decel = float(accel), float(decel)
        self.intention_length = float(intention_length)
        self.w_speed, self.w_collision, self.w_intention = float(w_speed), float(w_collision), float(w_intention)
        self.max_episode_steps = int(max_episode_steps)
        self.cav_control = cav_control
        self.sumo_args = tuple(str(a) for a in sumo_args)
        self.render_mode = render_mode
        self._closed = False

        cache = Path(network_cache) if network_cache is not None else default_cache_root()
        self.network: RoadNetwork = cached_network(cache, length=float(road_length), n_lanes=int(n_lanes),
                                                   exits=exits, v_max=float(v_max))
        self._vtypes = self.network.net_file.with_name(f"vtypes-{len(exits)}.add.xml")
        if not self._vtypes.exists():
            write_vtypes(self._vtypes, v_max=float(v_max), cav_exits=len(exits))
        self.geometry = SceneGeometry(road_length=float(road_length), n_lanes=int(n_lanes), v_max=float(v_max),
                                      n_cavs=self.n_cavs, n_exits=len(exits),
                                      perception_range=float(perception_range), grid_cells=int(grid_cells))
        self._observe = ObservationBuilder(self.geometry)
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self.step_length}
        self._renderer = self._make_renderer() if render_mode == "rgb_array" else None
        net = self.network
        self._lane_edge = {lane: int(lane[4:lane.index("_")]) for lane in net.main_lane if lane.startswith("main")}
        self._exit_x = np.array([net.exits[e - 1] for e in cav_exits])
        self._ids = [f"cav{i}" for i in range(self.n_cavs)] + [f"hdv{j}" for j in range(self.n_hdvs)]
        self._slot = {vid: k for k, vid in enumerate(self._ids)}
        self._vtype = np.array(list(cav_exits) + [len(exits) + 1] * self.n_hdvs, np.int64)

        L, V, C, geo = net.n_lanes, self.n_vehicles, self.n_cavs, self.geometry
        feat_high = np.ones(n_features(L), np.float32)
        feat_high[2], feat_high[3] = L, len(exits) + 1
        self.observation_space = spaces.Dict({
            "agent_grid": spaces.Box(0.0, 1.0, (C, L, geo.grid_cells), np.float32),
            "scene_grid": spaces.Box(0.0, 1.0, (L, geo.scene_cells), np.float32),
            "scene_ego": spaces.Box(0, np.array([[L - 1, geo.scene_cells - 1]] * C), (C, 2), np.int64),
            "features": spaces.Box(0.0, np.tile(feat_high, (V, 1)), (V, n_features(L)), np.float32),
            "adjacency": spaces.MultiBinary((V, V)),
            "vehicle_mask": spaces.MultiBinary(V),
            "cav_mask": spaces.MultiBinary(V),
            "agent_mask": spaces.MultiBinary(C),
        })
        self.action_space = spaces.MultiDiscrete(np.full(C, 9, np.int64))
        self._needs_reset = True

    def __deepcopy__(self, memo):
        raise TypeError(self._no_copy())

    def __reduce_ex__(self, protocol):
        raise TypeError(self._no_copy())

    def _no_copy(self) -> str:
        return (f"{type(self).__name__} cannot be copied or pickled: it drives this process's one libsumo "
                "simulation, which a copy would share. Create another env from the same arguments in its own "
                "process instead (e.g. gymnasium.vector.AsyncVectorEnv with a factory function).")

    # ------------------------------------------------------------------ process-wide libsumo ownership
    def _claim(self) -> None:
        global _owner
        other = _owner() if _owner is not None else None
        if other is not None and other is not self and not other._closed:
            raise RuntimeError(
                "another HighwayOffRampEnv is running in this process; libsumo runs one simulation per "
                "process, so a second env would silently take over the first one's simulation. Close the "
                "first env, or run each env in its own process (e.g. gymnasium.vector.AsyncVectorEnv)."
            )
        _owner = weakref.ref(self)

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

    def _load(self, seed: int) -> None:
        global _sumo_running
        options = self._sumo_options(seed)
        try:
            if _sumo_running:
                libsumo.load(options)
            else:
                libsumo.start(["sumo", *options])
                _sumo_running = True
        except Exception as exc:  # libsumo raises its own TraCIException / FatalTraCIError
            if _sumo_running:  # a failed load leaves no simulation: start afresh next time
                try:
                    libsumo.close()
                except Exception:
                    pass
                _sumo_running = False
            raise RuntimeError(f"SUMO failed to load the scenario (its own message is on stderr): {exc}") from exc

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self._closed:
            raise RuntimeError("this env is closed; create a new one")
        options = dict(options or {})
        departures = options.pop("departures", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; known: ['departures']")
        departures = self._draw_departures() if departures is None else self._check_departures(departures)
        self._claim()
        self._load(int(self.np_random.integers(0, 2**31 - 1)))
        self._needs_reset = True
        self._add_scenario(departures)

        C = self.n_cavs
        self._status = np.full(C, CavStatus.ABSENT, np.int64)
        self._status[[d.index for d in departures if d.kind == "cav"]] = CavStatus.PENDING
        self._to_ramp = np.zeros(C, bool)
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
        for _ in range(int(np.ceil((self.depart_window + 60.0) / self.step_length))):
            libsumo.simulationStep()
            self._after_sumo_step()
            if (self._status == CavStatus.DRIVING).any():
                break
        else:
            raise RuntimeError("no CAV could enter the road within the departure window + 60 s")
        self._needs_reset = False
        obs = self._observe(self._state)
        return obs, {"cav_status": self._status.copy(), "time": libsumo.simulation.getTime()}

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("call reset() before step(): the episode is over or was never started")
        action = self._check_action(action)
        if self.cav_control == "agent":
            self._apply(action)
        libsumo.simulationStep()
        n_collisions = self._after_sumo_step()
        self._t += 1

        state = self._state
        r_speed, r_coll, r_int = reward_terms(state, self.geometry, self._exit_x, n_collisions, self.intention_length)
        reward = self.w_speed * r_speed + self.w_collision * r_coll + self.w_intention * r_int
        self._return += reward
        n_present = int(np.count_nonzero(state.present[: self.n_cavs]))
        self._speed_sum += r_speed * self.network.v_max * n_present
        self._cav_steps += n_present

        terminated = bool(self._status.min() >= CavStatus.EXITED)  # every CAV done or absent
        truncated = not terminated and self._t >= self.max_episode_steps
        info = {
            "reward_speed": r_speed, "reward_collision": r_coll, "reward_intention": r_int,
            "collisions": n_collisions, "cav_status": self._status.copy(),
            "time": libsumo.simulation.getTime(),
        }
        if terminated or truncated:
            self._needs_reset = True
            info["metrics"] = self.episode_metrics()
        return self._observe(state), float(reward), terminated, truncated, info

    def episode_metrics(self) -> dict[str, float]:
        """The paper's four metrics of the episode so far."""
        return {
            "success_rate": float(np.mean(self._status[self._status != CavStatus.ABSENT] == CavStatus.EXITED)),
            "collisions": float(self._collisions),
            "mean_speed": self._speed_sum / self._cav_steps if self._cav_steps else 0.0,
            "return": float(self._return),
        }

    def render(self):
        """A top-down RGB frame ``(height, width, 3)`` of the current step (``render_mode="rgb_array"``)."""
        if self._renderer is None:
            gym.logger.warn("render() needs render_mode='rgb_array'")
            return None
        from gitsr.envs.rendering import VEHICLE_COLOURS

        state = self._state
        vehicles = [(state.x[k], self._y[k], state.length[k],
                     VEHICLE_COLOURS["hdv"] if k >= self.n_cavs else VEHICLE_COLOURS[self.cav_exits[k]])
                    for k in np.flatnonzero(state.present)]
        exited = int(np.sum(self._status == CavStatus.EXITED))
        text = (f"t = {libsumo.simulation.getTime():5.1f} s   exited by their ramp: {exited}   "
                f"collisions: {self._collisions}   return: {self._return:.1f}")
        return self._renderer.frame(vehicles, self._crashes, text)

    def _make_renderer(self):
        import sumolib

        from gitsr.envs.rendering import TopDownRenderer

        net = sumolib.net.readNet(str(self.network.net_file), withInternal=True)
        shapes = tuple(tuple(lane.getShape()) for edge in net.getEdges(withInternal=True) for lane in edge.getLanes())
        return TopDownRenderer(lane_shapes=shapes)

    def close(self) -> None:
        global _owner, _sumo_running
        if self._closed:
            return
        self._closed = True
        self._needs_reset = True
        if _owner is not None and _owner() is self:
            if _sumo_running:
                try:
                    libsumo.close()
                finally:
                    _sumo_running = False
            _owner = None

    # ------------------------------------------------------------------ scenario
    def _draw_departures(self) -> list[Departure]:
        rng = self.np_random
        n_slots = int(round(self.depart_window / self.step_length)) + 1
        deps = []
        for kind, n in (("hdv", self.n_hdvs), ("cav", self.n_cavs)):
            for i in range(n):
                deps.append(Departure(kind, i, time=float(rng.integers(n_slots)) * self.step_length,
                                      lane=int(rng.integers(self.network.n_lanes))))
        return deps

    def _check_departures(self, departures) -> list[Departure]:
        seen = set()
        out = []
        for dep in departures:
            if not isinstance(dep, Departure):
                raise ValueError(f"departures must be Departure objects, got {dep!r}")
            limit = {"cav": self.n_cavs, "hdv": self.n_hdvs}.get(dep.kind)
            if limit is None:
                raise ValueError(f"Departure.kind must be 'cav' or 'hdv', got {dep.kind!r}")
            if not 0 <= dep.index < limit:
                raise ValueError(f"{dep.kind} index {dep.index} out of range 0..{limit - 1}")
            if (dep.kind, dep.index) in seen:
                raise ValueError(f"two departures for {dep.kind}{dep.index}")
            if not 0 <= dep.lane < self.network.n_lanes:
                raise ValueError(f"departure lane {dep.lane} out of range 0..{self.network.n_lanes - 1}")
            if dep.time < 0:
                raise ValueError(f"departure time must be non-negative, got {dep.time}")
            if dep.x is not None and not 0 <= dep.x < self.network.length:
                raise ValueError(f"departure x={dep.x} is off the main road [0, {self.network.length})")
            if dep.x is not None:
                self.network.locate(dep.x)  # refuses a point inside a junction
            seen.add((dep.kind, dep.index))
            out.append(dep)
        if not any(dep.kind == "cav" for dep in out):
            raise ValueError("a scenario needs at least one CAV departure")
        return out

    def _add_scenario(self, departures: Sequence[Departure]) -> None:
        """Routes from every main edge (along the road, onto each later ramp) and the vehicles."""
        net = self.network
        for k in range(len(net.main_edges)):
            libsumo.route.add(f"main_from{k}", net.main_route(k))
            for e in range(k + 1, len(net.exits) + 1):
                libsumo.route.add(f"exit{e}_from{k}", net.exit_route(e, k))
        for dep in departures:
            self._add_vehicle(dep)

    def _add_vehicle(self, dep: Departure) -> None:
        edge, pos = (0, None) if dep.x is None else self.network.locate(dep.x)
        if dep.kind == "cav" and self.cav_control == "sumo":
            route = f"exit{self.cav_exits[dep.index]}_from{edge}"
            if self.cav_exits[dep.index] <= edge:
                raise ValueError(f"cav{dep.index} departs past its exit {self.cav_exits[dep.index]}")
        else:
            route = f"main_from{edge}"
        vtype = f"cav{self.cav_exits[dep.index]}" if dep.kind == "cav" else "hdv"
        speed = dep.speed if dep.speed is not None else (
            self.cav_depart_speed if dep.kind == "cav" else self.hdv_depart_speed)
        try:
            libsumo.vehicle.add(f"{dep.kind}{dep.index}", route, typeID=vtype, depart=repr(float(dep.time)),
                                departLane=str(dep.lane), departPos="base" if pos is None else repr(pos),
                                departSpeed=repr(float(speed)))
        except Exception as exc:
            raise RuntimeError(f"SUMO refused {dep}: {exc}") from exc

    # ------------------------------------------------------------------ per step
    def _check_action(self, action) -> list[int]:
        a = np.asarray(action)
        if a.shape != (self.n_cavs,):
            raise ValueError(f"action must have shape ({self.n_cavs},), one value per CAV; got shape {a.shape}")
        if a.dtype.kind not in "iu":
            if a.dtype.kind != "f" or not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
                raise ValueError(f"actions must be integers in 0..8, got {action!r}")
        a = a.tolist()
        if min(a) < 0 or max(a) > 8:
            raise ValueError(f"actions must be integers in 0..8, got {a}")
        return [int(v) for v in a]

    def _apply(self, action: list[int]) -> None:
        state, net, status = self._state, self.network, self._status
        dv = (self.accel * self.step_length, 0.0, -self.decel * self.step_length)
        lanes, speeds = state.lane.tolist(), state.v.tolist()
        for i, a in enumerate(action):
            if status[i] != CavStatus.DRIVING:
                continue  # absent CAVs ignore their actions
            vid = self._ids[i]
            lat, lon = divmod(a, 3)
            lane = lanes[i]
            edge = self._lane_edge.get(self._lane_id[i])  # None inside a junction
            target = lane + (1, 0, -1)[lat]
            if edge is not None and target != lane and 0 <= target < net.n_lanes:
                libsumo.vehicle.changeLane(vid, target, self.step_length)
            libsumo.vehicle.setSpeed(vid, min(max(speeds[i] + dv[lon], 0.0), net.v_max))
            # SUMO moves before it changes lanes: the lane now decides the diverge; a wrong-lane
            # vehicle routed onto the ramp would stop there for good, so route it along its lane
            if edge is not None:
                ramp = edge == self.cav_exits[i] - 1 and lane == 0
                if ramp != self._to_ramp[i]:
                    route = net.exit_route(self.cav_exits[i], edge) if ramp else net.main_route(edge)
                    libsumo.vehicle.setRoute(vid, route)
                    self._to_ramp[i] = ramp

    def _after_sumo_step(self) -> int:
        """Collisions, arrivals, departures and the bulk state read; returns CAV collisions."""

        status, slot, C = self._status, self._slot, self.n_cavs
        n_collisions = 0
        # collisions first: with --collision.action remove a crashed vehicle is also "arrived"
        for col in libsumo.simulation.getCollisions():
            hit = [slot[v] for v in (col.collider, col.victim) if v in slot and slot[v] < C]
            if hit:
                n_collisions += 1
                status[hit] = CavStatus.COLLIDED
                both = [slot[v] for v in (col.collider, col.victim) if v in slot]
                self._crashes.append((float(self._state.x[both].mean()), float(self._y[both].mean())))
        self._collisions += n_collisions
        for vid in libsumo.simulation.getArrivedIDList():
            k = slot[vid]
            if k < C and status[k] == CavStatus.DRIVING:
                status[k] = CavStatus.LEFT_END
        for vid in libsumo.simulation.getDepartedIDList():
            libsumo.vehicle.subscribe(vid, _STATE_VARS)
            k = slot[vid]
            if k < C:
                status[k] = CavStatus.DRIVING
                if self.cav_control == "agent":
                    libsumo.vehicle.setLaneChangeMode(vid, 0)
                    libsumo.vehicle.setSpeedMode(vid, 0)

        net = self.network
        main_lane, ramp_lane, lane_ids = net.main_lane, net.ramp_lane, self._lane_id
        slots, xs, ys, vs, lanes = [], [], [], [], []
        for vid, res in libsumo.vehicle.getAllSubscriptionResults().items():
            k = slot[vid]
            lane_id = res[tc.VAR_LANE_ID]
            lane = main_lane.get(lane_id)
            if lane is None:
                if k < C and ramp_lane.get(lane_id) == self.cav_exits[k]:
                    status[k] = CavStatus.EXITED  # on its own ramp: done, off the road
                    libsumo.vehicle.unsubscribe(vid)  # else SUMO's next step fails on the removed vehicle
                    libsumo.vehicle.remove(vid)
                    continue
                raise RuntimeError(f"{vid} is on lane {lane_id!r}, neither the main road nor its own ramp")
            slots.append(k)
            xs.append(res[tc.VAR_POSITION][0])
            ys.append(res[tc.VAR_POSITION][1])
            vs.append(res[tc.VAR_SPEED])
            lanes.append(lane)
            lane_ids[k] = lane_id
        state = self._state
        state.present[:] = False
        state.present[slots] = True
        state.x[slots] = xs
        self._y[slots] = ys
        state.v[slots] = np.minimum(vs, net.v_max)
        state.lane[slots] = lanes
        return n_collisions
