"""The training loop against the sum of its parts, idle and with one busy process beside it.

In one process, one after the other, for each recipe of ``--recipes`` (default the GITSR recipe,
``recipes/gitsr.yaml``; e.g. ``--recipes gitsr qmix mappo_quick`` for a row per learner):

(a) ``update``: one update alone (the learner's loss, backward, clipping, fused Adam) on batches
    already sampled (an on-policy learner's: minibatches of its recipe's size), no Lightning, no env;
(b) ``act``: one batch-1 forward alone (the learner's ``act`` at the loop's epsilon; an on-policy
    learner's ``sample_batch``, as its rollouts call it) on recorded observations;
(c) ``env_step``: one env step alone (random actions; resets counted per step);
(d) ``loop``: ``gitsr fit`` itself, in this process, for ``--episodes`` training episodes after
    a short warm-up, timed from the first update (a replay learner: the warm-up is over; an on-policy
    learner: from the first training episode's start, its first rollout included) to the end.

``(d) / (steps * c + acts * b + updates * a)`` is the loop's overhead ratio (1.0 = nothing but
its parts). The loop runs at a fixed epsilon (``--epsilon``) so that every step acts greedily,
as (b) does. Each row is measured idle and then with one busy process (a spinning Python) on
the machine; ``--threads`` lists the torch thread settings to compare (``0``: what ``gitsr fit``
chooses by default). The paper-scale projection is 3000 episodes of the measured mean length
plus the 20000 warm-up steps at the env's own rate (none for an on-policy learner).

    python benchmarks/training_loop.py [--episodes 30] [--threads 0 2] [--recipes gitsr qmix]
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from gitsr.testing import time_updates

RECIPES = Path(__file__).parents[1] / "recipes"


@contextlib.contextmanager
def busy_process(on: bool):
    """A process spinning on one core, as an editor, a second run or an evaluation would."""
    if not on:
        yield
        return
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)
        yield
    finally:
        proc.kill()
        proc.wait()


def recipe_file(recipe: str) -> Path:
    """A shipped recipe's file by name, or a path as given."""
    return Path(recipe) if Path(recipe).is_file() else RECIPES / f"{recipe}.yaml"


def on_policy(recipe: str) -> bool:
    import yaml

    data = yaml.safe_load(recipe_file(recipe).read_text()).get("data") or {}
    return data.get("class_path") == "gitsr.rl.RolloutDataModule"


def cli_args(tmp: str, episodes: int, epsilon: float, threads: int, recipe: str = "gitsr") -> list[str]:
    args = ["--config", str(recipe_file(recipe)), "--trainer.logger=false", f"--trainer.default_root_dir={tmp}",
            "--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false",
            f"--trainer.max_epochs={episodes}"]
    if not on_policy(recipe):  # an on-policy learner samples its own policy and has no warm-up: its recipe's data
        args += ["--data.warmup_steps=500", "--data.buffer_size=100000", f"--data.epsilon_start={epsilon}",
                 f"--data.epsilon_end={epsilon}"]
    return args + ([f"--torch_threads={threads}"] if threads else [])


def _minibatches(module, observations: list[dict], size: int, n: int, rng) -> list[dict]:
    """On-policy minibatches of ``size`` recorded observations, with the learner's own sampled actions,
    log-probabilities and values (advantages and returns drawn at random: their values cost nothing)."""
    out = []
    for _ in range(n):
        pick = rng.choice(len(observations), size, replace=False)
        obs = {k: np.stack([observations[i][k] for i in pick]) for k in module.obs_keys}
        action, log_prob, value = module.sample_batch(obs, rng)
        out.append({"obs": {k: torch.from_numpy(v) for k, v in obs.items()}, "action": torch.from_numpy(action),
                    "log_prob": torch.from_numpy(log_prob), "value": torch.from_numpy(value),
                    "advantage": torch.randn(value.shape), "return": torch.randn(value.shape)})
    return out


