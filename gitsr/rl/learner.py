"""What every learner offers the rest of the library: evaluation, rendering, transfer, experiments and the
replay datamodule use a learner through this and nothing else, so that ``model: class_path:`` in a recipe
can name any of them (the shipped one: :class:`gitsr.rl.MADQN`)."""

from __future__ import annotations

import importlib
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Learner", "learner_class", "check_learner_config", "config_error", "log_episode", "DEFAULT_LEARNER"]

#: the learner of checkpoints that name none (written before learners were chosen by class path)
DEFAULT_LEARNER = "gitsr.rl.MADQN"


@runtime_checkable
class Learner(Protocol):
    """A LightningModule that acts for the env and trains on what its datamodule gives it: a replay learner
    (:class:`gitsr.rl.MADQN`, :class:`gitsr.rl.QMIX`) on :class:`gitsr.rl.ReplayDataModule`'s batches, an
    on-policy one (``on_policy = True``: :class:`gitsr.rl.MAPPO`) on :class:`gitsr.rl.RolloutDataModule`'s
    minibatches, which also asks it for ``sample_batch(obs, rng) -> (actions, log_probs, critic outputs)``,
    ``values(obs)`` (the critic's outputs), ``value_of(outputs)`` (values from them: a value normalisation
    undone), ``gamma`` and ``gae_lambda``. Both datamodules collect with :class:`gitsr.rl.Collector`.

    - ``obs_keys``: the observation keys it reads (the replay stores those).
    - ``act(obs, epsilon, rng)``: actions ``(n_cavs,)`` for one unbatched observation; ``epsilon=0`` is the
      learner's greedy policy (evaluation), more explores.
    - ``act_batch(obs, epsilon, rng)``: the same for ``N`` stacked observations, ``(N, n_cavs)``.
    - ``materialize(obs)``: run once on a batched observation so that lazy layers take the env's widths.
    - ``encoder_names()``: its encoders' submodule names (what :class:`gitsr.rl.InitFromCheckpoint` copies
      for ``modules: [encoders]``).
    - ``training_step`` returns ``{"loss", "td_errors"}`` where its replay is prioritized.
    """

    @property
    def obs_keys(self) -> tuple[str, ...]: ...

    def act(self, obs: dict[str, np.ndarray], epsilon: float, rng: np.random.Generator) -> np.ndarray: ...

    def act_batch(self, obs: dict[str, np.ndarray], epsilon: float, rng: np.random.Generator) -> np.ndarray: ...

    def materialize(self, obs: dict[str, Any]) -> None: ...

    def encoder_names(self) -> list[str]: ...


def learner_class(class_path: str) -> type:
    """The learner class named by ``class_path`` (``module.Class``): imported, and refused in one line
    (``ValueError``) unless it is a LightningModule with every method of :class:`Learner`."""
    import lightning as L

    module_name, _, name = str(class_path).rpartition(".")
    try:
        cls = getattr(importlib.import_module(module_name), name) if module_name else None
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"no learner {class_path!r}: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, L.LightningModule)):
        raise ValueError(f"{class_path!r} is not a learner: not a LightningModule class")
    missing = [m for m in ("obs_keys", "act", "act_batch", "materialize", "encoder_names") if not hasattr(cls, m)]
    if missing:
        raise ValueError(f"{class_path!r} is not a learner: it lacks {missing} (see gitsr.rl.learner.Learner)")
    return cls


_WRAPPERS = ("Does not validate against any of the Union subtypes", "Problem with given class_path")


def config_error(exc: BaseException) -> str:
    """The message of an error of building from a configuration. Where jsonargparse wrapped a constructor's
    own ``ValueError`` in its union message ("Does not validate against any of the Union subtypes ..."), that
    error, in one line; where it refused a key of a class, its reason (``gitsr.rl.MADQN: Option 'nope' is not
    accepted``); any other error's message as it is."""
    text = str(exc).strip()
    if not any(w in text for w in _WRAPPERS):
        return str(exc)
    first = text.splitlines()[0]
    key = f"{first} " if first.startswith("Parser key") else ""  # 'Parser key "model":' names the key
    inner: BaseException | None = exc.__cause__ or exc.__context__
    while inner is not None:  # through jsonargparse's wrappers only, to the constructor's error
        inner_text = str(inner).strip()
        if isinstance(inner, ValueError) and inner_text and not any(w in inner_text for w in _WRAPPERS):
            return key + " ".join(inner_text.split())
        if not any(w in inner_text for w in _WRAPPERS):
            break
        inner = inner.__cause__ or inner.__context__
    raw = text.splitlines()
    for k, line in enumerate(raw):
        if line.strip().startswith("- Problem with given class_path") and k + 1 < len(raw):
            where = line.split("'")[1] if "'" in line else "the class"
            depth = len(line) - len(line.lstrip())
            reason = []  # the lines under it, to the next item at its depth: 'Parser key "x": Expected ...'
            for more in raw[k + 1:]:
                if len(more) - len(more.lstrip()) <= depth:
                    break
                reason.append(more.strip())
            return f"{key}{where}: {' '.join(reason)}"
    return " ".join(text.split())


def check_learner_config(model: Any) -> None:
    """Build the learner of a parsed ``gitsr fit`` configuration's ``model`` (its ``class_path`` and
    ``init_args``) once, so that what only its constructor refuses (a ``null`` where a number is needed, a
    value out of range) is a one-line ``ValueError`` (:func:`config_error`) before any run starts."""
    from jsonargparse import ArgumentParser
    import lightning as L

    parser = ArgumentParser(exit_on_error=False)
    parser.add_subclass_arguments(L.LightningModule, "model")
    try:
        config = parser.parse_object({"model": model.as_dict() if hasattr(model, "as_dict") else dict(model)})
        parser.instantiate_classes(config)
    except Exception as exc:  # jsonargparse's errors, the constructor's own
        raise ValueError(config_error(exc)) from None


def log_episode(module: Any) -> None:
    """Log the training episode that just ended (the datamodule's ``last_episode``) as ``episode/*``: what every
    learner's ``on_train_epoch_end`` does, one epoch being one training episode."""
    dm = getattr(module.trainer, "datamodule", None)
    episode = getattr(dm, "last_episode", None)
    if not episode:
        return
    for name in ("return", "success_rate", "collisions"):
        module.log(f"episode/{name}", episode[name], prog_bar=True)
    for name in ("mean_speed", "epsilon", "episode_steps", "env_steps", "env_steps_per_s"):
        module.log(f"episode/{name}", episode[name])
