"""Choose where each trial of an experiment stops, on a validation range: early stopping by a fixed rule.

The checkpoints an experiment's validation kept (``validation: {..., save_each: true}``: ``episode-<e>.ckpt``
every ``every_n_episodes``) from episode ``--from`` on are each evaluated on the validation seeds, under the
task's own reward and ``--env-kwargs``. Per trial, a checkpoint is eligible where its success is at least
``--min-success`` and its collisions per episode at most ``--max-collisions``; the trial's choice is its eligible
checkpoint with the highest mean CAV speed (a tie: the later one), and where none is eligible, its last one. The
choice is copied to the trial's ``checkpoints/selected.ckpt`` (its time stamp kept), which
``scripts/evaluate_settings.py --checkpoint selected`` then evaluates on a test range. A trial with no kept
checkpoint from ``--from`` on (still training, or trained without ``save_each``) is named on stderr and in the
tables, and a ``selected.ckpt`` an earlier run left there is removed.

    python scripts/select_checkpoints.py runs/experiments/driver10_merge --seed 5000 --episodes 100 \\
        --output docs/results/driver10_merge/validation5000

``--output`` keeps each evaluation (``<trial>--episode-<e>.json``, reused by a rerun as
``scripts/evaluate_settings.py`` does), the references' on the same seeds (``--references``, default SUMO's
driver), ``selection.json`` (per trial: every checkpoint's means and the choice) and ``selection.md`` (the tables).
The validation figures of the choices are biased upward by the choice itself: report on another range.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
from pathlib import Path

import numpy as np

from gitsr.envs.config import task_reward

sys.path.insert(0, str(Path(__file__).resolve().parent))
import evaluate_settings as es  # noqa: E402  (a script beside this one: its evaluation job and its bookkeeping)

EPISODE = re.compile(r"^episode-([0-9]{5,})\.ckpt$")  # what gitsr.rl.Validation(save_each=True) writes
METRICS = ("success_rate", "collisions", "mean_speed", "return")


def choose(means: dict[int, dict[str, float]], min_success: float, max_collisions: float) -> int:
    """The chosen episode of one trial, from each checkpoint's (by its training episode) validation means: the
    eligible one (success >= ``min_success``, collisions <= ``max_collisions``) with the highest ``mean_speed``,
    the later on a tie; where none is eligible, the last one."""
    if not means:
        raise ValueError("no checkpoint to choose from")
    for episode, m in means.items():
        bad = [k for k in ("success_rate", "collisions", "mean_speed") if not np.isfinite(m.get(k, np.nan))]
        if bad:
            raise ValueError(f"checkpoint of episode {episode}: {bad} missing or not finite ({m})")
    eligible = [e for e, m in means.items() if m["success_rate"] >= min_success and m["collisions"] <= max_collisions]
    if not eligible:
        return max(means)
    return max(eligible, key=lambda e: (means[e]["mean_speed"], e))


def checkpoints(trial: Path, first: int) -> dict[int, Path]:
    """A trial's ``episode-<e>.ckpt`` with ``e >= first``, by episode."""
    found: dict[int, Path] = {}
    for path in sorted((trial / "checkpoints").glob("episode-*.ckpt")):
        match = EPISODE.match(path.name)
        if match is None:
            raise SystemExit(f"{path}: not a checkpoint name a validation writes (episode-<five or more digits>.ckpt)")
        episode = int(match.group(1))
        if episode in found:
            raise SystemExit(f"{found[episode]} and {path} are both episode {episode}'s checkpoint: remove one")
        if episode >= first:
            found[episode] = path
    return dict(sorted(found.items()))


def jobs_for(experiment: Path, seed: int, episodes: int, output: Path, env_kwargs: dict, first: int,
             references: tuple[str, ...]) -> tuple[dict[str, dict[int, dict]], list[dict], list[str]]:
    """Per trial, per episode, its evaluation job; the references' jobs (one each, the checkpoints' task); and the
    trials without a kept checkpoint from episode ``first`` on (not trained yet, or without ``save_each``)."""
    if not (experiment / "trials").is_dir():
        raise SystemExit(f"{experiment}: no trials/ folder (an experiment's results folder, runs/experiments/<name>)")
    trials = sorted(p for p in (experiment / "trials").iterdir() if p.is_dir())
    found = {trial.name: checkpoints(trial, first) for trial in trials}
    without = [name for name, kept in found.items() if not kept]
    if len(without) == len(found):
        raise SystemExit(f"{experiment}: no trial with checkpoints/episode-<e>.ckpt from episode {first} on (an "
                         "experiment keeps them with validation: {..., save_each: true})")
    from gitsr.evaluation import resolve_policy

    trained = resolve_policy(checkpoint=str(next(p for kept in found.values() for p in kept.values())))
    kwargs = {**task_reward(trained.env_kwargs), **env_kwargs}
    per_trial: dict[str, dict[int, dict]] = {
        name: {e: {"checkpoint": str(path), "env_kwargs": kwargs, "seed": seed, "episodes": episodes,
                   "setting": "validation", "trial": name, "output": str(output / f"{name}--episode-{e:05d}.json")}
               for e, path in kept.items()} for name, kept in found.items() if kept}
    refs = []
    if references:
        ref_kwargs = es.reference_kwargs(trained.env_kwargs, kwargs)
        refs = [{"policy": ref, "env_id": trained.env_id, "env_kwargs": ref_kwargs, "seed": seed, "episodes": episodes,
                 "setting": "validation", "trial": ref, "output": str(output / f"{ref}.json")} for ref in references]
    return per_trial, refs, without


