"""The on-ramp merge task: CAVs on a SUMO highway, some of them merging from an on-ramp."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gitsr.envs import rewards
from gitsr.envs.config import MergeConfig
from gitsr.envs.network import VEHICLE_LENGTH, write_vtypes
from gitsr.envs.observation import SceneGeometry
from gitsr.envs.rewards import Reward, Term
from gitsr.envs.sumo import Departure, cached_build, netconvert, write_plain_xml
from gitsr.envs.task import SumoTask, cache_folder
from gitsr.envs.tracker import EXITED, LEFT_END

__all__ = ["HighwayMergeEnv", "MergeConfig", "MergeRoad", "build_merge_road"]

_ROAD_VERSION = 4  # part of the cache key: a change to how the road is built rebuilds cached ones
_END_MARGIN = 1.0  # m before the end of the acceleration lane at which a CAV still in it has failed


@dataclass(frozen=True)
class MergeRoad:
    """The merge road built by netconvert and its lane lookups.

    Attributes:
        net_file: the ``.net.xml``.
        length: main-road length (m); ``n_lanes``: its lanes; ``v_max``: speed limit (m/s).
        merge_x: where the ramp joins (the acceleration lane's start); ``accel_end``: where the
            acceleration lane ends (``merge_x + accel_length``, to 0.05 m).
        row: lane id -> observation row (0: the ramp and the acceleration lane, ``1 + i``: main
            lane ``i``), junction-internal lanes included.
        edge_start, edge_end: edge id -> x where it begins / ends along the road (the
            junctions lie between).
    """

    net_file: Path
    length: float
    n_lanes: int
    v_max: float
    merge_x: float
    accel_end: float
    ramp_start_x: float
    ramp_shape: tuple = field(repr=False)
    row: dict[str, int] = field(repr=False)
    edge_start: dict[str, float] = field(repr=False)
    edge_end: dict[str, float] = field(repr=False)


def _build(directory: Path, length: float, n_lanes: int, m1: float, m2: float, ramp_length: float,
           v_max: float) -> Path:
    rx, ry = m1 - 0.95 * ramp_length, -0.32 * ramp_length  # the ramp comes in at a shallow angle (about 1:3)
    # its last 15 m run beside the road at the acceleration lane's offset, so that the junction stays short
    side = -3.2 * n_lanes
    shape = f"{rx:.4f},{ry:.4f} {m1 - 15:.4f},{side:.4f} {m1:.4f},{side:.4f}"
    nodes = ['<node id="start" x="0" y="0"/>', f'<node id="m1" x="{m1:.4f}" y="0"/>',
             f'<node id="m2" x="{m2:.4f}" y="0"/>', f'<node id="end" x="{length:.4f}" y="0"/>',
             f'<node id="r0" x="{rx:.4f}" y="{ry:.4f}"/>']
    edges = [f'<edge id="main0" from="start" to="m1" numLanes="{n_lanes}" speed="{v_max}"/>',
             f'<edge id="main1" from="m1" to="m2" numLanes="{n_lanes + 1}" speed="{v_max}"/>',
             f'<edge id="main2" from="m2" to="end" numLanes="{n_lanes}" speed="{v_max}"/>',
             f'<edge id="ramp" from="r0" to="m1" numLanes="1" speed="{v_max}" shape="{shape}"/>']
    connections = [f'<connection from="main0" to="main1" fromLane="{i}" toLane="{i + 1}"/>' for i in range(n_lanes)]
    connections.append('<connection from="ramp" to="main1" fromLane="0" toLane="0"/>')
    connections += [f'<connection from="main1" to="main2" fromLane="{i + 1}" toLane="{i}"/>' for i in range(n_lanes)]
    write_plain_xml(directory, nodes, edges, connections)
    return netconvert(directory)


def build_merge_road(directory: Path, length: float, n_lanes: int, merge_x: float, accel_length: float,
                     ramp_length: float, v_max: float) -> dict:
    """Build the road into ``directory``; returns its description (see :class:`MergeRoad`).

    ``main0`` (``n_lanes``) runs to the merge, ``main1`` (``n_lanes + 1``: lane 0 is the
    acceleration lane) for ``accel_length`` m, ``main2`` (``n_lanes``) to the road's end; the
    ramp (one lane, ``ramp_length`` m, at a shallow angle) feeds the acceleration lane, which
    has no continuation: a vehicle on it must change left before it ends.
    """
    import sumolib

    # netconvert shapes the junctions around the nodes: move the nodes until the acceleration lane
    # starts at merge_x and ends at merge_x + accel_length (to 0.05 m), as the off-ramp's diverges
    m1, m2 = merge_x, merge_x + accel_length
    for _ in range(6):
        net_file = _build(directory, length, n_lanes, m1, m2, ramp_length, v_max)
        net = sumolib.net.readNet(str(net_file), withInternal=True)
        accel = net.getEdge("main1").getLanes()[0]
        start, end = accel.getShape()[0][0], accel.getShape()[-1][0]
        e1, e2 = start - merge_x, end - (merge_x + accel_length)
        if max(abs(e1), abs(e2)) < 0.05:
            break
        m1, m2 = m1 - e1, m2 - e2
    else:
        raise RuntimeError(f"could not place the acceleration lane at [{merge_x}, {merge_x + accel_length}]: it is "
                           f"at [{start:.2f}, {end:.2f}]")
    row: dict[str, int] = {}
    for edge_id, first_row in (("main0", 1), ("main1", 0), ("main2", 1)):
        for lane in net.getEdge(edge_id).getLanes():
            row[lane.getID()] = first_row + lane.getIndex()
    row[net.getEdge("ramp").getLanes()[0].getID()] = 0
    for edge_id in ("main0", "main1", "ramp"):
        for connections_ in net.getEdge(edge_id).getOutgoing().values():
            for conn in connections_:
                if conn.getViaLaneID():
                    row[conn.getViaLaneID()] = row[conn.getToLane().getID()]
    if any(c.getToLane().getEdge().getID() == "main2" for c in accel.getOutgoing()):
        raise RuntimeError("netconvert connected the acceleration lane onward; it must end")
    edge_start = {e: net.getEdge(e).getLanes()[-1].getShape()[0][0] for e in ("main0", "main1", "main2")}
    edge_start["ramp"] = net.getEdge("ramp").getLanes()[0].getShape()[0][0]
    edge_end = {e: max(lane.getShape()[-1][0] for lane in net.getEdge(e).getLanes()) for e in ("main0", "main1")}
    ramp_shape = [(float(x), float(y)) for x, y in net.getEdge("ramp").getLanes()[0].getShape()]
    return {"length": float(length), "n_lanes": int(n_lanes), "v_max": float(v_max), "merge_x": float(merge_x),
            "accel_end": float(accel.getShape()[-1][0]), "ramp_start_x": float(edge_start["ramp"]),
            "ramp_shape": ramp_shape, "row": row, "edge_start": edge_start, "edge_end": edge_end}


def _position_at_x(shape, x: float) -> float:
    """Distance along a polyline (increasing in x) to where it reaches ``x``."""
    pos = 0.0
    for (x0, y0), (x1, y1) in zip(shape, shape[1:]):
        seg = float(np.hypot(x1 - x0, y1 - y0))
        if x <= x1:
            return pos + seg * max(x - x0, 0.0) / max(x1 - x0, 1e-9)
        pos += seg
    return pos


def _merge_road(cache_root, **params) -> MergeRoad:
    def load(folder: Path, data: dict) -> MergeRoad:
        data["ramp_shape"] = tuple(tuple(p) for p in data["ramp_shape"])
        road = MergeRoad(net_file=folder / "net.net.xml", **data)
        if not road.net_file.is_file():
            raise OSError(f"{road.net_file} is missing")
        return road

    def build(folder: Path) -> dict:
        return build_merge_road(folder, **params)

    return cached_build(cache_root, f"merge-v{_ROAD_VERSION}", params, build, load)


class HighwayMergeEnv(SumoTask):
    """Multi-vehicle on-ramp merge on a SUMO highway (through libsumo).

    **Road.** A straight main road of ``road_length`` m with ``n_lanes`` lanes (lane 0 the
    rightmost). At ``merge_x`` a one-lane on-ramp of ``ramp_length`` m joins an acceleration
    lane beside lane 0, which ends ``accel_length`` m later: a vehicle on it must change left
    before its end. HDVs (SUMO's IDM and LC2013) start on the ramp or on the main road and
    drive to the road's end. Of the ``n_cavs`` CAVs, the first ``n_ramp_cavs`` start on the
    ramp (CAV type 1) and must merge; the others start on the main road (type 2).

    **Rows** (the lanes of the observation, and ``Departure.lane``): row 0 is the ramp and the
    acceleration lane, row ``1 + i`` main lane ``i``; so every grid has ``n_lanes + 1`` rows and
    a ramp vehicle is seen in row 0 at its x along the road.

    **Action space** ``MultiDiscrete([9] * n_cavs)``, as in the off-ramp task (``a = 3 * lat + lon``,
    :mod:`gitsr.envs.actions`): lat {change left, keep, change right}, lon {accelerate, keep,
    decelerate}. A change left from the acceleration lane is the merge; a change right from
    main lane 0 onto the acceleration lane is allowed (and leads nowhere); no change is made on
    the ramp or inside a junction. A change is made from the CAV's SUMO lane, not its row: on
    ``main0`` and ``main2`` (no acceleration lane beside) "right" from main lane 0 is no change.
    SUMO's safety checks are off for CAVs (speed mode 0, lane-change mode 0).

    **Success and failure.** A CAV that reaches the road's end has succeeded. A CAV still on the
    acceleration lane when its front is within 1 m of the lane's end has failed (it could not
    merge): it is removed, so it never stalls there. A CAV in a collision has failed.

    **Observation space**: the same keys, shapes conventions and builder as the off-ramp task
    (:class:`gitsr.envs.observation.ObservationBuilder`), with ``n_lanes + 1`` rows and vehicle
    types 1 (ramp CAV), 2 (main CAV), 3 (HDV).

    **Reward** ``w_speed * R_speed + w_collision * R_collision + w_merge * R_merge``: ``R_speed``
    the mean ``v / v_max`` of the CAVs on the road, ``R_collision`` minus the collisions
    involving a CAV in the step, ``R_merge`` the number of ramp CAVs that left the acceleration
    lane for the main road in the step (each merge is paid once; a ramp CAV a hand-made scenario
    places on the main road has no merge to make and is never paid one). Terms in
    ``info["reward_speed"]``, ``info["reward_collision"]``, ``info["reward_merge"]``; each CAV's
    own reward (its ``v / v_max``, minus its collisions, whether it merged in the step, with the
    same weights) in ``info["cav_reward"]`` ``(n_cavs,)``. Reported beside them, weighted only when
    asked for: ``info["reward_success"]``, the CAVs that reached the road's end in the step
    (``w_success``, default 0), ``info["reward_route"]``, the route shaping (``w_route``, default 0), and
    ``info["reward_progress"]``, the progress shaping (``w_progress``, default 0; see
    :class:`~gitsr.envs.config.TaskConfig`).

    **Start.** ``reset`` loads a fresh simulation seeded from the episode seed; every vehicle
    draws a departure time on the step grid in ``[0, depart_window]``, main-road vehicles a
    lane; ramp vehicles start at the ramp's start. A hand-made scenario:
    ``reset(options={"departures": [Departure(...)]})`` with rows as lanes (row 0 at an x before
    ``merge_x`` is the ramp, after it the acceleration lane), checked as in the off-ramp task.

    **Episode end.** *Terminated* when every CAV is done; *truncated* after
    ``max_episode_steps``. ``info["metrics"]``: ``success_rate``, ``collisions``, ``mean_speed``,
    ``return``, as in the off-ramp task.

    **Arguments** are the fields of :class:`~gitsr.envs.config.MergeConfig` (those every task has in
    :class:`~gitsr.envs.config.TaskConfig`, as in the off-ramp task), as keywords or a configuration:
    ``n_cavs=4``, ``n_ramp_cavs`` (default half, ``n_cavs // 2``), ``n_hdvs=10``, ``n_ramp_hdvs`` (default
    ``round(0.3 * n_hdvs)``), ``road_length=400``, ``n_lanes=3``, ``merge_x=150``, ``accel_length=100``,
    ``ramp_length=100``, ``v_max=25``, ``step_length=0.5``, ``hdv_depart_speed=5``, ``cav_depart_speed=10``,
    ``depart_window=10``, ``accel=3``, ``decel=3``, ``perception_range=50``, ``grid_cells=51``,
    ``w_speed=3``, ``w_collision=9``, ``w_merge=5``, ``max_episode_steps=200``, ``cav_control``,
    ``cav_safety``, ``shield_hdv_cut_in``, ``follower_gap``, ``action_mask``, ``route_observation``, ``route_mask``,
    ``route_commit``, ``network_cache``, ``sumo_args``, ``render_mode``, ``sumo_backend``;
    checked as a whole first, as in the off-ramp task (``MergeConfig.numbers()``).
    """

    Config = MergeConfig
    config: MergeConfig

    def _build(self) -> SceneGeometry:
        cfg = self.config
        self.n_ramp_cavs, self.n_ramp_hdvs = cfg.ramp_cavs, cfg.ramp_hdvs
        weights = {"speed": cfg.w_speed, "collision": cfg.w_collision, "merge": cfg.w_merge}
        if cfg.w_success:  # not part of the task's default reward: reported either way
            weights["success"] = cfg.w_success
        self.reward = Reward([Term("speed", "mean_of_present", cfg.v_max), Term("collision", "per_collision"),
                              Term("merge"), Term("success")], weights)
        self.network: MergeRoad = _merge_road(cache_folder(cfg.network_cache), length=cfg.road_length,
                                              n_lanes=cfg.n_lanes, merge_x=cfg.merge_x, accel_length=cfg.accel_length,
                                              ramp_length=cfg.ramp_length, v_max=cfg.v_max)
        self._vtypes = self.network.net_file.with_name("vtypes-2.add.xml")
        if not self._vtypes.exists():
            write_vtypes(self._vtypes, v_max=cfg.v_max, cav_exits=2)
        self.n_cav_types = 2
        self._cav_vtype = tuple(1 if i < self.n_ramp_cavs else 2 for i in range(self.n_cavs))
        self._rows = dict(self.network.row)
        # where on main1's lane 0 (the acceleration lane) a CAV still in it has failed
        self._accel_fail_pos = self.network.accel_end - self.network.edge_start["main1"] - _END_MARGIN
        self._outcome_lanes = frozenset({"main1_0"})
        return SceneGeometry(road_length=cfg.road_length, n_lanes=cfg.n_lanes + 1, v_max=cfg.v_max, n_cavs=cfg.n_cavs,
                             n_exits=2, perception_range=cfg.perception_range, grid_cells=cfg.grid_cells)

    def _on_ramp(self, dep: Departure) -> bool:
        n_ramp = self.n_ramp_cavs if dep.kind == "cav" else self.n_ramp_hdvs
        return dep.index < n_ramp

    # ------------------------------------------------------------------ the task
    def _start_lane(self, kind: str, index: int, lane: int) -> int:
        # ramp vehicles start on the ramp (row 0); the others in the drawn main lane (row 1 + lane)
        return 0 if self._on_ramp(Departure(kind, index)) else lane + 1

    def _check_departure(self, dep: Departure) -> None:
        road = self.network
        if not 0 <= dep.lane <= road.n_lanes:
            raise ValueError(f"departure lane {dep.lane} out of range 0..{road.n_lanes} (0: the ramp and the "
                             "acceleration lane, 1 + i: main lane i)")
        if dep.x is not None:
            low = road.ramp_start_x if dep.lane == 0 else 0.0
            high = road.accel_end - 10.0 if dep.lane == 0 else road.length
            if not low <= dep.x < high:
                raise ValueError(f"departure x={dep.x} in row {dep.lane} is off the road [{low:.1f}, {high:.1f})")
            self._locate(dep.lane, dep.x)

    def _front_x(self, dep: Departure) -> float:
        if dep.x is not None:
            return dep.x
        return VEHICLE_LENGTH + (self.network.ramp_start_x if dep.lane == 0 else 0.0)  # back at the ramp's start

    def _locate(self, row: int, x: float) -> tuple[str, int, float]:
        """(edge, SUMO lane index, position on the edge) of row ``row`` at ``x``."""
        road, start, end = self.network, self.network.edge_start, self.network.edge_end
        if row == 0 and x < road.merge_x:
            if x >= road.ramp_shape[-1][0]:
                raise ValueError(f"x={x} lies inside the merge junction; SUMO cannot place a vehicle there")
            return "ramp", 0, _position_at_x(road.ramp_shape, x)
        for a, b in (("main0", "main1"), ("main1", "main2")):
            if end[a] <= x < start[b]:
                raise ValueError(f"x={x} lies inside the junction between {a} and {b} ([{end[a]:.1f}, "
                                 f"{start[b]:.1f})); SUMO cannot place a vehicle there")
        for edge in ("main2", "main1", "main0"):
            if x >= start[edge]:
                if edge == "main1":
                    return edge, row, x - start[edge]
                if row == 0:
                    raise ValueError(f"x={x} is past the acceleration lane's end ({road.accel_end:.1f})")
                return edge, row - 1, x - start[edge]
        raise ValueError(f"x={x} lies inside the merge junction; SUMO cannot place a vehicle there")

    def _add_routes(self) -> None:
        sumo = self.sumo
        sumo.route.add("ramp", ["ramp", "main1", "main2"])
        for k in range(3):
            sumo.route.add(f"main_from{k}", ["main0", "main1", "main2"][k:])

    def _add_vehicle(self, dep: Departure) -> None:
        sumo = self.sumo
        if dep.x is None:
            if dep.lane == 0:
                route, lane, pos = "ramp", 0, "base"
            else:
                route, lane, pos = "main_from0", dep.lane - 1, "base"
        else:
            edge, lane, p = self._locate(dep.lane, dep.x)
            route = "ramp" if edge == "ramp" else f"main_from{int(edge[-1])}"
            pos = repr(p)
        vtype = f"cav{self._cav_vtype[dep.index]}" if dep.kind == "cav" else "hdv"
        try:
            sumo.vehicle.add(f"{dep.kind}{dep.index}", route, typeID=vtype, depart=repr(float(dep.time)),
                                departLane=str(lane), departPos=pos, departSpeed=repr(float(self._depart_speed(dep))))
        except Exception as exc:
            raise RuntimeError(f"SUMO refused {dep}: {exc}") from exc

    def _milestone_due(self, dep: Departure) -> bool:
        # a ramp CAV on the ramp or the acceleration lane has a merge to make (one placed on the main road has not)
        return dep.kind == "cav" and dep.index < self.n_ramp_cavs and dep.lane == 0

    def _reaches_milestone(self, i: int, row: int) -> bool:
        return row > 0  # on the main road: merged

    def _lane_edge(self, lane_id: str) -> str | None:
        edge = lane_id.rsplit("_", 1)[0]
        return edge if edge in ("main0", "main1", "main2") else None  # no changes on the ramp or in junctions

    def _n_lanes_at(self, edge: str) -> int:
        return self.network.n_lanes + (edge == "main1")

    def _outcome(self, i: int, vid: str, lane_id: str) -> int | None:
        if lane_id == "main1_0" and self.sumo.vehicle.getLanePosition(vid) >= self._accel_fail_pos:
            return LEFT_END  # at the end of the acceleration lane: could not merge
        if lane_id not in self._rows:
            raise RuntimeError(f"{vid} is on lane {lane_id!r}, which is not on the merge road")
        return None

    def _arrival_outcome(self, i: int) -> int:
        return EXITED  # reached the road's end

    def _route_need(self, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        # any CAV in row 0 (the ramp, then the acceleration lane) has one lane to cross before the acceleration
        # lane ends: a ramp CAV not yet merged, and a main-road CAV that changed onto the acceleration lane
        state, n = self._state, self.n_cavs
        rows = state.lane[:n] if rows is None else rows
        return (np.asarray(rows) == 0).astype(np.float64), self.network.accel_end - state.x[:n]

    def _goal_distance(self) -> np.ndarray:
        return self.network.length - self._state.x[:self.n_cavs]  # to the road's end

    def _cav_terms(self) -> dict[str, list[float]]:
        tracker = self.tracker
        return {"speed": rewards.speed(self._state, self.n_cavs), "collision": rewards.collision(tracker),
                "merge": rewards.flags(self.n_cavs, tracker.reached), "success": rewards.flags(self.n_cavs, tracker.exited)}

    def _colour(self, k: int):
        from gitsr.envs.rendering import VEHICLE_COLOURS

        return VEHICLE_COLOURS["hdv"] if k >= self.n_cavs else VEHICLE_COLOURS[self._cav_vtype[k]]

    def _caption(self) -> str:
        sumo = self.sumo
        done = int(np.sum(self._status == EXITED))
        return (f"t = {sumo.simulation.getTime():5.1f} s   at the road's end: {done}   "
                f"collisions: {self.tracker.collisions}   return: {self._return:.1f}")
