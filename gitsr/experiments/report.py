"""The report of an experiment folder: results table (Markdown, CSV) and the paper's figures (PNG)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from gitsr.envs.actions import KEEP
from gitsr.envs.config import POLICY_ONLY
from gitsr.evaluation import METRICS

__all__ = ["write_report", "load_trials", "statistics_tables", "moving_average", "ABLATION_PAIRS"]

LABELS = {"success_rate": "success rate", "collisions": "collisions / episode", "mean_speed": "mean CAV speed (m/s)",
          "return": "return"}
# agent-centric recipe -> its scene-centric twin (Fig. 8)
ABLATION_PAIRS = {"gitsr": "gitsr_scenecentric", "madqn_scene": "madqn_scene_scenecentric",
                  "madqn_transformer": "madqn_transformer_scenecentric"}
# the comparisons the paper makes: (method, against)
PAPER_COMPARISONS = [("gitsr", "madqn"), ("gitsr", "madqn_transformer"), ("madqn_transformer", "madqn"),
                     *ABLATION_PAIRS.items()]
COMPARED = ("success_rate", "collisions", "mean_speed", "return")
# env arguments that change what a policy observes (or, under the shield, which of its actions run), where files
# go or how SUMO is reached, not the task it is scored on: an ablation without action masks (action_mask) is
# evaluated on the same task as its full recipe, a recipe that observes the route (route_observation) or masks by
# it (route_mask) on the same task as one that does not, and so is one whose shield judges rule 2c otherwise or
# whose mask judges a follower's gap otherwise (follower_gap)
NOT_THE_TASK = (*POLICY_ONLY, "shield_hdv_cut_in", "follower_gap", "network_cache", "render_mode", "sumo_backend")


def _damaged(path: Path, why: str) -> ValueError:
    return ValueError(f"{path} is damaged: {why}; re-run that trial or evaluation (or delete it)")


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing")
    try:
        return json.loads(path.read_text())
    except ValueError as exc:  # json.JSONDecodeError, UnicodeDecodeError
        raise _damaged(path, f"not valid JSON ({exc})") from None


def _number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def read_evaluation(path: Path) -> dict:
    """A ``gitsr evaluate --per-episode`` result, its shape checked: each metric's ``mean`` and ``std``, and
    ``per_episode`` a list of each episode's metrics."""
    ev = _read_json(path)
    metrics = ev.get("metrics") if isinstance(ev, dict) else None
    for m in METRICS:
        if not (isinstance(metrics, dict) and isinstance(metrics.get(m), dict)
                and _number(metrics[m].get("mean")) and _number(metrics[m].get("std"))):
            raise _damaged(path, f"not a result of gitsr evaluate (no numbers metrics.{m}.mean and .std)")
    per = ev.get("per_episode", [])
    if not isinstance(per, list) or not all(isinstance(e, dict) and all(_number(e.get(m)) for m in METRICS)
                                            for e in per):
        raise _damaged(path, f"per_episode is not a list of each episode's {', '.join(METRICS)}")
    return ev


def read_experiment(folder: Path) -> dict:
    """The ``experiment.yaml`` of an experiment folder (``{}`` where there is none)."""
    path = folder / "experiment.yaml"
    if not path.is_file():
        return {}
    try:
        exp = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        where = getattr(exc, "problem_mark", None)
        line = f" at line {where.line + 1}" if where is not None else ""
        raise _damaged(path, f"not valid YAML{line}") from None
    exp = {} if exp is None else exp
    if not isinstance(exp, dict):
        raise _damaged(path, f"an experiment is a mapping of keys, not {type(exp).__name__}")
    return exp


def _task(ev: dict) -> tuple[str | None, str]:
    """The task an evaluation ran on: its env id and env arguments (but :data:`NOT_THE_TASK`), as a key."""
    raw = ev.get("env_kwargs")
    kwargs = raw if isinstance(raw, dict) else {}
    return ev.get("env_id"), json.dumps({k: v for k, v in kwargs.items() if k not in NOT_THE_TASK}, sort_keys=True,
                                        default=str)


def _tasks(methods: dict[str, list[dict]]) -> set[tuple[str | None, str]]:
    return {s["task"] for seeds in methods.values() for s in seeds if "task" in s}