def means_of(path: str) -> dict[str, float]:
    episodes = json.loads(Path(path).read_text())["per_episode"]
    return {m: float(np.mean([e[m] for e in episodes])) for m in METRICS}


def table(selection: dict, references: dict[str, dict[str, float]]) -> str:
    lines = [f"Each trial's checkpoints on the validation seeds; chosen (**bold**): the fastest with success >= "
             f"{selection['min_success']} and collisions per episode <= {selection['max_collisions']}, else the last."]
    sets = {tuple(entry["checkpoints"]) for entry in selection["trials"].values()}
    if len(sets) > 1:
        lines.append("The trials had different checkpoints to choose from (a retry on another node keeps only its "
                     "own): see each trial's rows.")
    if selection["without_checkpoints"]:
        lines.append(f"Not chosen for (no kept checkpoint from episode {selection['from']} on): "
                     f"{', '.join(selection['without_checkpoints'])}.")
    lines += ["",
             "| trial | episode | success | collisions / ep. | mean CAV speed (m/s) | return (task reward) |",
             "|---|---|---|---|---|---|"]
    for trial, entry in selection["trials"].items():
        for episode, m in entry["checkpoints"].items():
            mark = "**" if int(episode) == entry["chosen"] else ""
            lines.append(f"| {trial} | {mark}{episode}{mark} | {m['success_rate']:.4f} | {m['collisions']:.3f} | "
                         f"{m['mean_speed']:.2f} | {m['return']:.1f} |")
    chosen = [entry["checkpoints"][str(entry["chosen"])] for entry in selection["trials"].values()]
    last = [entry["checkpoints"][str(max(map(int, entry["checkpoints"])))] for entry in selection["trials"].values()]
    lines += ["", "| policy | runs | success | collisions / ep. | mean CAV speed (m/s) | return (task reward) |",
              "|---|---|---|---|---|---|"]
    for name, rows in (("chosen checkpoints", chosen), ("last checkpoints", last)):
        lines.append(f"| {name} | {len(rows)} | " + " | ".join(
            es.fmt([r[m] for r in rows], d) for m, d in zip(METRICS, (4, 3, 2, 1))) + " |")
    for name, m in references.items():
        lines.append(f"| {name} | 1 | {m['success_rate']:.4f} | {m['collisions']:.3f} | {m['mean_speed']:.2f} | "
                     f"{m['return']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("experiment", type=Path, help="an experiment's results folder, runs/experiments/<name>")
    parser.add_argument("--seed", type=int, required=True, help="the first validation seed")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--output", type=Path, required=True)
    parser.add_argument("--from", dest="first", type=int, default=1000, help="the first episode considered")
    parser.add_argument("--min-success", type=float, default=0.995)
    parser.add_argument("--max-collisions", type=float, default=0.01)
    parser.add_argument("--env-kwargs", type=json.loads, default={"route_commit": 80.0},
                        help="env arguments over the checkpoint's own and the task's reward (default route_commit 80)")
    parser.add_argument("--references", nargs="*", choices=es.REFERENCES, default=["sumo"])
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    from gitsr.evaluation import check_seeds

    check_seeds(args.seed, args.episodes)
    if not isinstance(args.env_kwargs, dict):
        raise SystemExit(f"--env-kwargs must be a JSON object, got {args.env_kwargs!r}")
    if not 0.0 <= args.min_success <= 1.0 or not np.isfinite(args.max_collisions) or args.max_collisions < 0:
        raise SystemExit(f"--min-success must lie in [0, 1] and --max-collisions be >= 0, got {args.min_success}, "
                         f"{args.max_collisions}")
    args.output.mkdir(parents=True, exist_ok=True)
    per_trial, refs, without = jobs_for(args.experiment, args.seed, args.episodes, args.output, args.env_kwargs,
                                        args.first, tuple(args.references))
    if without:
        print(f"no kept checkpoint from episode {args.first} on, not chosen for: {', '.join(without)}", file=sys.stderr)
    jobs = [j for trial in per_trial.values() for j in trial.values()] + refs
    es.run_all(jobs, args.jobs)
    selection: dict = {"seed": args.seed, "episodes": args.episodes, "env_kwargs": args.env_kwargs,
                       "min_success": args.min_success, "max_collisions": args.max_collisions, "from": args.first,
                       "trials": {}, "without_checkpoints": without}
    for trial, by_episode in per_trial.items():  # every choice first: a failure leaves no selected.ckpt changed
        means = {e: means_of(job["output"]) for e, job in by_episode.items()}
        chosen = choose(means, args.min_success, args.max_collisions)
        selection["trials"][trial] = {"chosen": chosen, "checkpoint": by_episode[chosen]["checkpoint"],
                                      "checkpoints": {str(e): m for e, m in means.items()}}
    for trial in without:  # a choice of an earlier run is not this one's
        (args.experiment / "trials" / trial / "checkpoints" / "selected.ckpt").unlink(missing_ok=True)
    for entry in selection["trials"].values():
        source = Path(entry["checkpoint"])
        staged = source.parent / ".selected.ckpt.tmp"
        shutil.copy2(source, staged)  # its time stamp kept: evaluate_settings' results of it are told apart by it
        os.replace(staged, source.parent / "selected.ckpt")
    references = {j["trial"]: means_of(j["output"]) for j in refs}
    selection["references"] = references
    (args.output / "selection.json").write_text(json.dumps(selection, indent=1) + "\n")
    text = table(selection, references)
    (args.output / "selection.md").write_text(f"Seeds {args.seed}-{args.seed + args.episodes - 1}, {args.experiment}, "
                                              f"env {json.dumps(args.env_kwargs)}\n\n" + text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
