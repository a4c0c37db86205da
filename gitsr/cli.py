"""The ``gitsr`` command: ``gitsr fit`` (LightningCLI), ``evaluate``, ``render``, ``experiment``, ``report``."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
from pathlib import Path


def run_dir(trainer) -> str:
    """The run's own folder, where ModelCheckpoint puts its ``checkpoints/``: ``save_dir/name/version``."""
    logger = trainer.logger
    if logger is None:
        return trainer.default_root_dir
    version = logger.version if isinstance(logger.version, str) else f"version_{logger.version}"
    return os.path.join(logger.save_dir or trainer.default_root_dir, str(logger.name), version)


#: ``ckpt_path`` values Lightning resolves itself (not files)
LIGHTNING_CKPT_NAMES = ("last", "best", "hpc", "registry")


class RunFolders:
    """The folders a fit's loggers and run config make, told apart from those that were there before.

    Taken before ``trainer.fit`` (when nothing of the run is on disk yet); :meth:`remove_new` then removes,
    after a fit that failed before its first update, what that fit made: its run folder (``config.yaml``,
    ``version_N/`` of a CSV logger), its W&B offline run and W&B's links to it, and the parents it had to
    create (``runs/``) once empty. A folder that existed before (a shared ``runs/``, a resumed run's own
    folder, another run's) is never touched.
    """

    def __init__(self, trainer) -> None:
        self.trainer = trainer
        self.watched = self._known(trainer)
        self.existed = {p for p in self.watched if os.path.lexists(p)}

    @staticmethod
    def _known(trainer) -> list[Path]:
        """Every folder of the run that can be named before it starts (a fresh W&B id cannot), with its parents."""
        paths = [Path(run_dir(trainer)), Path(trainer.default_root_dir)]
        for logger in trainer.loggers:
            if logger.save_dir is None:
                continue
            save = Path(logger.save_dir)
            paths += [save, save / str(logger.name), save / "wandb"]
            if getattr(logger, "log_dir", None):  # CSV, TensorBoard: save_dir/name/version_N
                paths.append(Path(logger.log_dir))
        out: list[Path] = []
        for p in paths:
            p = Path(os.path.abspath(p))
            out += [q for q in (p, *p.parents) if q not in out]
        return out

    def _made(self) -> list[Path]:
        """The run's own folders as they are now (a W&B run's id is known once it was started)."""
        from lightning.pytorch.loggers import WandbLogger

        made = [Path(run_dir(self.trainer))]
        for logger in self.trainer.loggers:
            if getattr(logger, "log_dir", None):
                made.append(Path(logger.log_dir))
            if isinstance(logger, WandbLogger) and logger._experiment is not None:
                made.append(Path(logger._experiment.dir).parent)  # .../wandb/offline-run-<time>-<id>
        return [Path(os.path.abspath(p)) for p in made]

    def remove_new(self) -> list[Path]:
        """Remove what the failed fit made (see the class); returns the folders removed."""
        import shutil

        from lightning.pytorch.loggers import WandbLogger

        for logger in self.trainer.loggers:  # stop W&B writing into its run before that run is removed
            if isinstance(logger, WandbLogger) and logger._experiment is not None:
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                    logger._experiment.finish(exit_code=1)  # quiet: its "wandb sync <run>" would name a removed run
        removed = []
        for folder in self._made():
            if not folder.is_dir() or folder.is_symlink() or any(e == folder or folder in e.parents
                                                                  for e in self.existed):
                continue  # not there, or there before this fit (or holding what was)
            removed.append(Path(os.path.realpath(folder)))
            shutil.rmtree(folder)
        for logger in self.trainer.loggers:  # W&B's latest-run and debug*.log links into a removed run
            links = Path(os.path.abspath(logger.save_dir or ".")) / "wandb"
            for link in links.iterdir() if links.is_dir() else ():
                target = Path(os.path.realpath(link))
                if link.is_symlink() and any(r == target or r in target.parents for r in removed):
                    link.unlink()
        for folder in sorted(set(self.watched) - self.existed, key=lambda p: len(p.parts), reverse=True):
            if folder.is_dir() and not folder.is_symlink() and not any(folder.iterdir()):
                folder.rmdir()  # a parent this fit made (runs/, runs/gitsr/), now empty
        return removed


def set_torch_threads(threads: int) -> None:
    """torch's intra-op threads (and inter-op ones, while torch still allows it) for this process."""
    import torch

    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(threads)
    except RuntimeError:  # only settable before the first parallel work
        pass


