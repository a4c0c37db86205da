"""What each representation costs: parameters, act time and update time, at batch 32 and 1 (issue 18).

The seven representations of the paper's comparison (``recipes/<name>.yaml``: GITSR, MADQN_Transformer,
MADQN, the scene-grid MADQN and their scene-centric ablations) and ``driver`` (the strong learner's
network: since v4 MADQN's feature list with a dueling head; v3 had GITSR's encoders), each recipe's
``model.q_network`` as its recipe builds it.

- ``params``: trainable parameters of the Q-network.
- ``act_ms``: one greedy forward pass without gradients, eval mode, of a batch of ``B`` observations (one
  observation holds every CAV: batch 1 is one env step of the learner's ``act``).
- ``update_ms``: one double-DQN TD update of ``B`` replayed transitions: the online network on ``obs`` and
  ``next_obs`` (the argmax), the target network on ``next_obs``, a Huber loss over the CAVs present,
  backward, gradient clipping and an Adam step. The learner's own loss adds n-step returns and priorities,
  which are the same for every representation.

The transitions are real env transitions of random actions on each recipe's own env. All recipes are timed in
one process, round-robin (each round times every recipe once, ``--repeats`` per round), so that the load of
the machine falls on all of them alike; the figures are medians over rounds, and ``x madqn`` is the ratio to
the paper's MADQN (the simplest network) measured in the same run.

    python benchmarks/representation_cost.py [--rounds 5] [--repeats 20] [--threads 1]
"""

from __future__ import annotations

import argparse
import copy
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

RECIPES = ["gitsr", "madqn_transformer", "madqn", "madqn_scene", "gitsr_scenecentric",
           "madqn_transformer_scenecentric", "madqn_scene_scenecentric", "driver"]
RECIPE_DIR = Path(__file__).parents[1] / "recipes"


def build(recipe: str, tmp: str):
    from gitsr.cli import lightning_cli

    return lightning_cli(["--config", str(RECIPE_DIR / f"{recipe}.yaml"), "--trainer.logger=false",
                          f"--trainer.default_root_dir={tmp}", "--trainer.enable_progress_bar=false",
                          "--trainer.enable_model_summary=false"], run=False)


def transitions(cli, n: int, seed: int = 0):
    """A replay buffer of ``n`` env transitions of random actions on the recipe's env."""
    from gitsr.envs import make
    from gitsr.rl import ReplayBuffer

    dm = cli.datamodule
    env = make(dm.env_id, **dm.env_kwargs)
    n_cavs = env.unwrapped.n_cavs
    buf = ReplayBuffer(n, env.observation_space, cli.model.obs_keys, n_agents=n_cavs, seed=seed)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    while len(buf) < n:
        action = rng.integers(0, 9, n_cavs)
        nxt, reward, term, trunc, _ = env.step(action)
        buf.add(obs, action, reward, nxt, term)
        obs = env.reset()[0] if term or trunc else nxt
    env.close()
    return buf


class Timed:
    """One recipe's network, its target and optimizer, and fixed batches to time them on."""

    def __init__(self, net: torch.nn.Module, buf, batch_sizes: tuple[int, ...], gamma: float = 0.98) -> None:
        self.net = copy.deepcopy(net).train()
        self.target = copy.deepcopy(net).requires_grad_(False).eval()
        self.opt = torch.optim.Adam(self.net.parameters(), lr=1e-4)
        self.batches = {b: buf.sample(b) for b in batch_sizes}
        self.gamma = gamma

    def act(self, b: int) -> None:
        self.net.eval()
        with torch.no_grad():
            self.net(self.batches[b]["obs"]).argmax(-1)
        self.net.train()

    def update(self, b: int) -> None:
        batch = self.batches[b]
        q = self.net(batch["obs"]).gather(-1, batch["action"].unsqueeze(-1)).squeeze(-1)
        with torch.no_grad():
            best = self.net(batch["next_obs"]).argmax(-1, keepdim=True)
            alive = batch["next_obs"]["agent_mask"].bool() & ~batch["terminated"].unsqueeze(-1)
            reward = batch["reward"] if batch["reward"].dim() == 2 else batch["reward"].unsqueeze(-1)  # shared
            y = reward + self.gamma * self.target(batch["next_obs"]).gather(-1, best).squeeze(-1) * alive
        mask = batch["obs"]["agent_mask"].float()
        loss = (F.huber_loss(q, y, reduction="none") * mask).sum() / mask.sum().clamp(min=1)
        self.opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), 10.0)
        self.opt.step()


def clock(fn, arg, repeats: int) -> float:
    """Median seconds of ``repeats`` calls of ``fn(arg)``."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(arg)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per recipe and round")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: the trials' setting)")
    parser.add_argument("--recipes", nargs="+", default=RECIPES)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    sizes = (32, 1)
    timed: dict[str, Timed] = {}
    params: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for recipe in args.recipes:
            cli = build(recipe, tmp)
            net, buf = cli.model.q_network, transitions(cli, 256)
            with torch.no_grad():
                net(buf.sample(2)["obs"])  # lazy layers take their input sizes from a first batch
            params[recipe] = sum(p.numel() for p in net.parameters() if p.requires_grad)
            timed[recipe] = Timed(net, buf, sizes, gamma=float(getattr(cli.model, "gamma", 0.98)))
    for t in timed.values():  # warm-up: first calls allocate
        for b in sizes:
            t.act(b)
            t.update(b)
    samples: dict[tuple[str, str, int], list[float]] = {}
    for _ in range(args.rounds):
        for recipe, t in timed.items():
            for b in sizes:
                samples.setdefault((recipe, "act", b), []).append(clock(t.act, b, args.repeats))
                samples.setdefault((recipe, "update", b), []).append(clock(t.update, b, args.repeats))
    ms = {k: 1e3 * statistics.median(v) for k, v in samples.items()}
    base = "madqn" if "madqn" in timed else next(iter(timed))
    print(f"torch threads {torch.get_num_threads()}, {args.rounds} rounds x {args.repeats} calls, medians; "
          f"x {base}: the ratio to {base} in this run\n")
    print("| recipe | parameters | act ms, batch 1 | act ms, batch 32 | update ms, batch 1 | update ms, batch 32 |")
    print("|---|---|---|---|---|---|")
    for recipe in timed:
        cells = [f"{ms[recipe, kind, b]:.2f} (x {ms[recipe, kind, b] / ms[base, kind, b]:.1f})"
                 for kind, b in (("act", 1), ("act", 32), ("update", 1), ("update", 32))]
        print(f"| {recipe} | {params[recipe]:,} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
