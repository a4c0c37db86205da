"""The ``gitsr`` command."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _evaluate(args: argparse.Namespace) -> None:
    from gitsr.evaluation import evaluate_reference

    result = evaluate_reference(args.policy, args.episodes, args.seed)
    if not args.per_episode:
        result.pop("per_episode")
    text = json.dumps(result, indent=2)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        with open(args.output, "w") as f:
            f.write(text + "\n")
    print(text)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="gitsr", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    ev = commands.add_parser("evaluate", help="evaluate a policy on the off-ramp scenario; prints JSON")
    ev.add_argument("--policy", choices=["random", "sumo"], required=True,
                    help="reference policy: uniform random actions, or SUMO's own models driving the CAVs")
    ev.add_argument("--episodes", type=int, default=10)
    ev.add_argument("--seed", type=int, default=0, help="episode k runs on seed + k")
    ev.add_argument("--per-episode", action="store_true", help="also list every episode's metrics")
    ev.add_argument("--output", help="also write the JSON to this file")
    ev.set_defaults(func=_evaluate)
    args = parser.parse_args(argv)
    try:
        args.func(args)
    except (ValueError, RuntimeError) as exc:
        print(f"gitsr {args.command}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc


if __name__ == "__main__":
    main()
