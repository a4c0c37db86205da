"""Sample efficiency of an experiment's recipes: training success against training episodes, with a 95% band
over seeds, and per seed the first episode at which its moving average reaches a threshold.

    python scripts/sample_efficiency.py runs/experiments/driver_offramp [more experiments] --threshold 0.95 --window 50 \
        --output docs/results/driver_offramp/sample_efficiency.png

The first curves are of the training episodes (each trial's ``metrics.csv``): the policy that collected them,
with its exploration, on training seeds. Where every trial of a recipe has a ``validation.jsonl`` (an
experiment's ``validation``: greedy episodes on held-out seeds during training), the held-out curves and the
training episodes to the first held-out validation at the threshold follow. The band is the mean ± the 95%
t-interval half-width over seeds (of each seed's trailing moving average, for the training curves).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def first_reach(curve: np.ndarray, threshold: float, window: int) -> int | None:
    """The first training episode (1-based) whose trailing moving average over ``window`` full episodes reaches
    ``threshold``; ``None`` if none does."""
    if len(curve) < window:
        return None
    # sums, not means of 1/window steps, with a tolerance: 8 of 10 must reach 0.8 despite rounding
    sums = np.convolve(np.asarray(curve, np.float64), np.ones(window), mode="valid")  # episodes k+1 .. k+window
    hits = np.flatnonzero(sums >= threshold * window - 1e-9)
    return int(hits[0]) + window if len(hits) else None


def t_band(runs: np.ndarray) -> np.ndarray:
    """The 95% t-interval half-width over the rows of ``runs`` (seeds x episodes)."""
    from scipy import stats

    n = runs.shape[0]
    if n < 2:
        return np.zeros(runs.shape[1])
    return stats.t.ppf(0.975, n - 1) * runs.std(0, ddof=1) / np.sqrt(n)


def held_out(records: list[dict], metric: str) -> tuple[np.ndarray, np.ndarray]:
    """(training episodes, the held-out means of ``metric`` there) of a trial's validation records."""
    return (np.array([r["episode"] for r in records], dtype=np.int64),
            np.array([float(r[f"val/{metric}"]) for r in records]))


def first_held_out_reach(records: list[dict], threshold: float) -> int | None:
    """The training episodes done at the first validation whose success rate reaches ``threshold``."""
    episodes, success = held_out(records, "success_rate")
    hits = np.flatnonzero(success >= threshold - 1e-9)
    return int(episodes[hits[0]]) if len(hits) else None


