"""GITSR training speed: one update through Lightning vs a bare PyTorch loop, and end to end.

All in one process, one after the other, so the ratio is measured under the same load:

1. ``bare``: the GITSR network of ``recipes/gitsr.yaml`` (the same layer objects), with a
   hand-written TD loss, backward, gradient clipping and a fused Adam step, no Lightning.
2. ``lightning``: ``MADQN`` updates run by a ``Trainer`` (same recipe, clipping, optimizer)
   over the same replayed batches, no env stepping.
3. ``end_to_end``: ``gitsr fit`` of the recipe for a few episodes after a short warm-up:
   env steps per second as logged per episode, with one update per env step and with the
   recipe's own ``train_every``; the paper-scale projection uses the recipe's.

Batches come from a replay buffer filled with real env transitions (random actions).

    python benchmarks/train_step.py [--updates 300] [--episodes 20]
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

RECIPE = Path(__file__).parents[1] / "recipes" / "gitsr.yaml"


def build(tmp: str):
    from gitsr.cli import lightning_cli

    return lightning_cli(["--config", str(RECIPE), "--trainer.logger=false", f"--trainer.default_root_dir={tmp}",
                          "--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false"], run=False)


def replay_batches(module, n: int, batch_size: int = 32) -> list[dict]:
    import gymnasium as gym

    import gitsr  # noqa: F401
    from gitsr.rl import ReplayBuffer

    env = gym.make(gitsr.ENV_ID)
    buf = ReplayBuffer(4000, env.observation_space, module.obs_keys, n_agents=4, seed=0)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    while len(buf) < 4000:
        action = rng.integers(0, 9, 4)
        nxt, r, term, trunc, _ = env.step(action)
        buf.add(obs, action, r, nxt, term)
        obs = env.reset()[0] if term or trunc else nxt
    env.close()
    return [buf.sample(batch_size) for _ in range(n)]


def bare_loop(net: torch.nn.Module, batches: list[dict], gamma: float = 0.9) -> float:
    """Seconds per update of a plain PyTorch DQN step over the same layers."""
    net = copy.deepcopy(net)
    target = copy.deepcopy(net).requires_grad_(False)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4, fused=True)
    times = []
    for i, b in enumerate(batches):
        t0 = time.perf_counter()
        q = net(b["obs"]).gather(-1, b["action"].unsqueeze(-1)).squeeze(-1)
        with torch.no_grad():
            alive = b["next_obs"]["agent_mask"].bool() & ~b["terminated"].unsqueeze(-1)
            y = b["reward"].unsqueeze(-1) + gamma * target(b["next_obs"]).max(-1).values * alive
        mask = b["obs"]["agent_mask"].float()
        loss = (F.huber_loss(q, y, reduction="none") * mask).sum() / mask.sum().clamp(min=1)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
        if i >= 20:  # warm
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def lightning_loop(cli, batches: list[dict]) -> float:
    """Seconds per update of MADQN under a Trainer over the same batches (median of per-step times)."""
    import lightning as L

    times = []

    class Clock(L.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            self.t0 = time.perf_counter()

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
            if batch_idx >= 20:
                times.append(time.perf_counter() - self.t0)

    model = copy.deepcopy(cli.model)
    trainer = L.Trainer(max_epochs=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, gradient_clip_val=10.0, callbacks=[Clock()], accelerator="cpu")
    trainer.fit(model, train_dataloaders=torch.utils.data.DataLoader(batches, batch_size=None))
    return statistics.median(times)


def end_to_end(episodes: int, tmp: str, train_every: int | None = None) -> dict:
    """env steps/s of `gitsr fit`, per the logged episodes (``train_every``: the recipe's if None)."""
    import csv
    import subprocess

    subprocess.run([sys.executable, "-m", "gitsr.cli", "fit", "--config", str(RECIPE),
                    f"--trainer.max_epochs={episodes}", "--data.warmup_steps=500", "--trainer.enable_progress_bar=false",
                    "--trainer.logger=lightning.pytorch.loggers.CSVLogger", f"--trainer.logger.save_dir={tmp}",
                    f"--trainer.default_root_dir={tmp}",
                    *([f"--data.train_every={train_every}"] if train_every else [])],
                   check=True, capture_output=True, cwd=tmp)
    metrics = next(Path(tmp).rglob("metrics.csv"))
    rows = [r for r in csv.DictReader(open(metrics)) if r.get("episode/env_steps_per_s")]
    steps = [float(r["episode/episode_steps"]) for r in rows]
    rates = [float(r["episode/env_steps_per_s"]) for r in rows]
    return {"episodes": len(rows), "env_steps": sum(steps),
            "env_steps_per_s": sum(steps) / sum(s / r for s, r in zip(steps, rates)),
            "mean_episode_steps": statistics.mean(steps)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--episode-steps", type=float, default=None,
                        help="episode length for the paper-scale projection (default: the measured mean)")
    args = parser.parse_args()
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        cli = build(tmp)
        batches = replay_batches(cli.model, args.updates)
        bare = bare_loop(cli.model.q_network, batches)
        light = lightning_loop(cli, batches)
    with tempfile.TemporaryDirectory() as tmp1, tempfile.TemporaryDirectory() as tmp2:
        every_step = end_to_end(args.episodes, tmp1, train_every=1)
        e2e = end_to_end(args.episodes, tmp2)
    length = args.episode_steps or e2e["mean_episode_steps"]
    projected_min = 3000 * length / e2e["env_steps_per_s"] / 60
    print(json.dumps({
        "torch_threads": torch.get_num_threads(),
        "update_ms": {"bare_pytorch": 1e3 * bare, "lightning_madqn": 1e3 * light, "ratio": light / bare},
        "end_to_end_one_update_per_step": every_step,
        f"end_to_end_recipe_train_every_{cli.datamodule.train_every}": e2e,
        "paper_scale_projection": {"episodes": 3000, "episode_steps": length, "minutes": projected_min},
    }, indent=2))


if __name__ == "__main__":
    main()
