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
   each vehicle behind in that lane must satisfy, by ``follower_gap``:

   - ``"brake"`` (the default): ``g' >= MIN_GAP + v_follow * FOLLOWER_REACTION + max(v_follow^2 - v'^2, 0) /
     (2 * FOLLOWER_DECEL)``, which lets a follower react within ``FOLLOWER_REACTION`` s and brake at SUMO's
     comfortable deceleration of the vehicle types (4.5 m/s²) even if the CAV then brakes to a stop;
   - ``"idm"``: ``g' >= minGap + max(0, v_follow * tau + v_follow * (v_follow - v') / (2 * sqrt(accel_f *
     decel_f)))``, the secure gap of the followers' own car-following model (IDM; the vehicle types' ``minGap``
     2.5 m, ``tau`` 1 s, ``accel`` 2.6 and ``decel`` 4.5 m/s²), which SUMO's lane changer asks of the follower
     for its own drivers (``MSCFModel_IDM::getSecureGap``). Against the braking rule it asks less where the CAV
     is faster than its follower by more than ``3.4 / v_follow`` m/s, or slower but above about
     ``0.32 * v_follow``; more at nearly equal speeds (0.5 m, the larger minGap) and behind a much slower CAV.
     SUMO's driver makes about half of its off-ramp lane changes into gaps the ``"brake"`` rule refuses
     (``scripts/gap_acceptance.py``).

A vehicle beside the CAV (overlapping it along the road) in the target lane makes every change
into that lane unsafe. *Keep lane and decelerate* is always allowed, so every CAV has at least
one allowed action; CAVs not on the road have every action allowed (the env ignores them).
"""

from __future__ import annotations

import numpy as np

from gitsr.envs.actions import LAT_KEEP, LAT_LEFT, LAT_RIGHT, LON_DECELERATE, N_ACTIONS
from gitsr.envs.config import FOLLOWER_GAPS
from gitsr.envs.network import MIN_GAP as VTYPE_MIN_GAP
from gitsr.envs.network import VTYPE_ACCEL, VTYPE_DECEL, VTYPE_TAU
from gitsr.envs.observation import VehicleState, _compiled

__all__ = ["MIN_GAP", "FOLLOWER_REACTION", "FOLLOWER_DECEL", "FOLLOWER_GAPS", "action_mask", "follower_need"]

MIN_GAP = 2.0  #: m, bumper to bumper, kept after the step to leader and follower
FOLLOWER_REACTION = 1.0  #: s, a follower's reaction time before it brakes
FOLLOWER_DECEL = VTYPE_DECEL  #: m/s², a follower's braking (the ``decel`` of gitsr's SUMO vehicle types)


def action_mask(state: VehicleState, n_cavs: int, can_change: np.ndarray, step_length: float, accel: float,
                decel: float, v_max: float, follower_gap: str = "brake") -> np.ndarray:
    """The allowed actions of every CAV.

    Args:
        state: the vehicles' state (CAVs in slots ``0 .. n_cavs - 1``).
        n_cavs: CAV slots.
        can_change: ``(n_cavs, 3)`` bool: whether the lateral part ``lat`` (left, keep, right) leads
            to a lane the env would change to (rule 1; ``keep`` is always ``True``).
        step_length: ``dt`` in s. accel, decel: the CAVs' speed change per second of the
            accelerate and decelerate actions (m/s²). v_max: the speed limit (m/s).
        follower_gap: rule 3's gap behind a lane change, ``"brake"`` (default) or ``"idm"`` (see the module).

    Returns:
        ``(n_cavs, 9)`` int8, 1 where the action ``3 * lat + lon`` is allowed.
    """
    # one compiled pass (numba, as the observation): the rule on 4-element NumPy arrays cost about 100 us a step
    return _mask_kernel(state.present, state.x, state.v, state.lane, state.length, n_cavs,
                        np.ascontiguousarray(can_change, np.bool_), float(step_length), float(accel), float(decel),
                        float(v_max), MIN_GAP, _is_idm(follower_gap))


def follower_need(v_follow: float, v_cav: float, follower_gap: str = "brake") -> float:
    """Rule 3: the gap (m, bumper to bumper after the step) a follower at ``v_follow`` needs behind a CAV changing
    in at ``v_cav`` (m/s), by ``follower_gap`` (``"brake"`` or ``"idm"``; see the module)."""
    return _follower_need(float(v_follow), float(v_cav), _is_idm(follower_gap))


def _is_idm(follower_gap: str) -> bool:
    if follower_gap not in FOLLOWER_GAPS:
        raise ValueError(f"follower_gap must be one of {list(FOLLOWER_GAPS)}, got {follower_gap!r}")
    return follower_gap == "idm"


_IDM_TWO_SQRT_AB = 2.0 * np.sqrt(VTYPE_ACCEL * VTYPE_DECEL)


@_compiled
def _follower_need(v_follow, v_cav, idm):
    if idm:  # MSCFModel_IDM::getSecureGap, behind the follower's minGap
        return VTYPE_MIN_GAP + max(v_follow * VTYPE_TAU + v_follow * (v_follow - v_cav) / _IDM_TWO_SQRT_AB, 0.0)
    return MIN_GAP + v_follow * FOLLOWER_REACTION + max(v_follow ** 2 - v_cav ** 2, 0.0) / (2.0 * FOLLOWER_DECEL)


@_compiled
def _mask_kernel(present, x, v, lane, length, n_cavs, can_change, dt, accel, decel, v_max, min_gap, idm):
    mask = np.ones((n_cavs, N_ACTIONS), np.int8)
    n_veh = present.shape[0]
    dv = np.array([accel * dt, 0.0, -decel * dt])  # by lon: accelerate, maintain, decelerate
    v_new = np.empty(3)
    moved = np.empty(3)
    ok = np.empty(3, np.bool_)
    for i in range(n_cavs):
        if not present[i]:
            continue
        for lon in range(3):
            v_new[lon] = min(max(v[i] + dv[lon], 0.0), v_max)
            moved[lon] = (v[i] + v_new[lon]) * 0.5 * dt  # the CAV's distance over the step
        for lat in range(3):
            if not can_change[i, lat]:
                for lon in range(3):
                    mask[i, 3 * lat + lon] = 0
                continue
            target = lane[i] + (1 if lat == LAT_LEFT else (-1 if lat == LAT_RIGHT else 0))  # LANE_CHANGE
            for lon in range(3):
                ok[lon] = True
            for j in range(n_veh):
                if j == i or not present[j] or lane[j] != target:
                    continue
                if x[j] >= x[i]:  # a leader: after the step, its back minus our front
                    for lon in range(3):
                        gap = (x[j] - length[j] + v[j] * dt) - (x[i] + moved[lon])
                        brake = max(v_new[lon] ** 2 - v[j] ** 2, 0.0) / (2.0 * decel)
                        if not gap >= min_gap + v_new[lon] * dt + brake:
                            ok[lon] = False
                elif lat != LAT_KEEP:  # a follower in the target lane
                    for lon in range(3):
                        gap = (x[i] - length[i] + moved[lon]) - (x[j] + v[j] * dt)
                        if not gap >= _follower_need(v[j], v_new[lon], idm):
                            ok[lon] = False
            for lon in range(3):
                mask[i, 3 * lat + lon] = 1 if ok[lon] else 0
        mask[i, 3 * LAT_KEEP + LON_DECELERATE] = 1  # always allowed
    return mask
