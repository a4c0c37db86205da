"""Start a run from parts of another run's model: chosen submodules, optionally frozen."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Sequence

import lightning as L
from lightning.pytorch.utilities.rank_zero import rank_zero_info

from gitsr.rl.checkpoint import load_checkpoint

__all__ = ["InitFromCheckpoint", "ENCODERS", "MissingSourceError"]

log = logging.getLogger(__name__)

#: the shorthand for every branch's encoder (``q_network.branches.<i>.encoder``)
ENCODERS = "encoders"


class MissingSourceError(FileNotFoundError, ValueError):
    """The checkpoint to copy from is not there. Also a ``ValueError``: ``gitsr fit`` reports it in one line."""


class InitFromCheckpoint(L.Callback):
    """Copy the weights of ``modules`` from ``checkpoint`` into the model before training.

    For transfer between tasks: e.g. the encoders of a run on the off-ramp task into a run on
    the merge task, frozen or fine-tuned. In a Trainer it runs at the start of ``fit``, once the
    model's lazy layers have their widths and Lightning knows whether the run resumes; the target
    network then copies the online one. Called outside a Trainer (``setup(None, module, stage)``), it
    copies at once.

    A resumed run (``gitsr fit ... --ckpt_path last.ckpt``) copies nothing: its weights are the
    checkpoint's, so ``checkpoint`` may since have been moved or deleted. What was frozen is saved
    in the run's checkpoints and frozen again.

    In a recipe or on the command line::

        trainer:
          callbacks:
            - class_path: gitsr.rl.InitFromCheckpoint
              init_args: {checkpoint: runs/offramp/checkpoints/last.ckpt, modules: [encoders], freeze: true}

    Args:
        checkpoint: a ``gitsr fit`` checkpoint (read with ``weights_only=True``).
        modules: names of submodules of the learner, e.g. ``q_network.branches.0.encoder``;
            ``"encoders"`` (default) stands for every encoder the learner names (``encoder_names()``:
            MADQN's are every branch's).
        freeze: keep the copied weights fixed (no gradients, no optimizer updates) (default ``False``);
            tensors kept fresh (``strict=False``) keep training.
        strict: refuse a tensor whose shape differs between the checkpoint and the model
            (default ``True``); with ``False`` such tensors keep their fresh weights, with a warning.
    """

    def __init__(self, checkpoint: str, modules: Sequence[str] = (ENCODERS,), freeze: bool = False,
                 strict: bool = True) -> None:
        if not modules:
            raise ValueError("modules must name at least one submodule")
        self.checkpoint, self.modules, self.freeze, self.strict = checkpoint, list(modules), freeze, strict
        self.copied: list[str] = []  #: the tensors copied (parameters and buffers)
        self.frozen: list[str] = []  #: the parameters frozen: the copied ones, with ``freeze``
        self._restored = False  # a resumed run's state of this callback was loaded

    @property
    def state_key(self) -> str:
        return self._generate_state_key(modules=self.modules)

    def state_dict(self) -> dict[str, Any]:
        # saved in the run's checkpoints: a resumed run freezes the same parameters without the source
        return {"copied": list(self.copied), "frozen": list(self.frozen)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.copied = list(state_dict.get("copied", []))
        self.frozen = list(state_dict.get("frozen", []))
        self._restored = True

    def _names(self, pl_module) -> list[str]:
        names = []
        for name in self.modules:
            if name == ENCODERS:
                names += pl_module.encoder_names()  # the learner's (gitsr.rl.learner.Learner)
            else:
                names.append(name)
        submodules = dict(pl_module.named_modules())
        for name in names:
            if name not in submodules:
                raise ValueError(f"InitFromCheckpoint: the model has no submodule {name!r}")
        return names

    def setup(self, trainer, pl_module, stage: str) -> None:
        names = self._names(pl_module)  # a wrong name fails at once, before the run starts
        if trainer is None:  # outside a Trainer: nothing resumes
            self.copy(pl_module, names)

    def on_fit_start(self, trainer, pl_module) -> None:
        # after Lightning restored a resumed run's checkpoint (trainer.ckpt_path), before the first step
        names = self._names(pl_module)
        if not trainer.ckpt_path:
            self.copy(pl_module, names)
            return
        # through Lightning's logger: shown in the run's output, next to its "Restored all states" line
        rank_zero_info(f"InitFromCheckpoint: resuming from {trainer.ckpt_path}: its weights are restored, nothing is "
                       f"copied from {self.checkpoint}{'' if Path(self.checkpoint).is_file() else ' (not there)'}")
        if not self.freeze:
            return
        params = dict(pl_module.named_parameters())
        if not self._restored:  # a checkpoint saved before the frozen parameters were recorded
            self.frozen = sorted(k for k in params if any(k.startswith(n + ".") for n in names))
            log.warning("InitFromCheckpoint: %s records no frozen parameters: freezing all of %s",
                        trainer.ckpt_path, names)
        for key in self.frozen:
            if key not in params:
                raise ValueError(f"InitFromCheckpoint: {key}, frozen in {trainer.ckpt_path}, is not in this model")
            params[key].requires_grad_(False)

    def copy(self, pl_module, names: list[str] | None = None) -> None:
        """Copy the weights of ``modules`` from ``checkpoint`` into ``pl_module`` (and freeze them, with ``freeze``)."""
        names = self._names(pl_module) if names is None else names
        path = Path(self.checkpoint)
        if not path.is_file():  # one line naming the file (as given and where that is), not torch's traceback
            where = f" ({path.resolve()})" if not path.is_absolute() else ""
            raise MissingSourceError(f"InitFromCheckpoint: no checkpoint at {self.checkpoint}{where}")
        source = load_checkpoint(path)["state_dict"]
        own = pl_module.state_dict()
        updates, skipped = {}, []
        for name in names:
            keys = [k for k in source if k.startswith(name + ".")]
            if not keys:
                raise ValueError(f"InitFromCheckpoint: {self.checkpoint} holds no weights of {name!r}")
            for key in keys:
                if key not in own:
                    raise ValueError(f"InitFromCheckpoint: {key} of {self.checkpoint} is not in this model")
                if source[key].shape != own[key].shape:
                    if self.strict:
                        raise ValueError(
                            f"InitFromCheckpoint: {key} has shape {tuple(source[key].shape)} in {self.checkpoint} "
                            f"but {tuple(own[key].shape)} here (other env widths?); strict: false keeps such "
                            "tensors fresh")
                    skipped.append(key)
                    continue
                updates[key] = source[key]
        pl_module.load_state_dict(updates, strict=False)
        if hasattr(pl_module, "sync_target"):  # a learner with target networks: they start as copies
            pl_module.sync_target()
        self.copied = sorted(updates)
        # per parameter, not per module: a tensor kept fresh (other shape) must go on training
        params = dict(pl_module.named_parameters())
        self.frozen = [k for k in self.copied if k in params] if self.freeze else []
        for key in self.frozen:
            params[key].requires_grad_(False)
        for key in skipped:
            log.warning("InitFromCheckpoint: %s kept fresh%s: its shape differs from %s's", key,
                        " (and trained)" if self.freeze else "", self.checkpoint)
        rank_zero_info(f"InitFromCheckpoint: {len(updates)} tensors of {names} from {self.checkpoint}"
                       + (f" ({len(self.frozen)} parameters frozen)" if self.freeze else ""))

    def _frozen_modules(self, pl_module) -> list:
        """The modules under ``modules`` all of whose parameters are frozen (a module without parameters, e.g.
        dropout, goes with its parent)."""
        names = set(self.frozen)
        frozen = {id(p) for k, p in pl_module.named_parameters() if k in names}
        submodules = dict(pl_module.named_modules())
        out = []
        for name in self._names(pl_module):
            for module in submodules[name].modules():
                params = list(module.parameters())
                if params and all(id(p) in frozen for p in params):
                    out.append(module)
        return out

    def on_train_start(self, trainer, pl_module) -> None:
        if self.freeze:  # frozen layers also stay in eval mode (dropout off), whatever Lightning sets
            for module in self._frozen_modules(pl_module):
                module.eval()

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self.on_train_start(trainer, pl_module)
