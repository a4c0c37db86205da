"""Start a run from parts of another run's model: chosen submodules, optionally frozen."""

from __future__ import annotations

import logging
from typing import Sequence

import lightning as L

from gitsr.rl.checkpoint import load_checkpoint

__all__ = ["InitFromCheckpoint", "ENCODERS"]

log = logging.getLogger(__name__)

#: the shorthand for every branch's encoder (``q_network.branches.<i>.encoder``)
ENCODERS = "encoders"


class InitFromCheckpoint(L.Callback):
    """Copy the weights of ``modules`` from ``checkpoint`` into the model before training.

    For transfer between tasks: e.g. the encoders of a run on the off-ramp task into a run on
    the merge task, frozen or fine-tuned. Runs at ``setup``, once the model's lazy layers have
    their widths, and before the optimizer is built; the target network then copies the online
    one. A resumed run (``--ckpt_path``) restores its own weights over these afterwards.

    In a recipe or on the command line::

        trainer:
          callbacks:
            - class_path: gitsr.rl.InitFromCheckpoint
              init_args: {checkpoint: runs/offramp/checkpoints/last.ckpt, modules: [encoders], freeze: true}

    Args:
        checkpoint: a ``gitsr fit`` checkpoint (read with ``weights_only=True``).
        modules: names of submodules of the ``MADQN`` module, e.g.
            ``q_network.branches.0.encoder``; ``"encoders"`` (default) stands for every branch's
            encoder.
        freeze: keep those weights fixed (no gradients, no optimizer updates) (default ``False``).
        strict: refuse a tensor whose shape differs between the checkpoint and the model
            (default ``True``); with ``False`` such tensors keep their fresh weights, with a warning.
    """

    def __init__(self, checkpoint: str, modules: Sequence[str] = (ENCODERS,), freeze: bool = False,
                 strict: bool = True) -> None:
        if not modules:
            raise ValueError("modules must name at least one submodule")
        self.checkpoint, self.modules, self.freeze, self.strict = checkpoint, list(modules), freeze, strict
        self.copied: list[str] = []

    def _names(self, pl_module) -> list[str]:
        names = []
        for name in self.modules:
            if name == ENCODERS:
                names += [f"q_network.branches.{i}.encoder" for i in range(len(pl_module.q_network.branches))]
            else:
                names.append(name)
        return names

    def setup(self, trainer, pl_module, stage: str) -> None:
        source = load_checkpoint(self.checkpoint)["state_dict"]
        own = pl_module.state_dict()
        names = self._names(pl_module)
        submodules = dict(pl_module.named_modules())
        updates, skipped = {}, []
        for name in names:
            if name not in submodules:
                raise ValueError(f"InitFromCheckpoint: the model has no submodule {name!r}")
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
        pl_module.sync_target()
        for name in names:
            if self.freeze:
                submodules[name].requires_grad_(False)
        self.copied = sorted(updates)
        for key in skipped:
            log.warning("InitFromCheckpoint: %s kept fresh: its shape differs from %s's", key, self.checkpoint)
        log.info("InitFromCheckpoint: %d tensors of %s from %s%s", len(updates), names, self.checkpoint,
                 " (frozen)" if self.freeze else "")

    def on_train_start(self, trainer, pl_module) -> None:
        if self.freeze:  # frozen layers also stay in eval mode (dropout off), whatever Lightning sets
            for name in self._names(pl_module):
                dict(pl_module.named_modules())[name].eval()

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self.on_train_start(trainer, pl_module)
