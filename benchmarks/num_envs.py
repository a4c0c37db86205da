"""Does ``data.num_envs`` change what is learned? The same recipe and budget with 1 and with N envs.

For each ``num_envs`` and seed: ``gitsr fit`` of ``--recipe`` (default ``recipes/quick.yaml``) for
``--episodes`` training episodes, then ``gitsr evaluate`` of its ``last.ckpt`` on
``--eval-episodes`` held-out episodes (seeds from 0). Prints, per ``num_envs``, the wall time,
the training env steps per second and the evaluation metrics as mean ± std over seeds. Each
run's result is kept in ``--out`` (one JSON per run) and skipped when present, so the
comparison can be run in pieces.

    python benchmarks/num_envs.py [--num-envs 1 2] [--seeds 0 1 2] [--episodes 150]
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).parents[1]


def run(recipe: str, num_envs: int, seed: int, episodes: int, eval_episodes: int, out: Path) -> dict:
    result_file = out / f"envs{num_envs}-seed{seed}.json"
    if result_file.is_file():
        return json.loads(result_file.read_text())
    folder = out / f"envs{num_envs}-seed{seed}"
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gitsr.cli", "fit", "--config", recipe, f"--trainer.max_epochs={episodes}",
                    f"--data.num_envs={num_envs}", f"--seed_everything={seed}", f"--data.seed={seed}",
                    "--trainer.enable_progress_bar=false", "--trainer.logger=lightning.pytorch.loggers.CSVLogger",
                    f"--trainer.logger.save_dir={folder}", "--trainer.logger.version=0"],
                   check=True, capture_output=True, cwd=folder)
    wall = time.perf_counter() - start
    run_dir = next(folder.rglob("metrics.csv")).parent
    rows = [r for r in csv.DictReader(open(run_dir / "metrics.csv")) if r.get("episode/env_steps")]
    env_steps = float(rows[-1]["episode/env_steps"])
    proc = subprocess.run([sys.executable, "-m", "gitsr.cli", "evaluate", "--checkpoint",
                           str(run_dir / "checkpoints" / "last.ckpt"), "--episodes", str(eval_episodes), "--seed", "0"],
                          check=True, capture_output=True, text=True, cwd=folder)
    metrics = {k: v["mean"] for k, v in json.loads(proc.stdout)["metrics"].items()}
    result = {"num_envs": num_envs, "seed": seed, "episodes": episodes, "wall_s": wall, "env_steps": env_steps,
              "train_env_steps_per_s": env_steps / wall, "eval": metrics}
    result_file.write_text(json.dumps(result))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipe", default=str(ROOT / "recipes" / "quick.yaml"))
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=150)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--out", default="runs/bench-num-envs")
    args = parser.parse_args()
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    results = [run(args.recipe, n, s, args.episodes, args.eval_episodes, out)
               for n in args.num_envs for s in args.seeds]
    print(json.dumps(results, indent=2))

    def ms(values):
        return f"{statistics.mean(values):.2f} ± {statistics.stdev(values) if len(values) > 1 else 0:.2f}"

    print(f"\n{args.episodes} training episodes of {Path(args.recipe).name}, {len(args.seeds)} seeds, "
          f"greedy evaluation on {args.eval_episodes} held-out episodes (mean ± std over seeds)\n")
    print("| num_envs | wall time | train env steps/s | success | collisions | mean speed | return |\n"
          "|---|---|---|---|---|---|---|")
    for n in args.num_envs:
        rs = [r for r in results if r["num_envs"] == n]
        print(f"| {n} | {statistics.mean(r['wall_s'] for r in rs):.0f} s | "
              f"{statistics.mean(r['train_env_steps_per_s'] for r in rs):.0f} | "
              + " | ".join(ms([r["eval"][k] for r in rs]) for k in ("success_rate", "collisions", "mean_speed", "return"))
              + " |")


if __name__ == "__main__":
    main()
