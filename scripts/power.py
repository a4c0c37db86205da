"""Seeds a side for Welch's test, Holm-corrected over a claims table, to detect the differences of a report's table.

Issue 18 sizes its grid with this: the spreads and differences of the paper's pairs in a ``gitsr report``
``results.csv`` (mean ± std over seeds per method and metric; docs/results.md §5: ``docs/results/grid5``),
taken as the size of the difference to detect, at the strictest level Holm's step-down uses over ``--tests``
tests (``0.05 / tests``: the smallest p must be below it for any claim to stand) and at 0.05 uncorrected.

    python scripts/power.py docs/results/grid5/results.csv --tests 24
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path


def read_table(path: Path) -> dict[str, dict[str, tuple[float, float, int]]]:
    """method -> metric -> (mean, std, seeds) of a report's ``results.csv`` (rows with a spread only)."""
    out: dict[str, dict[str, tuple[float, float, int]]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            cells = {}
            if not str(row.get("seeds", "")).isdigit():
                continue  # a reference policy's row: no seeds
            for metric, cell in row.items():
                if metric in ("method", "seeds") or "±" not in (cell or ""):
                    continue
                mean, std = (float(v) for v in cell.split("±"))
                cells[metric] = (mean, std, int(row["seeds"]))
            if cells:
                out[row["method"]] = cells
    if not out:
        raise SystemExit(f"{path}: no method with a spread over seeds (mean ± std)")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path, help="a gitsr report's results.csv")
    parser.add_argument("--tests", type=int, required=True, help="the tests of the claims table Holm corrects over")
    parser.add_argument("--power", type=float, default=0.8)
    parser.add_argument("--alpha", type=float, default=0.05)
    args = parser.parse_args(argv)
    if args.tests < 1:
        raise SystemExit("--tests must be at least 1")
    from gitsr.experiments.report import PAPER_COMPARISONS
    from gitsr.experiments.stats import seeds_for_power

    table = read_table(args.results)
    strict = args.alpha / args.tests
    print(f"| pair | metric | difference | std (seeds) | d | seeds a side, alpha {args.alpha} | seeds a side, "
          f"alpha {args.alpha}/{args.tests} (Holm's first step) |")
    print("|---|---|---|---|---|---|---|")
    for a, b in PAPER_COMPARISONS:
        if a not in table or b not in table:
            continue
        for metric in table[a]:
            if metric not in table[b]:
                continue
            (ma, sa, na), (mb, sb, nb) = table[a][metric], table[b][metric]
            delta, pooled = ma - mb, ((sa ** 2 + sb ** 2) / 2) ** 0.5
            need = [seeds_for_power(delta, sa, sb, alpha, args.power) for alpha in (args.alpha, strict)]
            shown = [str(n) if n is not None else "more than 10000" for n in need]
            d = f"{delta / pooled:.2f}" if pooled > 0 else "inf"
            print(f"| {a} vs {b} | {metric} | {delta:+.3f} | {sa:.3f} ({na}), {sb:.3f} ({nb}) | {d} | {shown[0]} | "
                  f"{shown[1]} |")
    print(f"\n| standardized difference d | seeds a side, alpha {args.alpha} | seeds a side, alpha "
          f"{args.alpha}/{args.tests} |")
    print("|---|---|---|")
    for d in (0.5, 1.0, 1.5, 2.0, 3.0):
        print(f"| {d} | {seeds_for_power(d, 1.0, 1.0, args.alpha, args.power)} | "
              f"{seeds_for_power(d, 1.0, 1.0, strict, args.power)} |")
    print(f"\nPower {args.power}; each pair's difference and spreads as measured, taken as the size to detect.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
