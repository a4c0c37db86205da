"""Sampling cost of the prioritized (sum-tree) replay against the uniform one, at growing capacity.

Both buffers hold the GITSR recipe's keys of real env observations (one observation copied into
every slot: the cost is the indexing, not the content); per capacity, the median time of one
batch-32 ``sample`` and, for the prioritized one, of one ``update_priorities`` of 32 TD errors.

    python benchmarks/replay_sampling.py [--capacities 1000 100000 1000000]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np


def timed(fn, n: int = 300) -> float:
    for _ in range(20):
        fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--capacities", type=int, nargs="+", default=[1000, 100_000, 1_000_000])
    args = parser.parse_args()
    import gymnasium as gym

    import gitsr
    from gitsr.rl import ReplayBuffer
    from gitsr.rl.prioritized import PrioritizedReplayBuffer

    env = gym.make(gitsr.ENV_ID)
    obs, _ = env.reset(seed=0)
    space = env.observation_space
    env.close()
    keys = ("adjacency", "agent_grid", "agent_mask", "cav_mask", "features", "vehicle_mask")
    rows = []
    rng = np.random.default_rng(0)
    for capacity in args.capacities:
        uniform = ReplayBuffer(capacity, space, keys, n_agents=4, seed=0)
        prioritized = PrioritizedReplayBuffer(capacity, space, keys, n_agents=4, seed=0)
        for buf in (uniform, prioritized):
            for k in keys:  # full buffers without a million add() calls: the same observation everywhere
                buf.obs[k][:] = obs[k]
                buf.next_obs[k][:] = obs[k]
            buf.size = capacity
        prioritized.tree.update(np.arange(capacity), rng.random(capacity) + 0.1)
        idx = rng.integers(0, capacity, 32)
        errors = rng.random(32)
        rows.append({"capacity": capacity, "uniform_sample_ms": 1e3 * timed(lambda u=uniform: u.sample(32)),
                     "prioritized_sample_ms": 1e3 * timed(lambda p=prioritized: p.sample(32)),
                     "prioritized_update_ms": 1e3 * timed(lambda p=prioritized, i=idx, e=errors:
                                                          p.update_priorities(i, e))})
        rows[-1]["sample_ratio"] = rows[-1]["prioritized_sample_ms"] / rows[-1]["uniform_sample_ms"]
    print(json.dumps(rows, indent=2))
    print("\n| capacity | uniform sample | prioritized sample | ratio | priority update |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['capacity']:,} | {r['uniform_sample_ms']:.3f} ms | {r['prioritized_sample_ms']:.3f} ms | "
              f"{r['sample_ratio']:.2f} | {r['prioritized_update_ms']:.3f} ms |")


if __name__ == "__main__":
    main()
