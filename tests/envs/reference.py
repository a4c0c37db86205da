"""An independent, vectorised NumPy statement of the observation spec: the test oracle.

Written from the docstring of ``ObservationBuilder`` in a different style than the
compiled loops it checks (broadcast pair arrays instead of per-vehicle loops).
"""

import numpy as np

from gitsr.envs.observation import MIN_OCCUPIED, SceneGeometry, VehicleState


def reference_observation(state: VehicleState, geo: SceneGeometry) -> dict:
    n_veh, C, L, W, S, cell = state.present.size, geo.n_cavs, geo.n_lanes, geo.grid_cells, geo.scene_cells, geo.cell
    p, x, v, lane, length = state.present, state.x, state.v, state.lane, state.length
    is_cav = np.arange(n_veh) < C
    speed = np.maximum(v / geo.v_max, MIN_OCCUPIED)
    centre = (W - 1) // 2

    agent = np.zeros((C, L, W), np.float32)
    col = np.arange(W)
    for i in np.flatnonzero(p & is_cav):
        lo = np.floor((x - length - x[i]) / cell + 0.5) + centre  # first column of each body
        hi = np.floor((x - x[i]) / cell + 0.5) + centre  # last column
        cover = (col[None, :] >= lo[:, None]) & (col[None, :] <= hi[:, None]) & p[:, None]
        for j in np.flatnonzero(cover.any(1)):
            agent[i, lane[j], cover[j]] = speed[j]

    scene = np.zeros((L, S), np.float32)
    col = np.arange(S)
    lo = np.floor((x - length) / cell)
    hi = np.floor(x / cell)
    cover = (col[None, :] >= lo[:, None]) & (col[None, :] <= hi[:, None]) & p[:, None]
    for j in np.flatnonzero(cover.any(1)):
        scene[lane[j], cover[j]] = speed[j]
    ego = np.stack([lane[:C], np.minimum(np.floor(x[:C] / cell), S - 1)], 1).astype(np.int64)
    ego[~p[:C]] = 0

    dx = x[None, :] - x[:, None]
    other = p[:, None] & p[None, :] & ~np.eye(n_veh, dtype=bool)
    same_lane = lane[None, :, None] == np.arange(L)[None, None, :]
    ahead = np.where((other & (dx >= 0))[..., None] & same_lane, dx[..., None], np.inf).min(1)
    behind = np.where((other & (dx < 0))[..., None] & same_lane, -dx[..., None], np.inf).min(1)
    feats = np.concatenate([
        (x / geo.road_length)[:, None], (v / geo.v_max)[:, None], (lane + 1)[:, None], state.vtype[:, None],
        np.minimum(ahead / geo.road_length, 1), np.minimum(behind / geo.road_length, 1),
    ], 1).astype(np.float32)
    feats[~p] = 0

    cav = p & is_cav
    hdv = p & ~is_cav
    near = np.abs(dx) <= geo.perception_range
    adj = (cav[:, None] & cav[None, :]) | (cav[:, None] & hdv[None, :] & near) | (hdv[:, None] & cav[None, :] & near)
    return {"agent_grid": agent, "scene_grid": scene, "scene_ego": ego, "features": feats,
            "adjacency": adj.astype(np.int8), "vehicle_mask": p.astype(np.int8), "cav_mask": cav.astype(np.int8),
            "agent_mask": cav[:C].astype(np.int8)}