class ParserOnly(Exception):
    """Raised by :func:`fit_parser`'s LightningCLI in place of parsing: it carries the parser."""

    def __init__(self, parser) -> None:
        super().__init__("gitsr fit's parser, built and not used")
        self.parser = parser


def fit_parser():
    """The argument parser of ``gitsr fit`` itself (its LightningCLI's), with nothing parsed or instantiated;
    its errors are raised (``jsonargparse.ArgumentError``), not printed with a usage and exited on. For
    checking a command line before it runs (``gitsr experiment`` checks every trial's)."""
    try:
        lightning_cli([], run=False, parser_only=True)
    except ParserOnly as built:
        built.parser.exit_on_error = False
        return built.parser
    raise AssertionError("LightningCLI did not parse")  # it always parses in its constructor


def lightning_cli(args: list[str] | None = None, run: bool = True, parser_only: bool = False):
    """LightningCLI over any learner (``model: class_path:``, :class:`~gitsr.rl.learner.Learner`; the default
    :class:`~gitsr.rl.MADQN`, ``recipes/defaults.yaml``) and its experience (``data: class_path:``: the default
    :class:`~gitsr.rl.ReplayDataModule`, or :class:`~gitsr.rl.RolloutDataModule` for on-policy learners).

    Trainer defaults: 3000 epochs (= training episodes), gradient clipping at 10 and ``last.ckpt``
    every 10 episodes and after the last (:class:`~gitsr.rl.checkpoint.EpisodeCheckpoint`). The recipes log to W&B
    in offline mode under ``runs/``
    (``wandb sync runs/wandb/offline-run-*`` uploads later). Each run's config is saved next to
    its checkpoints (``runs/gitsr/<run id>/`` for W&B), so runs never collide. ``run=False`` only
    builds the model, datamodule and trainer (no subcommand in ``args`` then).
    """
    import warnings

    from lightning.fabric.plugins import CheckpointIO
    from lightning.pytorch.callbacks import Callback, ModelCheckpoint, ProgressBar
    from lightning.pytorch.cli import LightningCLI, SaveConfigCallback

    import lightning as L

    from gitsr.rl.checkpoint import AtomicCheckpointIO, EpisodeCheckpoint, check_resume, load_checkpoint
    from gitsr.rl.progress import RunProgressBar

    # MADQN moves its own batches (one copy for a whole batch): Lightning's note that it does is no news
    warnings.filterwarnings("ignore", message="You have overridden `transfer_batch_to_device`")

    class SaveRunConfig(SaveConfigCallback):
        """Saves the config into the run's own folder instead of the shared ``save_dir``."""

        def setup(self, trainer, pl_module, stage: str) -> None:
            if self.already_saved or not trainer.is_global_zero:
                return
            folder = run_dir(trainer)
            os.makedirs(folder, exist_ok=True)
            self.parser.save(self.config, os.path.join(folder, self.config_filename), skip_none=False,
                             overwrite=True, multifile=self.multifile)
            self.already_saved = True

    class FirstUpdate(Callback):
        """Notes that the fit made an update: from then on its run folder holds a run, kept when it fails."""

        done = False

        def on_train_batch_end(self, *args, **kwargs) -> None:
            self.done = True

    class GitsrCLI(LightningCLI):
        first_update = FirstUpdate()

        @staticmethod
        def subcommands() -> dict[str, set[str]]:
            # validate/test/predict need loops this RL module does not have: only fit is offered
            return {"fit": LightningCLI.subcommands()["fit"]}

        def instantiate_trainer(self, **kwargs):
            # last.ckpt every 10 episodes and at the end, unless checkpointing is off or configured by hand
            trainer = self._get(self.config_init, "trainer", default={})
            callbacks = list(trainer.get("callbacks") or [])
            if trainer.get("enable_checkpointing") is not False and not any(
                    isinstance(c, ModelCheckpoint) for c in callbacks):
                kwargs["callbacks"] = [*callbacks, EpisodeCheckpoint()]
            if trainer.get("enable_progress_bar") is not False and not any(
                    isinstance(c, ProgressBar) for c in callbacks):
                kwargs.setdefault("callbacks", list(callbacks)).append(RunProgressBar())  # one bar for the run
            kwargs.setdefault("callbacks", list(callbacks)).append(self.first_update)
            plugins = trainer.get("plugins") or []
            plugins = list(plugins) if isinstance(plugins, (list, tuple)) else [plugins]
            if not any(isinstance(p, CheckpointIO) for p in plugins):
                kwargs["plugins"] = [*plugins, AtomicCheckpointIO()]  # a killed run never leaves half a file
            return super().instantiate_trainer(**kwargs)

        def add_arguments_to_parser(self, parser) -> None:
            parser.add_argument(
                "--torch_threads", type=int, default=1,
                help="torch intra-op threads for acting and updates (default 1: on a few CPU cores a batch-32 "
                     "update is no faster with 2, and with anything else busy every small op between SUMO "
                     "steps waits for the pool; 0 keeps torch's own choice, one per core)")

        def parse_arguments(self, parser, args) -> None:
            if parser_only:  # LightningCLI builds its parser and parses in one constructor: stop in between
                raise ParserOnly(parser)
            if not run:
                super().parse_arguments(parser, args)
                return
            # gitsr fit: a bad key or value is one line naming it (gitsr.rl.learner.config_error), not the usage
            # and jsonargparse's union message
            from jsonargparse import ArgumentError

            from gitsr.rl.learner import config_error

            subcommands = getattr(getattr(parser, "_subcommands_action", None), "_name_parser_map", {})
            for p in (parser, *subcommands.values()):  # the fit subcommand's parser reports its own errors
                p.exit_on_error = False
            try:
                super().parse_arguments(parser, args)
            except ArgumentError as exc:
                raise ValueError(config_error(exc)) from None

        def before_instantiate_classes(self) -> None:
            threads = self._get(self.config, "torch_threads")
            if threads is not None and threads < 0:
                raise ValueError(f"torch_threads must be 0 (torch's choice) or positive, got {threads}")
            if threads:
                set_torch_threads(threads)

        def before_fit(self) -> None:
            # the env's arguments and the network's widths, and a checkpoint to resume, checked before any
            # run folder is made
            if not hasattr(self.datamodule, "check_model"):
                raise ValueError(f"data: {type(self.datamodule).__name__} is not an experience source of gitsr: "
                                 "data.class_path takes gitsr.rl.ReplayDataModule or gitsr.rl.RolloutDataModule")
            self.datamodule.check_model(self.model)
            ckpt_path = self._get(self.config_init, "ckpt_path")
            if ckpt_path is not None and str(ckpt_path) not in LIGHTNING_CKPT_NAMES:
                check_resume(ckpt_path, self.model, self.datamodule.env_id)

        def _parse_ckpt_path(self) -> None:
            # Lightning reads the checkpoint's model hyper-parameters here, before anything else, and
            # torch.load's errors on a file that is no checkpoint are a traceback (a text file: "KeyError: 105"),
            # a missing file is skipped: refuse both in one line first
            ckpt_path = self.config.get(str(self.config.get("subcommand")), {}).get("ckpt_path")
            if ckpt_path is not None and str(ckpt_path) not in LIGHTNING_CKPT_NAMES:
                try:
                    load_checkpoint(ckpt_path)
                except FileNotFoundError as exc:
                    raise ValueError(f"ckpt_path: {exc}") from None
            super()._parse_ckpt_path()

        def fit(self, **kwargs) -> None:
            folders = RunFolders(self.trainer)
            try:
                self.trainer.fit(**kwargs)
            except Exception:
                if not self.first_update.done:  # nothing trained: its folders hold no run, only the start of one
                    folders.remove_new()
                raise

    return GitsrCLI(
        L.LightningModule,  # any learner, named by its class_path (recipes/defaults.yaml: gitsr.rl.MADQN)
        L.LightningDataModule,  # the learner's experience: gitsr.rl.ReplayDataModule, or RolloutDataModule (on-policy)
        subclass_mode_model=True,
        subclass_mode_data=True,
        args=None if args is None else resolve_recipe_args(args),
        save_config_callback=SaveRunConfig,
        seed_everything_default=0,
        trainer_defaults={
            "max_epochs": 3000,
            "gradient_clip_val": 10.0,
            "log_every_n_steps": 50,
        },
        parser_kwargs={"prog": "gitsr"} if run else {},
        run=run,
    )


