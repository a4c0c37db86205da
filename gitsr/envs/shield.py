"""A joint-action shield: the actions of all CAVs, made safe against each other before they are executed.

The action mask (:mod:`gitsr.envs.masking`) judges each CAV alone, every other vehicle assumed to keep
its lane and speed. Two CAVs whose actions are each allowed can still collide: both change into one
gap in the same step (each change was safe alone), or one brakes while the one behind it accelerates.
:func:`shield` takes the joint action a policy chose and returns the actions to execute, each CAV's
action checked against the mask *and* against what the CAVs already decided will do. A pure function of
the vehicles' state arrays (like :func:`gitsr.envs.masking.action_mask`), so it is tested on hand-built
scenes.

**The prediction.** The action ``(lat, lon)`` of a CAV at front bumper ``x``, speed ``v``, in lane
(observation row) ``lane`` puts it, after the step of ``dt`` s, in lane ``lane + change(lat)`` at speed
``v' = clip(v + dv(lon), 0, v_max)`` (``dv`` = ``+accel * dt``, ``0``, ``-decel * dt``) and front
bumper ``x' = x + v' * dt`` (SUMO's default, Euler, position update: the env sets the new speed and
SUMO moves the vehicle at it, then makes the lane change within the same step).

**The rules.**

1. **Priority order.** Present CAVs are decided one at a time, the CAV furthest ahead (largest ``x``)
   first, ties broken by the lower slot. The one ahead has the least room to wait; every CAV behind it
   sees its decision. The predicted states of the CAVs decided so far are kept.
2. **A chosen action is kept** when all three hold:

   a. it is allowed by the per-CAV mask (:func:`~gitsr.envs.masking.action_mask`: the lane exists,
      the gaps to the vehicles ahead and, for a change, behind in the target lane are safe, every other
      vehicle in its lane at constant speed);
   b. it is safe against every CAV already decided, by their predicted lanes, positions and speeds.
      A pair of CAVs is judged when after the step they are in one lane (two CAVs into one gap; a CAV
      into the lane another is changing into, beside it or not; a CAV into the gap another is leaving
      into; a CAV keeping its lane behind one that brakes or changes in) or when their changes cross
      (one from lane ``a`` to ``b``, the other from ``b`` to ``a``: each passes through the other's
      lane);
   c. for a lane change, it is safe against every HDV in the lane *beyond* the target lane (two lanes
      over, on the side of the change) as if that HDV changed into the target lane too, at constant
      speed: SUMO's drivers change lanes by their own model, which does not see a CAV coming into the
      target lane from the other side. ``hdv_cut_in="ahead"`` counts only the HDVs whose front is ahead of
      the CAV's after the step: SUMO makes the lane changes of an edge front to back (its lane changer takes
      the vehicle furthest along first), so an HDV behind sees the CAV in the target lane before it decides,
      and an HDV ahead decides first, unaware of it. ``hdv_cut_in="ahead_left"`` counts those HDVs ahead only
      where they would cut in by a change to the left (the CAV changes right): SUMO's HDVs on the tasks' short
      roads seldom change right. ``"none"`` leaves the rule out.

   A pair (b, c) is safe when the bumper-to-bumper gap after the step from the front one (larger
   ``x'``) to the one behind satisfies masking's leader rule with both predicted speeds,
   ``g' >= MIN_GAP + v_behind' * dt + max(v_behind'^2 - v_front'^2, 0) / (2 * decel)`` (:func:`pair_safe`):
   a CAV behind is shielded too, so it reacts within one step and brakes at ``decel``. Two vehicles
   overlapping along the road (``g' < 0``) are never safe.
3. **Otherwise the action is replaced** by the first action of the fallback order
   (:func:`fallback_order`) that passes rule 2: the same lateral part with each slower longitudinal part
   in turn (accelerate → maintain → decelerate), then keep lane with the chosen longitudinal part, then
   keep lane with each slower one. The last, *keep lane and decelerate*, is executed whether it passes
   or not: the mask always allows it, and there is nothing safer to do. So ``(left, accelerate)`` falls
   back to ``(left, maintain)``, ``(left, decelerate)``, ``(keep, accelerate)``, ``(keep, maintain)``,
   ``(keep, decelerate)``; ``(keep, maintain)`` to ``(keep, decelerate)``.
4. **CAVs not on the road** keep their actions (the env ignores them) and are not decided.

The executed joint action always passes the per-CAV mask, and a joint action already safe is returned
unchanged. Only the CAVs' own joint action is made safe: HDVs are predicted at constant speed, in their
lane (or, rule 2c, the next one).

*What it cannot see.* A CAV whose front has just left a junction has its back still on the junction's
lane, so a change then leaves its back in the old lane, unseen there (the state puts the CAV in its new
row): give ``can_change`` no change for a CAV whose front is less than its length into its lane.
"""

from __future__ import annotations

import numpy as np

from gitsr.envs.actions import LANE_CHANGE, LAT_KEEP, LON_DECELERATE, N_ACTIONS, N_LON, compose, split
from gitsr.envs.config import HDV_CUT_IN
from gitsr.envs.masking import MIN_GAP, action_mask
from gitsr.envs.observation import VehicleState

__all__ = ["shield", "fallback_order", "priority_order", "pair_safe"]


def fallback_order(action: int) -> list[int]:
    """Rule 3: ``action`` first, then the actions tried in its place, *keep lane and decelerate* last."""
    lat, lon = split(action)
    order = [compose(lat, slower) for slower in range(lon, N_LON)]
    if lat != LAT_KEEP:
        order += [compose(LAT_KEEP, slower) for slower in range(lon, N_LON)]
    return order


