"""Which of SUMO's own lane changes the action mask would have allowed: the gaps SUMO's driver accepts against the
mask's rules (gitsr/envs/masking.py), on the same episodes a learned policy is evaluated on.

    python scripts/gap_acceptance.py --env-id gitsr/HighwayOffRamp-v0 --seed 5000 --episodes 100

SUMO's driver runs the CAVs (``cav_control="sumo"``) with the action mask computed in every observation, as the
driver recipe's env computes it (``--env-kwargs`` update the env; the default is the driver's mask: the route mask
on). After each step, a CAV whose SUMO lane index changed on the same edge (``vehicle.getLaneIndex``, not the
observation row) made a lane change; it is judged by the mask of the observation before that step: *allowed* if any
action with that lateral part was allowed. Each change also gets the gap to its nearest follower in the target row
before the step and the gap the mask's follower rule (the env's ``follower_gap``) asks of that follower at the CAV's
speed kept, and the same for the nearest leader. Printed: a markdown table per CAV type, and the followers' figures
of the refused changes. With ``--hdvs``, also the HDVs' lane changes in the same episodes, by direction (the same
test: the SUMO lane index after the step, on the same edge), which is what the shield's rule 2c predicts. One
process.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np


def _nearest(present: np.ndarray, x: np.ndarray, lane: np.ndarray, i: int, row: int) -> tuple[int | None, int | None]:
    """The slots of the nearest follower and leader of vehicle ``i`` in observation row ``row``."""
    follower = leader = None
    for j in np.flatnonzero(present & (lane == row)):
        if j == i:
            continue
        if x[j] >= x[i]:
            if leader is None or x[j] < x[leader]:
                leader = int(j)
        elif follower is None or x[j] > x[follower]:
            follower = int(j)
    return follower, leader


def _where(sumo: Any, vid: str) -> tuple[str, int]:
    """A vehicle's SUMO edge and lane index."""
    return sumo.vehicle.getRoadID(vid), sumo.vehicle.getLaneIndex(vid)


def _changed(sumo: Any, live: set[str], vid: str, before: tuple[str, int]) -> int:
    """``+1`` (left) or ``-1`` (right) where ``vid`` changed lanes since ``before`` (its :func:`_where` then) on the
    same edge, else ``0`` (no change, gone, or on another edge, where lane indices do not compare)."""
    if vid not in live:
        return 0
    road, index = _where(sumo, vid)
    return 0 if road != before[0] or index == before[1] else (1 if index > before[1] else -1)


def changes(env_id: str, seed: int, episodes: int, env_kwargs: dict[str, Any],
            hdv_counts: dict[str, int] | None = None) -> list[dict[str, Any]]:
    """One record per lane change SUMO's driver made for a CAV over ``episodes`` episodes from ``seed``; the HDVs'
    lane changes counted by direction into ``hdv_counts`` (``"left"``, ``"right"``, and ``"hdv_steps"``: the
    HDV-steps watched) when it is given."""
    from gitsr.envs import make
    from gitsr.envs.actions import LAT_LEFT, LAT_RIGHT, N_LON, compose
    from gitsr.envs.masking import MIN_GAP, follower_need

    kwargs = {"action_mask": True, "route_mask": True, **env_kwargs, "cav_control": "sumo"}
    env = make(env_id, **kwargs)
    task = env.unwrapped
    n, dt, decel = task.n_cavs, task.step_length, task.config.decel
    action = np.full(n, compose(1, 1), np.int64)  # ignored under cav_control="sumo"
    out: list[dict[str, Any]] = []
    try:
        for s in range(seed, seed + episodes):
            obs, _ = env.reset(seed=s)
            while True:
                sumo, state = task.sumo, task._state
                mask = obs["action_mask"].copy()
                before = {}
                for i in np.flatnonzero(state.present[:n]):
                    vid = task._ids[i]
                    before[i] = (_where(sumo, vid), int(state.lane[i]), float(state.x[i]), float(state.v[i]),
                                 float(state.length[i]))
                hdvs = {}
                if hdv_counts is not None:
                    for k in np.flatnonzero(state.present[n:]) + n:
                        hdvs[task._ids[k]] = _where(sumo, task._ids[k])
                present, xs, vs, lanes, lengths = (state.present.copy(), state.x.copy(), state.v.copy(),
                                                   state.lane.copy(), state.length.copy())
                obs, _, terminated, truncated, _ = env.step(action)
                live = set(sumo.vehicle.getIDList())
                if hdv_counts is not None:
                    hdv_counts["hdv_steps"] = hdv_counts.get("hdv_steps", 0) + len(hdvs)
                    for vid, where in hdvs.items():
                        side = _changed(sumo, live, vid, where)
                        if side:
                            key = "left" if side > 0 else "right"
                            hdv_counts[key] = hdv_counts.get(key, 0) + 1
                for i, (where, row, x, v, length) in before.items():
                    side = _changed(sumo, live, task._ids[i], where)
                    if not side:
                        continue
                    lat = LAT_LEFT if side > 0 else LAT_RIGHT
                    allowed = bool(mask[i, [compose(lat, lon) for lon in range(N_LON)]].any())
                    target = row + (1 if lat == LAT_LEFT else -1)
                    f, ld = _nearest(present, xs, lanes, i, target)
                    rec: dict[str, Any] = {"seed": s, "cav": int(i), "type": int(task._cav_vtype[i]), "x": x, "v": v,
                                           "allowed": allowed}
                    if f is not None:  # the env's follower rule at the CAV's speed kept (lon = maintain)
                        vf = float(vs[f])
                        rec["follower_gap"] = (x - length + v * dt) - (float(xs[f]) + vf * dt)
                        rec["follower_need"] = follower_need(vf, v, task.config.follower_gap)
                        rec["follower_v"] = vf
                    if ld is not None:
                        vl = float(vs[ld])
                        rec["leader_gap"] = (float(xs[ld]) - float(lengths[ld]) + vl * dt) - (x + v * dt)
                        rec["leader_need"] = MIN_GAP + v * dt + max(v ** 2 - vl ** 2, 0.0) / (2 * decel)
                    out.append(rec)
                if terminated or truncated:
                    break
    finally:
        env.close()
    return out


