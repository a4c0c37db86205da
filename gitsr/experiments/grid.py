"""An experiment: a grid of recipes x seeds trained on Ray, then evaluated with the reference policies.

Each trial is one ``gitsr fit`` in its own process (libsumo: one simulation per process),
scheduled as a Ray task with ``cpus_per_trial`` CPUs: a local Ray runs as many trials at once as
the cores allow; given the ``address`` of a running Ray cluster, the same grid spreads over it
(each node needs this package installed). A trial that fails is retried ``max_retries`` times,
then reported; the others go on. Every attempt at a trial (a retry, a re-run after an
interruption) starts from an empty trial folder, so what is evaluated is always the model that
attempt trained. A trial that finished (``done.json``) is skipped on re-run only if it ran the
same configuration (recipe file contents, seed, overrides, evaluation settings); a changed
configuration is refused, naming the trials and what changed.

Layout of ``<root>/<name>/``::

    experiment.yaml                 the config as run
    summary.json                    every trial's status
    trials/<recipe>-seed<k>/        trial.yaml, fit.log, checkpoints/, csv/ (metrics.csv),
                                    wandb/ (its own offline W&B run), eval.json, done.json
    reference/<policy>.json         the random and SUMO-native policies on the same seeds
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from gitsr import recipes

__all__ = ["ExperimentConfig", "Trial", "run_experiment", "RECIPES_DIR"]

RECIPES_DIR = recipes.FOLDER
CONFIGS_DIR = Path(__file__).resolve().parent / "configs"  # the shipped experiments: paper, reduced, smoke


@dataclass
class ExperimentConfig:
    """What an ``experiments/<name>.yaml`` holds.

    Args:
        name: the experiment folder under ``root``.
        recipes: names of shipped recipes (``gitsr``) or paths to recipe files.
        seeds: a trial per recipe and seed (``seed_everything`` and ``data.seed``).
        overrides: LightningCLI arguments for every trial, e.g. ``{"trainer.max_epochs": 300}``.
        eval_episodes: greedy evaluation episodes per trained policy and per reference policy.
        eval_seed: first evaluation seed (held out: training seeds are >= 2**30).
        eval_env_kwargs: env arguments of every evaluation (trials and references), updating the ones a
            trial trained with: e.g. ``{w_success: 0.0}`` scores a policy trained with an extra reward
            term under the paper's reward, as the references are (default none).
        references: reference policies to evaluate (``random``, ``sumo``, ``keep``), on the task
            the overrides give the trials (``data.env_id``, ``data.env_kwargs``).
        root: where experiment folders go (default ``runs/experiments``).
        address: a running Ray cluster's address; ``None`` starts a local Ray.
        cpus_per_trial: CPUs (and torch threads) per trial.
        max_retries: retries of a failed trial.
    """

    name: str
    recipes: list[str]
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    overrides: dict[str, Any] = field(default_factory=dict)
    eval_episodes: int = 20
    eval_seed: int = 0
    eval_env_kwargs: dict[str, Any] = field(default_factory=dict)
    references: list[str] = field(default_factory=lambda: ["random", "sumo", "keep"])
    root: str = "runs/experiments"
    address: str | None = None
    cpus_per_trial: int = 1
    max_retries: int = 1

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "ExperimentConfig":
        """Read an experiment file; a bare name (``smoke``) is one of the shipped ones."""
        shipped = CONFIGS_DIR / f"{path}.yaml"
        if not Path(path).is_file() and "/" not in str(path) and shipped.is_file():
            path = shipped
        try:
            data = yaml.safe_load(Path(path).read_text())
        except yaml.YAMLError as exc:
            where = getattr(exc, "problem_mark", None)
            line = f" at line {where.line + 1}" if where is not None else ""
            raise ValueError(f"{path}: not valid YAML{line}: {getattr(exc, 'problem', None) or exc}") from None
        data = {} if data is None else data
        if not isinstance(data, dict):
            raise ValueError(f"{path}: an experiment is a mapping of keys, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{path}: unknown keys {unknown}; known: {sorted(known)}")
        missing = [k for k in ("name", "recipes") if k not in data]
        if missing:
            raise ValueError(f"{path}: missing {missing}")
        _check_types(path, data)
        cfg = cls(**data)
        if not cfg.recipes or not cfg.seeds:
            raise ValueError(f"{path}: recipes and seeds must not be empty")
        policies = ["random", "sumo", "keep"]
        bad = [r for r in cfg.references if r not in policies]
        if bad:
            raise ValueError(f"{path}: unknown reference policies {bad}; known: {policies}")
        for recipe in cfg.recipes:
            cfg.recipe_path(recipe)  # fails early, naming the recipe
        names: dict[str, str] = {}
        for recipe in cfg.recipes:
            name = Path(recipe).stem
            if name in names:
                raise ValueError(f"{path}: recipes {names[name]!r} and {recipe!r} would share the trial folders "
                                 f"'{name}-seed*': give each recipe file its own name")
            names[name] = recipe
        if len(set(cfg.seeds)) != len(cfg.seeds):
            raise ValueError(f"{path}: seeds {cfg.seeds} repeat a seed")
        return cfg

    def recipe_path(self, recipe: str) -> Path:
        path = Path(recipes.resolve(recipe))
        if not path.is_file():
            raise ValueError(f"no recipe {recipe!r} (neither a file nor one of the shipped {recipes.names()})")
        return path.resolve()

    @property
    def folder(self) -> Path:
        return Path(self.root) / self.name


def _check_types(path, data: dict) -> None:
    """One line naming the file and key of a value of the wrong type."""
    def is_int(v):
        return isinstance(v, int) and not isinstance(v, bool)

    checks = {
        "name": (lambda v: isinstance(v, str) and v and "/" not in v, "a folder name"),
        "recipes": (lambda v: isinstance(v, list) and all(isinstance(r, str) for r in v), "a list of recipe names"),
        "seeds": (lambda v: isinstance(v, list) and all(is_int(x) for x in v), "a list of integers"),
        "overrides": (lambda v: isinstance(v, dict), "a mapping of LightningCLI arguments"),
        "eval_episodes": (lambda v: is_int(v) and v >= 1, "an integer >= 1"),
        "eval_seed": (lambda v: is_int(v) and v >= 0, "an integer >= 0"),
        "eval_env_kwargs": (lambda v: isinstance(v, dict), "a mapping of env arguments"),
        "references": (lambda v: isinstance(v, list) and all(isinstance(r, str) for r in v), "a list of names"),
        "root": (lambda v: isinstance(v, str) and v, "a folder"),
        "address": (lambda v: v is None or isinstance(v, str), "a Ray address"),
        "cpus_per_trial": (lambda v: is_int(v) and v >= 1, "an integer >= 1"),
        "max_retries": (lambda v: is_int(v) and v >= 0, "an integer >= 0"),
    }
    for key, value in data.items():
        ok, want = checks[key]
        if not ok(value):
            raise ValueError(f"{path}: {key} must be {want}, got {value!r}")


@dataclass(frozen=True)
class Trial:
    recipe: str
    seed: int

    @property
    def name(self) -> str:
        return f"{Path(self.recipe).stem}-seed{self.seed}"


def trial_fingerprint(cfg: ExperimentConfig, trial: Trial) -> dict:
    """What decides a trial's result: a finished trial is reused only if this is unchanged."""
    recipe = cfg.recipe_path(trial.recipe)
    return {"recipe": str(recipe), "recipe_sha256": hashlib.sha256(recipe.read_bytes()).hexdigest(),
            "seed": trial.seed, "overrides": {str(k): v for k, v in cfg.overrides.items()},
            "eval_episodes": cfg.eval_episodes, "eval_seed": cfg.eval_seed,
            # only when set: the fingerprints of trials run before the key existed stay valid
            **({"eval_env_kwargs": cfg.eval_env_kwargs} if cfg.eval_env_kwargs else {})}


