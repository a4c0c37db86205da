"""Steps/s of HighwayOffRampEnv against a bare libsumo loop on the same scenario.

Both run in this one process, one after the other, on the same episodes (same
network, vehicle types, departures and SUMO seeds). The bare loop only steps
SUMO and reads the same per-vehicle state through the same subscriptions
(position, speed, lane); the env also applies the actions, re-routes the CAVs,
handles collisions and exits, and builds the whole observation and reward.
Resets are timed apart from steps.

    python benchmarks/env_step.py [--steps 5000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def run_env(seeds, policy_seed: int):
    from gitsr.envs import HighwayOffRampEnv

    env = HighwayOffRampEnv()
    rng = np.random.default_rng(policy_seed)
    steps, step_time, reset_time = 0, 0.0, 0.0
    for seed in seeds:
        t0 = time.perf_counter()
        env.reset(seed=seed)
        reset_time += time.perf_counter() - t0
        done = False
        t0 = time.perf_counter()
        while not done:
            _, _, term, trunc, _ = env.step(rng.integers(0, 9, env.n_cavs))
            steps += 1
            done = term or trunc
        step_time += time.perf_counter() - t0
    env.close()
    return steps, step_time, reset_time


def run_bare(seeds, max_steps: int):
    """The same episodes with SUMO alone: step and read the same state, nothing else."""
    import libsumo
    from libsumo import constants as tc

    from gitsr.envs import HighwayOffRampEnv

    # the env only to draw and load the identical scenario (network, options, departures); the loop is ours
    env = HighwayOffRampEnv(cav_control="sumo")
    steps, step_time, reset_time = 0, 0.0, 0.0
    vars_ = (tc.VAR_POSITION, tc.VAR_SPEED, tc.VAR_LANE_ID)
    for seed in seeds:
        t0 = time.perf_counter()
        env.load_scenario(*env.draw_scenario(seed))
        reset_time += time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(max_steps):
            libsumo.simulationStep()
            for vid in libsumo.simulation.getDepartedIDList():
                libsumo.vehicle.subscribe(vid, vars_)
            state = [(r[tc.VAR_POSITION][0], r[tc.VAR_SPEED], r[tc.VAR_LANE_ID])
                     for r in libsumo.vehicle.getAllSubscriptionResults().values()]
            steps += 1
            if not state and libsumo.simulation.getMinExpectedNumber() == 0:
                break
        step_time += time.perf_counter() - t0
    env.close()  # closes the session's simulation
    return steps, step_time, reset_time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=3, help="alternating env/bare rounds; the best of each is kept")
    args = parser.parse_args()
    seeds = list(range(args.episodes))
    best = {"env": None, "bare": None}
    for _ in range(args.repeats):
        e = run_env(seeds, policy_seed=0)
        # libsumo is one simulation per process; the env closed it, the bare loop starts its own
        b = run_bare(seeds, max_steps=200)
        for name, (n, st, rt) in (("env", e), ("bare", b)):
            rate = n / st
            if best[name] is None or rate > best[name]["steps_per_s"]:
                best[name] = {"steps": n, "steps_per_s": rate, "reset_ms": 1e3 * rt / len(seeds)}
    result = {
        "episodes": args.episodes,
        "env": best["env"],
        "bare_libsumo": best["bare"],
        "ratio_env_over_bare": best["env"]["steps_per_s"] / best["bare"]["steps_per_s"],
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