def _evaluate(args: argparse.Namespace) -> None:
    from gitsr.evaluation import check_output, evaluate

    check_output(args.output)
    result = evaluate(args.policy, args.checkpoint, args.episodes, args.seed, args.env,
                      parse_env_kwargs(args.env_kwargs), args.speed_margin)
    if not args.per_episode:
        result.pop("per_episode")
    text = json.dumps(result, indent=2)
    print(text, flush=True)  # first: the figures are never lost to a failing write
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        with open(args.output, "w") as f:
            f.write(text + "\n")


def _render(args: argparse.Namespace) -> None:
    from gitsr.evaluation import render_episode

    result = render_episode(args.output, args.policy, args.checkpoint, args.seed, args.env,
                            parse_env_kwargs(args.env_kwargs), args.speed_margin)
    if args.wandb:
        from gitsr.evaluation import log_video_to_wandb

        margin = f", speed margin {args.speed_margin:g}" if args.speed_margin else ""
        caption = f"{result['policy']} seed {args.seed}{margin}"
        result["wandb_run"] = log_video_to_wandb(args.output, args.checkpoint, caption=caption)
    print(json.dumps(result, indent=2))


def _experiment(args: argparse.Namespace) -> None:
    from gitsr.experiments import ExperimentConfig, run_experiment

    cfg = ExperimentConfig.from_yaml(args.config)
    if args.address:
        cfg.address = args.address
    summary = run_experiment(cfg)
    print(json.dumps(summary, indent=2))
    if any(t["status"] == "failed" for t in summary["trials"].values()):
        raise SystemExit(1)


