"""Observation and reward arrays of the off-ramp scene, computed in NumPy.

Pure functions of the vehicles' state arrays, so they are tested on
hand-built scenes and reused by any simulator that yields the same arrays.
Vehicle slots ``0 .. n_cavs-1`` are the CAVs, the rest the HDVs; absent
vehicles (not yet departed, or gone) have ``present = False``.

Positions ``x`` are of the front bumper along the main road, lanes are SUMO
lane indices (0 = rightmost).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["SceneGeometry", "VehicleState", "ObservationBuilder", "SceneObservation", "build_observation",
           "n_features", "feature_names"]

# A stopped vehicle still shows in a grid (0 would read as an empty cell).
MIN_OCCUPIED = 0.01


def n_features(n_lanes: int) -> int:
    """Columns of the motion-feature matrix N: X, V, lane, type, headways ahead and behind per lane."""
    return 4 + 2 * n_lanes


def feature_names(n_lanes: int) -> tuple[str, ...]:
    """The names of the columns of N, in order."""
    return ("x", "v", "lane", "type", *(f"ahead_lane{l}" for l in range(n_lanes)),
            *(f"behind_lane{l}" for l in range(n_lanes)))


@dataclass(frozen=True)
class SceneGeometry:
    """What the arrays are measured against.

    Args:
        road_length: ``x_road`` in metres.
        n_lanes: lanes of the main road.
        v_max: speed limit (m/s) that speeds are divided by.
        n_cavs: CAV slots (the first slots).
        n_exits: number of off-ramps; CAV types are ``1..n_exits``, HDVs ``n_exits + 1``.
        perception_range: metres ahead and behind a CAV that it perceives (default ``50``).
        grid_cells: columns of the agent-centric grid, odd (default ``51``): the cell
            size is ``2 * perception_range / (grid_cells - 1)``.
    """

    road_length: float
    n_lanes: int
    v_max: float
    n_cavs: int
    n_exits: int
    perception_range: float = 50.0
    grid_cells: int = 51

    def __post_init__(self) -> None:
        if self.grid_cells < 3 or self.grid_cells % 2 == 0:
            raise ValueError(f"grid_cells must be odd and at least 3, got {self.grid_cells}")
        if self.perception_range <= 0:
            raise ValueError(f"perception_range must be positive, got {self.perception_range}")

    @property
    def cell(self) -> float:
        return 2.0 * self.perception_range / (self.grid_cells - 1)

    @property
    def scene_cells(self) -> int:
        return int(np.ceil(self.road_length / self.cell - 1e-9))


@dataclass
class VehicleState:
    """Per-slot state arrays, each of shape ``(n_vehicles,)``."""

    present: np.ndarray  # bool
    x: np.ndarray  # float, front bumper (m)
    v: np.ndarray  # float (m/s)
    lane: np.ndarray  # int, 0 = rightmost
    length: np.ndarray  # float (m)
    vtype: np.ndarray  # int, 1..n_exits for CAVs by exit, n_exits + 1 for HDVs

    @classmethod
    def empty(cls, n_vehicles: int) -> "VehicleState":
        return cls(
            present=np.zeros(n_vehicles, bool),
            x=np.zeros(n_vehicles),
            v=np.zeros(n_vehicles),
            lane=np.zeros(n_vehicles, np.int64),
            length=np.full(n_vehicles, 5.0),
            vtype=np.zeros(n_vehicles, np.int64),
        )


def _compiled(fn):
    """``numba.njit`` with the on-disk cache where numba finds a writable place for it.

    With none (a read-only install and home), numba refuses ``cache=True`` at import; the
    kernel is then compiled in each process instead (about a second), and works the same.
    """
    try:
        return numba.njit(cache=True, nogil=True)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(nogil=True)(fn)


@_compiled
def _observe_kernel(present, x, v, lane, length, vtype, n_cavs, n_lanes, grid_cells, scene_cells,
                    cell, v_max, road_length, perception_range):
    n_veh = present.shape[0]
    centre = (grid_cells - 1) // 2
    agent_grid = np.zeros((n_cavs, n_lanes, grid_cells), np.float32)
    scene_grid = np.zeros((n_lanes, scene_cells), np.float32)
    scene_ego = np.zeros((n_cavs, 2), np.int64)
    features = np.zeros((n_veh, 4 + 2 * n_lanes), np.float32)
    adjacency = np.zeros((n_veh, n_veh), np.int8)
    vehicle_mask = np.zeros(n_veh, np.int8)
    cav_mask = np.zeros(n_veh, np.int8)
    agent_mask = np.zeros(n_cavs, np.int8)
    for j in range(n_veh):
        if not present[j]:
            continue
        vehicle_mask[j] = 1
        if j < n_cavs:
            cav_mask[j] = 1
            agent_mask[j] = 1
        speed = max(v[j] / v_max, MIN_OCCUPIED)
        # scene-centric: column c covers [c, c + 1) * cell
        last = min(int(np.floor(x[j] / cell)), scene_cells - 1)
        for c in range(max(int(np.floor((x[j] - length[j]) / cell)), 0), last + 1):
            scene_grid[lane[j], c] = speed
        # agent-centric: column centre + k covers [k - 1/2, k + 1/2) * cell from CAV i's front bumper
        for i in range(n_cavs):
            if not present[i]:
                continue
            rel = x[j] - x[i]
            first = int(np.floor((rel - length[j]) / cell + 0.5)) + centre
            last = int(np.floor(rel / cell + 0.5)) + centre
            for c in range(max(first, 0), min(last, grid_cells - 1) + 1):
                agent_grid[i, lane[j], c] = speed
            # adjacency E: CAV-CAV always (self loops too), CAV-HDV within the perception range
            if j < n_cavs or abs(rel) <= perception_range:
                adjacency[i, j] = 1
                adjacency[j, i] = 1
        # motion features N: front-to-front headways to the nearest vehicle ahead (or level) and
        # behind in every lane, 1 (= x_road) where there is none
        features[j, 0] = x[j] / road_length
        features[j, 1] = v[j] / v_max
        features[j, 2] = lane[j] + 1
        features[j, 3] = vtype[j]
        for l in range(n_lanes):
            features[j, 4 + l] = 1.0
            features[j, 4 + n_lanes + l] = 1.0
        for k in range(n_veh):
            if k == j or not present[k]:
                continue
            d = (x[k] - x[j]) / road_length
            if d >= 0:
                col = 4 + lane[k]
                features[j, col] = min(features[j, col], d)
            else:
                col = 4 + n_lanes + lane[k]
                features[j, col] = min(features[j, col], -d)
    for i in range(n_cavs):
        if present[i]:
            scene_ego[i, 0] = lane[i]
            scene_ego[i, 1] = min(int(np.floor(x[i] / cell)), scene_cells - 1)
    return agent_grid, scene_grid, scene_ego, features, adjacency, vehicle_mask, cav_mask, agent_mask


class ObservationBuilder:
    """Builds the observation dictionary of a step from a :class:`VehicleState`.

    The work is one compiled pass over the vehicles (numba, cached on disk after the
    first call): on scenes of a dozen vehicles NumPy's per-call overhead, not the
    arithmetic, would dominate every step.

    Args:
        geo: the scene geometry.

    Returns (from ``__call__``):
        ``agent_grid`` ``(n_cavs, n_lanes, grid_cells)`` float32: for each CAV, the
        cells ``±perception_range`` around it, its front bumper in the centre column
        of its own lane's row; a cell holds ``v / v_max`` of the vehicle whose body
        covers it (at least ``MIN_OCCUPIED``), 0 if empty. Rows are lanes, row 0 the
        rightmost.
        ``scene_grid`` ``(n_lanes, scene_cells)`` float32: the same occupancy over the
        whole road in the road's frame, column ``c`` covering ``[c, c + 1) * cell``.
        ``scene_ego`` ``(n_cavs, 2)`` int64: (lane, column) of each CAV's front bumper
        in ``scene_grid``, so each CAV can tell which vehicle is its own; zeros if absent.
        ``features`` ``(n_vehicles, 4 + 2 n_lanes)`` float32, the paper's matrix N:
        ``X = x / x_road``, ``V = v / v_max``, lane ``1..n_lanes`` (1 = rightmost), type,
        then per lane the front-to-front distance to the nearest other vehicle ahead
        (or level with it), then to the nearest one behind, divided by ``x_road``
        (1 where there is none); zeros if absent.
        ``adjacency`` ``(n_vehicles, n_vehicles)`` int8, the paper's E: CAV-CAV for all
        present CAVs, CAV-HDV within ``perception_range``, self loops on CAVs.
        ``vehicle_mask`` ``(n_vehicles,)`` int8: present vehicles.
        ``cav_mask`` ``(n_vehicles,)`` int8, the paper's M: present CAVs.
        ``agent_mask`` ``(n_cavs,)`` int8: present CAVs in action order (``cav_mask[:n_cavs]``),
        the mask of every per-CAV output.
    """

    KEYS = ("agent_grid", "scene_grid", "scene_ego", "features", "adjacency", "vehicle_mask", "cav_mask",
            "agent_mask")

    def __init__(self, geo: SceneGeometry) -> None:
        self.geo = geo
        self._args = (geo.n_cavs, geo.n_lanes, geo.grid_cells, geo.scene_cells, geo.cell, geo.v_max,
                      geo.road_length, geo.perception_range)

    def __call__(self, state: VehicleState) -> dict[str, np.ndarray]:
        if state.present.shape[0] < self.geo.n_cavs:
            raise ValueError(f"{state.present.shape[0]} vehicle slots are fewer than the {self.geo.n_cavs} CAVs")
        arrays = _observe_kernel(state.present, state.x, state.v, state.lane, state.length, state.vtype,
                                 *self._args)
        return dict(zip(self.KEYS, arrays))


class SceneObservation:
    """The observation of a scene: the arrays of a step, their ``gymnasium`` space, and their layout.

    One object owns all three, so the space cannot drift from the arrays. Vehicle slots are
    ``n_vehicles`` (the CAVs first); vehicle types are ``1 .. n_types`` (the CAV types), and
    ``n_types + 1`` for HDVs. See :class:`ObservationBuilder` for what each key holds.

    Args:
        geo: the scene geometry (its ``n_lanes`` grid rows, ``n_cavs`` CAV slots).
        n_vehicles: vehicle slots.
        n_types: CAV types (the off-ramp task: one per exit).

    Attributes:
        space: the ``spaces.Dict`` of the arrays.
        layout: ``keys``, ``n_vehicles``, ``n_cavs``, ``n_lanes``, ``grid_cells``, ``scene_cells``,
            ``features`` (the column names of N), ``hdv_type``.
    """

    def __init__(self, geo: SceneGeometry, n_vehicles: int, n_types: int) -> None:
        from gymnasium import spaces

        L, V, C = geo.n_lanes, n_vehicles, geo.n_cavs
        self.geometry, self._build = geo, ObservationBuilder(geo)
        feat_high = np.ones(n_features(L), np.float32)
        feat_high[2], feat_high[3] = L, n_types + 1
        self.space = spaces.Dict({
            "agent_grid": spaces.Box(0.0, 1.0, (C, L, geo.grid_cells), np.float32),
            "scene_grid": spaces.Box(0.0, 1.0, (L, geo.scene_cells), np.float32),
            "scene_ego": spaces.Box(0, np.array([[L - 1, geo.scene_cells - 1]] * C), (C, 2), np.int64),
            "features": spaces.Box(0.0, np.tile(feat_high, (V, 1)), (V, n_features(L)), np.float32),
            # a Box, not MultiBinary((V, V)): same int8 0/1 values, and libraries that take only 1-D MultiBinary
            # (TorchRL's spec conversion) take it
            "adjacency": spaces.Box(0, 1, (V, V), np.int8),
            "vehicle_mask": spaces.MultiBinary(V),
            "cav_mask": spaces.MultiBinary(V),
            "agent_mask": spaces.MultiBinary(C),
        })
        self.layout = {"keys": ObservationBuilder.KEYS, "n_vehicles": V, "n_cavs": C, "n_lanes": L,
                       "grid_cells": geo.grid_cells, "scene_cells": geo.scene_cells,
                       "features": feature_names(L), "hdv_type": n_types + 1}

    def __call__(self, state: VehicleState) -> dict[str, np.ndarray]:
        return self._build(state)


def build_observation(state: VehicleState, geo: SceneGeometry) -> dict[str, np.ndarray]:
    """The observation of ``state``: see :class:`ObservationBuilder` for the keys."""
    return ObservationBuilder(geo)(state)