def _changes(before: dict | None, now: dict) -> list[str]:
    if not isinstance(before, dict):
        return ["(no configuration recorded)"]
    return [f"{k}: {before.get(k)!r} -> {now[k]!r}" for k in now if before.get(k) != now[k]]


def _trial_config(folder: Path, trial: Trial) -> dict:
    """Per-trial trainer settings: its own W&B offline run and a CSV metrics file (the checkpoint callback
    is appended on the command line, see :func:`run_trial`)."""
    return {"trainer": {
        "default_root_dir": str(folder),
        "enable_progress_bar": False,
        "logger": [
            {"class_path": "lightning.pytorch.loggers.WandbLogger",
             "init_args": {"project": "gitsr", "save_dir": str(folder), "offline": True, "name": trial.name}},
            {"class_path": "lightning.pytorch.loggers.CSVLogger",
             "init_args": {"save_dir": str(folder), "name": "csv", "version": 0}},
        ],
    }}


def _evaluate(cfg: ExperimentConfig, who: list[str], out: Path, what: str, env: dict | None = None) -> None:
    """``gitsr evaluate`` of a checkpoint or reference policy on the experiment's held-out seeds."""
    if cfg.eval_env_kwargs and "--env-kwargs" not in who:
        who = [*who, "--env-kwargs", json.dumps(cfg.eval_env_kwargs)]
    proc = subprocess.run([sys.executable, "-m", "gitsr.cli", "evaluate", *who, "--episodes", str(cfg.eval_episodes),
                           "--seed", str(cfg.eval_seed), "--per-episode", "--output", str(out)],
                          capture_output=True, text=True, env=env, cwd=out.parent.parent)  # never a folder holding gitsr/
    if proc.returncode != 0:
        raise RuntimeError(f"{what}: evaluation failed:\n{proc.stderr[-2000:]}")


