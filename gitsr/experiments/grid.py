"""An experiment: a grid of recipes x seeds trained on Ray, then evaluated with the reference policies.

Each trial is one ``gitsr fit`` in its own process (libsumo: one simulation per process),
scheduled as a Ray task with ``cpus_per_trial`` CPUs (and ``gpus_per_trial`` GPUs): a local Ray runs as
many trials at once as the cores allow; given the ``address`` of a running Ray cluster, the same grid
spreads over it (each node needs this package installed, nothing else: the recipes travel with the trials).

Results come home from any node. A trial works in a scratch folder of the node that runs it, and its
outputs reach the experiment's storage (:mod:`gitsr.experiments.storage`, ``pyarrow.fs``): the driver's
folder ``<root>/<name>`` by default (a node that does not see it writes through the driver's node), or
``storage`` (a URI, ``s3://bucket/path``, or a folder every node shares). While it trains, each new
``last.ckpt`` (every ``checkpoint_every`` episodes) is copied to ``trials/<trial>/resume/``; an attempt
cut short (a failure, a lost node, an interrupted run) is retried ``max_retries`` times, and a retry, on
whichever node, resumes from there. Only a finished attempt's outputs are written to the trial's folder
(what was there before, but ``resume/``, is removed first), ``done.json`` last, so a trial's partial
outputs never mix with a retry's. A trial that finished is skipped on re-run only if it ran the same
configuration (recipe file contents, seed, overrides, evaluation settings); a changed configuration is
refused, naming the trials and what changed.

Every trial's ``gitsr fit`` arguments are parsed by ``gitsr fit``'s own parser, and every evaluation's env
arguments checked against the env class, before anything trains or Ray starts. One run at a time writes an
experiment: a second run of it from the same machine is refused while the first holds ``<root>/<name>/.lock``.

Layout of the storage folder (``<root>/<name>/`` or ``<storage>/<name>/``)::

    experiment.yaml                 the config as run
    summary.json                    every trial's status
    trials/<recipe>-seed<k>/        trial.yaml, recipe.yaml, fit.log, checkpoints/, csv/ (metrics.csv),
                                    wandb/ (its own offline W&B run), eval.json, done.json
    trials/<recipe>-seed<k>/resume/ while it trains: last.ckpt, metrics.csv, fit.log, meta.json
    reference/<policy>.json         the random and SUMO-native policies on the same seeds
"""

from __future__ import annotations

import csv
import fcntl
import functools
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import IO, Any, Callable, Iterator

import yaml

from gitsr import recipes
from gitsr.experiments.storage import Storage, StorageSpec, is_uri

__all__ = ["ExperimentConfig", "Trial", "run_experiment", "evaluation_env", "check_trials", "check_resources",
           "experiment_lock", "storage_spec", "RECIPES_DIR"]

RECIPES_DIR = recipes.FOLDER
CONFIGS_DIR = Path(__file__).resolve().parent / "configs"  # the shipped experiments: paper, reduced, smoke