def table(records: list[dict[str, Any]]) -> str:
    lines = ["| CAV type | SUMO's changes | allowed by the mask | refused: follower too close | refused: leader too "
             "close | refused: other (route mask, junction) |", "|---|---|---|---|---|---|"]
    for vtype in sorted({r["type"] for r in records}) + [None]:
        rs = [r for r in records if vtype is None or r["type"] == vtype]
        refused = [r for r in rs if not r["allowed"]]
        by_f = [r for r in refused if r.get("follower_gap", np.inf) < r.get("follower_need", -np.inf)]
        by_l = [r for r in refused if r not in by_f and r.get("leader_gap", np.inf) < r.get("leader_need", -np.inf)]
        other = len(refused) - len(by_f) - len(by_l)
        lines.append(f"| {'all' if vtype is None else vtype} | {len(rs)} | {len(rs) - len(refused)} | {len(by_f)} | "
                     f"{len(by_l)} | {other} |")
    by_f = [r for r in records if not r["allowed"] and r.get("follower_gap", np.inf) < r.get("follower_need", -np.inf)]
    if by_f:
        gap = np.array([r["follower_gap"] for r in by_f])
        need = np.array([r["follower_need"] for r in by_f])
        vf = np.array([r["follower_v"] for r in by_f])
        v = np.array([r["v"] for r in by_f])
        lines += ["", f"The {len(by_f)} changes refused for the follower (medians): gap {np.median(gap):.1f} m against "
                      f"the rule's {np.median(need):.1f} m; follower {np.median(vf):.1f} m/s, CAV {np.median(v):.1f} m/s; "
                      f"gap / need {np.median(gap / need):.2f} (quartiles {np.quantile(gap / need, 0.25):.2f}-"
                      f"{np.quantile(gap / need, 0.75):.2f})."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", default="gitsr/HighwayOffRamp-v0")
    parser.add_argument("--seed", type=int, default=5000)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON: env arguments over the driver's mask")
    parser.add_argument("--json", help="write every change's record here")
    parser.add_argument("--hdvs", action="store_true", help="also count the HDVs' lane changes by direction")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    import torch

    torch.set_num_threads(1)
    hdv_counts: dict[str, int] | None = {} if args.hdvs else None
    records = changes(args.env_id, args.seed, args.episodes, args.env_kwargs, hdv_counts)
    print(f"{args.env_id}, SUMO's driver, seeds {args.seed}-{args.seed + args.episodes - 1}\n")
    print(table(records))
    if hdv_counts is not None:
        print(f"\nThe HDVs, in {hdv_counts.get('hdv_steps', 0)} HDV-steps: {hdv_counts.get('left', 0)} lane changes to the "
              f"left, {hdv_counts.get('right', 0)} to the right.")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(records, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
