"""A hyperparameter search on Ray Tune: a search space over any ``gitsr fit`` argument of one recipe, early
stopping on the validation metric of :class:`gitsr.rl.Validation` (asynchronous successive halving, ASHA), and
the best configuration written as a recipe file.

Each sample is one ``gitsr fit`` in its own process on whichever node Tune puts it (``cpus_per_trial``,
``gpus_per_trial``), validating every ``validation.every_n_episodes`` episodes on the validation seeds; each
validation is reported to Tune, whose scheduler stops the samples that trail. Their outputs reach the storage
as a grid's do (:mod:`gitsr.experiments.storage`)::

    search.yaml                 the config as run
    trials/<trial id>/          recipe.yaml, trial.yaml, fit.log, csv/, checkpoints/ (best.ckpt), validation.jsonl
    search.json                 every sample: its values, validations, how far it trained, why it stopped
    best.yaml                   the recipe with the best sample's values: ``gitsr fit --config best.yaml``
    tune/                       Ray Tune's own experiment state
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from gitsr.experiments.grid import (_check_address, _cli_value, _node, _one_line,
                                    check_client_storage, check_resources, fit_parser, is_folder_name, is_gpu_share,
                                    read_config, results_location, run_watched, scratch_folder, start_local_ray,
                                    storage_spec)
from gitsr.experiments.storage import Storage, StorageSpec, is_uri

__all__ = ["SearchConfig", "run_search", "DISTRIBUTIONS"]

#: a value of ``space``: ``{name: arguments}`` -> the Ray Tune sampler
DISTRIBUTIONS = ("choice", "grid", "uniform", "loguniform", "randint", "lograndint", "quniform")
METRICS = ("success_rate", "collisions", "mean_speed", "return")


@dataclass
class SearchConfig:
    """What a search YAML holds.

    Args:
        name: the search's folder under ``root`` (or ``storage``).
        recipe: a shipped recipe's name or a recipe file: what every sample starts from.
        space: ``gitsr fit`` arguments and how to sample each, e.g. ``{"model.optimizer.init_args.lr":
            {"loguniform": [1e-4, 1e-3]}, "data.batch_size": {"choice": [32, 64]}}``; the distributions are
            :data:`DISTRIBUTIONS` (Ray Tune's: ``grid`` runs every value, ``num_samples`` times each).
        num_samples: samples of the space (default ``8``).
        metric: the validation metric chosen by, one of ``success_rate`` (default), ``collisions``,
            ``mean_speed``, ``return``.
        mode: ``max`` (default) or ``min``.
        validation: :class:`gitsr.rl.Validation` arguments (default every 25 episodes, 5 episodes, on its
            validation seeds).
        grace_period: training episodes a sample runs before it may be stopped (default ``50``).
        reduction_factor: ASHA's: about ``1 / reduction_factor`` of the samples go on at each rung (default ``3``).
        overrides: ``gitsr fit`` arguments of every sample, e.g. ``{"trainer.max_epochs": 300}``.
        seed: every sample's training seed (the same: the samples differ only in their values).
        root, storage, address, cpus_per_trial, gpus_per_trial: as an experiment's
            (:class:`~gitsr.experiments.ExperimentConfig`).
        max_concurrent: samples at once (default ``0``: as many as the cluster's CPUs allow).
        max_failures: retries of a sample that failed (default ``1``).
    """

    name: str
    recipe: str
    space: dict[str, Any]
    num_samples: int = 8
    metric: str = "success_rate"
    mode: str = "max"
    validation: dict[str, Any] = field(default_factory=lambda: {"every_n_episodes": 25, "episodes": 5})
    grace_period: int = 50
    reduction_factor: int = 3
    overrides: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    root: str = "runs/searches"
    storage: str | None = None
    address: str | None = None
    cpus_per_trial: int = 1
    gpus_per_trial: float = 0.0
    max_concurrent: int = 0
    max_failures: int = 1

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "SearchConfig":
        """Read a search file; a bare name (``search_quick``) is one of the shipped ones."""
        path, data = read_config(path, cls, "a search", ("name", "recipe", "space"))
        cfg = cls(**data)
        cfg.check(str(path))
        return cfg

    def check(self, where: str = "search") -> None:
        """One line naming the key of a bad value; each value of ``space`` sampled once (a bad range fails here)."""
        from gitsr import recipes

        def is_int(v: Any) -> bool:
            return isinstance(v, int) and not isinstance(v, bool)

        if not is_folder_name(self.name):
            raise ValueError(f"{where}: name must be one plain folder name, got {self.name!r}")
        if not Path(recipes.resolve(self.recipe)).is_file():
            raise ValueError(f"{where}: no recipe {self.recipe!r} (neither a file nor one of {recipes.names()})")
        if not isinstance(self.space, dict) or not self.space:
            raise ValueError(f"{where}: space must be a non-empty mapping of gitsr fit arguments to distributions")
        for key, spec in self.space.items():
            _sampler(key, spec, where)
        checks = {
            "num_samples": is_int(self.num_samples) and self.num_samples >= 1,
            "metric": self.metric in METRICS, "mode": self.mode in ("max", "min"),
            "validation": isinstance(self.validation, dict), "overrides": isinstance(self.overrides, dict),
            "grace_period": is_int(self.grace_period) and self.grace_period >= 1,
            "reduction_factor": is_int(self.reduction_factor) and self.reduction_factor >= 2,
            "seed": is_int(self.seed) and self.seed >= 0,
            "cpus_per_trial": is_int(self.cpus_per_trial) and self.cpus_per_trial >= 1,
            "gpus_per_trial": is_gpu_share(self.gpus_per_trial),
            "root": isinstance(self.root, str) and bool(self.root),
            "storage": self.storage is None or (isinstance(self.storage, str) and bool(self.storage)),
            "address": self.address is None or isinstance(self.address, str),
            "max_concurrent": is_int(self.max_concurrent) and self.max_concurrent >= 0,
            "max_failures": is_int(self.max_failures) and self.max_failures >= 0,
        }
        for key, ok in checks.items():
            if not ok:
                want = f"one of {list(METRICS)}" if key == "metric" else "valid"
                raise ValueError(f"{where}: {key} is not {want}: {getattr(self, key)!r}")
        clash = sorted(set(self.space) & set(self.overrides))
        if clash:
            raise ValueError(f"{where}: {clash} both searched (space) and fixed (overrides)")
        fixed = sorted({"monitor", "mode", "log_file", "dirpath"} & set(self.validation))
        if fixed:
            raise ValueError(f"{where}: validation {fixed}: the search sets these itself (from metric, mode and the "
                             "sample's folder)")
        if "trainer.max_epochs" in self.space:
            raise ValueError(f"{where}: space trainer.max_epochs: a search's samples all train as long (set it in "
                             "overrides); the scheduler decides how far each goes")
        if self.max_episodes < 1:
            raise ValueError(f"{where}: trainer.max_epochs must be >= 1 for a search, got {self.max_episodes}")

    @property
    def location(self) -> str:
        return results_location(self.root, self.storage, self.name)

    @property
    def max_episodes(self) -> int:
        """Training episodes of a sample that is never stopped: ``trainer.max_epochs`` of the overrides or recipe."""
        value = self.overrides.get("trainer.max_epochs")
        if value is None:
            from gitsr import recipes

            for path in (recipes.DEFAULTS, recipes.resolve(self.recipe)):
                value = (yaml.safe_load(Path(path).read_text()) or {}).get("trainer", {}).get("max_epochs", value)
        if value is None:
            raise ValueError(f"search {self.name}: no trainer.max_epochs in its overrides or recipe")
        return int(value)


def _sampler(key: str, spec: Any, where: str) -> Any:
    """The Ray Tune sampler of one ``space`` entry (``{"loguniform": [low, high]}``)."""
    from ray import tune

    if not (isinstance(spec, dict) and len(spec) == 1):
        raise ValueError(f"{where}: space {key}: a mapping of one distribution to its arguments, e.g. "
                         f"{{choice: [32, 64]}}; got {spec!r}")
    (kind, args), = spec.items()
    if kind not in DISTRIBUTIONS:
        raise ValueError(f"{where}: space {key}: unknown distribution {kind!r}; known: {list(DISTRIBUTIONS)}")
    if kind in ("choice", "grid"):
        if not isinstance(args, list) or not args:
            raise ValueError(f"{where}: space {key}: {kind} takes a non-empty list of values, got {args!r}")
        return tune.choice(args) if kind == "choice" else tune.grid_search(args)
    count = 3 if kind == "quniform" else 2
    if not (isinstance(args, list) and len(args) == count
            and all(isinstance(a, int | float) and not isinstance(a, bool) for a in args)):
        want = "[low, high, q]" if kind == "quniform" else "[low, high]"
        raise ValueError(f"{where}: space {key}: {kind} takes {want}, got {args!r}")
    low, high = args[:2]
    if not low < high or (kind in ("loguniform", "lograndint") and low <= 0):
        raise ValueError(f"{where}: space {key}: {kind} needs low < high{' and low > 0' if 'log' in kind else ''}, "
                         f"got {args!r}")
    sampler = getattr(tune, kind)
    return sampler(*args)


def _sample_config(cfg: SearchConfig, folder: Path, values: dict[str, Any]) -> tuple[list[str], str]:
    """A sample's ``gitsr fit`` arguments after ``fit`` (the recipe at ``folder/recipe.yaml``), and its trial.yaml."""
    from gitsr.experiments.grid import _override_args

    trial = {"trainer": {
        "default_root_dir": str(folder), "enable_progress_bar": False,
        "logger": [{"class_path": "lightning.pytorch.loggers.CSVLogger",
                    "init_args": {"save_dir": str(folder), "name": "csv", "version": 0}}]}}
    validation = {**cfg.validation, "monitor": cfg.metric, "mode": cfg.mode,
                  "log_file": str(folder / "validation.jsonl"), "dirpath": str(folder / "checkpoints")}
    args = ["--config", str(folder / "recipe.yaml"), "--config", str(folder / "trial.yaml"),
            f"--seed_everything={cfg.seed}", f"--data.seed={cfg.seed}", f"--torch_threads={cfg.cpus_per_trial}",
            "--trainer.callbacks+=gitsr.rl.Validation",
            *[f"--trainer.callbacks.{k}={_cli_value(v)}" for k, v in validation.items()],
            *_override_args({**cfg.overrides, **values})]
    return args, yaml.safe_dump(trial)


def check_search(cfg: SearchConfig) -> None:
    """Every value the space can take (each choice, each bound of a range), parsed by ``gitsr fit``'s own parser,
    its env arguments checked against the env class and its learner built once in memory: a wrong key, type or
    range is one line naming it, before Tune starts, not an error in every sample."""
    from gitsr import recipes
    from gitsr.cli import resolve_recipe_args
    from gitsr.envs import check_env_args
    from gitsr.rl.learner import check_learner_config

    def built(args: list[str]) -> None:
        config = parser.parse_args(args)
        data = config.data.init_args
        check_env_args(data.env_id, dict(data.env_kwargs or {}))
        check_learner_config(config.model)

    parser = fit_parser()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        Path(folder / "recipe.yaml").write_text(Path(recipes.resolve(cfg.recipe)).read_text())
        args, trial = _sample_config(cfg, folder, {})
        (folder / "trial.yaml").write_text(trial)
        base = resolve_recipe_args(args)
        try:
            built(base)
        except Exception as exc:  # jsonargparse.ArgumentError, a ValueError of the env or learner
            raise ValueError(f"search {cfg.name}: recipe {cfg.recipe} with its overrides: {_one_line(exc)}") from None
        for key, spec in cfg.space.items():
            (kind, values), = spec.items()
            for value in (values if kind in ("choice", "grid") else values[:2]):
                try:
                    built([*base, *_sample_config(cfg, folder, {key: value})[0][-1:]])
                except Exception as exc:
                    raise ValueError(f"search {cfg.name}: space {key}={value!r}: {_one_line(exc)}") from None


def _read_validations(path: Path, seen: int) -> list[dict]:
    """The complete lines of ``validation.jsonl`` after the first ``seen``."""
    if not path.is_file():
        return []
    text = path.read_text()
    lines = text.splitlines() if text.endswith("\n") else text.splitlines()[:-1]  # a line being written: later
    return [json.loads(line) for line in lines[seen:]]


def search_trial(values: dict[str, Any], *, cfg: SearchConfig, recipe_text: str, spec: StorageSpec) -> None:
    """One sample (a Ray Tune function trainable): ``gitsr fit`` in a child process; each validation it logs is
    reported to Tune, which may stop it (then the child is killed); its folder goes to the storage before each
    report and once it ends. A sample does not resume: a retry (``max_failures``) trains it again, and its folder
    replaces the failed attempt's."""
    from ray import tune

    from gitsr.experiments.grid import _device_env

    trial_id = tune.get_context().get_trial_id()
    store = spec.open()
    store.delete(f"trials/{trial_id}")  # a failed attempt's files never mix with this one's
    with scratch_folder(f"search-{trial_id}") as scratch:
        folder = scratch / trial_id
        folder.mkdir()
        (folder / "recipe.yaml").write_text(recipe_text)
        args, trial = _sample_config(cfg, folder, values)
        (folder / "trial.yaml").write_text(trial)
        env = {**os.environ, **_device_env(cfg)}  # type: ignore[arg-type]
        seen = 0
        with open(folder / "fit.log", "w") as log:
            def report() -> None:
                nonlocal seen
                for line in _read_validations(folder / "validation.jsonl", seen):
                    seen += 1
                    # the outputs so far, first: the scheduler may stop this sample at this report, and a stopped
                    # sample's process ends without a word (its child killed with it, _die_with_parent)
                    (folder / "values.json").write_text(json.dumps(values))
                    try:
                        store.upload(folder, f"trials/{trial_id}", live=True)  # the run is still writing
                    except Exception as exc:  # noqa: BLE001 - the storage briefly unreachable: the next report
                        log.write(f"[gitsr tune] the sample's folder did not reach the storage ({_one_line(exc, 300)})\n")
                        log.flush()
                    tune.report({"episode": line["episode"], **{k: v for k, v in line.items() if k != "episode"},
                                 "node": _node()})

            try:
                code = run_watched([sys.executable, "-m", "gitsr.cli", "fit", *args], cwd=scratch, env=env, log=log,
                                   every=1.0, on_poll=report)
            finally:
                (folder / "values.json").write_text(json.dumps(values))
                store.upload(folder, f"trials/{trial_id}")
        if code != 0:
            tail = (folder / "fit.log").read_text()[-2000:]
            raise RuntimeError(f"search sample {trial_id}: gitsr fit exited with {code}:\n{tail}")


def _nest(values: dict[str, Any]) -> dict:
    """``{"model.optimizer.init_args.lr": 1e-3}`` as a recipe's nested mapping; a string value is YAML, as on the
    command line the samples ran with (``data.env_kwargs: "{n_hdvs: 2}"`` is a mapping)."""
    from gitsr.experiments.grid import _yaml_value

    out: dict = {}
    for key, value in values.items():
        value = _yaml_value(value, key)
        *parents, last = key.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    return out


def _merge(base: dict, top: dict) -> dict:
    out = dict(base)
    for key, value in top.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def best_recipe(cfg: SearchConfig, values: dict[str, Any], score: float) -> str:
    """The recipe file of the best sample: the search's recipe with its overrides and the sample's values."""
    from gitsr import recipes

    base = yaml.safe_load(Path(recipes.resolve(cfg.recipe)).read_text()) or {}
    recipe = _merge(_merge(base, _nest(cfg.overrides)), _nest(values))
    head = (f"# The best sample of gitsr tune search {cfg.name!r}: val/{cfg.metric} {score:.4g} ({cfg.mode}) on the\n"
            f"# validation seeds, from recipe {cfg.recipe} with {json.dumps(values)}.\n"
            f"#   gitsr fit --config best.yaml\n")
    return head + yaml.safe_dump(recipe, sort_keys=False)


def run_search(cfg: SearchConfig) -> dict:
    """Run the search on Ray Tune; write ``search.json`` and ``best.yaml`` to its storage and return the summary."""
    import ray
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler

    from gitsr import recipes

    check_client_storage(cfg.address, cfg.storage)
    check_search(cfg)
    store = Storage.open(cfg.location)
    store.write_text("search.yaml", yaml.safe_dump(asdict(cfg), sort_keys=False))
    started = not ray.is_initialized()
    if started:
        if cfg.address:
            _check_address(cfg.address)
            ray.init(address=cfg.address, log_to_driver=False)
        else:
            start_local_ray()
    try:
        check_resources(cfg.cpus_per_trial, cfg.gpus_per_trial)
        spec = storage_spec(cfg.location)
        trainable = tune.with_resources(
            tune.with_parameters(search_trial, cfg=cfg, recipe_text=Path(recipes.resolve(cfg.recipe)).read_text(),
                                 spec=spec),
            {"cpu": cfg.cpus_per_trial, "gpu": cfg.gpus_per_trial})
        metric = f"val/{cfg.metric}"
        scheduler = ASHAScheduler(time_attr="episode", max_t=cfg.max_episodes, grace_period=cfg.grace_period,
                                  reduction_factor=cfg.reduction_factor)
        tune_root = cfg.location if is_uri(cfg.location) else str(Path(cfg.location))
        tuner = tune.Tuner(
            trainable, param_space={k: _sampler(k, v, cfg.name) for k, v in cfg.space.items()},
            tune_config=tune.TuneConfig(metric=metric, mode=cfg.mode, scheduler=scheduler, num_samples=cfg.num_samples,
                                        max_concurrent_trials=cfg.max_concurrent or None),
            run_config=tune.RunConfig(name="tune", storage_path=tune_root, verbose=0,
                                      failure_config=tune.FailureConfig(max_failures=cfg.max_failures)))
        results = tuner.fit()
    finally:
        if started:
            ray.shutdown()
    samples: list[dict[str, Any]] = []
    for result in (results[i] for i in range(len(results))):
        history = result.metrics_dataframe
        rows = [] if history is None else history.to_dict("records")
        validations = [{"episode": int(r["episode"]), **{f"val/{m}": r.get(f"val/{m}") for m in METRICS}}
                       for r in rows if "episode" in r and r.get(metric) is not None]
        reached = validations[-1]["episode"] if validations else 0
        samples.append({"trial_id": (result.metrics or {}).get("trial_id"),
                        "values": {k: (result.config or {}).get(k) for k in cfg.space},
                        "validations": validations, "episodes": reached,
                        "stopped_early": bool(validations) and reached < cfg.max_episodes and result.error is None,
                        "error": None if result.error is None else _one_line(result.error)})
    finished = [s for s in samples if s["validations"] and s["error"] is None]
    if not finished:
        raise RuntimeError(f"search {cfg.name}: no sample validated even once; see {store.url('trials')}: "
                           f"{[s['error'] for s in samples]}")
    pick = max if cfg.mode == "max" else min
    # among the samples that trained longest (ASHA let the promising ones go on), by their last validation: a
    # sample stopped early on a lucky few validation episodes does not win over one that trained to the end
    longest = max(s["episodes"] for s in finished)
    best = pick([s for s in finished if s["episodes"] == longest], key=lambda s: s["validations"][-1][metric])
    score = best["validations"][-1][metric]
    store.write_text("best.yaml", best_recipe(cfg, best["values"], score))
    summary = {"search": cfg.name, "folder": store.where, "metric": metric, "mode": cfg.mode,
               "best": {"trial_id": best["trial_id"], "values": best["values"], metric: score,
                        "recipe": store.url("best.yaml")},
               "samples": samples}
    store.write_text("search.json", json.dumps(summary, indent=2, default=str))
    return summary
