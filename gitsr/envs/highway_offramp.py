"""The off-ramp task of the GITSR paper: CAVs leaving a SUMO highway by two off-ramps."""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np

from gitsr.envs.network import RoadNetwork, cached_network, write_vtypes
from gitsr.envs.observation import SceneGeometry, cav_reward_terms, reward_terms
from gitsr.envs.sumo import Departure
from gitsr.envs.arguments import POSITIVE, REAL, Number, check_numbers
from gitsr.envs.task import COMMON_NUMBERS, EXITED, CavStatus, SumoTask, cache_folder

__all__ = ["HighwayOffRampEnv", "Departure", "CavStatus"]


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
    ramp in the step, weighted by ``w_success``, default 0). ``info["cav_reward"]`` ``(n_cavs,)``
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

    Every numeric argument is checked first (finite, an integer where a count, in the range of
    ``HighwayOffRampEnv.NUMBERS``), with a ``ValueError`` naming it, before a road is built or
    SUMO started.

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
        w_success: weight of ``R_success``, the number of CAVs that took their own ramp in the step
            (default ``0``: not part of the paper's reward, and then not in the sum at all).
        max_episode_steps: truncation limit in steps (default ``200``).
        cav_control: ``"agent"`` (default), or ``"sumo"``: SUMO drives the CAVs along
            their exit routes with its own models and actions are ignored (the
            SUMO-native reference policy).
        cav_safety: ``"off"`` (default, the paper's setting: the agent alone keeps CAVs apart) or
            ``"sumo"``: the agent's speed and lane-change commands are executed only as far as
            SUMO's own safety rules allow (speed mode 31, lane-change mode 512; see
            :data:`gitsr.envs.task.CAV_SAFETY_MODES`). A collision-free task is a different task:
            report which setting a figure belongs to. ``"shield"``: the joint action of all CAVs is made
            safe before it is executed (:func:`gitsr.envs.shield.shield`: two CAVs into one gap and the
            like; replaced actions by a documented priority and fallback order), and
            ``info["executed_action"]`` ``(n_cavs,)`` and ``info["shield_replaced"]`` say what ran, so a
            learner can store the executed actions.
        action_mask: add the key ``action_mask`` ``(n_cavs, 9)`` int8 to the observation: 1 where
            an action is allowed now (lane changes that exist and into gaps that are safe, by the
            rule and numbers of :mod:`gitsr.envs.masking`; keep lane and decelerate always is).
            Nothing is enforced: a masked action is still executed as given. Default ``False``
            (the paper's observation, unchanged).
        network_cache: folder for built road networks (default
            ``$XDG_CACHE_HOME/gitsr/networks`` or ``~/.cache/gitsr/networks``; where that
            cannot be written, a folder in the temporary directory, with a warning).
        sumo_args: extra command-line options for SUMO (e.g. output files). Options the env
            sets itself (network, step length, seed, begin/end, collision and teleport rules)
            are refused with ``ValueError``.
        render_mode: ``None`` (default) or ``"rgb_array"``: :meth:`render` returns a top-down
            frame of the road (HDVs green, CAVs coloured by their exit, collisions marked).
        sumo_backend: how the env reaches SUMO. ``"libsumo"``: SUMO inside this process, the
            fastest, and one simulation per process (a second env is refused while the first is
            open). ``"traci"``: a SUMO process of the env's own over a TraCI connection on a
            loopback port, any number per process, slower per step (``benchmarks/env_step.py``).
            ``"auto"`` (default): libsumo where no other open env of this process holds it, else
            TraCI; an env keeps the backend it started on until it is closed.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}
    NUMBERS = {**COMMON_NUMBERS, "road_length": POSITIVE, "n_lanes": Number(low=1, integer=True),
               "exits": Number(low=0.0, low_open=True, each=True),
               "cav_exits": Number(low=1, integer=True, each=True, optional=True),
               "intention_length": POSITIVE, "w_intention": REAL, "w_success": REAL}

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
        w_success: float = 0.0,
        max_episode_steps: int = 200,
        cav_control: str = "agent",
        cav_safety: str = "off",
        action_mask: bool = False,
        network_cache: str | os.PathLike | None = None,
        sumo_args: Sequence[str] = (),
        render_mode: str | None = None,
        sumo_backend: str = "auto",
    ) -> None:
        super().__init__()
        check_numbers(self.NUMBERS, locals())
        self._common_args(n_cavs, n_hdvs, v_max, step_length, hdv_depart_speed, cav_depart_speed, depart_window,
                          accel, decel, max_episode_steps, cav_control, sumo_args, render_mode, grid_cells,
                          cav_safety, action_mask, sumo_backend)
        exits = tuple(float(x) for x in exits)
        if not exits:
            raise ValueError("exits must give at least one off-ramp position, got none")
        if cav_exits is None:
            cav_exits = [i * len(exits) // n_cavs + 1 for i in range(n_cavs)]
        cav_exits = tuple(int(e) for e in cav_exits)
        if len(cav_exits) != n_cavs or not all(1 <= e <= len(exits) for e in cav_exits):
            raise ValueError(f"cav_exits must give an exit in 1..{len(exits)} for each of the {n_cavs} CAVs, "
                             f"got {list(cav_exits)}")
        self.cav_exits = cav_exits
        self.intention_length = float(intention_length)
        self.w_speed, self.w_collision, self.w_intention = float(w_speed), float(w_collision), float(w_intention)
        self.w_success = float(w_success)
        self.reward_weights = {"speed": self.w_speed, "collision": self.w_collision, "intention": self.w_intention}
        if self.w_success:  # not a term of the paper's reward: only there when asked for
            self.reward_weights["success"] = self.w_success

        self.network: RoadNetwork = cached_network(cache_folder(network_cache), length=float(road_length),
                                                   n_lanes=int(n_lanes), exits=exits, v_max=float(v_max))
        self._vtypes = self.network.net_file.with_name(f"vtypes-{len(exits)}.add.xml")
        if not self._vtypes.exists():
            write_vtypes(self._vtypes, v_max=float(v_max), cav_exits=len(exits))
        self.n_cav_types, self._cav_vtype = len(exits), cav_exits
        net = self.network
        self._lane_edges = {lane: int(lane[4:lane.index("_")]) for lane in net.main_lane if lane.startswith("main")}
        self._exit_x = np.array([net.exits[e - 1] for e in cav_exits])
        self._setup(SceneGeometry(road_length=float(road_length), n_lanes=int(n_lanes), v_max=float(v_max),
                                  n_cavs=self.n_cavs, n_exits=len(exits), perception_range=float(perception_range),
                                  grid_cells=int(grid_cells)))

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
        self._to_ramp = np.zeros(self.n_cavs, bool)
        self._n_exited = 0
        self._was_exited = np.zeros(self.n_cavs, bool)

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

    def _lane_row(self, k: int, vid: str, lane_id: str) -> int | None:
        lane = self.network.main_lane.get(lane_id)
        if lane is not None:
            return lane
        if k < self.n_cavs and self.network.ramp_lane.get(lane_id) == self.cav_exits[k]:
            self._status[k] = EXITED  # on its own ramp: done, off the road
            self._remove(vid)
            return None
        raise RuntimeError(f"{vid} is on lane {lane_id!r}, neither the main road nor its own ramp")

    def _reward_terms(self, n_collisions: int) -> dict[str, float]:
        r_speed, r_coll, r_int = reward_terms(self._state, self.geometry, self._exit_x, n_collisions,
                                              self.intention_length)
        n_exited = int(np.count_nonzero(self._status == EXITED))
        r_success, self._n_exited = float(n_exited - self._n_exited), n_exited
        return {"speed": r_speed, "collision": r_coll, "intention": r_int, "success": r_success}

    def _cav_reward_terms(self, collided: np.ndarray) -> dict[str, np.ndarray]:
        terms = cav_reward_terms(self._state, self.geometry, self._exit_x, collided, self.intention_length)
        exited = self._status == EXITED
        terms["success"] = (exited & ~self._was_exited).astype(np.float64)
        self._was_exited = exited
        return terms

    def _colour(self, k: int):
        from gitsr.envs.rendering import VEHICLE_COLOURS

        return VEHICLE_COLOURS["hdv"] if k >= self.n_cavs else VEHICLE_COLOURS[self.cav_exits[k]]

    def _caption(self) -> str:
        sumo = self.sumo
        exited = int(np.sum(self._status == EXITED))
        return (f"t = {sumo.simulation.getTime():5.1f} s   exited by their ramp: {exited}   "
                f"collisions: {self._collisions}   return: {self._return:.1f}")
