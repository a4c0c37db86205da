"""One progress bar over a whole training run, instead of Lightning's bar per episode; plain lines in a log."""

from __future__ import annotations

import sys
import time
from typing import IO, Any, Optional

from lightning.pytorch.callbacks.progress.progress_bar import ProgressBar

__all__ = ["RunProgressBar"]

#: the clock of the log lines (a module attribute, so that a test can drive it)
_clock = time.monotonic


def _hms(seconds: float) -> str:
    """``mm:ss``, or ``h:mm:ss`` from an hour on (tqdm's format)."""
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h:d}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class RunProgressBar(ProgressBar):
    """A bar over the run's episodes (``max_epochs``), after one over the warm-up steps.

    It shows episodes done of the total, elapsed time and ETA, env steps/s, and the latest
    episode's return, success rate and collisions, e.g.::

        train: 37%|███▋      | 1110/3000 [03:54<06:39, 4.7 episode/s, steps/s=212, return=183.4, success=0.75, coll=1]

    When its stream is not a terminal (a log file, CI) it prints plain lines instead, one
    every ``every_episodes`` episodes or ``every_seconds`` seconds, whichever comes first
    (checked at each episode's end), and one after the last episode; the warm-up likewise
    every ``every_seconds`` and when it is done::

        warm-up: 1250/2000 steps | elapsed 00:12 | ETA 00:07
        train: episode 1110/3000 (37%) | elapsed 03:54 | ETA 06:39 | steps/s 212 | return 183.4 | success 0.75 | coll 1

    Elapsed time and ETA are of this run's episodes (a resumed run counts from where it
    resumed); with no ``max_epochs`` there is no total and no ETA. Nothing is shown while
    Lightning has it disabled (``enable_progress_bar=False``, ranks other than 0).

    Args:
        stream: where to draw or print (default ``sys.stderr``).
        force: draw the bar even when the stream is not a terminal (default ``False``).
        every_episodes: a log line at least every this many episodes (default ``10``).
        every_seconds: a log line at least every this many seconds (default ``60``).
    """

    def __init__(self, stream: Optional[IO[str]] = None, force: bool = False, every_episodes: int = 10,
                 every_seconds: float = 60.0) -> None:
        super().__init__()
        if isinstance(every_episodes, bool) or not isinstance(every_episodes, int) or every_episodes < 1:
            raise ValueError(f"every_episodes must be a positive integer, got {every_episodes!r}")
        if not every_seconds > 0:
            raise ValueError(f"every_seconds must be positive, got {every_seconds!r}")
        self.stream, self.force = stream, force
        self.every_episodes, self.every_seconds = every_episodes, float(every_seconds)
        self._enabled = True
        self.bar: Any = None
        self._warm: Any = None
        self._total: Optional[int] = None
        self._initial = self._done = self._last_done = 0
        self._start: Optional[float] = None  # the first episode's start: the warm-up is not in the ETA's rate
        self._last_time = 0.0  # of the last line
        self._warm_start: Optional[float] = None
        self._warm_time = 0.0

    def disable(self) -> None:
        self._enabled = False

    def enable(self) -> None:
        self._enabled = True

    @property
    def active(self) -> bool:
        """Whether it draws the bar (its stream a terminal, or ``force``)."""
        stream = self.stream or sys.stderr
        return self._enabled and (self.force or (hasattr(stream, "isatty") and stream.isatty()))

    @property
    def logs_lines(self) -> bool:
        """Whether it prints plain lines (enabled, and no bar drawn)."""
        return self._enabled and not self.active

    def _line(self, text: str) -> None:
        stream = self.stream or sys.stderr
        print(text, file=stream, flush=True)  # flushed: a log file shows it while the run goes on

    def _new(self, total, desc: str, unit: str, initial: int = 0):
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, unit=unit, initial=initial, file=self.stream or sys.stderr,
                    dynamic_ncols=True, smoothing=0.05)

    def setup(self, trainer, pl_module, stage: str) -> None:
        super().setup(trainer, pl_module, stage)
        self._warm = None
        self._warm_start = None
        dm = trainer.datamodule
        # the warm-up runs when Lightning first draws from the data, before on_train_start
        if (self.active or self.logs_lines) and dm is not None and hasattr(dm, "warmup_progress"):
            dm.warmup_progress = self._warmup
            self._warm_start = self._warm_time = _clock()

    def on_train_start(self, trainer, pl_module) -> None:
        total = trainer.max_epochs if trainer.max_epochs and trainer.max_epochs > 0 else None
        self._total, self._initial = total, trainer.current_epoch
        self._done = self._last_done = self._initial
        self._start = None

    def _warmup(self, done: int, total: int) -> None:
        if self.active:
            if self._warm is None:
                self._warm = self._new(total, "warm-up", "step")
            self._warm.update(done - self._warm.n)
            if done >= total:
                self._warm.close()
            return
        if not self.logs_lines:
            return
        now = _clock()
        if done >= total or now - self._warm_time >= self.every_seconds:
            elapsed = now - (self._warm_start if self._warm_start is not None else now)
            eta = elapsed / done * (total - done) if done else None
            self._line(f"warm-up: {done}/{total} steps | elapsed {_hms(elapsed)} | "
                       f"ETA {_hms(eta) if eta is not None else '?'}")
            self._warm_time = now

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        if self.active and self.bar is None:
            self.bar = self._new(self._total, "train", "episode", initial=self._initial)
        if self.logs_lines and self._start is None:
            self._start = self._last_time = _clock()

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        episode = getattr(trainer.datamodule, "last_episode", None) or {}
        self._done += 1
        if self.bar is not None:
            if episode:
                self.bar.set_postfix({"steps/s": f"{episode['env_steps_per_s']:.0f}",
                                      "return": f"{episode['return']:.1f}",
                                      "success": f"{episode['success_rate']:.2f}",
                                      "coll": f"{episode['collisions']:.0f}"}, refresh=False)
            self.bar.update(1)
        elif self.logs_lines:
            now = _clock()
            if self._done - self._last_done >= self.every_episodes or now - self._last_time >= self.every_seconds:
                self._log_episode(now, episode)

    def _log_episode(self, now: float, episode: dict) -> None:
        done, total = self._done, self._total
        elapsed = now - self._start if self._start is not None else 0.0
        ran = done - self._initial  # this run's episodes: a resumed run's rate is its own
        head = f"train: episode {done}/{total} ({100 * done / total:.0f}%)" if total else f"train: episode {done}"
        eta = "?" if not total or not ran else _hms(elapsed / ran * max(total - done, 0))
        parts = [head, f"elapsed {_hms(elapsed)}", f"ETA {eta}"]
        if episode:
            parts += [f"steps/s {episode['env_steps_per_s']:.0f}", f"return {episode['return']:.1f}",
                      f"success {episode['success_rate']:.2f}", f"coll {episode['collisions']:.0f}"]
        self._line(" | ".join(parts))
        self._last_done, self._last_time = done, now

    def on_train_end(self, trainer, pl_module) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        elif self.logs_lines and self._done > self._last_done:  # the last episode's line, unless just printed
            self._log_episode(_clock(), getattr(trainer.datamodule, "last_episode", None) or {})