def _tune(args: argparse.Namespace) -> None:
    from gitsr.experiments.search import SearchConfig, run_search

    cfg = SearchConfig.from_yaml(args.config)
    if args.address:
        cfg.address = args.address
    summary = run_search(cfg)
    print(json.dumps({k: v for k, v in summary.items() if k != "samples"}, indent=2, default=str))


def _report(args: argparse.Namespace) -> None:
    from gitsr.experiments.report import write_report

    pairs = []
    for spec in args.compare or []:
        a, sep, b = spec.partition(":")
        if not sep or not a or not b:
            raise ValueError(f"--compare takes METHOD:OTHER, got {spec!r}")
        pairs.append((a, b))
    folders: list[str | Path] = [_local_results(f) for f in [args.folder, *(args.also or [])]]
    output = args.output
    if output is None and folders[0] != args.folder:  # a URI: the report is written here, not into the storage
        output = str(Path("runs") / "reports" / args.folder.rstrip("/").rsplit("/", 1)[-1])
    result = write_report(folders[0], output, window=args.window, comparisons=pairs or None, also=folders[1:] or None)
    print(result.pop("table"))
    print(json.dumps(result, indent=2))


def _local_results(folder: str) -> str:
    """An experiment folder to report on: a local one as it is; one in storage (``s3://bucket/path/name``) fetched
    into a temporary folder, but its checkpoints and W&B runs."""
    from gitsr.experiments.storage import Storage, is_uri

    if not is_uri(folder):
        return folder
    import tempfile

    local = Path(tempfile.mkdtemp(prefix="gitsr-report-")) / folder.rstrip("/").rsplit("/", 1)[-1]
    if not Storage.open(folder).fetch(local):
        raise FileNotFoundError(f"{folder} holds no files")
    return str(local)


def parse_env_kwargs(text: str | None) -> dict | None:
    """``--env-kwargs``: a JSON object of the env's keyword arguments (``None`` when not given)."""
    if text is None:
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--env-kwargs is not JSON ({exc.msg} at character {exc.pos}): {text!r}") from None
    if not isinstance(value, dict):
        raise ValueError(f"--env-kwargs must be a JSON object of the env's keyword arguments, e.g. "
                         f"'{{\"n_hdvs\": 6}}', not {type(value).__name__} {text!r}")
    return value


def _add_policy_arguments(parser: argparse.ArgumentParser) -> None:
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", choices=["random", "sumo", "keep"],
                     help="reference policy: uniform random actions, SUMO's own models driving the CAVs, or "
                          "keep lane and speed")
    who.add_argument("--checkpoint", help="a checkpoint of 'gitsr fit': its greedy policy, on its env")
    parser.add_argument("--env", default=None,
                        help="the task's gymnasium id (default gitsr/HighwayOffRamp-v0; a checkpoint: its own)")
    parser.add_argument("--env-kwargs", default=None, metavar="JSON",  # parsed by parse_env_kwargs: one-line errors
                        help='the env\'s arguments as a JSON object, e.g. \'{"n_hdvs": 6}\'')
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="torch threads for the policy's forward passes (default 1; 0: torch's own choice)")


def resolve_recipe_args(args: list[str]) -> list[str]:
    """The shipped ``defaults.yaml`` first (what every recipe shares), then ``args`` with each
    ``--config NAME`` (or ``-c NAME``, ``--config=NAME``) of a shipped recipe made its path."""
    from gitsr import recipes

    head = ["fit"] if args[:1] == ["fit"] else []
    out, take = [*head, "--config", str(recipes.DEFAULTS)], False
    args = args[len(head):]
    for a in args:
        if take:
            a, take = recipes.resolve(a), False
        elif a in ("--config", "-c"):
            take = True
        elif a.startswith("--config="):
            a = "--config=" + recipes.resolve(a.split("=", 1)[1])
        out.append(a)
    return out


