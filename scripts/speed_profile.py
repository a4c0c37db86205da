"""Where a learned policy's CAVs lose (or gain) speed against SUMO's driver: the CAVs' mean speed per stretch of
road and lane row, by CAV type, for a checkpoint's greedy policy and for SUMO's driver on the same episodes.

    python scripts/speed_profile.py runs/experiments/driver4_offramp/trials/madqn-seed1/checkpoints/last.ckpt \\
        --seed 5000 --episodes 100 --bin 100

Each step after the joint action, every CAV on the road adds its speed to the cell of its CAV type (the off-ramp
task: its exit; the merge task: main road or ramp), the stretch its front bumper is in (``--bin`` m from the
road's start) and its lane row (0 = rightmost: an observation row, not a SUMO lane index). A cell's speed is the
mean over the CAV-steps in it; the steps show where the CAVs spend their time. The policies run under the task's
own reward; ``--env-kwargs`` update the checkpoint's env, and SUMO's driver runs the task with those arguments,
less what only a learned policy reads (as an experiment's references do). One process, one policy after the other.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

Cell = tuple[int, int, int]  # (CAV type, stretch index, lane row)


def profile(policy: str | None, checkpoint: str | None, env_id: str | None, seed: int, episodes: int, bin_m: float,
            env_kwargs: dict[str, Any]) -> tuple[str, dict[Cell, list[float]]]:
    """The env's id, and cell -> [sum of speeds, CAV-steps] over ``episodes`` episodes of seeds ``seed, seed + 1,
    ...``."""
    import torch

    torch.set_num_threads(1)
    from gitsr.envs import make
    from gitsr.evaluation import _n_cavs, resolve_policy

    _, env_id, kwargs, make_policy = resolve_policy(policy, checkpoint, env_id, env_kwargs)
    env = make(env_id, **kwargs)
    task = env.unwrapped
    cells: dict[Cell, list[float]] = {}
    act = make_policy(_n_cavs(env), seed)
    try:
        for s in range(seed, seed + episodes):
            obs, _ = env.reset(seed=s)
            while True:
                obs, _, terminated, truncated, _ = env.step(act(obs))
                state, n = task._state, task.n_cavs
                for i in np.flatnonzero(state.present[:n]):
                    cell = (int(state.vtype[i]), int(state.x[i] // bin_m), int(state.lane[i]))
                    book = cells.setdefault(cell, [0.0, 0])
                    book[0] += float(state.v[i])
                    book[1] += 1
                if terminated or truncated:
                    break
    finally:
        env.close()
    return env_id, cells


def table(learned: dict[Cell, list[float]], sumo: dict[Cell, list[float]], bin_m: float) -> str:
    """A markdown table, one row per cell either policy visited, then each policy's mean over all its CAV-steps."""
    def cell(book: list[float] | None) -> str:
        return f"{book[0] / book[1]:.2f} | {int(book[1])}" if book and book[1] else "- | 0"

    lines = ["| CAV type | stretch (m) | lane row | learned: speed (m/s) | CAV-steps | SUMO's driver: speed (m/s) | "
             "CAV-steps |", "|---|---|---|---|---|---|---|"]
    for key in sorted(set(learned) | set(sumo)):
        kind, stretch, row = key
        lines.append(f"| {kind} | {stretch * bin_m:g}-{(stretch + 1) * bin_m:g} | {row} | {cell(learned.get(key))} | "
                     f"{cell(sumo.get(key))} |")

    def total(cells: dict[Cell, list[float]]) -> list[float]:
        return [sum(b[0] for b in cells.values()), sum(b[1] for b in cells.values())]

    lines.append(f"| all | all | all | {cell(total(learned))} | {cell(total(sumo))} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--seed", type=int, required=True, help="the first evaluation seed")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--bin", type=float, default=100.0, help="metres of road per stretch")
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="a JSON object updating the env")
    args = parser.parse_args(argv)
    if args.episodes < 1 or not np.isfinite(args.bin) or args.bin <= 0:
        raise SystemExit("--episodes must be at least 1 and --bin a positive number of metres")
    from gitsr.envs.config import reference_env_kwargs

    kwargs = {"w_success": 0.0, "w_route": 0.0, **args.env_kwargs}
    env_id, learned = profile(None, args.checkpoint, None, args.seed, args.episodes, args.bin, kwargs)
    # SUMO's driver on the task with the same traffic: the given arguments, less what only a learned policy reads
    _, sumo = profile("sumo", None, env_id, args.seed, args.episodes, args.bin, reference_env_kwargs(kwargs))
    print(f"{args.checkpoint} on {env_id}, seeds {args.seed}-{args.seed + args.episodes - 1}\n")
    print(table(learned, sumo, args.bin))
    return 0


if __name__ == "__main__":
    sys.exit(main())