def _reach_cells(reach: list[int | None], seeds: list[dict]) -> tuple[str, str]:
    reached = [r for r in reach if r is not None]
    median = f"median {np.median(reached):g}" if len(reached) == len(reach) else \
        f"{len(reached)} of {len(reach)} seeds reached it"
    return median, ", ".join(f"{s['seed']}: {r if r is not None else 'not reached'}" for s, r in zip(seeds, reach))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("experiment", type=Path, nargs="+", help="experiments' results folders (their recipes together)")
    parser.add_argument("--threshold", type=float, default=0.95)
    parser.add_argument("--window", type=int, default=50)
    parser.add_argument("--output", type=Path, default=None, help="a figure of the curves (.png)")
    parser.add_argument("--pool", action="store_true",
                        help="a recipe of the same name in several folders is one population (distinct seeds), "
                             "not one row per folder")
    args = parser.parse_args(argv)
    if args.window < 1:
        raise SystemExit("--window must be at least 1")
    from gitsr.experiments.report import load_trials, moving_average

    methods: dict[str, list[dict]] = {}
    for folder in args.experiment:
        for method, seeds in load_trials(folder).items():
            if args.pool:
                repeated = {s["seed"] for s in methods.get(method, [])} & {s["seed"] for s in seeds}
                if repeated:
                    raise SystemExit(f"--pool: {method} seeds {sorted(repeated)} are in two folders")
            methods.setdefault(method if args.pool or method not in methods else f"{method} ({folder.name})",
                               []).extend(seeds)
    if not methods:
        raise SystemExit(f"{args.experiment}: no finished trial")
    print(f"| recipe | seeds | episodes to a moving average ({args.window}) of training success >= {args.threshold} "
          "| per seed | success over the last 100 training episodes |")
    print("|---|---|---|---|---|")
    for method, seeds in sorted(methods.items()):
        seeds = sorted(seeds, key=lambda s: s["seed"])
        median, per_seed = _reach_cells([first_reach(s["curve"]["success_rate"], args.threshold, args.window)
                                         for s in seeds], seeds)
        last = [float(s["curve"]["success_rate"][-100:].mean()) for s in seeds]
        print(f"| {method} | {len(seeds)} | {median} | {per_seed} | {np.mean(last):.3f} (min {min(last):.3f}) |")
    validated = {m: sorted(seeds, key=lambda s: s["seed"]) for m, seeds in methods.items()
                 if all(s["validation"] for s in seeds)}
    if validated:
        print(f"\n| recipe | seeds | training episodes to a held-out validation success >= {args.threshold} | "
              "per seed | held-out success at the last validation |")
        print("|---|---|---|---|---|")
        for method, seeds in sorted(validated.items()):
            median, per_seed = _reach_cells([first_held_out_reach(s["validation"], args.threshold) for s in seeds],
                                            seeds)
            last = [held_out(s["validation"], "success_rate")[1][-1] for s in seeds]
            print(f"| {method} | {len(seeds)} | {median} | {per_seed} | {np.mean(last):.3f} (min {min(last):.3f}) |")
    if args.output is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        rows = 2 if validated else 1
        fig, axes = plt.subplots(rows, 2, figsize=(11, 3.6 * rows), squeeze=False)
        panels = [(axes[0, 0], "success_rate", f"training success (moving average of {args.window})", False),
                  (axes[0, 1], "mean_speed", f"training mean CAV speed (m/s, moving average of {args.window})", False)]
        if validated:
            panels += [(axes[1, 0], "success_rate", "held-out validation success", True),
                       (axes[1, 1], "mean_speed", "held-out validation mean CAV speed (m/s)", True)]
        for ax, metric, label, validation in panels:
            for method, seeds in sorted((validated if validation else methods).items()):
                if validation:
                    curves = [held_out(s["validation"], metric) for s in seeds]
                    x = curves[0][0]
                    if any(len(c[0]) != len(x) or (c[0] != x).any() for c in curves):  # another schedule
                        common = set.intersection(*(set(c[0].tolist()) for c in curves))
                        x = np.array(sorted(common), dtype=np.int64)
                    runs = np.stack([c[1][np.isin(c[0], x)] for c in curves])
                else:
                    n = min(len(s["curve"][metric]) for s in seeds)
                    if n < args.window:
                        continue
                    # the means of full windows, as first_reach reads them: episode k shows k - window + 1 .. k
                    runs = np.stack([moving_average(s["curve"][metric][:n], args.window, full_windows=True)
                                     for s in seeds])
                    x = np.arange(args.window, n + 1)
                if runs.shape[1] == 0:
                    continue
                mean, half = runs.mean(0), t_band(runs)
                (line,) = ax.plot(x, mean, label=f"{method} ({len(seeds)} seeds)", marker="o" if validation else None,
                                  ms=3)
                low, high = mean - half, mean + half
                if metric == "success_rate":
                    low, high = np.maximum(low, 0.0), np.minimum(high, 1.0)
                ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2)
            if metric == "success_rate":
                ax.axhline(args.threshold, color="grey", lw=0.8, ls="--")
            ax.set_xlabel("training episode")
            ax.set_ylabel(label, fontsize=8)
            ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=7)
        fig.suptitle("mean and 95% t-band over seeds (one seed: no band)", fontsize=9)
        fig.tight_layout()
        args.output.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.output, dpi=110)
        print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
