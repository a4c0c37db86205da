"""One progress bar over a whole training run, instead of Lightning's bar per episode."""

from __future__ import annotations

import sys
from typing import IO, Any, Optional

from lightning.pytorch.callbacks.progress.progress_bar import ProgressBar

__all__ = ["RunProgressBar"]


class RunProgressBar(ProgressBar):
    """A bar over the run's episodes (``max_epochs``), after one over the warm-up steps.

    It shows episodes done of the total, elapsed time and ETA, env steps/s, and the latest
    episode's return, success rate and collisions, e.g.::

        train: 37%|███▋      | 1110/3000 [03:54<06:39, 4.7 episode/s, steps/s=212, return=183.4, success=0.75, coll=1]

    Quiet when its stream is not a terminal (a log file, CI): the per-episode figures are in
    the logger then.

    Args:
        stream: where to draw (default ``sys.stderr``).
        force: draw even when the stream is not a terminal (default ``False``).
    """

    def __init__(self, stream: Optional[IO[str]] = None, force: bool = False) -> None:
        super().__init__()
        self.stream, self.force = stream, force
        self._enabled = True
        self.bar: Any = None
        self._warm: Any = None

    def disable(self) -> None:
        self._enabled = False

    def enable(self) -> None:
        self._enabled = True

    @property
    def active(self) -> bool:
        stream = self.stream or sys.stderr
        return self._enabled and (self.force or (hasattr(stream, "isatty") and stream.isatty()))

    def _new(self, total, desc: str, unit: str, initial: int = 0):
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, unit=unit, initial=initial, file=self.stream or sys.stderr,
                    dynamic_ncols=True, smoothing=0.05)

    def setup(self, trainer, pl_module, stage: str) -> None:
        super().setup(trainer, pl_module, stage)
        self._warm = None
        dm = trainer.datamodule
        # the warm-up runs when Lightning first draws from the data, before on_train_start
        if self.active and dm is not None and hasattr(dm, "warmup_progress"):
            dm.warmup_progress = self._warmup

    def on_train_start(self, trainer, pl_module) -> None:
        total = trainer.max_epochs if trainer.max_epochs and trainer.max_epochs > 0 else None
        self._total, self._initial = total, trainer.current_epoch

    def _warmup(self, done: int, total: int) -> None:
        if self._warm is None:
            self._warm = self._new(total, "warm-up", "step")
        self._warm.update(done - self._warm.n)
        if done >= total:
            self._warm.close()

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        if self.active and self.bar is None:
            self.bar = self._new(self._total, "train", "episode", initial=self._initial)

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if self.bar is None:
            return
        episode = getattr(trainer.datamodule, "last_episode", None) or {}
        if episode:
            self.bar.set_postfix({"steps/s": f"{episode['env_steps_per_s']:.0f}",
                                  "return": f"{episode['return']:.1f}",
                                  "success": f"{episode['success_rate']:.2f}",
                                  "coll": f"{episode['collisions']:.0f}"}, refresh=False)
        self.bar.update(1)

    def on_train_end(self, trainer, pl_module) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