def _task_difference(mine: set, theirs: set) -> str:
    """``env_id A vs B; n_hdvs 2 vs '(default)'``: what differs between the tasks of two folders."""
    if len(mine) == 1 and len(theirs) == 1:
        (id_a, kw_a), (id_b, kw_b) = next(iter(mine)), next(iter(theirs))
        a, b = json.loads(kw_a), json.loads(kw_b)
        parts = [f"env_id {id_a} vs {id_b}"] if id_a != id_b else []
        parts += [f"{k} {a.get(k, '(default)')!r} vs {b.get(k, '(default)')!r}" for k in sorted({*a, *b})
                  if a.get(k, "(default)") != b.get(k, "(default)")]
        return "; ".join(parts)
    return f"tasks {sorted(mine, key=str)} vs {sorted(theirs, key=str)}"


def load_trials(folder: Path) -> dict[str, list[dict]]:
    """method -> per seed ``{"seed", "eval": metrics means, "curve": {metric: per training episode},
    "episodes": {metric: per evaluation episode}, "validation": the records of the trial's ``validation.jsonl``
    (``{"episode": e, "val/<metric>": ...}``, held-out greedy episodes during training; ``[]`` without one)}``."""
    methods: dict[str, list[dict]] = {}
    for done in sorted((folder / "trials").glob("*/done.json")):
        trial = done.parent
        info = _read_json(done)
        if not (isinstance(info, dict) and isinstance(info.get("recipe"), str) and "seed" in info):
            raise _damaged(done, "not a finished trial's record (no recipe and seed)")
        ev = read_evaluation(trial / "eval.json")
        path = trial / "csv" / "version_0" / "metrics.csv"
        if not path.is_file():
            raise FileNotFoundError(f"{path} is missing: {trial.name}'s training curves")
        with open(path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get("episode/return")]
        try:
            curve = {m: np.array([float(r[f"episode/{m}"]) for r in rows]) for m in METRICS}
        except (KeyError, TypeError, ValueError) as exc:
            raise _damaged(path, f"an episode row without a number ({exc})") from None
        episodes = {m: [float(e[m]) for e in ev.get("per_episode", [])] for m in METRICS}
        methods.setdefault(Path(info["recipe"]).stem, []).append(
            {"seed": info["seed"], "eval": {m: ev["metrics"][m]["mean"] for m in METRICS}, "curve": curve,
             "episodes": episodes, "task": _task(ev), "validation": _validation_records(trial / "validation.jsonl")})
    return methods


def _validation_records(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    records = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        try:
            record = json.loads(line)
            ok = isinstance(record, dict) and isinstance(record.get("episode"), int)
        except json.JSONDecodeError:
            ok = False
        if not ok:
            raise _damaged(path, f"line {number} is no validation record {{\"episode\": ..., ...}}")
        records.append(record)
    return records


def moving_average(y: np.ndarray, window: int, full_windows: bool = False) -> np.ndarray:
    """The trailing moving average of ``y`` over ``window`` points. By default it is defined from the first point
    on (the first value repeated before it: as long as ``y``); with ``full_windows`` only the means of whole
    windows, ``len(y) - window + 1`` of them (point ``k`` of ``y[k - window + 1 .. k]``)."""
    if full_windows:
        if window < 1:
            raise ValueError(f"moving_average window must be >= 1, got {window}")
        return np.convolve(y, np.ones(window) / window, mode="valid") if len(y) >= window else np.zeros(0)
    if len(y) == 0 or window <= 1:
        return y
    window = min(window, len(y))
    kernel = np.ones(window) / window
    return np.convolve(np.pad(y, (window - 1, 0), mode="edge"), kernel, mode="valid")


def _band(ax, runs: list[np.ndarray], label: str, window: int) -> None:
    n = min(len(r) for r in runs)
    ys = np.stack([moving_average(r[:n], window) for r in runs])
    mean, std = ys.mean(0), ys.std(0)
    x = np.arange(1, n + 1)
    (line,) = ax.plot(x, mean, label=f"{label} ({len(runs)} seeds)")
    ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)