@dataclass
class ExperimentConfig:
    """What an ``experiments/<name>.yaml`` holds.

    Args:
        name: the experiment folder under ``root``.
        recipes: names of shipped recipes (``gitsr``) or paths to recipe files.
        base: a recipe every trial starts from, of which each of ``recipes`` replaces only the ``take`` keys
            (default ``None``: each trial runs its recipe as it is). With ``base: driver`` and ``take:
            [model.q_network.init_args.branches]``, the trials differ from ``driver`` only in the representation
            (the branches) of each recipe; the composed file is each trial's ``recipe.yaml``.
        take: dotted keys of the recipes' YAML (``model.q_network.init_args.branches``), each replacing the
            base's value as a whole (no merge of mappings: a ``class_path`` never keeps another class's
            ``init_args``); every recipe and the base must hold each key. Only with ``base``.
        seeds: a trial per recipe and seed (``seed_everything`` and ``data.seed``).
        overrides: LightningCLI arguments for every trial, e.g. ``{"trainer.max_epochs": 300}``.
        eval_episodes: greedy evaluation episodes per trained policy and per reference policy.
        eval_seed: first evaluation seed (held out: training seeds are >= 2**30).
        eval_env_kwargs: env arguments of every evaluation (trials and references), updating the ones a
            trial trained with: e.g. ``{w_success: 0.0}`` scores a policy trained with an extra reward
            term under the paper's reward, as the references are (default none).
        references: reference policies to evaluate (``random``, ``sumo``, ``keep``), on the task
            the overrides give the trials (``data.env_id``, ``data.env_kwargs`` or ``data.env_kwargs.<key>``)
            and ``eval_env_kwargs``: the env of :func:`evaluation_env`, which the trials are evaluated on too.
        root: where experiment folders go (default ``runs/experiments``), on the machine that runs
            ``gitsr experiment``.
        storage: where the results go instead: a URI ``pyarrow.fs`` opens (``s3://bucket/path``,
            ``gs://bucket/path``, ``hdfs://...``) or a folder; the experiment is ``<storage>/<name>``
            (default ``None``: ``<root>/<name>``; the lock stays there).
        address: a running Ray cluster's address; ``None`` starts a local Ray.
        cpus_per_trial: CPUs (and torch threads) per trial.
        gpus_per_trial: GPUs per trial, fractional to share one (``0.5``: two trials a GPU); the trial's
            ``gitsr fit`` sees only the GPUs Ray gave it (``CUDA_VISIBLE_DEVICES``), which
            ``accelerator: auto`` then uses (default ``0``: none, and none visible).
        checkpoint_every: training episodes between the ``last.ckpt`` a retry resumes from (default ``10``).
        max_retries: retries of a failed trial (a lost node's trials are retried as often).
        validation: :class:`gitsr.rl.Validation` arguments for every trial (``every_n_episodes``, ``episodes``,
            ``seed``, ``monitor``, ``mode``, ``save_best``, ``save_each``, ``env_kwargs``): held-out greedy episodes
            during training, each validation's means appended to the trial's ``validation.jsonl`` (held-out learning
            curves: ``scripts/sample_efficiency.py``) and ``best.ckpt`` beside ``last.ckpt`` (with ``save_each``,
            every validation's ``episode-<e>.ckpt`` too; a retry resumed on another node has only those its own
            attempt saved). The
            trial's evaluation scores ``last.ckpt`` unless ``eval_checkpoint`` says otherwise (default ``None``:
            no validation during training).
        eval_checkpoint: which checkpoint of a trial is evaluated: ``"last"`` (default, the end of training) or
            ``"best"`` (``best.ckpt``, the one the ``validation`` kept by its ``monitor``: a selection on the
            validation's seeds, so choose them apart from ``eval_seed``'s range).
    """

    name: str
    recipes: list[str]
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    base: str | None = None
    take: list[str] = field(default_factory=list)
    overrides: dict[str, Any] = field(default_factory=dict)
    eval_episodes: int = 20
    eval_seed: int = 0
    eval_env_kwargs: dict[str, Any] = field(default_factory=dict)
    references: list[str] = field(default_factory=lambda: ["random", "sumo", "keep"])
    root: str = "runs/experiments"
    storage: str | None = None
    address: str | None = None
    cpus_per_trial: int = 1
    gpus_per_trial: float = 0.0
    checkpoint_every: int = 10
    max_retries: int = 1
    validation: dict[str, Any] | None = None
    eval_checkpoint: str = "last"

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "ExperimentConfig":
        """Read an experiment file; a bare name (``smoke``) is one of the shipped ones."""
        path, data = read_config(path, cls, "an experiment", ("name", "recipes"))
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
        if (cfg.base is None) != (not cfg.take):
            raise ValueError(f"{path}: base and take go together (the keys each recipe gives the base), got base "
                             f"{cfg.base!r} and take {cfg.take!r}")
        if cfg.base is not None:
            for recipe in cfg.recipes:
                try:
                    cfg.recipe_text(recipe)  # every key in the base and each recipe
                except ValueError as exc:
                    raise ValueError(f"{path}: {exc}") from None
        names: dict[str, str] = {}
        for recipe in cfg.recipes:
            name = Path(recipe).stem
            if name in names:
                raise ValueError(f"{path}: recipes {names[name]!r} and {recipe!r} would share the trial folders "
                                 f"'{name}-seed*': give each recipe file its own name")
            names[name] = recipe
        if len(set(cfg.seeds)) != len(cfg.seeds):
            raise ValueError(f"{path}: seeds {cfg.seeds} repeat a seed")
        if cfg.eval_checkpoint == "best" and (cfg.validation is None or cfg.validation.get("save_best") is False):
            raise ValueError(f"{path}: eval_checkpoint 'best' needs a validation that keeps best.ckpt (validation "
                             f"without save_best: false), got validation {cfg.validation!r}")
        if cfg.validation is not None:
            from gitsr.rl import Validation

            try:  # its own checks (a range, a metric, an unknown argument), before any trial
                Validation(**cfg.validation)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{path}: validation: {exc}") from None
        return cfg

    def recipe_path(self, recipe: str) -> Path:
        path = Path(recipes.resolve(recipe))
        if not path.is_file():
            raise ValueError(f"no recipe {recipe!r} (neither a file nor one of the shipped {recipes.names()})")
        return path.resolve()

    def recipe_text(self, recipe: str) -> str:
        """What a trial of ``recipe`` runs: the recipe file's text, or, with ``base``, the base recipe with each
        ``take`` key's value from ``recipe``."""
        path = self.recipe_path(recipe)
        if self.base is None:
            return path.read_text()
        base_path = self.recipe_path(self.base)
        composed = _yaml_mapping(base_path)
        given = _yaml_mapping(path)
        for key in self.take:
            value = _dotted(given, key, f"recipe {recipe!r} ({path})")
            *parents, last = key.split(".")
            _dotted(composed, key, f"base {self.base!r} ({base_path})")  # replaced, never added
            node = composed
            for part in parents:
                node = node[part]
            node[last] = value
        header = f"# composed by experiment {self.name}: {base_path} with {', '.join(self.take)} from {path}\n"
        return header + yaml.safe_dump(composed, sort_keys=False)

    @property
    def folder(self) -> Path:
        """The local folder: the experiment's results unless ``storage`` is given, and its lock."""
        return Path(self.root) / self.name

    @property
    def location(self) -> str:
        """Where the results are (:func:`results_location`)."""
        return results_location(self.root, self.storage, self.name)


def read_config(path: str | os.PathLike, cls: type, what: str, required: tuple[str, ...]) -> tuple[Path, dict]:
    """``(path, mapping)`` of a config file for dataclass ``cls`` (a bare name: one of the shipped ones), refused in
    one line naming the file: not readable, not YAML (with the line), not a mapping, an unknown or a missing key."""
    shipped = CONFIGS_DIR / f"{path}.yaml"
    if not Path(path).is_file() and "/" not in str(path) and shipped.is_file():
        path = shipped
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        where = getattr(exc, "problem_mark", None)
        line = f" at line {where.line + 1}" if where is not None else ""
        raise ValueError(f"{path}: not valid YAML{line}: {getattr(exc, 'problem', None) or exc}") from None
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ValueError(f"{path}: {what} is a mapping of keys, got {type(data).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{path}: unknown keys {unknown}; known: {sorted(known)}")
    missing = [k for k in required if k not in data]
    if missing:
        raise ValueError(f"{path}: missing {missing}")
    return path, data


def results_location(root: str, storage: str | None, name: str) -> str:
    """Where an experiment's (or a search's) results are: ``<storage>/<name>`` (a URI, or a folder made absolute),
    else ``<root>/<name>`` on this machine (absolute)."""
    if storage is None:
        return str((Path(root) / name).resolve())
    if is_uri(storage):
        return f"{storage.rstrip('/')}/{name}"
    return str((Path(storage) / name).resolve())


def is_folder_name(name: Any) -> bool:
    """One plain folder name: ``<root>/<name>`` stays inside ``root`` (no ``..``, ``/``, absolute path or empty)."""
    return (isinstance(name, str) and name not in ("", ".", "..") and not any(c in name for c in "/\\\0")
            and Path(name).name == name)


def is_gpu_share(value: Any) -> bool:
    """A trial's GPUs as Ray takes them: a fraction of one GPU (``0.5``), or whole GPUs (``2``); ``0``: none."""
    return (isinstance(value, int | float) and not isinstance(value, bool) and 0 <= value
            and (value <= 1 or float(value).is_integer()))


def _yaml_mapping(path: Path) -> dict:
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a recipe must be a YAML mapping, got {type(data).__name__}")
    return data


