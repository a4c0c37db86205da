"""Checkpoints: written atomically beside their target, read without running code from them."""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any, Callable, Optional

import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.pytorch.callbacks import ModelCheckpoint

__all__ = ["AtomicCheckpointIO", "EpisodeCheckpoint", "load_checkpoint", "load_module", "check_resume",
           "NotACheckpointError"]


class NotACheckpointError(ValueError):
    """The file is not a checkpoint of ``gitsr fit`` (or is damaged)."""


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint I/O, but a checkpoint replaces its file only once fully on disk.

    Lightning's default stages the file in the system's temporary folder and moves it into
    place; where that folder is on another filesystem (``TMPDIR=/dev/shm``), the move is a
    copy, and a kill during it leaves a truncated checkpoint and a stray temporary file. Here
    the checkpoint is written to a hidden file in its own folder, flushed to disk (fsync) and
    renamed over the target, which is atomic within a filesystem: a reader sees the old file
    or the new one, never a part. A temporary file left by a killed process is removed by
    the next save into the same folder.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Optional[Any] = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temporaries(path)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as f:
                torch.save(checkpoint, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        _fsync_folder(path.parent)  # the rename itself survives a power cut


def _remove_stale_temporaries(path: Path) -> None:
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:-len(".tmp")]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            tmp.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def load_checkpoint(path: str | os.PathLike, map_location: str | Callable | None = "cpu") -> dict[str, Any]:
    """The contents of a ``gitsr fit`` checkpoint, read with ``torch.load(weights_only=True)``.

    ``weights_only`` unpickles tensors, containers and plain values only, so a crafted file
    cannot run code while it is read. Anything that is not such a checkpoint (a text or empty
    file, a damaged archive, another program's pickle) raises :class:`NotACheckpointError`,
    one line naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, EOFError, zipfile.BadZipFile, RuntimeError, ValueError, TypeError,
            AttributeError, ImportError, IndexError, KeyError, UnicodeDecodeError) as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if isinstance(exc, pickle.UnpicklingError) and "Unsupported global" in str(exc):
            reason = "it holds objects other than tensors and plain values, which are not loaded (weights_only)"
        elif isinstance(exc, (pickle.UnpicklingError, KeyError, IndexError, EOFError, UnicodeDecodeError)):
            # the unpickler met bytes no pickle has (a text file: torch names an opcode, or fails on a lookup)
            plain = isinstance(exc, pickle.UnpicklingError) or reason == type(exc).__name__  # no more to say
            detail = "" if plain else f" ({type(exc).__name__}: {reason})"
            reason = "it is empty" if path.stat().st_size == 0 else f"it is not a file torch.save wrote{detail}"
        raise NotACheckpointError(f"{path} is not a gitsr checkpoint: {reason[:300]}") from None
    hparams = data.get("hyper_parameters") if isinstance(data, dict) else None
    if not isinstance(hparams, dict) or "state_dict" not in data or not (
            "_class_path" in hparams or "q_network" in hparams):  # a learner's, or one before learners were named
        raise NotACheckpointError(f"{path} is not a gitsr checkpoint: it holds no learner and hyper-parameters")
    return data


def load_module(path: str | os.PathLike, map_location: str = "cpu"):
    """``(learner, datamodule hyper-parameters)`` of a checkpoint; see :func:`load_checkpoint`.

    The learner is rebuilt by the class the checkpoint recorded (``gitsr fit`` records its ``class_path``;
    one that records none is a :data:`~gitsr.rl.learner.DEFAULT_LEARNER`'s), which must be a learner
    (:func:`gitsr.rl.learner.learner_class`), from the checkpoint's configuration (its networks'
    ``class_path`` entries are imported and must be ``torch.nn.Module`` classes, as in a recipe); then its
    weights are loaded.
    """
    from gitsr.rl.learner import DEFAULT_LEARNER, learner_class

    data = load_checkpoint(path, map_location)
    try:
        cls: Any = learner_class(data["hyper_parameters"].get("_class_path", DEFAULT_LEARNER))
    except ValueError as exc:
        raise NotACheckpointError(f"{path}: {exc}") from None
    try:
        module = cls.load_from_checkpoint(str(path), map_location=map_location, weights_only=True)
    except (RuntimeError, ValueError, TypeError, KeyError) as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise NotACheckpointError(f"{path}: its model could not be rebuilt: {reason[:300]}") from None
    return module, dict(data.get("datamodule_hyper_parameters") or {})


def check_resume(path: str | os.PathLike, module: torch.nn.Module, env_id: str) -> None:
    """Refuse, before training starts, a checkpoint that ``module`` (built, its lazy layers given their widths by
    :meth:`gitsr.rl.ReplayDataModule.check_model`) cannot resume on ``env_id``: a missing file or one that is
    not a checkpoint (:func:`load_checkpoint`), one trained on another task, or one whose network has other
    parameters or widths. Each is a one-line :class:`ValueError`, where Lightning would fail after the run's
    folders are made, with a traceback (or a long list of mismatched tensors).
    """
    try:
        data = load_checkpoint(path)
    except FileNotFoundError as exc:
        raise ValueError(f"ckpt_path: {exc}") from None
    trained = dict(data.get("datamodule_hyper_parameters") or {})
    trained_on = trained.get("env_id")
    if trained_on is not None and trained_on != env_id:
        raise ValueError(f"{path} was trained on {trained_on}, and this run's env is {env_id}: a run resumes on its "
                         "own task (to start a run on another task from its weights, use gitsr.rl.InitFromCheckpoint)")
    theirs, ours = data["state_dict"], module.state_dict()
    missing, extra = [k for k in ours if k not in theirs], [k for k in theirs if k not in ours]
    if missing or extra:
        raise ValueError(f"{path} holds another network than this run's ({len(missing)} of this run's parameters "
                         f"are not in it, e.g. {(missing or ['-'])[0]}; {len(extra)} of its are not in this run's, "
                         f"e.g. {(extra or ['-'])[0]}): resume with the recipe it was trained with")
    differ = [(k, tuple(theirs[k].shape), tuple(v.shape)) for k, v in ours.items()
              if not torch.nn.parameter.is_lazy(v) and tuple(theirs[k].shape) != tuple(v.shape)]
    if differ:
        name, was, now = differ[0]
        more = f" (and {len(differ) - 1} more)" if len(differ) > 1 else ""
        raise ValueError(f"{path}'s network has other widths than this run's: {name} is {was} in the checkpoint and "
                         f"{now} here{more}; resume with the env arguments it was trained with: "
                         f"data.env_kwargs={dict(trained.get('env_kwargs') or {})}")


class EpisodeCheckpoint(ModelCheckpoint):
    """``last.ckpt`` every ``every_n_episodes`` training episodes and after the last one.

    One file, rewritten in place (atomically, by :class:`AtomicCheckpointIO`): a per-episode
    checkpoint plus Lightning's default top-k copy cost about a tenth of a GITSR run on two
    CPU cores; every 10 episodes it is under 1%. A killed run resumes from at most
    ``every_n_episodes - 1`` episodes back.

    Args:
        dirpath: folder of ``last.ckpt`` (default: the run's ``checkpoints/``, as ModelCheckpoint's).
        every_n_episodes: (default ``10``).
    """

    def __init__(self, dirpath: str | None = None, every_n_episodes: int = 10) -> None:
        if every_n_episodes < 1:
            raise ValueError(f"every_n_episodes must be at least 1, got {every_n_episodes}")
        super().__init__(dirpath=dirpath, save_last=True, save_top_k=0, enable_version_counter=False)
        self.every_n_episodes = every_n_episodes

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        done = trainer.current_epoch + 1
        last = trainer.max_epochs is not None and trainer.max_epochs > 0 and done >= trainer.max_epochs  # -1: none
        if done % self.every_n_episodes == 0 or last or trainer.should_stop:
            trainer.save_checkpoint(os.path.join(str(self.dirpath), f"{self.CHECKPOINT_NAME_LAST}{self.FILE_EXTENSION}"),
                                    weights_only=False)  # the full training state, for resuming

    def on_validation_end(self, trainer, pl_module) -> None:
        pass  # no validation loop; saving is per episode only