def priority_order(state: VehicleState, n_cavs: int) -> np.ndarray:
    """Rule 1: the slots of the present CAVs, the one furthest ahead first, ties by the lower slot."""
    present = np.flatnonzero(state.present[:n_cavs])
    return present[np.lexsort((present, -state.x[present]))]


def pair_safe(x_a: float, v_a: float, len_a: float, x_b: float, v_b: float, len_b: float, step_length: float,
              decel: float) -> bool:
    """Rule 2's pair test: two vehicles in one lane after the step (front bumpers ``x``, speeds ``v``,
    lengths ``len``) are safe when the one behind could react within a step and brake at ``decel``."""
    if x_a < x_b:
        x_a, v_a, len_a, x_b, v_b, len_b = x_b, v_b, len_b, x_a, v_a, len_a
    gap = x_a - len_a - x_b
    return gap >= 0.0 and gap >= MIN_GAP + v_b * step_length + max(v_b * v_b - v_a * v_a, 0.0) / (2.0 * decel)


def shield(state: VehicleState, n_cavs: int, actions, can_change: np.ndarray, step_length: float, accel: float,
           decel: float, v_max: float, *, mask: np.ndarray | None = None,
           hdv_cut_in: str = "all", follower_gap: str = "brake") -> tuple[np.ndarray, np.ndarray]:
    """The joint action to execute: ``actions`` with every unsafe action replaced (see the module docstring).

    Args:
        state: the vehicles' state (CAVs in slots ``0 .. n_cavs - 1``).
        n_cavs: CAV slots.
        actions: ``(n_cavs,)`` the chosen action ``3 * lat + lon`` of every CAV.
        can_change: ``(n_cavs, 3)`` bool, as :func:`~gitsr.envs.masking.action_mask` takes: whether the
            lateral part (left, keep, right) leads to a lane the env would change to.
        step_length: ``dt`` in s. accel, decel: the CAVs' speed change per second of the accelerate and
            decelerate actions (m/s²). v_max: the speed limit (m/s).
        mask: the ``(n_cavs, 9)`` per-CAV mask of this very state and ``can_change``, where the caller has
            it already (an env with ``action_mask=True`` computed it for the observation); computed here
            otherwise.
        hdv_cut_in: rule 2c's HDVs two lanes over: ``"all"`` (default), ``"ahead"`` (those whose front is
            ahead of the CAV's after the step), ``"ahead_left"`` (those, for a CAV's change to the right only)
            or ``"none"``.
        follower_gap: rule 2a's mask, where it is computed here: its follower rule (``"brake"``, default, or
            ``"idm"``; :func:`~gitsr.envs.masking.action_mask`). A ``mask`` given is used as it is.

    Returns:
        ``(executed, replaced)``: ``(n_cavs,)`` int64, the actions to execute, and ``(n_cavs,)`` bool,
        where ``executed`` differs from ``actions`` (never for an absent CAV).
    """
    if hdv_cut_in not in HDV_CUT_IN:
        raise ValueError(f"hdv_cut_in must be one of {list(HDV_CUT_IN)}, got {hdv_cut_in!r}")
    chosen = np.asarray(actions)
    if chosen.shape != (n_cavs,):
        raise ValueError(f"actions must have shape ({n_cavs},), one per CAV; got {chosen.shape}")
    executed = chosen.astype(np.int64)  # a copy
    if executed.size and (executed.min() < 0 or executed.max() >= N_ACTIONS):
        raise ValueError(f"actions must be in 0..{N_ACTIONS - 1}, got {chosen.tolist()}")
    order = priority_order(state, n_cavs)
    if order.size == 0:
        return executed, np.zeros(n_cavs, bool)
    if mask is None:
        mask = action_mask(state, n_cavs, can_change, step_length, accel, decel, v_max, follower_gap)
    dt = step_length
    dv = (accel * dt, 0.0, -decel * dt)
    keep_decel = compose(LAT_KEEP, LON_DECELERATE)
    hdv = state.present.copy()
    hdv[:n_cavs] = False
    xs, vs, lanes, lengths = state.x.tolist(), state.v.tolist(), state.lane, state.length.tolist()
    # the predicted state after the step of each decided CAV: (lane before, lane after, x', v', length)
    decided: list[tuple[int, int, float, float, float]] = []
    for i in order.tolist():
        x, v, lane, length = float(state.x[i]), float(state.v[i]), int(state.lane[i]), float(state.length[i])
        pick = keep_decel
        for a in fallback_order(int(executed[i])):  # rule 3
            if not mask[i, a]:  # rule 2a
                continue
            lat, lon = split(a)
            to = lane + LANE_CHANGE[lat]
            v_new = min(max(v + dv[lon], 0.0), v_max)
            x_new = x + v_new * dt
            if not all(pair_safe(x_new, v_new, length, xj, vj, lj, dt, decel)  # rule 2b
                       for fj, tj, xj, vj, lj in decided
                       if tj == to or (to != lane and fj == to and tj == lane)):
                continue
            cut_in = hdv_cut_in != "none" and to != lane and not (hdv_cut_in == "ahead_left" and to > lane)
            if cut_in and not all(  # rule 2c
                    pair_safe(x_new, v_new, length, xs[k] + vs[k] * dt, vs[k], lengths[k], dt, decel)
                    for k in np.flatnonzero(hdv & (lanes == 2 * to - lane)).tolist()
                    if hdv_cut_in == "all" or xs[k] + vs[k] * dt >= x_new):
                continue
            pick = a
            break
        lat, lon = split(pick)
        v_new = min(max(v + dv[lon], 0.0), v_max)
        decided.append((lane, lane + LANE_CHANGE[lat], x + v_new * dt, v_new, length))
        executed[i] = pick
    return executed, executed != chosen
