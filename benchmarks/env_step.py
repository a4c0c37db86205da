"""Steps/s of HighwayOffRampEnv against a bare libsumo loop on the same scenario.

Both run in this one process, one after the other, on the same episodes (same
network, vehicle types, departures and SUMO seeds). The bare loop only steps
SUMO and reads the same per-vehicle state through the same subscriptions
(position, speed, lane); the env also applies the actions, re-routes the CAVs,
handles collisions and exits, and builds the whole observation and reward.
Resets are timed apart from steps.

With ``--action-mask`` the env also computes every CAV's allowed actions each step
(``action_mask=True``, :mod:`gitsr.envs.masking`), timed in the same rounds as the plain env.
With ``--shield`` the env is also timed with ``cav_safety="shield"`` (and the mask, which the shield
reads): per step, the shield's joint-action check on top of the mask (its episodes differ: it
replaces unsafe actions, so fewer CAVs collide and episodes run longer). With ``--traci`` the env is
also timed on the TraCI backend (``sumo_backend="traci"``: a SUMO process of its own over a loopback
socket, what a second env in one process gets), against the same bare libsumo loop.

    python benchmarks/env_step.py [--episodes 60] [--repeats 3] [--action-mask] [--shield] [--traci]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def run_env(seeds, policy_seed: int, action_mask: bool = False, backend: str = "libsumo", safety: str = "off"):
    from gitsr.envs import HighwayOffRampEnv

    env = HighwayOffRampEnv(action_mask=action_mask, sumo_backend=backend, cav_safety=safety)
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
    parser.add_argument("--action-mask", action="store_true", help="also time the env with action_mask=True")
    parser.add_argument("--shield", action="store_true", help="also time the env with cav_safety='shield' and the mask")
    parser.add_argument("--traci", action="store_true", help="also time the env on the TraCI backend")
    args = parser.parse_args()
    seeds = list(range(args.episodes))
    best: dict = {"env": None, "bare": None, **({"env_masked": None} if args.action_mask else {}),
                  **({"env_shielded": None} if args.shield else {}),
                  **({"env_traci": None} if args.traci else {})}
    for _ in range(args.repeats):
        runs = [("env", run_env(seeds, policy_seed=0))]
        if args.action_mask:
            runs.append(("env_masked", run_env(seeds, policy_seed=0, action_mask=True)))
        if args.shield:
            runs.append(("env_shielded", run_env(seeds, policy_seed=0, action_mask=True, safety="shield")))
        if args.traci:
            runs.append(("env_traci", run_env(seeds, policy_seed=0, backend="traci")))
        # libsumo is one simulation per process; the env closed it, the bare loop starts its own
        runs.append(("bare", run_bare(seeds, max_steps=200)))
        for name, (n, st, rt) in runs:
            rate = n / st
            if best[name] is None or rate > best[name]["steps_per_s"]:
                best[name] = {"steps": n, "steps_per_s": rate, "reset_ms": 1e3 * rt / len(seeds)}
    result = {
        "episodes": args.episodes,
        "env": best["env"],
        "bare_libsumo": best["bare"],
        "ratio_env_over_bare": best["env"]["steps_per_s"] / best["bare"]["steps_per_s"],
    }
    if args.action_mask:
        result["env_masked"] = best["env_masked"]
        result["ratio_masked_over_env"] = best["env_masked"]["steps_per_s"] / best["env"]["steps_per_s"]
    if args.shield:
        result["env_shielded"] = best["env_shielded"]
    if args.traci:
        result["env_traci"] = best["env_traci"]
        result["ratio_traci_env_over_bare"] = best["env_traci"]["steps_per_s"] / best["bare"]["steps_per_s"]
    result["us_per_step"] = {name: 1e6 / best[name]["steps_per_s"] for name in best}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