def run_trial(cfg: ExperimentConfig, trial: Trial) -> dict:
    """Train and evaluate one trial in subprocesses; raise on failure (Ray retries).

    Each attempt starts from an empty trial folder: an interrupted or failed attempt's
    checkpoints, logs and evaluation never mix with this one's.
    """
    folder = (cfg.folder / "trials" / trial.name).resolve()
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    (folder / "trial.yaml").write_text(yaml.safe_dump(_trial_config(folder, trial)))
    args = [sys.executable, "-m", "gitsr.cli", "fit", "--config", str(cfg.recipe_path(trial.recipe)),
            "--config", str(folder / "trial.yaml"), f"--seed_everything={trial.seed}", f"--data.seed={trial.seed}",
            f"--torch_threads={cfg.cpus_per_trial}",
            # appended on the command line, so that a recipe's own callbacks (e.g. InitFromCheckpoint) stay
            "--trainer.callbacks+=gitsr.rl.checkpoint.EpisodeCheckpoint",
            f"--trainer.callbacks.dirpath={folder / 'checkpoints'}"]
    args += [f"--{k}={v}" for k, v in cfg.overrides.items()]
    env = {**os.environ, "OMP_NUM_THREADS": str(cfg.cpus_per_trial)}
    start = time.time()
    with open(folder / "fit.log", "w") as log:
        # cwd is the trials/ folder: python -m puts the cwd on sys.path, and a trial folder holds a
        # "gitsr/" run folder (W&B project) that would shadow the package on a retry
        proc = subprocess.run(args, stdout=log, stderr=subprocess.STDOUT, cwd=folder.parent, env=env)
    if proc.returncode != 0:
        tail = (folder / "fit.log").read_text()[-2000:]
        raise RuntimeError(f"trial {trial.name}: gitsr fit exited with {proc.returncode}:\n{tail}")
    last = folder / "checkpoints" / "last.ckpt"
    if not last.is_file():
        raise RuntimeError(f"trial {trial.name}: gitsr fit exited 0 but wrote no {last}")
    _evaluate(cfg, ["--checkpoint", str(last)], folder / "eval.json", f"trial {trial.name}", env=env)
    done = {"trial": trial.name, "recipe": trial.recipe, "seed": trial.seed, "seconds": time.time() - start,
            "config": trial_fingerprint(cfg, trial)}
    (folder / "done.json").write_text(json.dumps(done))
    return done


