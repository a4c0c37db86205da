"""How the env step, the act and the update grow with the scene, from 4 CAVs / 10 HDVs / 400 m
to 32 CAVs / 80 HDVs / 3.2 km (env arguments only: the exits stay at the same fractions of the
road).

For each size, in a fresh process each (libsumo: one simulation per process; torch threads 1,
as ``gitsr fit`` sets them): env steps per second under random actions (resets included),
one greedy batch-1 act and one batch-32 update of the GITSR network (``recipes/gitsr.yaml``'s
layers, its input widths taken from the env). Prints JSON and a Markdown table, and plots the
per-step costs to ``--plot``.

    python benchmarks/scale.py [--plot docs/scale.png]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

from gitsr.testing import time_updates

SIZES = [(4, 10, 400.0), (8, 20, 800.0), (16, 40, 1600.0), (32, 80, 3200.0)]


def one(n_cavs: int, n_hdvs: int, length: float, seconds: float = 4.0) -> dict:
    import gymnasium as gym
    import numpy as np
    import torch

    import gitsr
    from gitsr.encoders import GraphEncoder, SceneTransformer
    from gitsr.models import GraphBranch, GridBranch, QNetwork
    from gitsr.rl import MADQN, ReplayBuffer

    torch.set_num_threads(1)
    torch.manual_seed(0)
    exits = (length * 250 / 400, length * 370 / 400)
    env = gym.make(gitsr.ENV_ID, n_cavs=n_cavs, n_hdvs=n_hdvs, road_length=length, exits=exits,
                   max_episode_steps=int(200 * length / 400))
    space = env.observation_space
    grid_in = space["agent_grid"].shape[1] * space["agent_grid"].shape[2]
    net = QNetwork([GridBranch(SceneTransformer(grid_in)), GraphBranch(GraphEncoder(space["features"].shape[1]))],
                   head_hidden=[256])
    module = MADQN(net, optimizer=lambda p: torch.optim.Adam(p, lr=1e-4, fused=True))
    buf = ReplayBuffer(2000, space, module.obs_keys, n_agents=n_cavs, seed=0)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    steps, observations, start = 0, [], time.perf_counter()
    while time.perf_counter() - start < seconds or len(buf) < 200:
        action = rng.integers(0, 9, n_cavs)
        nxt, r, term, trunc, _ = env.step(action)
        buf.add(obs, action, r, nxt, term)
        if len(observations) < 300:
            observations.append(obs)
        obs = env.reset()[0] if term or trunc else nxt
        steps += 1
    env_rate = steps / (time.perf_counter() - start)
    env.close()
    act = []
    for o in observations[:200]:
        t0 = time.perf_counter()
        module.act(o, 0.0, rng)
        act.append(time.perf_counter() - t0)
    update = time_updates(module, [buf.sample(32) for _ in range(60)])
    return {"n_cavs": n_cavs, "n_hdvs": n_hdvs, "road_m": length, "env_steps_per_s": env_rate,
            "env_step_ms": 1e3 / env_rate, "act_ms": 1e3 * statistics.median(act[10:]),
            "update_ms": 1e3 * update}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--plot", default=None, help="write a PNG of the per-step costs here")
    args = parser.parse_args()
    rows = []
    for size in SIZES:
        proc = subprocess.run([sys.executable, __file__, "--_one", *map(str, size)], capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(proc.stderr[-3000:])
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(json.dumps(rows, indent=2))
    print("\n| CAVs / HDVs / road | env steps/s | env step | act (batch 1) | update (batch 32) |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['n_cavs']} / {r['n_hdvs']} / {r['road_m'] / 1000:g} km | {r['env_steps_per_s']:,.0f} | "
              f"{r['env_step_ms']:.2f} ms | {r['act_ms']:.2f} ms | {r['update_ms']:.1f} ms |")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        x = [r["n_cavs"] + r["n_hdvs"] for r in rows]
        fig, ax = plt.subplots(figsize=(6, 4))
        for key, label in (("env_step_ms", "env step"), ("act_ms", "act (batch 1)"), ("update_ms", "update (batch 32)")):
            ax.plot(x, [r[key] for r in rows], marker="o", label=label)
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xticks(x, [f"{r['n_cavs']}/{r['n_hdvs']}\n{r['road_m'] / 1000:g} km" for r in rows])
        ax.set_xlabel("CAVs / HDVs / road length")
        ax.set_ylabel("ms per call (1 torch thread)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--_one":
        print(json.dumps(one(int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]))))
    else:
        main()
