"""Why CAVs miss their goal lane: per CAV, the steps it spent within ``--window`` m of where it must be in its goal
lane with lanes still to cross; its speed there against the speed of the vehicles beside it in the lane it must
change into, how often the action mask allowed a change toward its goal, and what its policy chose. Where the shield
refused a chosen change toward the goal, whether it would have kept it without its rule 2c (the HDVs two lanes over
predicted to cut in: ``shield_hdv_cut_in="none"``), asked of the shield on the same state before the step.

    python scripts/failure_trace.py runs/experiments/driver3_merge/trials/driver-seed2/checkpoints/last.ckpt \\
        --seed 5000 --episodes 100

CAVs that succeeded and CAVs that failed are tabulated apart (a CAV counts where it had a lane to cross inside the
window at least once). One process, the checkpoint's env under the task's own reward (``--env-kwargs`` update it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from gitsr.evaluation import add_speed_margin_argument, speed_margin_from_flag


def trace(checkpoint: str, seed: int, episodes: int, window: float, beside: float,
          env_kwargs: dict[str, Any], speed_margin: float = 0.0) -> dict[str, list[dict[str, float]]]:
    """outcome ("succeeded" / "failed") -> one record per CAV that had lanes to cross inside the window
    (``speed_margin``: the checkpoint's greedy policy with that margin, :class:`gitsr.evaluation.GreedyPolicy`)."""
    import torch

    torch.set_num_threads(1)
    from gitsr.envs import make
    from gitsr.envs.actions import LANE_CHANGE, LAT_KEEP, LAT_LEFT, LAT_RIGHT, LON_ACCELERATE, LON_DECELERATE, N_LON
    from gitsr.envs.tracker import ABSENT, EXITED
    from gitsr.evaluation import _n_cavs, resolve_policy

    from gitsr.envs.config import task_reward

    _, env_id, kwargs, make_policy = resolve_policy(None, checkpoint, None, {**task_reward(), **env_kwargs},
                                                    speed_margin)
    env = make(env_id, **kwargs)
    task = env.unwrapped
    if not task.masks_actions:
        raise SystemExit(f"{checkpoint}: its env has no action mask to read")
    out: dict[str, list[dict[str, float]]] = {"succeeded": [], "failed": []}
    policy = make_policy(_n_cavs(env), seed)
    try:
        for s in range(seed, seed + episodes):
            obs, _ = env.reset(seed=s)
            n = task.n_cavs
            books = [dict(steps=0, speed=0.0, beside=0.0, beside_steps=0, allowed=0, accelerate=0, decelerate=0,
                          chose=0, refused=0, refused_2c=0) for _ in range(n)]
            while True:
                action = np.asarray(policy(obs))
                state = task._state
                lanes, dist = (np.asarray(a, np.float64) for a in task._route_need())
                rows = state.lane[:n].astype(np.int64)
                toward_all = task.route_toward()
                # dist > 0: before the point of no return (past it the off-ramp task counts no distance left)
                inside = np.flatnonzero(state.present[:n] & (lanes > 0) & (dist > 0) & (dist < window))
                chose_toward = {}
                for i in inside:
                    toward = [lat for lat in (LAT_LEFT, LAT_RIGHT) if toward_all[i, lat]]
                    b = books[i]
                    b["steps"] += 1
                    b["speed"] += float(state.v[i])
                    if any(obs["action_mask"][i, lat * N_LON:(lat + 1) * N_LON].any() for lat in toward):
                        b["allowed"] += 1
                    chose_toward[i] = int(action[i]) // N_LON in toward
                    b["chose"] += chose_toward[i]
                    lon = int(action[i]) % N_LON
                    b["accelerate"] += lon == LON_ACCELERATE and int(action[i]) // N_LON == LAT_KEEP
                    b["decelerate"] += lon == LON_DECELERATE and int(action[i]) // N_LON == LAT_KEEP
                    for lat in toward:
                        near = (state.present & (state.lane == rows[i] + LANE_CHANGE[lat])
                                & (np.abs(state.x - state.x[i]) < beside))
                        near[i] = False
                        if near.any():
                            b["beside"] += float(state.v[near].mean())
                            b["beside_steps"] += 1
                shielded = task.config.cav_safety == "shield" and any(chose_toward.values())
                without_2c = task._shield(action.tolist(), hdv_cut_in="none")[0] if shielded else None
                obs, _, terminated, truncated, info = env.step(action)
                if "executed_action" in info:  # the shield: a change toward the goal replaced by keeping the lane
                    for i, chose in chose_toward.items():
                        refused = chose and int(info["executed_action"][i]) // N_LON == LAT_KEEP
                        books[i]["refused"] += refused
                        books[i]["refused_2c"] += bool(refused and without_2c is not None
                                                       and int(without_2c[i]) // N_LON == int(action[i]) // N_LON)
                if terminated or truncated:
                    break
            for i, status in enumerate(info["cav_status"]):
                b = books[i]
                if status == ABSENT or b["steps"] == 0:
                    continue
                out["succeeded" if status == EXITED else "failed"].append(
                    {"steps": b["steps"], "speed": b["speed"] / b["steps"],
                     "beside": b["beside"] / b["beside_steps"] if b["beside_steps"] else float("nan"),
                     "allowed": b["allowed"] / b["steps"], "chose": b["chose"] / b["steps"],
                     "refused": b["refused"] / b["steps"], "refused_2c": b["refused_2c"] / b["steps"],
                     "refused_steps": b["refused"], "refused_2c_steps": b["refused_2c"],
                     "accelerate": b["accelerate"] / b["steps"],
                     "decelerate": b["decelerate"] / b["steps"]})
    finally:
        env.close()
    return out


def _mean(values: list[float]) -> float:
    """The mean of the numbers (a CAV with no vehicle beside it has none for that column); NaN for none."""
    kept = [v for v in values if np.isfinite(v)]
    return float(np.mean(kept)) if kept else float("nan")


def table(results: dict[str, list[dict[str, float]]], window: float) -> str:
    lines = [f"| CAVs with a lane to cross within {window:g} m | CAVs | steps there | their speed (m/s) | speed "
             "beside them in the lane to change into (m/s) | steps a change toward the goal was allowed | steps "
             "choosing such a change | steps it was refused by the shield | of those, kept without rule 2c | steps "
             "keeping the lane accelerating | steps keeping the lane braking |", "|---" * 11 + "|"]
    for outcome, rows in results.items():
        if not rows:
            lines.append(f"| {outcome} | 0 |" + " - |" * 9)
            continue

        means = {k: _mean([r[k] for r in rows]) for k in rows[0]}
        lines.append(f"| {outcome} | {len(rows)} | {means['steps']:.1f} | {means['speed']:.1f} | "
                     f"{means['beside']:.1f} | {means['allowed']:.2f} | {means['chose']:.2f} | {means['refused']:.2f} | "
                     f"{means['refused_2c']:.2f} | "
                     f"{means['accelerate']:.2f} | "
                     f"{means['decelerate']:.2f} |")
    counts = [f"{outcome} {sum(r.get('refused_steps', 0) for r in rows)} ({sum(r.get('refused_2c_steps', 0) for r in rows)})"
              for outcome, rows in results.items()]
    lines += ["", "Steps on which the shield refused a chosen change toward the goal (of them, kept when the shield is "
                  "asked again with rule 2c off for every CAV): " + ", ".join(counts) + "."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", nargs="+")
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--window", type=float, default=100.0, help="metres before the point of no return")
    parser.add_argument("--beside", type=float, default=40.0, help="metres either side counted as beside")
    parser.add_argument("--env-kwargs", type=json.loads, default={})
    add_speed_margin_argument(parser, "the greedy policy")
    args = parser.parse_args(argv)
    speed_margin_from_flag(args.speed_margin)
    missing = [c for c in args.checkpoint if not Path(c).is_file()]
    if missing:  # before any SUMO run: one line, not resolve_policy's traceback
        raise SystemExit(f"no such checkpoint: {', '.join(missing)}")
    results: dict[str, list[dict[str, float]]] = {"succeeded": [], "failed": []}
    for ckpt in args.checkpoint:
        for outcome, rows in trace(ckpt, args.seed, args.episodes, args.window, args.beside, args.env_kwargs,
                                     args.speed_margin).items():
            results[outcome] += rows
    margin = f", speed margin {args.speed_margin:g}" if args.speed_margin else ""
    print(f"Seeds {args.seed}-{args.seed + args.episodes - 1}, {len(args.checkpoint)} checkpoint(s){margin}\n")
    print(table(results, args.window))
    return 0


if __name__ == "__main__":
    sys.exit(main())