def _fit(argv: list[str] | None) -> None:
    """``gitsr fit``: LightningCLI, with a bad value's one-line message instead of a traceback."""
    if argv is None:  # LightningCLI reads sys.argv itself: resolve recipe names there
        sys.argv[1:] = resolve_recipe_args(sys.argv[1:])
    from gitsr.envs.sumo import SumoError
    from gitsr.rl.workers import EnvWorkerError

    try:
        lightning_cli(argv)
    except (ValueError, FileNotFoundError, SumoError, EnvWorkerError) as exc:  # bad input; other errors keep their traceback
        from gitsr.rl.learner import config_error

        print(f"gitsr fit: error: {config_error(exc)}", file=sys.stderr)  # one line, the constructor's own where wrapped
        raise SystemExit(2) from None


def main(argv: list[str] | None = None) -> None:
    from_command_line = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "fit":
        _fit(None if from_command_line else argv)
        return
    from gitsr.evaluation import add_speed_margin_argument

    parser = argparse.ArgumentParser(
        prog="gitsr", description=f"{__doc__} Run 'gitsr fit --help' for training.")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("fit", help="train a recipe: gitsr fit --config recipes/gitsr.yaml (see gitsr fit --help)",
                        add_help=False)  # only listed here: 'gitsr fit ...' goes to LightningCLI above
    ev = commands.add_parser("evaluate", help="evaluate a policy on a task (default: the off-ramp); prints JSON")
    _add_policy_arguments(ev)
    ev.add_argument("--episodes", type=int, default=10)
    ev.add_argument("--seed", type=int, default=0, help="episode k runs on seed + k")
    ev.add_argument("--per-episode", action="store_true", help="also list every episode's metrics")
    ev.add_argument("--output", help="also write the JSON to this file")
    add_speed_margin_argument(ev)
    ev.set_defaults(func=_evaluate)
    rd = commands.add_parser("render", help="write a top-down video (GIF or MP4) of one episode; prints its metrics")
    _add_policy_arguments(rd)
    rd.add_argument("--seed", type=int, default=0)
    rd.add_argument("--output", default="runs/episode.gif",
                    help="the .gif or .mp4 to write (default runs/episode.gif)")
    add_speed_margin_argument(rd)
    rd.add_argument("--wandb", action="store_true",
                    help="also log the video to W&B (offline): into the checkpoint's own run when it has one")
    rd.set_defaults(func=_render)
    ex = commands.add_parser("experiment", help="train a grid of recipes x seeds on Ray, then evaluate it")
    ex.add_argument("--config", required=True, help="an experiments/<name>.yaml")
    ex.add_argument("--address", help="a running Ray cluster to spread the trials over (default: a local Ray)")
    ex.set_defaults(func=_experiment)
    tn = commands.add_parser("tune", help="a hyperparameter search of one recipe on Ray Tune (ASHA on the validation "
                                          "metric); writes the best configuration as a recipe")
    tn.add_argument("--config", required=True, help="a search YAML (name, recipe, space, ...)")
    tn.add_argument("--address", help="a running Ray cluster to spread the samples over (default: a local Ray)")
    tn.set_defaults(func=_tune)
    rp = commands.add_parser("report", help="results table and figures of an experiment folder")
    rp.add_argument("folder", help="the experiment folder (runs/experiments/<name>)")
    rp.add_argument("--output", help="where to write (default <folder>/report)")
    rp.add_argument("--window", type=int, default=25, help="moving-average window of the curves, in episodes")
    rp.add_argument("--compare", action="append", metavar="METHOD:OTHER",
                    help="a pair to test (Welch, probability of improvement); repeatable; default: the paper's pairs")
    rp.add_argument("--with", dest="also", action="append", metavar="FOLDER",
                    help="another experiment folder evaluated on the same episodes whose trials join the table "
                         "(e.g. an ablation next to its full recipe); repeatable")
    rp.set_defaults(func=_report)
    args = parser.parse_args(argv)
    try:
        threads = getattr(args, "torch_threads", 0)
        if threads < 0:
            raise ValueError(f"--torch-threads must be 0 (torch's choice) or positive, got {threads}")
        if threads and args.checkpoint:  # reference policies never load torch
            set_torch_threads(threads)
        args.func(args)
    except (ValueError, RuntimeError, OSError, KeyError) as exc:  # OSError: a file, or a storage it cannot reach
        print(f"gitsr {args.command}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