def _dotted(data: dict, key: str, where: str) -> Any:
    """``data``'s value at a dotted ``key`` (``model.q_network.init_args.branches``), or a ValueError naming it."""
    node: Any = data
    for depth, part in enumerate(key.split(".")):
        if not isinstance(node, dict) or part not in node:
            have = sorted(node) if isinstance(node, dict) else type(node).__name__
            raise ValueError(f"{where} has no {key} (no {'.'.join(key.split('.')[:depth + 1])}; there: {have})")
        node = node[part]
    return node


def _check_types(path, data: dict) -> None:
    """One line naming the file and key of a value of the wrong type."""
    def is_int(v):
        return isinstance(v, int) and not isinstance(v, bool)

    checks = {
        "name": (is_folder_name, "one plain folder name (no '/', not '.' or '..')"),
        "recipes": (lambda v: isinstance(v, list) and all(isinstance(r, str) for r in v), "a list of recipe names"),
        "seeds": (lambda v: isinstance(v, list) and all(is_int(x) for x in v), "a list of integers"),
        "base": (lambda v: v is None or (isinstance(v, str) and v), "null or a recipe name"),
        "take": (lambda v: isinstance(v, list) and all(isinstance(k, str) and k and "" not in k.split(".")
                                                       for k in v), "a list of dotted keys (model.q_network)"),
        "overrides": (lambda v: isinstance(v, dict), "a mapping of LightningCLI arguments"),
        "eval_episodes": (lambda v: is_int(v) and v >= 1, "an integer >= 1"),
        "eval_seed": (lambda v: is_int(v) and v >= 0, "an integer >= 0"),
        "eval_env_kwargs": (lambda v: isinstance(v, dict), "a mapping of env arguments"),
        "references": (lambda v: isinstance(v, list) and all(isinstance(r, str) for r in v), "a list of names"),
        "root": (lambda v: isinstance(v, str) and v, "a folder"),
        "storage": (lambda v: v is None or (isinstance(v, str) and v), "a URI (s3://bucket/path) or a folder"),
        "address": (lambda v: v is None or isinstance(v, str), "a Ray address"),
        "cpus_per_trial": (lambda v: is_int(v) and v >= 1, "an integer >= 1"),
        "gpus_per_trial": (is_gpu_share, "a number >= 0 (a fraction of one GPU, or whole GPUs)"),
        "checkpoint_every": (lambda v: is_int(v) and v >= 1, "an integer >= 1"),
        "max_retries": (lambda v: is_int(v) and v >= 0, "an integer >= 0"),
        "validation": (lambda v: v is None or (isinstance(v, dict) and not {"log_file", "dirpath"} & set(v)),
                       "null or a mapping of gitsr.rl.Validation arguments but log_file and dirpath (the grid "
                       "sets them: the trial's validation.jsonl and checkpoints/)"),
        "eval_checkpoint": (lambda v: v in ("last", "best"), "'last' or 'best'"),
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
    text = recipe.read_bytes() if cfg.base is None else cfg.recipe_text(trial.recipe).encode()
    fingerprint = {"recipe": str(recipe), "recipe_sha256": hashlib.sha256(text).hexdigest(),
                   "seed": trial.seed, "overrides": {str(k): v for k, v in cfg.overrides.items()},
                   "eval_episodes": cfg.eval_episodes, "eval_seed": cfg.eval_seed,
                   # only when set: the fingerprints of trials run before the key existed stay valid
                   **({"base": str(cfg.recipe_path(cfg.base)), "take": cfg.take} if cfg.base is not None else {}),
                   **({"eval_env_kwargs": cfg.eval_env_kwargs} if cfg.eval_env_kwargs else {}),
                   **({"validation": cfg.validation} if cfg.validation is not None else {}),
                   **({"eval_checkpoint": cfg.eval_checkpoint} if cfg.eval_checkpoint != "last" else {})}
    # as done.json and resume/meta.json hold it (JSON: a tuple is a list, a date a string), so that it compares
    return json.loads(json.dumps(fingerprint, default=str))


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


def _cli_value(value: Any) -> str:
    """An override's value on the ``gitsr fit`` command line: a string as written (e.g. a YAML flow mapping),
    anything else as JSON, which LightningCLI reads as YAML: ``None`` is ``null`` (not the string ``"None"``),
    ``True`` is ``true``, a mapping stays a mapping."""
    return value if isinstance(value, str) else json.dumps(value, default=str)


def _override_args(overrides: dict[str, Any]) -> list[str]:
    return [f"--{k}={_cli_value(v)}" for k, v in overrides.items()]


def _fit_args(cfg: ExperimentConfig, trial: Trial, folder: Path, trial_config: str,
              recipe: Path | None = None) -> list[str]:
    """A trial's ``gitsr fit`` arguments (after ``fit``) but the overrides; ``trial_config`` is its ``trial.yaml``
    (a path, or the YAML text itself); ``recipe`` the recipe file (default: the trial's recipe on this machine)."""
    return ["--config", str(recipe or cfg.recipe_path(trial.recipe)), "--config", trial_config,
            f"--seed_everything={trial.seed}", f"--data.seed={trial.seed}", f"--torch_threads={cfg.cpus_per_trial}",
            # appended on the command line, so that a recipe's own callbacks (e.g. InitFromCheckpoint) stay
            "--trainer.callbacks+=gitsr.rl.checkpoint.EpisodeCheckpoint",
            f"--trainer.callbacks.dirpath={folder / 'checkpoints'}",
            f"--trainer.callbacks.every_n_episodes={cfg.checkpoint_every}",
            *_validation_args(cfg, folder)]


def _validation_args(cfg: ExperimentConfig, folder: Path) -> list[str]:
    """The trial's :class:`gitsr.rl.Validation` callback, after the checkpoint callback (each
    ``--trainer.callbacks.<arg>`` sets the callback appended last)."""
    if cfg.validation is None:
        return []
    init = {**cfg.validation, "log_file": str(folder / "validation.jsonl"), "dirpath": str(folder / "checkpoints")}
    return ["--trainer.callbacks+=gitsr.rl.Validation", *[f"--trainer.callbacks.{k}={_cli_value(v)}"
                                                           for k, v in init.items()]]


def _trial_folder(cfg: ExperimentConfig, trial: Trial) -> Path:
    return (cfg.folder / "trials" / trial.name).resolve()


def evaluation_env(cfg: ExperimentConfig, reference: bool = False) -> tuple[str | None, dict[str, Any]]:
    """``(env id, env arguments)`` of the trials' evaluations: the env the overrides give the trials
    (:func:`_overrides_env`), updated by ``eval_env_kwargs``. With ``reference``, the references' on the same task:
    without what only a learned policy reads (:func:`gitsr.envs.config.reference_env_kwargs`)."""
    env_id, kwargs = _overrides_env(cfg)
    kwargs = {**kwargs, **cfg.eval_env_kwargs}
    return env_id, _reference_kwargs(kwargs) if reference else kwargs


def _reference_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    from gitsr.envs.config import reference_env_kwargs

    return reference_env_kwargs(kwargs)


def _overrides_env(cfg: ExperimentConfig) -> tuple[str | None, dict[str, Any]]:
    """The env the overrides give the trials: ``data.env_id``; ``data.env_kwargs`` as a whole (a mapping or its
    YAML text) and ``data.env_kwargs.<key>``, in their order, as ``gitsr fit`` applies them. The id is ``None``
    where the overrides leave it to the recipes (the default task)."""
    env_id: str | None = None
    kwargs: dict[str, Any] = {}
    prefix = "data.env_kwargs."
    for key, value in cfg.overrides.items():
        key = str(key)
        if key == "data.env_id":
            env_id = None if value is None else str(value)
        elif key == "data.env_kwargs":
            value = _yaml_value(value, key)
            if not isinstance(value, dict | None):
                raise ValueError(f"overrides {key} must be a mapping of env arguments, got {value!r}")
            kwargs = dict(value or {})  # the whole mapping replaces the recipe's
        elif key.startswith(prefix):
            *parents, last = key[len(prefix):].split(".")
            node = kwargs
            for part in parents:  # data.env_kwargs.a.b: a nested mapping
                node = node.setdefault(part, {})
                if not isinstance(node, dict):
                    raise ValueError(f"overrides {key}: data.env_kwargs.{part} is {node!r}, not a mapping")
            node[last] = _yaml_value(value, key)
    return env_id, kwargs


def _yaml_value(value: Any, key: str) -> Any:
    """An override's value as LightningCLI reads it from the command line (a string is YAML)."""
    if not isinstance(value, str):
        return value
    try:
        return yaml.safe_load(value)
    except yaml.YAMLError:
        raise ValueError(f"overrides {key}: {value!r} is not valid YAML") from None


def _env_args(cfg: ExperimentConfig, reference: bool = False) -> list[str]:
    """``gitsr evaluate``'s ``--env`` and ``--env-kwargs`` of :func:`evaluation_env`. For a checkpoint they update the
    env it was trained on, which the overrides already set: the task of the references too."""
    env_id, kwargs = evaluation_env(cfg, reference)
    return [*(["--env", env_id] if env_id else []), *(["--env-kwargs", json.dumps(kwargs)] if kwargs else [])]


def _evaluate(cfg: ExperimentConfig, who: list[str], out: Path, what: str, env: dict | None = None,
              reference: bool = False) -> None:
    """``gitsr evaluate`` of a checkpoint or (``reference``) a reference policy on the experiment's held-out seeds
    and env."""
    who = [*who, *_env_args(cfg, reference)]
    proc = subprocess.run([sys.executable, "-m", "gitsr.cli", "evaluate", *who, "--episodes", str(cfg.eval_episodes),
                           "--seed", str(cfg.eval_seed), "--per-episode", "--output", str(out)],
                          capture_output=True, text=True, env=env, cwd=out.parent.parent,  # never a folder holding gitsr/
                          preexec_fn=_die_with_parent())
    if proc.returncode != 0:
        raise RuntimeError(f"{what}: evaluation failed:\n{proc.stderr[-2000:]}")


def _die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` for a trial's child process: it is killed when the Ray worker that started it dies (a lost
    node, a cancelled task) instead of training on as an orphan (Linux ``PR_SET_PDEATHSIG``; elsewhere ``None``).
    ``prctl`` is looked up here, in the parent; the child only calls it, then checks that its parent is still
    the one that started it (it may have died before the call)."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    prctl, parent = ctypes.CDLL(None, use_errno=True).prctl, os.getpid()

    def preexec() -> None:
        prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
        if os.getppid() != parent:
            os._exit(1)

    return preexec


def run_watched(args: list[str], *, cwd: Path, env: dict, log: IO[str], every: float,
                on_poll: Callable[[], None]) -> int:
    """``args`` in a child process (its output into ``log``; killed with this process: :func:`_die_with_parent`),
    calling ``on_poll`` every ``every`` s while it runs and once after it ended; its exit code. Where ``on_poll``
    raises, or this is interrupted, the child is killed: no orphan trains on."""
    proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, cwd=cwd, env=env, preexec_fn=_die_with_parent())
    try:
        while True:
            time.sleep(every)
            ended = proc.poll() is not None
            on_poll()
            if ended:
                return proc.returncode
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


SCRATCH_PREFIX = "gitsr-scratch-"


@contextmanager
def scratch_folder(label: str) -> Iterator[Path]:
    """A temporary folder of this node for one attempt, removed after it. Its name holds this process's PID: the
    folders of processes that died without removing theirs (a killed node's worker, a search sample Tune
    stopped) are removed here first, so that a node's disk does not fill with dead trials' checkpoints."""
    from gitsr.rl.checkpoint import _alive

    base = Path(tempfile.gettempdir())
    for old in base.glob(f"{SCRATCH_PREFIX}*"):
        pid = old.name[len(SCRATCH_PREFIX):].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            shutil.rmtree(old, ignore_errors=True)
    with tempfile.TemporaryDirectory(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-{label}-") as folder:
        yield Path(folder)


def _node() -> str:
    """This node, as Ray names it (its ID), or the host name outside Ray."""
    try:
        import ray

        if ray.is_initialized():
            return ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - only a label
        pass
    return socket.gethostname()


def _device_env(cfg: ExperimentConfig) -> dict[str, str]:
    """The trial's view of the GPUs: exactly the ones Ray assigned it (none: none visible, so that a CPU trial
    on a GPU node does not take a GPU another trial was given)."""
    try:
        import ray

        ids = [str(i) for i in ray.get_gpu_ids()] if ray.is_initialized() else []
    except Exception:  # noqa: BLE001 - outside a Ray task
        ids = []
    return {"CUDA_VISIBLE_DEVICES": ",".join(ids), "OMP_NUM_THREADS": str(cfg.cpus_per_trial)}


def _read_csv(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _write_csv(path: Path, rows: list[dict]) -> None:
    keys = sorted(set().union(*rows)) if rows else []
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def _up_to_epoch(rows: list[dict], epoch: int) -> list[dict]:
    """The rows logged in episodes ``<= epoch`` (those a checkpoint of that episode holds)."""
    def ep(row: dict) -> float:
        try:
            return float(row.get("epoch") or 0)
        except ValueError:
            return 0.0
    return [r for r in rows if ep(r) <= epoch]


class _Attempt:
    """One attempt at a trial, in a scratch folder of this node; its resume checkpoints and, once it finished,
    its outputs go to the storage's ``trials/<name>/``."""

    POLL_S = 2.0  # how often a new last.ckpt is looked for: a stat call

    def __init__(self, store: Storage, name: str, fingerprint: dict, folder: Path) -> None:
        self.store, self.rel, self.fingerprint, self.folder = store, f"trials/{name}", fingerprint, folder
        self.last = folder / "checkpoints" / "last.ckpt"
        self.best = folder / "checkpoints" / "best.ckpt"  # a Validation's (an experiment's ``validation``)
        self.validations = folder / "validation.jsonl"
        self.prior = folder / ".metrics-before-resume.csv"  # the rows of the attempts this one resumes
        self.metrics = folder / "csv" / "version_0" / "metrics.csv"
        self.log = folder / "fit.log"
        self.seen: tuple | None = None

    def restore(self) -> int | None:
        """The episode a resume checkpoint in storage ends at (downloaded to ``last.ckpt``), or ``None``; the
        earlier attempts' metrics and log are taken over. A resume folder of another configuration is removed."""
        from gitsr.rl.checkpoint import NotACheckpointError, load_checkpoint

        meta = self.store.read_json(f"{self.rel}/resume/meta.json")
        ours = isinstance(meta, dict) and meta.get("config") == self.fingerprint
        data = self.store.read_bytes(f"{self.rel}/resume/last.ckpt") if ours else None  # read only if ours
        if data is None:
            self.store.delete(f"{self.rel}/resume")  # none, or another configuration's: never resumed from
            return None
        self.last.parent.mkdir(parents=True, exist_ok=True)
        self.last.write_bytes(data)
        try:
            epoch = int(load_checkpoint(self.last)["epoch"])
        except (NotACheckpointError, KeyError, TypeError, ValueError):
            self.last.unlink()
            self.store.delete(f"{self.rel}/resume")
            return None
        rows = self.store.read_bytes(f"{self.rel}/resume/metrics.csv")
        if rows is not None:
            self.prior.write_bytes(rows)
            _write_csv(self.prior, _up_to_epoch(_read_csv(self.prior), epoch))
        self._restore_validation(epoch)
        before = self.store.read_bytes(f"{self.rel}/resume/fit.log") or b""
        self.log.write_bytes(before + f"[gitsr experiment] resuming from the checkpoint of episode {epoch + 1}\n"
                                      .encode())
        self.seen = self._stamp()  # not uploaded again
        return epoch

    def _restore_validation(self, epoch: int) -> None:
        """The validations the resume checkpoint of ``epoch`` holds: their records (``validation.jsonl``, which the
        resumed run appends to) and ``best.ckpt`` where it is of that episode or before."""
        from gitsr.rl.checkpoint import NotACheckpointError, load_checkpoint

        records = self.store.read_bytes(f"{self.rel}/resume/validation.jsonl")
        if records is not None:
            kept = []
            for line in records.decode(errors="replace").splitlines():
                try:
                    episode = json.loads(line).get("episode")
                except (json.JSONDecodeError, AttributeError):
                    continue  # a line cut short by the node's end: not a record
                if isinstance(episode, int) and episode <= epoch + 1:
                    kept.append(line)
            self.validations.write_text("".join(line + "\n" for line in kept))
        best = self.store.read_bytes(f"{self.rel}/resume/best.ckpt")
        if best is not None:
            self.best.write_bytes(best)
            try:
                if int(load_checkpoint(self.best)["epoch"]) > epoch:  # of episodes the resumed run trains again
                    self.best.unlink()
            except (NotACheckpointError, KeyError, TypeError, ValueError):
                self.best.unlink()

    def _stamp(self) -> tuple | None:
        try:
            st = self.last.stat()
        except FileNotFoundError:
            return None
        return st.st_mtime_ns, st.st_size

    def merged_metrics(self) -> list[dict]:
        return _read_csv(self.prior) + _read_csv(self.metrics)

    def sync(self) -> None:
        """Copy ``last.ckpt`` to ``resume/`` if it changed (it is replaced atomically: a read gets one whole file),
        with the metrics and log so far. ``meta.json``, which says whose checkpoint it is, is written last: a
        retry resumes only from a checkpoint of this configuration."""
        stamp = self._stamp()
        if stamp is None or stamp == self.seen:
            return
        data = self.last.read_bytes()
        staged = self.folder / ".metrics-snapshot.csv"
        _write_csv(staged, self.merged_metrics())  # rows past the checkpoint's episode are dropped on restore
        self.store.upload(staged, f"{self.rel}/resume/metrics.csv")
        if self.log.is_file():
            self.store.upload(self.log, f"{self.rel}/resume/fit.log")
        for extra in (self.validations, self.best):  # an experiment's validation: its records and best.ckpt
            try:
                self.store.write_bytes(f"{self.rel}/resume/{extra.name}", extra.read_bytes())
            except FileNotFoundError:
                pass
        self.store.write_bytes(f"{self.rel}/resume/last.ckpt", data)
        self.store.write_text(f"{self.rel}/resume/meta.json", json.dumps({"config": self.fingerprint, "node": _node()}))
        self.seen = stamp

    def run(self, args: list[str], env: dict) -> int:
        """``gitsr fit`` in a child process, syncing resume checkpoints until it ends. A sync that fails (the
        storage briefly unreachable) is noted in the log and tried again at the next poll: only the outputs of
        a finished attempt must reach the storage."""
        with open(self.log, "a") as log:
            def sync() -> None:
                try:
                    self.sync()
                except Exception as exc:  # noqa: BLE001 - any storage error: the next poll tries again
                    log.write(f"[gitsr experiment] the resume checkpoint did not reach the storage "
                              f"({_one_line(exc, 300)}); trying again\n")
                    log.flush()

            return run_watched(args, cwd=self.folder.parent, env=env, log=log, every=self.POLL_S, on_poll=sync)

    def publish(self, done: dict) -> None:
        """The finished attempt's outputs into ``trials/<name>/``: what was there is removed first, ``done.json``
        is written last (a trial is finished only with it), and ``resume/`` goes once it is."""
        if self.prior.is_file():  # one metrics file for the whole trial, the resumed episodes included
            _write_csv(self.metrics, self.merged_metrics())
        for stray in (self.prior, self.folder / ".metrics-snapshot.csv"):
            stray.unlink(missing_ok=True)
        for link in [p for p in self.folder.rglob("*") if p.is_symlink()]:  # W&B's latest-run: a second copy
            link.unlink()
        for entry in self.store.listdir(self.rel):
            if entry != "resume":
                self.store.delete(f"{self.rel}/{entry}")
        self.store.upload(self.folder, self.rel)
        self.store.write_text(f"{self.rel}/done.json", json.dumps(done))
        self.store.delete(f"{self.rel}/resume")


def run_trial(cfg: ExperimentConfig, trial: Trial, spec: StorageSpec, recipe_text: str, fingerprint: dict) -> dict:
    """Train and evaluate one trial in subprocesses on this node; its outputs go to the storage; raise on failure
    (Ray retries).

    The recipe travels as text (``recipe.yaml``), so that no node needs the driver's files. An attempt resumes
    from the last resume checkpoint in storage of the same configuration (``fingerprint``); its outputs reach
    the trial's folder only once it finished (:meth:`_Attempt.publish`). A retry of a trial that finished (its
    result lost with its node) returns that result.
    """
    store = spec.open()
    done = store.read_json(f"trials/{trial.name}/done.json")
    if isinstance(done, dict) and done.get("config") == fingerprint:
        return done
    start = time.time()
    with scratch_folder(trial.name) as scratch:
        folder = scratch / trial.name  # cwd is its parent: see _Attempt.run
        folder.mkdir()
        attempt = _Attempt(store, trial.name, fingerprint, folder)
        resumed = attempt.restore()
        (folder / "recipe.yaml").write_text(recipe_text)
        (folder / "trial.yaml").write_text(yaml.safe_dump(_trial_config(folder, trial)))
        args = [sys.executable, "-m", "gitsr.cli", "fit",
                *_fit_args(cfg, trial, folder, str(folder / "trial.yaml"), recipe=folder / "recipe.yaml"),
                *_override_args(cfg.overrides), *([f"--ckpt_path={attempt.last}"] if resumed is not None else [])]
        env = {**os.environ, **_device_env(cfg)}
        code = attempt.run(args, env)
        if code != 0:
            tail = attempt.log.read_text()[-2000:]
            raise RuntimeError(f"trial {trial.name}: gitsr fit exited with {code}:\n{tail}")
        if not attempt.last.is_file():
            raise RuntimeError(f"trial {trial.name}: gitsr fit exited 0 but wrote no {attempt.last.name}")
        attempt.sync()  # the final checkpoint, should the evaluation fail (a storage error here fails the attempt)
        scored = attempt.best if cfg.eval_checkpoint == "best" else attempt.last
        if not scored.is_file():
            raise RuntimeError(f"trial {trial.name}: eval_checkpoint 'best' but the run kept no {scored.name} (no "
                               "validation improved on the one its resume checkpoint recorded)")
        _evaluate(cfg, ["--checkpoint", str(scored)], folder / "eval.json", f"trial {trial.name}", env=env)
        done = {"trial": trial.name, "recipe": trial.recipe, "seed": trial.seed, "seconds": time.time() - start,
                "node": _node(), "resumed_from_episode": None if resumed is None else resumed + 1,
                "gpus": env["CUDA_VISIBLE_DEVICES"], "storage": store.via, "config": fingerprint}
        attempt.publish(done)
    return done


def run_reference(cfg: ExperimentConfig, policy: str, spec: StorageSpec) -> dict:
    store = spec.open()
    with scratch_folder(policy) as scratch:
        out = scratch / "reference" / f"{policy}.json"
        out.parent.mkdir()
        # on the trials' task: _evaluate adds the env of evaluation_env, less what only a learned policy reads
        _evaluate(cfg, ["--policy", policy], out, f"reference {policy}", env={**os.environ, **_device_env(cfg)},
                  reference=True)
        store.upload(out, f"reference/{policy}.json")
    return {"reference": policy}


@functools.cache
def fit_parser() -> Any:
    """:func:`gitsr.cli.fit_parser`, built once per process (a few seconds); parsing does not change it."""
    from gitsr.cli import fit_parser as build

    return build()


def _one_line(exc: BaseException, limit: int = 500) -> str:
    from gitsr.rl.learner import config_error

    text = " ".join(config_error(exc).split())  # a learner's own error where jsonargparse wrapped it
    return text if len(text) <= limit else text[:limit] + " ..."


def check_trials(cfg: ExperimentConfig, trials: list[Trial], references: bool = True) -> None:
    """Refuse, in one line naming the trial and key, what would fail only once a trial runs: every trial's
    ``gitsr fit`` arguments (recipe, overrides) parsed by the parser of ``gitsr fit`` (null, a wrong type, an
    unknown key), and the env arguments of each evaluation (the trial's env updated by ``eval_env_kwargs``;
    with ``references``, the env of :func:`evaluation_env`) checked against the env class's constructor, and
    each recipe's learner built once (:func:`gitsr.rl.learner.check_learner_config`: what only its constructor
    refuses, such as a null gamma).

    No env or trainer is made, SUMO is not started and no folder is written (but a temporary one of the composed
    recipes, with ``base``, removed after); the learner is built in memory, about 0.3 s a recipe.
    """
    from gitsr.envs import ENV_ID, check_env_args, task_class  # check_env_args: as gitsr fit and gitsr evaluate

    def config_check(env_id: str, kwargs: dict[str, Any]) -> None:
        check_env_args(env_id, kwargs)  # the keys; then the values and their relations, as the task checks them
        if "config" not in kwargs:
            task_class(env_id).Config.from_kwargs(kwargs)  # type: ignore[attr-defined]

    def env_check(env_id: str, trained: dict[str, Any], what: str) -> None:
        try:  # the trial's own env first: a bad key there is the recipe's or an override's, not eval_env_kwargs'
            config_check(env_id, trained)
        except ValueError as exc:
            raise ValueError(f"{what}: data.env_id / data.env_kwargs: {_one_line(exc)}") from None
        try:
            config_check(env_id, {**trained, **cfg.eval_env_kwargs})
        except ValueError as exc:
            raise ValueError(f"{what}: eval_env_kwargs: {_one_line(exc)}") from None

    parser = fit_parser() if trials else None  # a few seconds: only when some trial is to run
    learners_checked: set[str] = set()
    composed = Path(tempfile.mkdtemp(prefix="gitsr-composed-")) if cfg.base is not None else None
    try:
        for trial in trials:
            assert parser is not None
            recipe = None
            if composed is not None:  # the trial's composed recipe, as it will run
                recipe = composed / f"{trial.name}.yaml"
                recipe.write_text(cfg.recipe_text(trial.recipe))
            _check_trial(cfg, trial, parser, recipe, learners_checked, env_check)
    finally:
        if composed is not None:
            shutil.rmtree(composed, ignore_errors=True)
    if references and cfg.references:
        env_id, kwargs = evaluation_env(cfg, reference=True)
        try:
            config_check(env_id or ENV_ID, kwargs)
        except ValueError as exc:
            raise ValueError(f"references {cfg.references}: their env (the overrides' and eval_env_kwargs', less "
                             f"what only a learned policy reads) {kwargs}: {_one_line(exc)}") from None


def _check_trial(cfg: ExperimentConfig, trial: Trial, parser, recipe: Path | None, learners_checked: set[str],
                 env_check: Callable[[str, dict[str, Any], str], None]) -> None:
    """:func:`check_trials` of one trial (``recipe``: its composed recipe file, else its own)."""
    from gitsr.cli import resolve_recipe_args
    from gitsr.rl.learner import check_learner_config

    folder = _trial_folder(cfg, trial)
    base = resolve_recipe_args(_fit_args(cfg, trial, folder, json.dumps(_trial_config(folder, trial)),
                                         recipe=recipe))
    try:
        config = parser.parse_args([*base, *_override_args(cfg.overrides)])
    except Exception as exc:  # jsonargparse.ArgumentError, or a recipe that is no YAML mapping
        try:
            parser.parse_args(base)
        except Exception as recipe_exc:
            raise ValueError(f"trial {trial.name}: recipe {trial.recipe}: {_one_line(recipe_exc)}") from None
        for key, value in cfg.overrides.items():  # the override that fails alone
            try:
                parser.parse_args([*base, *_override_args({key: value})])
            except Exception as key_exc:
                raise ValueError(f"trial {trial.name}: override {key}={value!r}: {_one_line(key_exc)}") from None
        raise ValueError(f"trial {trial.name}: overrides: {_one_line(exc)}") from None
    data = config.data.init_args  # the datamodule's arguments (data: class_path, init_args)
    env_check(data.env_id, dict(data.env_kwargs or {}), f"trial {trial.name}")
    if trial.recipe not in learners_checked:  # its constructor's checks (a null, a range), once per recipe
        try:
            check_learner_config(config.model)
        except ValueError as exc:
            raise ValueError(f"trial {trial.name}: model: {exc}") from None
        learners_checked.add(trial.recipe)


def start_local_ray() -> None:
    """A new Ray on this machine, over all its cores, even where a cluster started by ``ray start`` runs here:
    ``ray.init()`` alone would join that one (and refuse ``num_cpus``), which ``address: null`` does not mean."""
    import ray

    ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)


def _check_address(address: str, timeout: float = 10.0) -> None:
    """Refuse, within ``timeout`` s, a Ray address nothing listens at: ``ray.init`` would wait minutes on it."""
    if address in ("auto", "local"):
        return
    host, sep, port = address.split("://", 1)[-1].rstrip("/").rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"Ray address {address!r} is not HOST:PORT (or ray://HOST:PORT, auto)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise RuntimeError(f"no Ray cluster at {address}: cannot connect ({exc.strerror or exc}); start one "
                           "(ray start --head) or fix --address") from None


def _clip(text: str, head: int = 1000, tail: int = 1000) -> str:
    """The head (which trial, what failed) and the tail (the log's last lines) of a long error."""
    if len(text) <= head + tail:
        return text
    return f"{text[:head]}\n[... {len(text) - head - tail} characters left out ...]\n{text[-tail:]}"


def failure(exc: BaseException) -> dict:
    """A failed trial's entry of ``summary.json``: the error as the trial raised it (not Ray's wrapper of it)."""
    cause = getattr(exc, "cause", None)  # ray.exceptions.RayTaskError: the exception raised in the task
    return {"status": "failed", "error": _clip(str(cause if isinstance(cause, BaseException) else exc))}


@contextmanager
def experiment_lock(folder: Path) -> Iterator[None]:
    """Hold ``<folder>/.lock`` (exclusive ``flock``) while the block runs; refuse at once if another process holds it.

    A second run of the same experiment would delete the first's trial folders mid-training and mix their
    results. The kernel releases the lock when the holder ends, even when killed; the file keeps the
    holder's PID for the message.
    """
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip()
            raise RuntimeError(f"{folder} is being written by another gitsr experiment"
                               f"{f' (PID {holder})' if holder else ''}: wait for it to end, or give this "
                               "experiment another name") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def run_experiment(cfg: ExperimentConfig) -> dict:
    """Run every unfinished trial and reference on Ray; write and return ``summary.json``.

    The experiment folder is locked for the whole run (:func:`experiment_lock`); the trials and the env
    arguments are checked (:func:`check_trials`) and the Ray address tried before any trial starts.
    """
    if not is_folder_name(cfg.name):
        raise ValueError(f"name must be one plain folder name (no '/', not '.' or '..'), got {cfg.name!r}")
    existed = cfg.folder.exists()
    with experiment_lock(cfg.folder):  # refused here, at once, while another run holds the folder
        try:
            return _run_locked(cfg)
        except BaseException:
            # this run, holding the lock, was refused before it wrote anything (a bad override, say): leave no
            # folder holding only the lock
            if not existed and {p.name for p in cfg.folder.iterdir()} <= {".lock", ".storage-token"}:
                shutil.rmtree(cfg.folder, ignore_errors=True)
            raise


def _run_locked(cfg: ExperimentConfig) -> dict:
    import ray

    from gitsr.envs import ENV_ID

    check_client_storage(cfg.address, cfg.storage)
    store = Storage.open(cfg.location)  # the driver's view: a local folder or the URI
    trials = [Trial(str(r), int(s)) for r in cfg.recipes for s in cfg.seeds]
    status: dict[str, dict] = {}
    todo, changed = [], []
    for t in trials:
        done = store.read_json(f"trials/{t.name}/done.json")
        if not isinstance(done, dict):
            todo.append(t)
            continue
        diff = _changes(done.get("config"), trial_fingerprint(cfg, t))
        if diff:
            changed.append(f"{t.name} ({'; '.join(diff)})")
        else:
            status[t.name] = {"status": "skipped (finished before)"}
    refs = []
    env_id, env_kwargs = evaluation_env(cfg, reference=True)
    for p in cfg.references:
        ran = store.read_json(f"reference/{p}.json")
        if not isinstance(ran, dict):
            refs.append(p)
        elif (ran.get("episodes"), ran.get("seed")) != (cfg.eval_episodes, cfg.eval_seed):
            changed.append(f"reference/{p} (evaluated on {ran.get('episodes')} episodes from seed {ran.get('seed')})")
        elif ran.get("env_id", ENV_ID) != (env_id or ENV_ID):
            changed.append(f"reference/{p} (evaluated on {ran.get('env_id')})")
        elif {k: v for k, v in (ran.get("env_kwargs") or {}).items() if k != "cav_control"} != env_kwargs:
            changed.append(f"reference/{p} (evaluated with env arguments {ran.get('env_kwargs')})")
    if changed:
        raise ValueError(f"{store.where} holds results of another configuration: {', '.join(changed)}. Give the "
                         "experiment a new name, or delete those folders to re-run them")
    if todo or refs:  # what would fail only in a trial, or after Ray started, fails here
        check_trials(cfg, todo, references=bool(refs))
        if cfg.address and not ray.is_initialized():
            _check_address(cfg.address)
    store.write_text("experiment.yaml", yaml.safe_dump(asdict(cfg), sort_keys=False))
    if todo or refs:
        started = not ray.is_initialized()
        if started and cfg.address:
            try:
                ray.init(address=cfg.address, log_to_driver=False)
            except Exception as exc:  # e.g. ray's AuthenticationError: one line, not Ray's traceback
                raise RuntimeError(f"cannot join the Ray cluster at {cfg.address}: {_one_line(exc, 300)}") from None
        elif started:
            start_local_ray()
        try:
            status.update(_run_tasks(cfg, todo, refs))
        finally:
            if started:
                ray.shutdown()
    summary = {"experiment": cfg.name, "folder": store.where, "trials": status}
    store.write_text("summary.json", json.dumps(summary, indent=2))
    return summary


def check_resources(cpus: float, gpus: float) -> None:
    """Refuse, before any trial is queued, what no node of the Ray cluster can run: a trial needing more CPUs or
    GPUs than any one node has would wait forever."""
    import ray

    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    if any(r.get("CPU", 0) >= cpus and r.get("GPU", 0) >= gpus for r in nodes):
        return
    have = "; ".join(f"{r.get('CPU', 0):g} CPUs, {r.get('GPU', 0):g} GPUs" for r in nodes) or "no node"
    want = f"{cpus:g} CPUs" + (f" and {gpus:g} GPUs" if gpus else "")
    hint = " (this machine has no GPU Ray can see)" if gpus and not any(r.get("GPU", 0) for r in nodes) else ""
    raise RuntimeError(f"no node of the Ray cluster has {want} for a trial{hint}: the nodes have {have}. "
                       "Lower cpus_per_trial / gpus_per_trial or add such a node")


def check_client_storage(address: str | None, storage: str | None) -> None:
    """A Ray client (``ray://``) runs the driver off the cluster: its folder is on no node, so the results need a
    storage the nodes reach themselves."""
    if address and address.startswith("ray://") and storage is None:
        raise ValueError(f"with a Ray client ({address}) no node can reach this machine's folder: give a storage "
                         "every node reaches (storage: s3://bucket/path, or a folder all nodes and this machine "
                         "mount), or run on a node of the cluster (ray job submit)")


def storage_spec(location: str) -> StorageSpec:
    """The experiment's storage as trials on any node open it: a URI as it is; a local folder with its token and,
    for nodes that do not see it, a :class:`~gitsr.experiments.storage.DriverFolder` on the driver's node (none for
    a Ray client, whose folder is on no node: a node that does not see the folder then fails, naming it)."""
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    from gitsr.experiments.storage import DriverFolder

    if is_uri(location):
        return StorageSpec.for_driver(location)
    if ray.util.client.ray.is_connected():
        return StorageSpec.for_driver(location)
    here = ray.get_runtime_context().get_node_id()
    server = ray.remote(DriverFolder).options(
        num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False)).remote(location)
    return StorageSpec.for_driver(location, server)


def _run_tasks(cfg: ExperimentConfig, todo: list[Trial], refs: list[str]) -> dict[str, dict]:
    """Every trial and reference as a Ray task; their statuses, as each ends."""
    import ray

    check_resources(cfg.cpus_per_trial, cfg.gpus_per_trial if todo else 0)  # references use no GPU
    spec = storage_spec(cfg.location)
    # max_retries: a task whose node was lost is retried too (a system failure), and resumes from storage
    options = {"num_cpus": cfg.cpus_per_trial, "num_gpus": cfg.gpus_per_trial, "max_retries": cfg.max_retries,
               "retry_exceptions": True}
    trial_task = ray.remote(run_trial).options(**options)
    ref_task = ray.remote(run_reference).options(**{**options, "num_gpus": 0})  # references never use a GPU
    pending = {trial_task.remote(cfg, t, spec, cfg.recipe_text(t.recipe), trial_fingerprint(cfg, t)):
               t.name for t in todo}
    pending.update({ref_task.remote(cfg, p, spec): f"reference/{p}" for p in refs})
    status: dict[str, dict] = {}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        name = pending.pop(ready[0])
        try:
            result = ray.get(ready[0])
            status[name] = {"status": "finished", **({"node": result["node"]} if "node" in result else {}),
                            **({"resumed_from_episode": result["resumed_from_episode"]}
                               if result.get("resumed_from_episode") else {})}
        except Exception as exc:  # reported; the other trials go on
            status[name] = failure(exc)
        print(f"[gitsr experiment] {name}: {status[name]['status']}", flush=True)
    return status