def _curves_figure(methods, metrics, path: Path, window: int, title: str) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(metrics), figsize=(5 * len(metrics), 3.6), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        for method, seeds in sorted(methods.items()):
            _band(ax, [s["curve"][metric] for s in seeds], method, window)
        ax.set_xlabel("training episode")
        ax.set_ylabel(LABELS[metric])
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"{title} (mean ± std over seeds, moving average of {window} episodes)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ablation_figure(methods, path: Path, window: int) -> bool:
    import matplotlib.pyplot as plt

    pairs = [(a, s) for a, s in ABLATION_PAIRS.items() if a in methods and s in methods]
    if not pairs:
        return False
    metrics = ("return", "success_rate", "collisions")
    fig, axes = plt.subplots(len(metrics), len(pairs), figsize=(4.5 * len(pairs), 8), squeeze=False)
    for col, (agent, scene) in enumerate(pairs):
        for row, metric in enumerate(metrics):
            ax = axes[row][col]
            for method, label in ((agent, "agent-centric"), (scene, "scene-centric")):
                _band(ax, [s["curve"][metric] for s in methods[method]], label, window)
            ax.set_ylabel(LABELS[metric])
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(agent)
            if row == len(metrics) - 1:
                ax.set_xlabel("training episode")
        axes[0][col].legend(fontsize=7)
    fig.suptitle(f"agent-centric vs scene-centric (mean ± std over seeds, moving average of {window})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def grid_figure(path: Path, seed: int = 0, step: int = 24) -> None:
    """Like the paper's Fig. 3: one CAV's agent-centric grid next to the road it came from."""
    import matplotlib.pyplot as plt

    from gitsr.envs import HighwayOffRampEnv

    env = HighwayOffRampEnv(cav_control="sumo", render_mode="rgb_array")
    try:
        obs, _ = env.reset(seed=seed)
        frame = env.render()
        for _ in range(step):  # drive a while, keeping the last step at which some CAV is on the road
            nxt, _, terminated, truncated, _ = env.step([KEEP] * env.n_cavs)
            if terminated or truncated or not nxt["agent_mask"].any():
                break
            obs = nxt
            frame = env.render()
        cav = int(np.flatnonzero(obs["agent_mask"])[0])
        x = obs["features"][cav, 0] * env.network.length
        r = env.renderer
        lo, hi = r.to_pixels(x - env.geometry.perception_range, 0)[0], r.to_pixels(x + env.geometry.perception_range, 0)[0]
    finally:
        env.close()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(11, 4.2), gridspec_kw={"height_ratios": [1.2, 1]})
    top.imshow(frame)
    top.axvspan(lo, hi, color="orange", alpha=0.25)
    top.set_title(f"the road (seed {seed}, SUMO-driven CAVs); shaded: CAV {cav}'s perception range ±50 m", fontsize=9)
    top.axis("off")
    im = bottom.imshow(obs["agent_grid"][cav][::-1], cmap="Greys", vmin=0, vmax=1, aspect="auto",
                       extent=(-51, 51, -0.5, env.geometry.n_lanes - 0.5))
    bottom.set_yticks(range(env.geometry.n_lanes), [f"lane {i}" for i in range(env.geometry.n_lanes)])
    bottom.set_xlabel(f"metres from CAV {cav}'s front bumper (cells of 2 m)")
    bottom.set_title(f"CAV {cav}'s agent-centric grid: cell = v / v_max of the vehicle covering it (darker = faster)",
                     fontsize=9)
    fig.colorbar(im, ax=bottom, fraction=0.02)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _episode_matrix(seeds: list[dict], metric: str) -> np.ndarray | None:
    """seeds x evaluation episodes of one metric, or ``None`` where the seeds' episode lists differ in length."""
    rows = [s["episodes"][metric] for s in seeds]
    if not rows or not rows[0] or any(len(r) != len(rows[0]) for r in rows):
        return None
    return np.asarray(rows, np.float64)


