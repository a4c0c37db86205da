"""The off-ramp task of the GITSR paper: CAVs leaving a SUMO highway by two off-ramps."""

from __future__ import annotations

import numpy as np

from gitsr.envs import rewards
from gitsr.envs.config import OffRampConfig
from gitsr.envs.network import RoadNetwork, cached_network, write_vtypes
from gitsr.envs.observation import SceneGeometry
from gitsr.envs.rewards import Reward, Term
from gitsr.envs.sumo import Departure
from gitsr.envs.task import SumoTask, cache_folder
from gitsr.envs.tracker import EXITED, CavStatus

__all__ = ["HighwayOffRampEnv", "OffRampConfig", "Departure", "CavStatus"]


class HighwayOffRampEnv(SumoTask):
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
    ``info["reward_intention"]`` every step (and ``info["reward_success"]``: CAVs that took their
    ramp in the step, weighted by ``w_success``, default 0; ``info["reward_route"]`` and ``info["reward_progress"]``,
    the potential-based shaping of :class:`~gitsr.envs.config.TaskConfig`, weighted by ``w_route`` and ``w_progress``,
    default 0). ``info["cav_reward"]`` ``(n_cavs,)``
    gives each CAV's own reward, the same weighted sum of its own terms: its ``v / v_max`` (0 when
    absent), minus the collisions it was in, its own intention term and whether it took its ramp
    in the step (for learners with per-CAV rewards, ``ReplayDataModule(per_cav_reward=True)``; the
    env's reward stays the paper's shared one).

    *The paper's reward can be gamed:* ``R_intention`` is paid for every step a CAV spends in
    lane 0 near its exit, and taking the ramp ends it, so crawling there pays more than leaving.
    With ``cav_safety="sumo"`` the random policy's return (298.6 on seeds 7000-7099) is above
    SUMO's own driver's (255) at about a third of its success. Never rank policies by return
    alone: report success, collisions and speed beside it.

    **Collisions** are detected by SUMO each step on physical contact only
    (``--collision.mingap-factor 0``), on lanes and in junctions; the vehicles
    involved are removed and a collided CAV is done.

    **Start.** ``reset`` loads a fresh simulation seeded from the episode seed (SUMO
    ``--seed`` too) and adds every vehicle: each draws a departure lane uniformly and a
    departure time uniformly on the step grid in ``[0, depart_window]``; HDVs depart at
    ``hdv_depart_speed``, CAVs at ``cav_depart_speed``, with their backs at the road
    start. The simulation then runs until the first CAV is on the road. A hand-made
    scenario replaces the draw: ``reset(options={"departures": [Departure(...), ...]})``. Two of its
    vehicles that would overlap (one lane, one step, less than a vehicle length apart) are refused;
    one that SUMO's insertion rules still delay (too close to brake for) gets a ``RuntimeWarning``.

    **Episode end.** *Terminated* when every CAV has departed and none is left on the
    road (each exited, collided or left by the road's end; CAVs missing from a hand-made
    scenario are ``ABSENT`` and not counted). *Truncated* after
    ``max_episode_steps`` steps (default 200 steps = 100 s). At the end ``info["metrics"]``
    holds ``success_rate`` (CAVs that left by their own ramp / CAVs in the episode), ``collisions``
    (collisions involving a CAV), ``mean_speed`` (m/s over all CAV steps) and
    ``return``. ``info["cav_status"]`` gives each CAV's :class:`CavStatus` every step.

    **More than one env in a process.** libsumo runs one simulation per process: the first env
    takes it, and with ``sumo_backend="auto"`` (the default) each further open env drives a SUMO
    process of its own over TraCI, so gymnasium's ``SyncVectorEnv`` and its env checker, SB3's
    ``DummyVecEnv`` and PettingZoo's seed test work as they are. ``sumo_backend="libsumo"`` refuses
    a second env instead. ``close`` is idempotent and ends the env's SUMO.

    **Arguments** are the fields of :class:`~gitsr.envs.config.OffRampConfig` (those every task has in
    :class:`~gitsr.envs.config.TaskConfig`), given as keywords or as a configuration
    (``HighwayOffRampEnv(OffRampConfig(n_hdvs=6))``): ``n_cavs=4``, ``n_hdvs=10``, ``cav_exits`` (default the CAVs split
    evenly over the exits in order, ``(1, 1, 2, 2)``), ``road_length=400``, ``n_lanes=3``, ``exits=(250, 370)``,
    ``v_max=25``, ``step_length=0.5``, ``hdv_depart_speed=5``, ``cav_depart_speed=10``, ``depart_window=10``,
    ``accel=3``, ``decel=3``, ``perception_range=50``, ``grid_cells=51``, ``intention_length=50``, ``w_speed=3``,
    ``w_collision=9``, ``w_intention=15``, ``w_success=0``, ``max_episode_steps=200``, ``cav_control="agent"``,
    ``cav_safety="off"``, ``shield_hdv_cut_in="all"``, ``follower_gap="brake"``, ``action_mask=False``,
    ``route_observation=False``, ``route_mask=False``, ``route_commit=0``, ``network_cache``, ``sumo_args``,
    ``render_mode``, ``sumo_backend="auto"``. The configuration is checked as a whole first, before a road is built or
    SUMO started: every numeric field (finite, an integer where a count, in its range; ``OffRampConfig.numbers()``), the
    choices, the relations; a ``ValueError`` names the field, and an unknown field is refused with the known ones named.
    ``cav_control="sumo"``: SUMO drives the CAVs along their exit routes with its own models and actions are ignored (the
    SUMO-native reference policy). ``cav_safety``: ``"off"`` (the paper's setting), ``"sumo"`` (SUMO's safety rules bound
    the commands) or ``"shield"`` (the joint action made safe first; ``info["executed_action"]`` and
    ``info["shield_replaced"]``); a collision-free task is a different task: report which setting a figure belongs to.
    ``render_mode="rgb_array"``: :meth:`render` returns a top-down frame of the road (HDVs green, CAVs coloured by their
    exit, collisions marked).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}
    Config = OffRampConfig
    config: OffRampConfig

    def _build(self) -> SceneGeometry:
        cfg = self.config
        #: each CAV's exit (1-based), resolved from cav_exits
        self.cav_exits = cfg.exit_of_cav
        # the paper's reward: three terms; R_success only when asked for (reported either way)
        weights = {"speed": cfg.w_speed, "collision": cfg.w_collision, "intention": cfg.w_intention}
        if cfg.w_success:
            weights["success"] = cfg.w_success
        self.reward = Reward([Term("speed", "mean_of_present", cfg.v_max), Term("collision", "per_collision"),
                              Term("intention"), Term("success")], weights)
        self.network: RoadNetwork = cached_network(cache_folder(cfg.network_cache), length=cfg.road_length,
                                                   n_lanes=cfg.n_lanes, exits=cfg.exits, v_max=cfg.v_max)
        self._vtypes = self.network.net_file.with_name(f"vtypes-{len(cfg.exits)}.add.xml")
        if not self._vtypes.exists():
            write_vtypes(self._vtypes, v_max=cfg.v_max, cav_exits=len(cfg.exits))
        self.n_cav_types, self._cav_vtype = len(cfg.exits), self.cav_exits
        net = self.network
        self._rows = dict(net.main_lane)
        self._lane_edges = {lane: int(lane[4:lane.index("_")]) for lane in net.main_lane if lane.startswith("main")}
        # the lanes of each CAV's own ramp (its junction-internal lanes too): reaching one is its success
        goal = {e: frozenset(lane for lane, r in net.ramp_lane.items() if r == e and lane not in self._rows)
                for e in set(self.cav_exits)}
        self._goal_lanes = [goal[e] for e in self.cav_exits]
        self._exit_x = [float(net.exits[e - 1]) for e in self.cav_exits]
        return SceneGeometry(road_length=cfg.road_length, n_lanes=cfg.n_lanes, v_max=cfg.v_max, n_cavs=cfg.n_cavs,
                             n_exits=len(cfg.exits), perception_range=cfg.perception_range, grid_cells=cfg.grid_cells)

    # ------------------------------------------------------------------ the task
    def _check_departure(self, dep: Departure) -> None:
        if not 0 <= dep.lane < self.network.n_lanes:
            raise ValueError(f"departure lane {dep.lane} out of range 0..{self.network.n_lanes - 1}")
        if dep.x is not None and not 0 <= dep.x < self.network.length:
            raise ValueError(f"departure x={dep.x} is off the main road [0, {self.network.length})")
        if dep.x is not None:
            self.network.locate(dep.x)  # refuses a point inside a junction

    def _add_routes(self) -> None:
        """Routes from every main edge: along the road, and onto each later ramp."""
        sumo = self.sumo
        net = self.network
        for k in range(len(net.main_edges)):
            sumo.route.add(f"main_from{k}", net.main_route(k))
            for e in range(k + 1, len(net.exits) + 1):
                sumo.route.add(f"exit{e}_from{k}", net.exit_route(e, k))

    def _add_vehicle(self, dep: Departure) -> None:
        sumo = self.sumo
        edge, pos = (0, None) if dep.x is None else self.network.locate(dep.x)
        if dep.kind == "cav" and self.cav_control == "sumo":
            route = f"exit{self.cav_exits[dep.index]}_from{edge}"
            if self.cav_exits[dep.index] <= edge:
                raise ValueError(f"cav{dep.index} departs past its exit {self.cav_exits[dep.index]}")
        else:
            route = f"main_from{edge}"
        vtype = f"cav{self.cav_exits[dep.index]}" if dep.kind == "cav" else "hdv"
        try:
            sumo.vehicle.add(f"{dep.kind}{dep.index}", route, typeID=vtype, depart=repr(float(dep.time)),
                                departLane=str(dep.lane), departPos="base" if pos is None else repr(pos),
                                departSpeed=repr(float(self._depart_speed(dep))))
        except Exception as exc:
            raise RuntimeError(f"SUMO refused {dep}: {exc}") from exc

    def _reset_task(self) -> None:
        self._to_ramp = np.zeros(self.n_cavs, bool)  # routed onto its ramp now (_steer)

    def _lane_edge(self, lane_id: str) -> int | None:
        return self._lane_edges.get(lane_id)

    def _steer(self, i: int, vid: str, lane: int | None, edge: int | None) -> None:
        # SUMO moves before it changes lanes: the lane now decides the diverge; a wrong-lane
        # vehicle routed onto the ramp would stop there for good, so route it along its lane
        if edge is not None:
            sumo = self.sumo
            net = self.network
            ramp = edge == self.cav_exits[i] - 1 and lane == 0
            if ramp != self._to_ramp[i]:
                route = net.exit_route(self.cav_exits[i], edge) if ramp else net.main_route(edge)
                sumo.vehicle.setRoute(vid, route)
                self._to_ramp[i] = ramp

    def _outcome(self, i: int, vid: str, lane_id: str) -> int | None:
        if lane_id in self._goal_lanes[i]:
            return EXITED  # on its own ramp: done, off the road
        raise RuntimeError(f"{vid} is on lane {lane_id!r}, neither the main road nor its own ramp")

    def _route_need(self, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        # lane 0 leads onto the ramps: the lanes to cross are the lane index, until the CAV's own diverge;
        # past it in the main road nothing can be mended: the most lanes, at full pressure (a constant)
        state, n = self._state, self.n_cavs
        lanes = np.asarray(state.lane[:n] if rows is None else rows).astype(np.float64)
        dist = np.asarray(self._exit_x) - state.x[:n]
        past = dist < 0
        return np.where(past, self.network.n_lanes - 1, lanes), np.where(past, 0.0, dist)

    def _goal_distance(self) -> np.ndarray:
        return np.asarray(self._exit_x) - self._state.x[:self.n_cavs]  # to its own diverge

    def _cav_terms(self) -> dict[str, list[float]]:
        state, n = self._state, self.n_cavs
        return {"speed": rewards.speed(state, n), "collision": rewards.collision(self.tracker),
                "intention": rewards.intention(state, n, self._exit_x, self.config.intention_length),
                "success": rewards.flags(n, self.tracker.exited)}

    def _colour(self, k: int):
        from gitsr.envs.rendering import VEHICLE_COLOURS

        return VEHICLE_COLOURS["hdv"] if k >= self.n_cavs else VEHICLE_COLOURS[self.cav_exits[k]]

    def _caption(self) -> str:
        sumo = self.sumo
        exited = int(np.sum(self._status == EXITED))
        return (f"t = {sumo.simulation.getTime():5.1f} s   exited by their ramp: {exited}   "
                f"collisions: {self.tracker.collisions}   return: {self._return:.1f}")
