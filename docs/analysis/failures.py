"""Why a policy's CAVs fail on the off-ramp task, on held-out episodes (docs/results.md §4.2).

For every CAV of every episode: its exit, how it ended (CavStatus), and where it first drove in
lane 0; while off lane 0, how often the env's action mask forbade "change right, keep speed";
and the mean CAV speed inside the intention zone (lane 0, 0 to intention_length m before its own
exit) and elsewhere. Everything is read from the observation (``features``: x / road_length,
v / v_max, lane + 1) and ``info``, with the env's own action mask.

    python docs/analysis/failures.py --checkpoint runs/experiments/plus/trials/gitsr_plus-seed3/checkpoints/last.ckpt
    python docs/analysis/failures.py --policy sumo --episodes 20
"""

from __future__ import annotations

import argparse
import collections
import json

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint")
    who.add_argument("--policy", choices=["random", "sumo", "keep"])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=7000)
    args = parser.parse_args()

    import gymnasium as gym
    import torch

    from gitsr.envs import CavStatus
    from gitsr.envs.actions import LAT_RIGHT, LON_MAINTAIN, compose
    from gitsr.evaluation import resolve_policy

    torch.set_num_threads(1)
    resolved = resolve_policy(args.policy, args.checkpoint)
    env = gym.make(resolved.env_id, **{**resolved.env_kwargs, "action_mask": True}).unwrapped
    act = resolved.make_policy(env.n_cavs, args.seed)
    n, length, v_max = env.n_cavs, env.network.length, env.network.v_max
    exit_x = np.array([env.network.exits[e - 1] for e in env.cav_exits])
    ends: collections.Counter = collections.Counter()
    late: list[float] = []  # exit-1 CAVs that failed: where they first drove in lane 0
    masked = off_lane0 = 0
    zone_v: list[float] = []
    other_v: list[float] = []
    right = compose(LAT_RIGHT, LON_MAINTAIN)
    for seed in range(args.seed, args.seed + args.episodes):
        obs, info = env.reset(seed=seed)
        first_lane0 = np.full(n, np.nan)
        while True:
            f, present = obs["features"][:n], obs["agent_mask"].astype(bool)
            x, v, lane = f[:, 0] * length, f[:, 1] * v_max, np.rint(f[:, 2]).astype(int) - 1
            for i in np.flatnonzero(present):
                if lane[i] == 0 and np.isnan(first_lane0[i]):
                    first_lane0[i] = x[i]
                if lane[i] != 0:
                    off_lane0 += 1
                    masked += int(obs["action_mask"][i, right] == 0)
                in_zone = lane[i] == 0 and 0.0 <= exit_x[i] - x[i] <= env.config.intention_length
                (zone_v if in_zone else other_v).append(float(v[i]))
            obs, _, terminated, truncated, info = env.step(act(obs))
            if terminated or truncated:
                break
        for i in range(n):
            status = CavStatus(int(info["cav_status"][i]))
            ends[f"exit {env.cav_exits[i]}: {status.name}"] += 1
            if status == CavStatus.LEFT_END and env.cav_exits[i] == 1 and not np.isnan(first_lane0[i]):
                late.append(float(first_lane0[i]))
    env.close()
    print(json.dumps({
        "policy": resolved.name, "episodes": args.episodes, "seed": args.seed,
        "cav_ends": dict(sorted(ends.items())),
        "exit1_failed_after_lane0_first_x": sorted(round(x) for x in late),
        "right_change_masked_off_lane0": f"{masked} of {off_lane0} CAV steps",
        "mean_speed_in_intention_zone": round(float(np.mean(zone_v)), 2) if zone_v else None,
        "mean_speed_elsewhere": round(float(np.mean(other_v)), 2) if other_v else None,
        "cav_steps_zone_elsewhere": [len(zone_v), len(other_v)],
    }, indent=2))


if __name__ == "__main__":
    main()