def statistics_tables(methods: dict[str, list[dict]], comparisons=None) -> str:
    """Per method: the mean over seeds with its 95% bootstrap CI, and the IQM over every seed x episode result
    with its 95% two-way bootstrap CI (:func:`~gitsr.experiments.stats.stratified_bootstrap_ci`: seeds and
    evaluation episodes both resampled). Per compared pair and metric (together, the claims table): Welch's p over
    the seeds' means, the same p Holm-adjusted over every test of the table, Hedges' g over the seeds' means with
    its bootstrap CI (from 3 seeds a side), and the probability of improvement over seed x episode results; ``*``
    where the Holm-adjusted p < 0.05. A p that is not a number (NaN results) is shown and not in the family."""
    from gitsr.experiments.stats import (bootstrap_ci, hedges_g, hedges_g_ci, holm, iqm, probability_of_improvement,
                                         stratified_bootstrap_ci, welch)

    # the compared metrics every trial has (an evaluation always has all four; hand-made data may not)
    compared = [m for m in COMPARED if all(m in s["eval"] for seeds in methods.values() for s in seeds)]
    lines = ["| method | metric | mean over seeds [95% bootstrap CI] | IQM over seed x episode [95% seed x episode "
             "bootstrap CI] |", "|---|---|---|---|"]
    for method, seeds in sorted(methods.items()):
        for m in compared:
            means = [s["eval"][m] for s in seeds]
            low, high = bootstrap_ci(means)
            flat = [v for s in seeds for v in s["episodes"][m]]
            matrix = _episode_matrix(seeds, m)
            if matrix is not None:
                ilow, ihigh = stratified_bootstrap_ci(matrix, "iqm")
                iqm_text = f"{iqm(flat):.3f} [{ilow:.3f}, {ihigh:.3f}]"
            else:
                iqm_text = f"{iqm(flat):.3f}" if flat else "-"
            lines.append(f"| {method} | {LABELS[m]} | {np.mean(means):.3f} [{low:.3f}, {high:.3f}] | {iqm_text} |")
    pairs = [(a, b) for a, b in (comparisons or PAPER_COMPARISONS) if a in methods and b in methods]
    if pairs:
        tests: list[tuple[str, str, str, float | None, str, float]] = []  # (pair, metric, p, g text, P(first better))
        for a, b in pairs:
            for m in compared:
                ma, mb = [s["eval"][m] for s in methods[a]], [s["eval"][m] for s in methods[b]]
                fa = [v for s in methods[a] for v in s["episodes"][m]] or ma
                fb = [v for s in methods[b] for v in s["episodes"][m]] or mb
                better = probability_of_improvement(fb, fa) if m == "collisions" else probability_of_improvement(fa, fb)
                if len(ma) >= 2 and len(mb) >= 2:
                    g_text = f"{hedges_g(ma, mb):.2f}"
                    if min(len(ma), len(mb)) >= 3:  # with 2 a side a quarter of the resamples are constant: inf
                        g_low, g_high = hedges_g_ci(ma, mb)
                        g_text += f" [{g_low:.2f}, {g_high:.2f}]"
                    tests.append((a, b, m, welch(ma, mb)[1], g_text, better))
                else:
                    tests.append((a, b, m, None, "n/a (one seed)", better))
        family = [t[3] for t in tests if t[3] is not None and np.isfinite(t[3])]
        adjusted = iter(holm(family))
        n_tests = len(family)
        lines += ["", "| comparison | metric | Welch p (seeds) | Holm-adjusted p | Hedges' g (seeds) [95% bootstrap CI] "
                  "| P(first better) | significant at 0.05 (Holm) |", "|---|---|---|---|---|---|---|"]
        for a, b, m, p, g_text, better in tests:
            if p is None:
                p_text = holm_text = "n/a (one seed)"
                mark = ""
            elif not np.isfinite(p):
                p_text, holm_text, mark = f"{p}", "n/a", ""
            else:
                p_holm = next(adjusted)
                p_text, holm_text, mark = f"{p:.3f}", f"{p_holm:.3f}", ("*" if p_holm < 0.05 else "")
            lines.append(f"| {a} vs {b} | {LABELS[m]} | {p_text} | {holm_text} | {g_text} | {better:.2f} | {mark} |")
        if n_tests:
            lines.append(f"\nHolm-Bonferroni over the {n_tests} tests of this table (every pair and metric with two or "
                         "more seeds a side): a * keeps the chance of any false claim in the table at 0.05.")
    note = ("\nP(first better): the probability that a seed x episode result of the first method is better than "
            "one of the second (fewer collisions is better), ties counted half. Welch's test and Hedges' g compare the "
            "seeds' means (g: the difference over the pooled standard deviation, positive where the first is higher, "
            "for collisions too); with few seeds read the CIs too.\n")
    return "\n".join(lines) + "\n" + note


def _fmt(values: list[float]) -> str:
    return f"{np.mean(values):.3f} ± {np.std(values):.3f}"


