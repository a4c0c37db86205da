"""Which of the 9 actions each CAV may take: lane changes that exist and gaps that are safe.

A pure function of the vehicles' state arrays (like :mod:`gitsr.envs.observation`), so it is
tested on hand-built scenes. An env built with ``action_mask=True`` puts its result in the
observation (key ``action_mask``); :class:`gitsr.rl.MADQN` with ``action_masking=True`` then
acts, and takes the target's max, over the allowed actions only.

**The rule.** For CAV ``i`` at front-bumper position ``x`` with speed ``v``, an action
``(lat, lon)`` gives the lane ``lane + change(lat)`` and the speed
``v' = clip(v + dv(lon), 0, v_max)`` (``dv`` = ``+accel * dt``, ``0``, ``-decel * dt``). Every
other vehicle is assumed to keep its speed over the step. The action is *not* allowed when:

1. **the lane does not exist or cannot be changed to** (left of the leftmost lane, right of
   lane 0, or the CAV is inside a junction, where the env makes no lane change);
2. **a leader in the action's lane would be too close** after the step: the bumper-to-bumper gap
   ``g'`` to each vehicle ahead in that lane must satisfy
   ``g' >= MIN_GAP + v' * dt + max(v'^2 - v_lead^2, 0) / (2 * decel)``: room to react for one
   step, then to brake at the CAV's own ``decel`` to the leader's speed;
3. **for a lane change, a follower in the target lane would be too close**: the gap ``g'`` from
   each vehicle behind in that lane must satisfy
   ``g' >= MIN_GAP + v_follow * FOLLOWER_REACTION + max(v_follow^2 - v'^2, 0) / (2 * FOLLOWER_DECEL)``,
   which lets a follower react within ``FOLLOWER_REACTION`` s and brake at SUMO's comfortable
   deceleration of the vehicle types (4.5 m/s²).

A vehicle beside the CAV (overlapping it along the road) in the target lane makes every change
into that lane unsafe. *Keep lane and decelerate* is always allowed, so every CAV has at least
one allowed action; CAVs not on the road have every action allowed (the env ignores them).
"""

from __future__ import annotations

import numpy as np

from gitsr.envs.actions import LANE_CHANGE, N_LAT, N_LON, LAT_KEEP, LON_DECELERATE, compose
from gitsr.envs.observation import VehicleState

__all__ = ["MIN_GAP", "FOLLOWER_REACTION", "FOLLOWER_DECEL", "action_mask"]

MIN_GAP = 2.0  #: m, bumper to bumper, kept after the step to leader and follower
FOLLOWER_REACTION = 1.0  #: s, a follower's reaction time before it brakes
FOLLOWER_DECEL = 4.5  #: m/s², a follower's braking (the ``decel`` of gitsr's SUMO vehicle types)


def action_mask(state: VehicleState, n_cavs: int, can_change: np.ndarray, step_length: float, accel: float,
                decel: float, v_max: float) -> np.ndarray:
    """The allowed actions of every CAV.

    Args:
        state: the vehicles' state (CAVs in slots ``0 .. n_cavs - 1``).
        n_cavs: CAV slots.
        can_change: ``(n_cavs, 3)`` bool: whether the lateral part ``lat`` (left, keep, right) leads
            to a lane the env would change to (rule 1; ``keep`` is always ``True``).
        step_length: ``dt`` in s. accel, decel: the CAVs' speed change per second of the
            accelerate and decelerate actions (m/s²). v_max: the speed limit (m/s).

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
                brake = np.maximum(vs[behind, None] ** 2 - v_new[None, :] ** 2, 0.0) / (2.0 * FOLLOWER_DECEL)
                ok &= np.all(gap >= MIN_GAP + vs[behind, None] * FOLLOWER_REACTION + brake, axis=0)
            row[:] = ok
        mask[i, compose(LAT_KEEP, LON_DECELERATE)] = 1
    return mask
