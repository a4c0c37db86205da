"""A claims table from evaluation files: per method the seeds' means with their CIs, and per compared pair and
metric Welch's p, the Holm-adjusted p over the whole table, Hedges' g with its bootstrap CI and the probability
of improvement (``gitsr.experiments.report.statistics_tables``, the statistics of ``gitsr report``).

``gitsr report`` reads an experiment's trial folders. A comparison can also draw on evaluations that ran outside
one experiment (``scripts/evaluate_settings.py``'s JSONs, a trial's ``eval.json``): one file per training seed,
each with its episodes (``per_episode``). Every file must be on the same episodes: the same env, env arguments,
first evaluation seed and episode count, or the script stops and names the two files that differ.

    python scripts/claims.py --method gitsr='docs/results/driver3_offramp/test/default--driver-seed*.json' \\
        --method madqn='docs/results/driver4_offramp/issue18_test7000/default--madqn-seed*.json' \\
        --compare gitsr:madqn --output docs/results/strong_offramp/claims.md
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
from pathlib import Path

import numpy as np

from gitsr.evaluation import METRICS
from gitsr.experiments.report import statistics_tables

#: what makes two evaluations the same episodes
SAME = ("env_id", "env_kwargs", "seed", "episodes")


def read_seed(path: Path) -> dict:
    """One training seed's evaluation: ``{"eval": metric means, "episodes": metric -> per-episode values}``."""
    try:
        ev = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable evaluation JSON ({exc})") from None
    per = ev.get("per_episode") if isinstance(ev, dict) else None
    if not per or not all(isinstance(e, dict) and all(isinstance(e.get(m), (int, float)) for m in METRICS)
                          for e in per):
        raise ValueError(f"{path}: no per_episode list with {', '.join(METRICS)} in every episode (an evaluation "
                         "of gitsr evaluate --per-episode or scripts/evaluate_settings.py)")
    missing = [k for k in SAME if k not in ev]
    if missing:
        raise ValueError(f"{path}: the evaluation does not say its {', '.join(missing)}")
    episodes = {m: [float(e[m]) for e in per] for m in METRICS}
    return {"eval": {m: float(np.mean(v)) for m, v in episodes.items()}, "episodes": episodes,
            "same": {k: ev[k] for k in SAME}, "path": path}


def load_methods(specs: list[str]) -> dict[str, list[dict]]:
    """``NAME=GLOB`` per method -> method name -> its seeds; every file on the same episodes."""
    methods: dict[str, list[dict]] = {}
    for spec in specs:
        name, sep, pattern = spec.partition("=")
        if not sep or not name or not pattern:
            raise ValueError(f"--method takes NAME=GLOB, got {spec!r}")
        if name in methods:
            raise ValueError(f"method {name!r} is given twice")
        paths = sorted(Path(p) for p in glob.glob(pattern))
        if not paths:
            raise ValueError(f"method {name!r}: no file matches {pattern!r}")
        methods[name] = [read_seed(p) for p in paths]
    seeds = [s for group in methods.values() for s in group]
    first = seeds[0]
    for s in seeds[1:]:
        differ = [k for k in SAME if s["same"][k] != first["same"][k]]
        if differ:
            raise ValueError(f"{s['path']} and {first['path']} are not the same episodes: "
                             + "; ".join(f"{k} {s['same'][k]!r} vs {first['same'][k]!r}" for k in differ))
    return methods


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--method", action="append", required=True, metavar="NAME=GLOB",
                        help="a method and the glob of its evaluation files, one per training seed (repeat)")
    parser.add_argument("--compare", action="append", metavar="A:B",
                        help="a pair to test (repeat; default: every pair, in the order the methods are given)")
    parser.add_argument("--output", help="a markdown file (default: standard output)")
    args = parser.parse_args(argv)
    try:
        methods = load_methods(args.method)
        names = list(methods)
        if args.compare:
            pairs = []
            for c in args.compare:
                a, sep, b = c.partition(":")
                if not sep or a not in methods or b not in methods or a == b:
                    raise ValueError(f"--compare takes A:B, two different methods of {names}; got {c!r}")
                pairs.append((a, b))
        else:
            pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    first = next(iter(methods.values()))[0]["same"]
    head = (f"Evaluations on {first['episodes']} episodes from seed {first['seed']} of {first['env_id']}, "
            f"env arguments {json.dumps(first['env_kwargs'], sort_keys=True)}; seeds per method: "
            + ", ".join(f"{n} {len(s)}" for n, s in methods.items()) + ".\n\n")
    text = head + statistics_tables(methods, pairs)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