def reference_env_kwargs(cfg: ExperimentConfig) -> dict:
    """The env arguments of the reference policies: the trials' (``data.env_kwargs`` of the overrides),
    updated by ``eval_env_kwargs``."""
    kwargs = cfg.overrides.get("data.env_kwargs", {})
    kwargs = yaml.safe_load(kwargs) if isinstance(kwargs, str) else dict(kwargs)
    return {**kwargs, **cfg.eval_env_kwargs}


def run_reference(cfg: ExperimentConfig, policy: str) -> dict:
    out = (cfg.folder / "reference" / f"{policy}.json").resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    who = ["--policy", policy]
    # on the trials' task: the env the overrides give them (the recipes' default otherwise)
    if "data.env_id" in cfg.overrides:
        who += ["--env", str(cfg.overrides["data.env_id"])]
    kwargs = reference_env_kwargs(cfg)
    if kwargs:
        who += ["--env-kwargs", json.dumps(kwargs)]
    _evaluate(cfg, who, out, f"reference {policy}")
    return {"reference": policy}


def run_experiment(cfg: ExperimentConfig) -> dict:
    """Run every unfinished trial and reference on Ray; write and return ``summary.json``."""
    import ray

    trials = [Trial(str(r), int(s)) for r in cfg.recipes for s in cfg.seeds]
    status: dict[str, dict] = {}
    todo, changed = [], []
    for t in trials:
        done = cfg.folder / "trials" / t.name / "done.json"
        if not done.is_file():
            todo.append(t)
            continue
        try:
            before = json.loads(done.read_text()).get("config")
        except (OSError, ValueError, AttributeError):
            before = None
        diff = _changes(before, trial_fingerprint(cfg, t))
        if diff:
            changed.append(f"{t.name} ({'; '.join(diff)})")
        else:
            status[t.name] = {"status": "skipped (finished before)"}
    refs = []
    for p in cfg.references:
        out = cfg.folder / "reference" / f"{p}.json"
        try:
            ran = json.loads(out.read_text()) if out.is_file() else None
        except (OSError, ValueError):
            ran = None
        if ran is None:
            refs.append(p)
        elif (ran.get("episodes"), ran.get("seed")) != (cfg.eval_episodes, cfg.eval_seed):
            changed.append(f"reference/{p} (evaluated on {ran.get('episodes')} episodes from seed {ran.get('seed')})")
        elif {k: v for k, v in (ran.get("env_kwargs") or {}).items() if k != "cav_control"} != reference_env_kwargs(cfg):
            changed.append(f"reference/{p} (evaluated with env arguments {ran.get('env_kwargs')})")
    if changed:
        raise ValueError(f"{cfg.folder} holds results of another configuration: {', '.join(changed)}. Give the "
                         "experiment a new name, or delete those folders to re-run them")
    cfg.folder.mkdir(parents=True, exist_ok=True)
    (cfg.folder / "experiment.yaml").write_text(yaml.safe_dump(asdict(cfg), sort_keys=False))
    if todo or refs:
        started = not ray.is_initialized()
        if started and cfg.address:
            ray.init(address=cfg.address, log_to_driver=False)
        elif started:
            ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
        options = {"num_cpus": cfg.cpus_per_trial, "max_retries": cfg.max_retries, "retry_exceptions": True}
        trial_task = ray.remote(run_trial).options(**options)
        ref_task = ray.remote(run_reference).options(**options)
        pending = {trial_task.remote(cfg, t): t.name for t in todo}
        pending.update({ref_task.remote(cfg, p): f"reference/{p}" for p in refs})
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            name = pending.pop(ready[0])
            try:
                ray.get(ready[0])
                status[name] = {"status": "finished"}
            except Exception as exc:  # reported; the other trials go on
                status[name] = {"status": "failed", "error": str(exc)[-2000:]}
            print(f"[gitsr experiment] {name}: {status[name]['status']}", flush=True)
        if started:
            ray.shutdown()
    summary = {"experiment": cfg.name, "folder": str(cfg.folder), "trials": status}
    (cfg.folder / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
