"""Independent, vectorised NumPy statements of the observation spec and of the action-mask rule: the test oracles.

Written from the docstring of ``ObservationBuilder`` in a different style than the
compiled loops it checks (broadcast pair arrays instead of per-vehicle loops).
"""

import numpy as np

from gitsr.envs.actions import LANE_CHANGE, LAT_KEEP, LON_DECELERATE, N_LAT, N_LON, compose
from gitsr.envs.masking import FOLLOWER_DECEL, FOLLOWER_REACTION, MIN_GAP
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


def reference_action_mask(state: VehicleState, n_cavs: int, can_change: np.ndarray, step_length: float, accel: float,
                decel: float, v_max: float, follower_gap: str = "brake") -> np.ndarray:
    """The allowed actions of every CAV, by the rule of :mod:`gitsr.envs.masking` in NumPy (the kernel's first form).

    Args:
        state: the vehicles' state (CAVs in slots ``0 .. n_cavs - 1``).
        n_cavs: CAV slots.
        can_change: ``(n_cavs, 3)`` bool: whether the lateral part ``lat`` (left, keep, right) leads
            to a lane the env would change to (rule 1; ``keep`` is always ``True``).
        step_length: ``dt`` in s. accel, decel: the CAVs' speed change per second of the
            accelerate and decelerate actions (m/s²). v_max: the speed limit (m/s).
        follower_gap: rule 3, ``"brake"`` or ``"idm"`` (the vehicle types' IDM: minGap 2.5 m, tau 1 s, accel 2.6
            and decel 4.5 m/s², written out here from the module's docstring).

    Returns:
        ``(n_cavs, 9)`` int8, 1 where the action ``3 * lat + lon`` is allowed.
    """
    mask = np.ones((n_cavs, N_LAT * N_LON), np.int8)
    present = np.flatnonzero(state.present)
    if present.size == 0:
        return mask
    xs, vs, lanes, lengths = state.x[present], state.v[present], state.lane[present], state.length[present]
    dt = step_length
    dv = np.array([accel * dt, 0.0, -decel * dt])  # by lon: accelerate, maintain, decelerate
    for i in range(n_cavs):
        if not state.present[i]:
            continue
        x, v, lane, length = state.x[i], state.v[i], int(state.lane[i]), state.length[i]
        v_new = np.clip(v + dv, 0.0, v_max)  # (3,) by lon
        moved = (v + v_new) * 0.5 * dt  # the CAV's distance over the step, by lon
        others = present != i
        for lat in range(N_LAT):
            row = mask[i, compose(lat, 0):compose(lat, 0) + N_LON]
            if not can_change[i, lat]:
                row[:] = 0
                continue
            in_lane = others & (lanes == lane + LANE_CHANGE[lat])
            ahead = in_lane & (xs >= x)
            behind = in_lane & (xs < x)
            ok = np.ones(N_LON, bool)
            if ahead.any():
                # after the step: the leader's back minus our front
                gap = (xs[ahead] - lengths[ahead] + vs[ahead] * dt)[:, None] - (x + moved)[None, :]
                brake = np.maximum(v_new[None, :] ** 2 - vs[ahead, None] ** 2, 0.0) / (2.0 * decel)
                ok &= np.all(gap >= MIN_GAP + v_new[None, :] * dt + brake, axis=0)
            if lat != LAT_KEEP and behind.any():
                gap = (x - length + moved)[None, :] - (xs[behind] + vs[behind] * dt)[:, None]
                vf = vs[behind, None]
                if follower_gap == "idm":
                    need = 2.5 + np.maximum(vf * 1.0 + vf * (vf - v_new[None, :]) / (2.0 * np.sqrt(2.6 * 4.5)), 0.0)
                else:
                    brake = np.maximum(vf ** 2 - v_new[None, :] ** 2, 0.0) / (2.0 * FOLLOWER_DECEL)
                    need = MIN_GAP + vf * FOLLOWER_REACTION + brake
                ok &= np.all(gap >= need, axis=0)
            row[:] = ok
        mask[i, compose(LAT_KEEP, LON_DECELERATE)] = 1
    return mask
