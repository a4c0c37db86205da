"""Evaluation during training: the greedy policy on a fixed validation range of seeds every K episodes, logged as
``val/*``, with ``best.ckpt`` kept by a validation metric beside ``last.ckpt``."""

from __future__ import annotations

import json
import math
import os
from typing import Any

import lightning as L
import numpy as np

__all__ = ["Validation", "VALIDATION_SEED", "TEST_RANGES"]

#: the first seed of the default validation range: 5000-5999 is never reported on (the reported test ranges are
#: 0-49 and 7000-7099, docs/results.md); training episodes are seeded from [2**30, 2**31)
VALIDATION_SEED = 5000
#: the seed ranges results are reported on (inclusive): a validation there warns
TEST_RANGES = ((0, 49), (7000, 7099))


class Validation(L.Callback):
    """Greedy evaluation of the learner during training, on a validation range no result is reported on.

    After every ``every_n_episodes`` training episodes (and after the last), the learner's greedy policy
    (``act`` at epsilon 0, eval mode) plays ``episodes`` episodes of seeds ``seed, seed + 1, ...`` in an env
    of its own in this process: the training env's task and arguments, with ``env_kwargs`` on top. With one
    training env in this process that env holds libsumo, so the validation env runs on TraCI (a SUMO process
    of its own; ``sumo_backend="auto"``); with ``num_envs > 1`` the training envs are in workers and the
    validation env takes libsumo. The mean of each metric is logged as ``val/success_rate``,
    ``val/collisions``, ``val/mean_speed``, ``val/return``, and where ``monitor`` improves (by ``mode``) the
    full training state is saved as ``best.ckpt`` beside ``last.ckpt`` (``dirpath``: default the run's
    ``checkpoints/``). The same episodes every time, so validations compare; training is not touched (the
    learner's and the datamodule's generators are not drawn from).

    Args:
        every_n_episodes: training episodes between validations (default ``50``).
        episodes: validation episodes each time (default ``10``).
        seed: the first validation seed (default :data:`VALIDATION_SEED`, ``5000``); the range must stay
            below ``2**30`` (training seeds), and one overlapping :data:`TEST_RANGES` warns.
        monitor: the metric ``best.ckpt`` is kept by: ``success_rate`` (default), ``collisions``,
            ``mean_speed`` or ``return``.
        mode: ``"max"`` (default) or ``"min"``.
        save_best: keep ``best.ckpt`` (default ``True``).
        save_each: also keep each validation's training state as ``episode-<e>.ckpt`` (``e`` the training
            episodes done, five digits) beside it, so that where to stop can be chosen afterwards on a larger
            validation range: the checkpoint of episode ``e`` is what the same run with ``max_epochs: e`` ends
            with (default ``False``).
        env_kwargs: env arguments on top of the training env's (default none: the training env's own).
        dirpath: folder of ``best.ckpt`` (default: the run's ``checkpoints/``, where ``last.ckpt`` is).
        log_file: also append each validation's means to this JSON-lines file, one line
            ``{"episode": e, "val/success_rate": ..., ...}`` each time, flushed at once (what
            ``gitsr tune`` reads while the run trains; default ``None``: none).
    """

    METRICS = ("success_rate", "collisions", "mean_speed", "return")

    def __init__(self, every_n_episodes: int = 50, episodes: int = 10, seed: int = VALIDATION_SEED,
                 monitor: str = "success_rate", mode: str = "max", save_best: bool = True,
                 save_each: bool = False, env_kwargs: dict[str, Any] | None = None, dirpath: str | None = None,
                 log_file: str | None = None) -> None:
        from gitsr.evaluation import check_seeds

        if every_n_episodes < 1 or episodes < 1:
            raise ValueError(f"Validation needs every_n_episodes >= 1 and episodes >= 1, got {every_n_episodes}, "
                             f"{episodes}")
        for name, value in (("every_n_episodes", every_n_episodes), ("episodes", episodes), ("seed", seed)):
            if not isinstance(value, int) or isinstance(value, bool):
                raise ValueError(f"Validation {name} must be an integer, got {value!r}")
        try:  # the evaluation's own rule: never a training episode's seed
            check_seeds(seed, episodes)
        except ValueError as exc:
            raise ValueError(f"Validation seeds {seed}..{seed + episodes - 1}: {exc}") from None
        overlap = [f"{a}-{b}" for a, b in TEST_RANGES if seed <= b and a <= seed + episodes - 1]
        if overlap:
            import warnings

            warnings.warn(f"Validation seeds {seed}..{seed + episodes - 1} overlap the test range(s) {overlap} that "
                          "docs/results.md reports on: a best.ckpt chosen there is not judged on held-out episodes",
                          UserWarning, stacklevel=2)
        for name, flag in (("save_best", save_best), ("save_each", save_each)):
            if not isinstance(flag, bool):
                raise ValueError(f"Validation {name} must be true or false, got {flag!r}")
        if monitor not in self.METRICS:
            raise ValueError(f"Validation monitor must be one of {list(self.METRICS)}, got {monitor!r}")
        if mode not in ("max", "min"):
            raise ValueError(f"Validation mode must be 'max' or 'min', got {mode!r}")
        self.every_n_episodes, self.episodes, self.seed = every_n_episodes, episodes, seed
        self.monitor, self.mode, self.save_best, self.save_each = monitor, mode, save_best, save_each
        self.log_file = log_file
        self.env_kwargs, self.dirpath = dict(env_kwargs or {}), dirpath
        self.best = -math.inf if mode == "max" else math.inf  #: the best ``monitor`` value so far
        self.best_episode = 0  #: the training episodes done at that validation
        self.last: dict[str, float] = {}  #: the means of the latest validation
        self._env: Any = None

    @property
    def state_key(self) -> str:
        return self._generate_state_key(monitor=self.monitor, mode=self.mode, seed=self.seed, episodes=self.episodes)

    def state_dict(self) -> dict[str, Any]:  # a resumed run keeps its best so far
        return {"best": self.best, "best_episode": self.best_episode}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.best, self.best_episode = float(state_dict["best"]), int(state_dict["best_episode"])

    def setup(self, trainer, pl_module, stage: str) -> None:
        from gitsr.envs import check_env_args, task_class

        dm = trainer.datamodule
        kwargs = {**dm.env_kwargs, **self.env_kwargs}
        check_env_args(dm.env_id, kwargs)  # a wrong key or value: at once, not after K episodes
        task: Any = task_class(dm.env_id)
        task.Config.from_kwargs({k: v for k, v in kwargs.items() if k != "config"})

    def _make_env(self, trainer):
        if self._env is None:
            from gitsr.envs import make

            dm = trainer.datamodule
            # the training env may hold this process's libsumo: "auto" then gives this one a SUMO of its own
            self._env = make(dm.env_id, **{**dm.env_kwargs, "sumo_backend": "auto", **self.env_kwargs})
        return self._env

    def validate(self, trainer, pl_module) -> dict[str, float]:
        """Play the validation episodes now; the means of the four metrics."""
        from gitsr.evaluation import GreedyPolicy, run_episodes

        training = pl_module.training
        try:
            results = run_episodes(self._make_env(trainer), GreedyPolicy(pl_module),
                                   range(self.seed, self.seed + self.episodes))
        finally:
            pl_module.train(training)
        return {name: float(np.mean([r[name] for r in results])) for name in self.METRICS}

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        done = trainer.current_epoch + 1
        last = trainer.max_epochs is not None and trainer.max_epochs > 0 and done >= trainer.max_epochs  # -1: none
        if not (done % self.every_n_episodes == 0 or last or trainer.should_stop):
            return
        self.last = self.validate(trainer, pl_module)
        for name, value in self.last.items():
            pl_module.log(f"val/{name}", value, prog_bar=name == self.monitor)
        value = self.last[self.monitor]
        better = value > self.best if self.mode == "max" else value < self.best
        if better:
            self.best, self.best_episode = value, done
            if self.save_best:
                trainer.save_checkpoint(os.path.join(self._folder(trainer), "best.ckpt"), weights_only=False)
        if self.save_each:
            trainer.save_checkpoint(os.path.join(self._folder(trainer), f"episode-{done:05d}.ckpt"), weights_only=False)
        if self.log_file is not None:  # after best.ckpt: a reader of the line finds the checkpoint of it in place
            with open(self.log_file, "a") as f:
                f.write(json.dumps({"episode": done, **{f"val/{k}": v for k, v in self.last.items()}}) + "\n")

    def _folder(self, trainer) -> str:
        """``dirpath``, else where the run's ``last.ckpt`` goes."""
        if self.dirpath is not None:
            return self.dirpath
        for callback in trainer.checkpoint_callbacks:
            if getattr(callback, "dirpath", None):
                return str(callback.dirpath)
        from gitsr.cli import run_dir

        return os.path.join(run_dir(trainer), "checkpoints")

    def teardown(self, trainer, pl_module, stage: str) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None