def write_report(folder: str | Path, out: str | Path | None = None, window: int = 25,
                 comparisons: list[tuple[str, str]] | None = None, also: list[str | Path] | None = None) -> dict:
    """Write ``results.md``, ``results.csv`` and the figures into ``out`` (default ``<folder>/report``).

    ``results.md`` also holds the statistics: per method a 95% bootstrap CI and the IQM, and for
    each of ``comparisons`` (default: the paper's pairs that are present) Welch's test and the
    probability of improvement. ``also``: further experiment folders whose trials join the table (e.g. an
    ablation's next to its full recipe's); they must have been evaluated on the same episodes and task
    (env id and env arguments, but those of :data:`NOT_THE_TASK`).

    Everything is read and checked before anything is written: a damaged file, an ``out`` that is a
    file, a compared method that is in no folder are refused in one line."""
    import matplotlib

    matplotlib.use("Agg")
    folder = Path(folder)
    if not (folder / "trials").is_dir():
        raise FileNotFoundError(f"{folder} is not an experiment folder (no trials/)")
    out = Path(out) if out else folder / "report"
    if out.exists() and not out.is_dir():
        raise ValueError(f"the output {out} is a file: a report is a folder (results.md, results.csv, figures)")
    methods = load_trials(folder)
    if not methods:
        raise ValueError(f"{folder}: no finished trial to report")
    exp = read_experiment(folder)
    tasks = _tasks(methods)
    for other in map(Path, also or []):
        if not (other / "trials").is_dir():
            raise FileNotFoundError(f"{other} is not an experiment folder (no trials/)")
        theirs = read_experiment(other)
        keys = ("eval_episodes", "eval_seed", "eval_env_kwargs")
        if any(exp.get(k) != theirs.get(k) for k in keys):
            raise ValueError(f"{other} was evaluated on other episodes or env arguments than {folder} "
                             f"({ {k: theirs.get(k) for k in keys} } vs { {k: exp.get(k) for k in keys} })")
        joined = load_trials(other)
        their_tasks = _tasks(joined)
        if joined and their_tasks != tasks:  # e.g. the merge task next to the off-ramp one
            raise ValueError(f"{other} was evaluated on another task than {folder}: "
                             f"{_task_difference(their_tasks, tasks)}")
        for method, seeds in joined.items():
            if method in methods:
                raise ValueError(f"method {method!r} is in both {folder} and {other}")
            methods[method] = seeds
    for pair in comparisons or []:  # the default pairs are those present; a pair asked for must be
        unknown = [m for m in pair if m not in methods]
        if unknown:
            raise ValueError(f"compare {pair[0]}:{pair[1]}: no method {unknown[0]!r} in "
                             f"{', '.join(map(str, [folder, *(also or [])]))}; the methods are {sorted(methods)}")
    references = [(ref.stem, read_evaluation(ref)) for ref in sorted((folder / "reference").glob("*.json"))]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot make the output folder {out}: {exc.strerror or exc}") from None
    rows = []
    for method, seeds in sorted(methods.items()):
        rows.append([method, str(len(seeds))] + [_fmt([s["eval"][m] for s in seeds]) for m in METRICS])
    for name, r in references:
        rows.append([f"{name} (reference)", "-"] + [
            f"{r['metrics'][m]['mean']:.3f} ± {r['metrics'][m]['std']:.3f}" for m in METRICS])
    header = ["method", "seeds"] + [LABELS[m] for m in METRICS]
    with open(out / "results.csv", "w", newline="") as f:
        csv.writer(f).writerows([header] + rows)
    md = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]
    note = (f"\nMethods: mean ± std over seeds of each trained policy's greedy evaluation "
            f"({exp.get('eval_episodes', '?')} episodes from seed {exp.get('eval_seed', '?')}, held out from training). "
            "References: mean ± std over the same episodes.\n")
    stats_md = statistics_tables(methods, comparisons)
    (out / "results.md").write_text("\n".join(md) + "\n" + note + "\n" + stats_md)
    figures = ["fig6_training.png", "fig7_speed.png", "fig3_grid.png"]
    _curves_figure(methods, ("return", "success_rate", "collisions"), out / "fig6_training.png", window,
                   "training curves")
    _curves_figure(methods, ("mean_speed",), out / "fig7_speed.png", window, "mean CAV speed")
    if _ablation_figure(methods, out / "fig8_ablation.png", window):
        figures.insert(2, "fig8_ablation.png")
    grid_figure(out / "fig3_grid.png")
    return {"folder": str(folder), "report": str(out), "methods": sorted(methods), "figures": figures,
            "table": "\n".join(md)}