def parts(cli, epsilon: float, n: int = 400) -> dict:
    """(a), (b), (c): median seconds of one update, one act and one env step."""
    import gymnasium as gym

    import gitsr  # noqa: F401
    from gitsr.rl import ReplayBuffer

    module = copy.deepcopy(cli.model)
    env = gym.make(gitsr.ENV_ID)
    buf = ReplayBuffer(4000, env.observation_space, module.obs_keys, n_agents=4, seed=0)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    observations, step_times = [], []
    while len(buf) < 4000:
        action = rng.integers(0, 9, 4)
        t0 = time.perf_counter()
        nxt, r, term, trunc, _ = env.step(action)
        if term or trunc:
            nxt_obs = env.reset()[0]
        step_times.append(time.perf_counter() - t0)
        buf.add(obs, action, r, nxt, term)
        observations.append(obs)
        obs = nxt_obs if term or trunc else nxt
    env.close()
    env_step = sum(step_times) / len(step_times)  # mean: resets are part of the per-step cost

    act_times = []
    act_rng = np.random.default_rng(1)
    sampled = getattr(module, "on_policy", False)
    for o in observations[:n]:
        t0 = time.perf_counter()
        if sampled:  # what the rollout calls: a sampled action, its log-probability and the value
            module.sample_batch({k: v[None] for k, v in o.items()}, act_rng)
        else:
            module.act(o, epsilon, act_rng)
        act_times.append(time.perf_counter() - t0)

    if sampled:
        batches = _minibatches(module, observations, cli.datamodule.minibatch_size, n // 4, rng)
        update = time_updates(module, batches, skip=10)
    else:
        update = time_updates(module, [buf.sample(32) for _ in range(n)], skip=20)
    return {"update_ms": 1e3 * update, "act_ms": 1e3 * statistics.median(act_times[20:]),
            "env_step_ms": 1e3 * env_step}


def loop(cli) -> dict:
    """(d): the training episodes of ``gitsr fit``: wall time, env steps, acts and updates."""
    import lightning as L

    class Clock(L.Callback):
        def __init__(self):
            self.start = None
            self.end = None
            self.updates = 0

        def _begin(self, trainer) -> None:
            if self.start is None:
                self.start, self.steps0 = time.perf_counter(), trainer.datamodule.env_steps

        def on_train_epoch_start(self, trainer, pl_module):
            if getattr(pl_module, "on_policy", False):  # no warm-up: its first rollout is part of the loop
                self._begin(trainer)

        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            self._begin(trainer)  # a replay learner's warm-up is over when the first batch comes
            if not (isinstance(batch, dict) and batch.get("no_update")):  # the pause after a rollout: no update
                self.updates += 1

        def on_train_end(self, trainer, pl_module):
            self.end = time.perf_counter()

    clock = Clock()
    cli.trainer.callbacks.append(clock)
    cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    dm = cli.datamodule
    steps = dm.env_steps - clock.steps0
    return {"seconds": clock.end - clock.start, "env_steps": steps, "acts": steps, "updates": clock.updates,
            "episodes": dm.episodes, "mean_episode_steps": dm.env_steps / max(dm.episodes, 1)}


def measure(threads: int, loaded: bool, episodes: int, epsilon: float, recipe: str = "gitsr") -> dict:
    from gitsr.cli import lightning_cli

    with tempfile.TemporaryDirectory() as tmp, busy_process(loaded):
        cli = lightning_cli(cli_args(tmp, episodes, epsilon, threads, recipe), run=False)
        p = parts(cli, epsilon)
        d = loop(cli)
    sum_of_parts = (d["env_steps"] * p["env_step_ms"] + d["acts"] * p["act_ms"] + d["updates"] * p["update_ms"]) / 1e3
    rate = d["env_steps"] / d["seconds"]
    warmup_s = 0.0 if getattr(cli.model, "on_policy", False) else 20000 * p["env_step_ms"] / 1e3  # no warm-up
    return {"recipe": recipe, "learner": type(cli.model).__name__, "torch_threads": torch.get_num_threads(),
            "load": "one busy process" if loaded else "idle", **p,
            "loop": d, "loop_env_steps_per_s": rate, "sum_of_parts_s": sum_of_parts,
            "loop_over_parts": d["seconds"] / sum_of_parts,
            "paper_scale_minutes": (3000 * d["mean_episode_steps"] / rate + warmup_s) / 60}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--epsilon", type=float, default=0.02)
    parser.add_argument("--threads", type=int, nargs="+", default=[0, 2],
                        help="torch threads to compare; 0 = gitsr fit's default choice")
    parser.add_argument("--recipes", nargs="+", default=["gitsr"], help="a row per recipe (and so per learner)")
    args = parser.parse_args()
    rows = []
    settings = [(recipe, threads, loaded) for recipe in args.recipes for threads in args.threads
                for loaded in (False, True)]
    for recipe, threads, loaded in settings:
        # each setting in a fresh process: torch's thread pool cannot be resized once used
        proc = subprocess.run([sys.executable, __file__, "--_one", str(threads), str(int(loaded)),
                               str(args.episodes), str(args.epsilon), recipe], capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(proc.stderr[-3000:])
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(json.dumps(rows, indent=2))
    print("\n| recipe (learner) | torch threads | load | update (a) | act (b) | env step (c) | loop env steps/s "
          "| loop / (a+b+c) | paper scale |\n|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['recipe']} ({r['learner']}) | {r['torch_threads']} | {r['load']} | {r['update_ms']:.2f} ms | "
              f"{r['act_ms']:.2f} ms | "
              f"{r['env_step_ms']:.2f} ms | {r['loop_env_steps_per_s']:.0f} | {r['loop_over_parts']:.2f} | "
              f"{r['paper_scale_minutes']:.0f} min |")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--_one":
        threads, loaded, episodes, epsilon = int(sys.argv[2]), bool(int(sys.argv[3])), int(sys.argv[4]), float(sys.argv[5])
        print(json.dumps(measure(threads, loaded, episodes, epsilon, sys.argv[6])))
    else:
        main()
