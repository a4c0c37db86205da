"""Evaluate an experiment's trained trials, and the reference policies, under several traffic settings and
with and without the shield, on one range of evaluation seeds; then tabulate, with a failure analysis.

Issue 17's report (docs/results.md §7) comes from this script: the experiment picks nothing here, it only
evaluates every trial's ``checkpoints/last.ckpt`` (``--checkpoint best``: its ``best.ckpt``; ``selected``: the one
``scripts/select_checkpoints.py`` chose) once per setting
on the seeds given (the test range).

    python scripts/evaluate_settings.py runs/experiments/driver_offramp --seed 7000 --episodes 100 \
        --output docs/results/driver_offramp/test

Several experiment folders are one population where their trials ran one configuration but the seed and have
distinct names (the same recipe, seeds trained in two experiments).

Each evaluation is one JSON in ``--output`` (kept: a rerun skips what exists; its name does not say which
checkpoint, so another ``--checkpoint`` into the same folder is refused, not mixed in), run in its own process (libsumo:
one simulation per process), ``--jobs`` at a time. ``summary.md`` there holds the tables: per setting, the
mean over trials of each trial's mean over episodes, the spread over trials, and the references on the same
episodes; each learned policy against SUMO's driver episode by episode (the paired differences of success and
speed, with bootstrap CIs over seeds x episodes); and what failed, per CAV, by the CAV's goal (off-ramp: its exit;
merge: ramp or main road) and how (collided, missed its goal, still driving at the truncation).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from gitsr.envs.config import POLICY_ONLY, TRAINING_ONLY, task_reward
from gitsr.evaluation import add_speed_margin_argument, check_seeds, speed_margin_from_flag

#: name -> env arguments over the checkpoint's own, under the task's own reward (no success bonus, no shaping)
SETTINGS: dict[str, dict[str, Any]] = {
    "default": {},
    "default, no shield": {"cav_safety": "off"},
    "default, no route mask": {"route_mask": False},
    "default, no shield, no route mask": {"cav_safety": "off", "route_mask": False},
    "default, rule 2c for HDVs ahead only": {"shield_hdv_cut_in": "ahead"},
    "default, shield without rule 2c": {"shield_hdv_cut_in": "none"},
    "denser (14 HDVs)": {"n_hdvs": 14},
    "lighter (6 HDVs)": {"n_hdvs": 6},
    "departures in 5 s": {"depart_window": 5.0},
    "departures in 20 s": {"depart_window": 20.0},
}
REFERENCES = ("sumo", "keep", "random")
#: the failures of a CAV that is in the episode (CavStatus codes; ABSENT CAVs are not counted, EXITED succeeded)
STATUS = {0: "never departed", 1: "still driving at truncation", 3: "collided", 4: "missed its goal"}
ABSENT = 5
#: the checkpoint's env arguments the references do not take: the learned system's own (what it observes, its
#: safety layer, its training reward) and where files go; what is left (the traffic) is the references' task too
NOT_FOR_REFERENCES = (*POLICY_ONLY, *TRAINING_ONLY, "cav_safety", "shield_hdv_cut_in", "follower_gap", "route_gamma",
                      "route_horizon", "network_cache", "render_mode", "sumo_backend")


def reference_kwargs(trained_env_kwargs: dict[str, Any], env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """A reference policy's env arguments: the trained checkpoint's traffic with ``env_kwargs`` on top, less what
    only the learned system reads (:data:`NOT_FOR_REFERENCES`)."""
    return {**{k: v for k, v in trained_env_kwargs.items() if k not in NOT_FOR_REFERENCES},
            **{k: v for k, v in env_kwargs.items() if k not in NOT_FOR_REFERENCES}}


def checkpoint_name(name: str) -> str:
    """``--checkpoint``: a file name in a trial's ``checkpoints/``, without ``.ckpt`` and without a path."""
    if not name or not all(c.isalnum() or c in "-_" for c in name):
        raise argparse.ArgumentTypeError(f"a checkpoint name such as last, best, selected or episode-01500 (letters, "
                                         f"digits, - and _ only, no .ckpt), got {name!r}")
    return name


def slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_")


class CavBookkeeping:
    """Per CAV, over its steps on the road (an :class:`gitsr.evaluation.EpisodeHook`): the lane changes its policy
    chose, those the action mask did not allow, those the shield replaced by keeping the lane; its lane row where
    it was last seen; and the episode's shield replacements, each CAV's final status and its goal."""

    def reset(self, env, obs) -> None:
        task = env.unwrapped
        if hasattr(task, "cav_exits"):
            self.goals = [f"exit {e}" for e in task.cav_exits]
        else:
            self.goals = ["ramp" if i < task.n_ramp_cavs else "main road" for i in range(task.n_cavs)]
        n = len(self.goals)
        self.chosen, self.unmasked, self.refused = np.zeros(n, int), np.zeros(n, int), np.zeros(n, int)
        self.last_row: list[int | None] = [None] * n
        self.replaced, self.status = 0, []

    def step(self, obs, action, info) -> None:
        from gitsr.envs.actions import LAT_KEEP, N_LON

        n = len(self.goals)
        on_road = obs["agent_mask"].astype(bool)
        change = on_road & (action // N_LON != LAT_KEEP)
        self.chosen += change
        if "action_mask" in obs:
            self.unmasked += change & (obs["action_mask"][np.arange(n), action] == 0)
        for i in np.flatnonzero(on_road):
            self.last_row[i] = int(round(float(obs["features"][i, 2]))) - 1  # lane 1..n_lanes -> row
        self.replaced += int(np.sum(info.get("shield_replaced", 0)))
        if "executed_action" in info:
            self.refused += change & (np.asarray(info["executed_action"]) // N_LON == LAT_KEEP)
        self.status = [int(s) for s in info["cav_status"]]

    def record(self) -> dict[str, Any]:
        return {"shield_replaced": self.replaced, "cav_status": self.status, "cav_goal": self.goals,
                "cav_changes_chosen": self.chosen.tolist(), "cav_changes_not_allowed": self.unmasked.tolist(),
                "cav_changes_refused": self.refused.tolist(), "cav_last_row": self.last_row}


def run_one(job: dict[str, Any]) -> str:
    """One policy under one setting: per episode the four metrics and each CAV's final status and goal."""
    import torch

    torch.set_num_threads(1)
    from gitsr.envs import make
    from gitsr.evaluation import _n_cavs, resolve_policy, run_episodes

    name, env_id, env_kwargs, make_policy = resolve_policy(job.get("policy"), job.get("checkpoint"),
                                                           job.get("env_id"), job["env_kwargs"],
                                                           job.get("speed_margin", 0.0))
    env = make(env_id, **env_kwargs)
    seeds = range(job["seed"], job["seed"] + job["episodes"])
    try:
        episodes = [dict(e, seed=seed) for seed, e in zip(seeds, run_episodes(
            env, make_policy(_n_cavs(env), job["seed"]), seeds, hook=CavBookkeeping()))]
    finally:
        env.close()
    margin = {"speed_margin": job["speed_margin"]} if job.get("speed_margin") else {}
    out = {"policy": name, "env_id": env_id, "env_kwargs": env_kwargs, **margin, "seed": job["seed"],
           "episodes": job["episodes"], "setting": job["setting"], "job": identity(job), "per_episode": episodes}
    tmp = job["output"] + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f)
    os.replace(tmp, job["output"])
    return job["output"]


def run_all(jobs: list[dict[str, Any]], n_jobs: int) -> None:
    """Run the jobs whose results are not on disk yet, ``n_jobs`` processes at a time (one simulation each)."""
    todo = [j for j in jobs if not reusable(j)]
    print(f"{len(jobs)} evaluations, {len(todo)} to run", flush=True)
    with ProcessPoolExecutor(n_jobs, mp_context=get_context("spawn"), max_tasks_per_child=1) as pool:
        for done in pool.map(run_one, todo):
            print("done", done, flush=True)


def identity(job: dict[str, Any]) -> dict[str, Any]:
    """What an evaluation's result depends on: a result on disk is reused only where this is the same."""
    ident = {k: job.get(k) for k in ("policy", "checkpoint", "env_id", "env_kwargs", "seed", "episodes")}
    if job.get("speed_margin"):  # only where set: every evaluation without it keeps the identity it always had
        ident["speed_margin"] = job["speed_margin"]
    if job.get("checkpoint"):
        stat = os.stat(job["checkpoint"])
        ident["checkpoint_stat"] = [stat.st_size, stat.st_mtime_ns]
    return ident


def reusable(job: dict[str, Any]) -> bool:
    """Whether ``job``'s output exists from this very evaluation; one from another is refused, not reused."""
    path = Path(job["output"])
    if not path.exists():
        return False
    found = json.loads(path.read_text()).get("job")
    if found != json.loads(json.dumps(identity(job))):
        raise SystemExit(f"{path} holds another evaluation ({found}, not {identity(job)}): delete it or choose "
                         "another --output")
    return True


def configuration(checkpoint: Path) -> dict[str, Any]:
    """A trained checkpoint's learner and data arguments (``model.*``, ``data.*``) but its seed."""
    from gitsr.rl.checkpoint import load_checkpoint

    ckpt = load_checkpoint(checkpoint)
    out = {f"model.{k}": v for k, v in ckpt.get("hyper_parameters", {}).items()}
    out.update({f"data.{k}": v for k, v in ckpt.get("datamodule_hyper_parameters", {}).items() if k != "seed"})
    return out


def jobs_for(experiments: Path | list[Path], seed: int, episodes: int, output: Path, settings: dict[str, dict],
             checkpoint: str = "last", references: tuple[str, ...] = REFERENCES,
             speed_margin: float = 0.0) -> list[dict]:
    """The evaluations of every trial of ``experiments`` (one folder, or several whose trials are one population:
    one configuration but the seed, distinct trial names) under each setting, and of the references where the
    traffic changes. ``speed_margin``: the trials' greedy policies' (:class:`gitsr.evaluation.GreedyPolicy`)."""
    from gitsr.evaluation import check_speed_margin

    margin = {"speed_margin": check_speed_margin(speed_margin)} if speed_margin else {}
    folders = [experiments] if isinstance(experiments, Path) else list(experiments)
    name = f"{checkpoint}.ckpt"
    trials = []
    for folder in folders:
        found = sorted(p for p in (folder / "trials").iterdir() if (p / "checkpoints" / name).exists())
        if not found:
            raise SystemExit(f"{folder}: no trial with checkpoints/{name}")
        trials += found
    names = [t.name for t in trials]
    if len(set(names)) != len(names):
        raise SystemExit(f"trial names repeat across {[str(f) for f in folders]} ({sorted(names)}): their results "
                         "would overwrite each other; evaluate them to separate --output folders")
    from gitsr.evaluation import resolve_policy

    # the references' task; and a margin the learner cannot take is refused here, before any worker starts
    trained = resolve_policy(checkpoint=str(trials[0] / "checkpoints" / name), speed_margin=speed_margin)
    env_id = trained.env_id
    if len(folders) > 1:  # one population: the same learner and data configuration but the seed
        first = configuration(trials[0] / "checkpoints" / name)
        for t in trials[1:]:
            other = configuration(t / "checkpoints" / name)
            differ = sorted(k for k in first.keys() | other.keys() if first.get(k) != other.get(k))
            if differ:
                raise SystemExit(f"{t} and {trials[0]} were trained otherwise ({', '.join(differ)} differ): trials "
                                 "of several experiments are tabulated together only where they ran one configuration")
    names = [slug(setting) for setting in settings]
    if len(set(names)) != len(names):
        raise SystemExit(f"settings {list(settings)} give the same file name twice ({names}): rename one")
    jobs = []
    # the references' row of the checkpoint's own traffic: the "default" setting's ({}), or where there is none,
    # the first setting that changes the learned system only
    base_row = next((s for s, kw in settings.items() if not kw), None)
    for setting, kwargs in settings.items():
        env_kwargs = {**task_reward(trained.env_kwargs), **kwargs}
        own = bool(kwargs) and set(kwargs) <= set(NOT_FOR_REFERENCES)  # changes the learned system only
        if own and base_row is None:
            base_row = setting
        # where the references ran on this setting's traffic (summarise pairs the learned runs with it)
        reference_setting = base_row if own else setting
        for t in trials:
            jobs.append({"checkpoint": str(t / "checkpoints" / name), "env_kwargs": env_kwargs, **margin, "seed": seed,
                         "episodes": episodes, "setting": setting, "reference_setting": reference_setting,
                         "trial": t.name, "output": str(output / f"{slug(setting)}--{t.name}.json")})
        if own and base_row != setting:
            continue  # the learned system's own (its shield, what it observes): the references' base row stands
        # a setting that changes the traffic and the learned system at once: the references take the traffic only
        ref_kwargs = reference_kwargs(trained.env_kwargs, env_kwargs)
        for ref in references:
            jobs.append({"policy": ref, "env_id": env_id, "env_kwargs": ref_kwargs, "seed": seed, "episodes": episodes,
                         "setting": setting, "trial": ref, "output": str(output / f"{slug(setting)}--{ref}.json")})
    return jobs


def fmt(values: list[float], digits: int) -> str:
    a = np.asarray(values, float)
    if len(a) == 1:
        return f"{a[0]:.{digits}f}"
    return f"{a.mean():.{digits}f} ± {a.std(ddof=1):.{digits}f}"


def summarise(jobs: list[dict]) -> str:
    from gitsr.experiments.stats import bootstrap_ci

    rows: dict[str, dict[str, list[dict]]] = {}
    for job in jobs:
        result = json.loads(Path(job["output"]).read_text())
        kind = job["trial"] if "policy" in job else job["trial"].rsplit("-seed", 1)[0]  # the recipe
        rows.setdefault(job["setting"], {}).setdefault(kind, []).append(result)
    lines = ["| setting | policy | runs | success | collisions / ep. | mean CAV speed (m/s) | return (task reward) "
             "| shield replaced / ep. |", "|---|---|---|---|---|---|---|---|"]
    failures: dict[str, dict[tuple[str, str], int]] = {}
    changes: dict[str, dict[tuple[str, str], list[tuple]]] = {}
    for setting, kinds in rows.items():
        for kind in sorted(kinds, key=lambda k: (k in REFERENCES, REFERENCES.index(k) if k in REFERENCES else k)):
            results = kinds[kind]
            per_run = {m: [float(np.mean([e[m] for e in r["per_episode"]])) for r in results]
                       for m in ("success_rate", "collisions", "mean_speed", "return", "shield_replaced")}
            success = fmt(per_run["success_rate"], 3)
            if len(results) > 1:
                lo, hi = bootstrap_ci(per_run["success_rate"])
                success += f" [{lo:.3f}, {hi:.3f}]"
            lines.append(f"| {setting} | {kind} | {len(results)} | {success} | {fmt(per_run['collisions'], 3)} | "
                         f"{fmt(per_run['mean_speed'], 2)} | {fmt(per_run['return'], 1)} | "
                         f"{fmt(per_run['shield_replaced'], 2)} |")
            if kind not in REFERENCES:
                counts = failures.setdefault(f"{setting} | {kind}", {})
                groups = changes.setdefault(f"{setting} | {kind}", {})
                for r in results:
                    for e in r["per_episode"]:
                        for i, (status, goal) in enumerate(zip(e["cav_status"], e["cav_goal"])):
                            if status in (2, 4) and "cav_changes_chosen" in e:  # succeeded, missed its goal
                                groups.setdefault((goal, "succeeded" if status == 2 else "missed"), []).append(
                                    (e["cav_changes_chosen"][i], e["cav_changes_not_allowed"][i],
                                     e["cav_changes_refused"][i], e["cav_last_row"][i]))
                        for status, goal in zip(e["cav_status"], e["cav_goal"]):
                            if status == ABSENT:
                                continue
                            counts[(goal, "CAVs")] = counts.get((goal, "CAVs"), 0) + 1
                            if status in STATUS:
                                counts[(goal, STATUS[status])] = counts.get((goal, STATUS[status]), 0) + 1
    lines += against_sumo(rows, {j["setting"]: j.get("reference_setting", j["setting"]) for j in jobs
                                 if "checkpoint" in j})
    lines += ["", "Lane changes of the learned policies' CAVs per CAV, by how the CAV ended: chosen by the policy, of "
              "those not allowed by the action mask, and replaced by the shield with keeping the lane; and the lane "
              "row (0 = rightmost, the off-ramp task's exit lane) where a CAV that missed its goal was last seen:", "",
              "| setting | policy | goal | ended | CAVs | changes chosen | not allowed by the mask | refused by the "
              "shield | last row of those that missed (counts) |", "|---|---|---|---|---|---|---|---|---|"]
    for key, groups in changes.items():
        for (goal, ended), rows in sorted(groups.items()):
            c = np.asarray([r[:3] for r in rows], float)
            last = [r[3] for r in rows if r[3] is not None]
            where = ", ".join(f"{row}: {last.count(row)}" for row in sorted(set(last))) if ended == "missed" else ""
            lines.append(f"| {key} | {goal} | {ended} | {len(rows)} | {c[:, 0].mean():.2f} | {c[:, 1].mean():.2f} | "
                         f"{c[:, 2].mean():.2f} | {where} |")
    lines += ["", "Failures of the learned policies, all runs together, by each CAV's goal:", "",
              "| setting | policy | goal | CAVs | " + " | ".join(STATUS.values()) + " |",
              "|---|---|---|---|" + "---|" * len(STATUS)]
    for setting, counts in failures.items():
        for goal in sorted({g for g, _ in counts}):
            lines.append(f"| {setting} | {goal} | {counts[(goal, 'CAVs')]} | " +
                         " | ".join(str(counts.get((goal, s), 0)) for s in STATUS.values()) + " |")
    return "\n".join(lines) + "\n"


def against_sumo(rows: dict[str, dict[str, list[dict]]], reference_setting: dict[str, str]) -> list[str]:
    """Each learned policy against SUMO's driver on the same episodes: per run and episode, the learned run's success
    and speed less SUMO's on that episode; their mean over runs and episodes with the 95% bootstrap CI over seeds x
    episodes (:func:`gitsr.experiments.stats.stratified_bootstrap_ci`: the spread between training seeds and between
    scenarios), and on how many episodes the runs' mean speed is above SUMO's (a tie is not).

    ``reference_setting``: setting -> the setting whose SUMO run has its traffic (a setting that changes only the
    learned system, e.g. no shield, has the base row's; :func:`jobs_for`). A policy any of whose runs are not on
    SUMO's episodes (other seeds, another count), or a setting without a SUMO run, is named, not paired. Where SUMO's
    driver ran nowhere (``--references`` without ``sumo``), one line says so."""
    from gitsr.experiments.stats import stratified_bootstrap_ci

    if not any("sumo" in kinds for kinds in rows.values()):
        return ["", "No learned policy is compared with SUMO's driver episode by episode: SUMO's driver was not run "
                "here (--references without sumo)."]
    out: list[str] = []
    for setting, kinds in rows.items():
        learned = sorted(k for k in kinds if k not in REFERENCES)
        ref_setting = reference_setting.get(setting, setting)
        if "sumo" not in rows.get(ref_setting, {}):
            out += [f"| {setting} | {kind} | not paired: no SUMO run on this setting's traffic | - | - | - |"
                    for kind in learned]
            continue
        ref = rows[ref_setting]["sumo"][0]["per_episode"]
        seeds = [e.get("seed") for e in ref]
        shown = setting if ref_setting == setting else f"{setting} (SUMO's run: {ref_setting})"
        for kind in learned:
            results = kinds[kind]
            if any([e.get("seed") for e in r["per_episode"]] != seeds for r in results):
                out.append(f"| {shown} | {kind} | not paired: its episodes are not SUMO's driver's | - | - | - |")
                continue
            cells, ours, theirs = [], {}, {}
            for metric, digits in (("success_rate", 3), ("mean_speed", 2)):
                ours[metric] = np.asarray([[e[metric] for e in r["per_episode"]] for r in results], float)  # runs x eps
                theirs[metric] = np.asarray([e[metric] for e in ref], float)
                diff = ours[metric] - theirs[metric]
                lo, hi = stratified_bootstrap_ci(diff)
                cells.append(f"{diff.mean():+.{digits}f} [{lo:+.{digits}f}, {hi:+.{digits}f}]")
            faster = int((ours["mean_speed"].mean(0) > theirs["mean_speed"]).sum())
            out.append(f"| {shown} | {kind} | {len(results)} x {len(ref)} | {cells[0]} | {cells[1]} | "
                       f"{faster} of {len(ref)} |")
    return ["", "Against SUMO's driver on the same episodes: each learned run's episode less SUMO's on it, the mean "
            "over runs and episodes [95% bootstrap CI over seeds x episodes]; a setting that changes only the learned "
            "system is paired with the SUMO run on its traffic (named):", "",
            "| setting | policy | runs x episodes | success - SUMO's | speed - SUMO's (m/s) | episodes faster "
            "(the runs' mean) |", "|---|---|---|---|---|---|", *out]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("experiment", type=Path, nargs="+",
                        help="an experiment's results folder, runs/experiments/<name>; or several, whose trials "
                             "(distinct names, one configuration but the seed) are tabulated as one population")
    parser.add_argument("--seed", type=int, required=True, help="the first evaluation seed")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--output", type=Path, required=True)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--references", nargs="*", choices=REFERENCES, default=list(REFERENCES),
                        help="the reference policies to run beside (default all)")
    parser.add_argument("--checkpoint", type=checkpoint_name, default="last",
                        help="each trial's checkpoints/<name>.ckpt: last (default), best (an experiment's validation "
                             "kept it), selected (scripts/select_checkpoints.py chose it) or episode-<e>")
    parser.add_argument("--settings", type=json.loads, default=None,
                        help="a JSON object, name -> env arguments, instead of the built-in settings")
    add_speed_margin_argument(parser, "each trial's greedy policy (gitsr.evaluation.GreedyPolicy)")
    args = parser.parse_args(argv)
    speed_margin_from_flag(args.speed_margin)
    try:
        check_seeds(args.seed, args.episodes)
    except ValueError as e:
        raise SystemExit(f"--seed/--episodes: {e}") from None
    args.output.mkdir(parents=True, exist_ok=True)
    jobs = jobs_for(args.experiment, args.seed, args.episodes, args.output, args.settings or SETTINGS, args.checkpoint,
                    tuple(args.references), args.speed_margin)
    run_all(jobs, args.jobs)
    summary = summarise(jobs)
    margin = f", speed margin {args.speed_margin}" if args.speed_margin else ""
    (args.output / "summary.md").write_text(f"Seeds {args.seed}-{args.seed + args.episodes - 1}, "
                                            f"{', '.join(map(str, args.experiment))}{margin}\n\n" + summary)
    print(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
