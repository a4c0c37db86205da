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

``--slow V``: also why the learned policy's CAVs go slowly short of their goal lane. Over its CAV-steps under ``V`` m/s
with a lane still to cross to the goal lane (the route shaping's ``_route_need``), how often the observation's action
mask allowed a change toward it (``route_toward``), how often the policy chose one, and how often one ran (after the
shield). Few allowed: the mask (its gap rules) holds the CAVs back; allowed and not chosen: the policy waits. And how
they got slow: of their steps at ``V`` m/s or more with a lane still to cross, on how many the CAV kept its lane and
braked (as executed), and on how many of those the mask allowed no keep-lane action but braking (a leader too
close: the braking was forced, not chosen).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from gitsr.evaluation import add_speed_margin_argument, speed_margin_from_flag

Cell = tuple[int, int, int]  # (CAV type, stretch index, lane row)


def profile(policy: str | None, checkpoint: str | None, env_id: str | None, seed: int, episodes: int, bin_m: float,
            env_kwargs: dict[str, Any], slow: float = 0.0,
            speed_margin: float = 0.0) -> tuple[str, dict[Cell, list[float]], dict[str, int]]:
    """The env's id, cell -> [sum of speeds, CAV-steps] over ``episodes`` episodes of seeds ``seed, seed + 1,
    ...``, and the slow CAV-steps' counts (``--slow``; zeros where ``slow`` is 0 or the env has no action mask):
    ``steps``, ``allowed`` (a change toward the goal lane allowed by the mask), ``chosen``, ``executed``.
    ``speed_margin``: a checkpoint's greedy policy with that margin (:class:`gitsr.evaluation.GreedyPolicy`)."""
    import torch

    torch.set_num_threads(1)
    from gitsr.envs import make
    from gitsr.evaluation import _n_cavs, resolve_policy

    _, env_id, kwargs, make_policy = resolve_policy(policy, checkpoint, env_id, env_kwargs, speed_margin)
    env = make(env_id, **kwargs)
    task = env.unwrapped
    from gitsr.envs.actions import LAT_KEEP, LON_ACCELERATE, LON_DECELERATE, LON_MAINTAIN, N_LAT, N_LON, compose, split

    cells: dict[Cell, list[float]] = {}
    waits = {"steps": 0, "allowed": 0, "chosen": 0, "executed": 0, "fast_steps": 0, "braked": 0, "braked_forced": 0}
    act = make_policy(_n_cavs(env), seed)
    try:
        for s in range(seed, seed + episodes):
            obs, _ = env.reset(seed=s)
            while True:
                action = np.asarray(act(obs))
                slow_toward = None
                if slow > 0 and "action_mask" in obs:
                    state, n = task._state, task.n_cavs
                    lanes = np.asarray(task._route_need()[0], np.float64)
                    waiting = state.present[:n] & (state.v[:n] < slow) & (lanes > 0)
                    toward = task.route_toward()  # (n, lat)
                    by_lat = obs["action_mask"].reshape(n, N_LAT, N_LON) > 0  # action 3 * lat + lon
                    allowed = by_lat.any(axis=2)  # (n, lat)
                    fast = state.present[:n] & (state.v[:n] >= slow) & (lanes > 0)
                    # (n,) keeping the lane without braking is allowed
                    keep_up = by_lat[:, LAT_KEEP, [LON_ACCELERATE, LON_MAINTAIN]].any(axis=1)
                    slow_toward = (waiting, toward, fast, keep_up)
                    waits["fast_steps"] += int(fast.sum())
                    waits["steps"] += int(waiting.sum())
                    waits["allowed"] += int((waiting & (allowed & toward).any(axis=1)).sum())
                    chosen = np.array([split(int(a))[0] for a in action])
                    waits["chosen"] += int((waiting & toward[np.arange(n), chosen] & (chosen != LAT_KEEP)).sum())
                obs, _, terminated, truncated, info = env.step(action)
                if slow_toward is not None:
                    waiting, toward, fast, keep_up = slow_toward
                    executed = np.asarray(info.get("executed_action", action))
                    ran = np.array([split(int(a))[0] for a in executed])
                    waits["executed"] += int((waiting & toward[np.arange(task.n_cavs), ran] & (ran != LAT_KEEP)).sum())
                    braked = fast & (executed == compose(LAT_KEEP, LON_DECELERATE))
                    waits["braked"] += int(braked.sum())
                    waits["braked_forced"] += int((braked & ~keep_up).sum())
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
    return env_id, cells, waits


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


def slow_line(waits: dict[str, int], slow: float) -> str:
    """The ``--slow`` counts in a sentence, with their shares of the slow steps."""
    steps = waits["steps"]

    def share(k: str) -> str:
        return f"{waits[k]} ({waits[k] / steps:.2f})" if steps else str(waits[k])

    braked, forced = waits["braked"], waits["braked_forced"]
    return (f"Learned CAV-steps under {slow:g} m/s with a lane still to cross to the goal lane: {steps}; a change toward "
            f"it allowed by the mask: {share('allowed')}; chosen by the policy: {share('chosen')}; executed: "
            f"{share('executed')}.\nIts CAV-steps at {slow:g} m/s or more with a lane still to cross: "
            f"{waits['fast_steps']}; "
            f"kept its lane and braked on {braked}; of those, the mask allowed no keep-lane action but braking on "
            f"{forced}{f' ({forced / braked:.2f})' if braked else ''}.")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--seed", type=int, required=True, help="the first evaluation seed")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--bin", type=float, default=100.0, help="metres of road per stretch")
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="a JSON object updating the env")
    parser.add_argument("--slow", type=float, default=0.0,
                        help="m/s: also count the learned CAVs' steps under it short of their goal lane (see above)")
    add_speed_margin_argument(parser, "the greedy policy")
    args = parser.parse_args(argv)
    speed_margin_from_flag(args.speed_margin)
    if args.episodes < 1 or not np.isfinite(args.bin) or args.bin <= 0:
        raise SystemExit("--episodes must be at least 1 and --bin a positive number of metres")
    if not np.isfinite(args.slow) or args.slow < 0:
        raise SystemExit(f"--slow must be a speed of at least 0 m/s, got {args.slow}")
    if not Path(args.checkpoint).is_file():  # before any SUMO run: one line, not resolve_policy's traceback
        raise SystemExit(f"no such checkpoint: {args.checkpoint}")
    from gitsr.envs.config import reference_env_kwargs, task_reward

    kwargs = {**task_reward(), **args.env_kwargs}
    env_id, learned, waits = profile(None, args.checkpoint, None, args.seed, args.episodes, args.bin, kwargs, args.slow,
                                     args.speed_margin)
    # SUMO's driver on the task with the same traffic: the given arguments, less what only a learned policy reads
    _, sumo, _ = profile("sumo", None, env_id, args.seed, args.episodes, args.bin, reference_env_kwargs(kwargs))
    margin = f", speed margin {args.speed_margin:g}" if args.speed_margin else ""
    print(f"{args.checkpoint}{margin} on {env_id}, seeds {args.seed}-{args.seed + args.episodes - 1}\n")
    print(table(learned, sumo, args.bin))
    if args.slow > 0:
        print("\n" + slow_line(waits, args.slow))
    return 0


if __name__ == "__main__":
    sys.exit(main())
