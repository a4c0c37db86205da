"""The driving tasks on SUMO (one file each) and their building blocks (``sumo``, ``task``,
``observation``, ``actions``).

The envs are imported lazily so that ``import gitsr`` loads neither libsumo nor gymnasium's
env machinery; ``TASKS`` lists their gymnasium ids and where each is defined.
"""

from __future__ import annotations

from typing import Any

ENV_ID = "gitsr/HighwayOffRamp-v0"
MERGE_ENV_ID = "gitsr/HighwayMerge-v0"

#: gymnasium id -> entry point of every task
TASKS = {
    ENV_ID: "gitsr.envs.highway_offramp:HighwayOffRampEnv",
    MERGE_ENV_ID: "gitsr.envs.highway_merge:HighwayMergeEnv",
}

__all__ = ["ENV_ID", "MERGE_ENV_ID", "TASKS", "make", "task_class", "check_env_args",
           "HighwayOffRampEnv", "HighwayMergeEnv", "Departure", "CavStatus",
           "TaskConfig", "OffRampConfig", "MergeConfig",
           "CavParallelEnv", "HighwayOffRampParallelEnv", "register_envs"]


def register_envs() -> None:
    """Register every task of ``TASKS`` with gymnasium (idempotent)."""
    import gymnasium

    for env_id, entry_point in TASKS.items():
        if env_id not in gymnasium.registry:
            # A task truncates by itself (max_episode_steps argument): no TimeLimit wrapper on top. No passive
            # env checker either: after one failed first reset (e.g. refused while another env owns libsumo)
            # it fails every later step with a TypeError. The tests run gymnasium's full check_env instead.
            gymnasium.register(id=env_id, entry_point=entry_point, disable_env_checker=True)


def task_class(env_id: str) -> type:
    """The class of the task ``env_id`` (``ValueError``, with the close match and the known ids, for another id)."""
    import difflib
    import importlib

    tasks = ", ".join(TASKS)
    if env_id not in TASKS:
        import gymnasium

        if env_id in gymnasium.registry:  # e.g. CartPole-v1: no CAVs, no metrics to train or evaluate on
            raise ValueError(f"{env_id} is a gymnasium env but not a gitsr task; the tasks are: {tasks}")
        close = difflib.get_close_matches(str(env_id), list(TASKS), n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise ValueError(f"unknown env id {env_id!r}{hint}; the gitsr tasks are: {tasks}")
    module, _, name = TASKS[env_id].partition(":")
    return getattr(importlib.import_module(module), name)


def check_env_args(env_id: str, env_kwargs: Any) -> None:
    """Refuse, in one line and before any env is made, an id that is no gitsr task, env arguments that are
    not a mapping of keywords, or a keyword that is no field of the task's configuration (with the closest one
    that is). The values themselves are the configuration's to check, when the task is made."""
    import difflib

    cls = task_class(env_id)
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"the env arguments must be an object of keyword arguments, e.g. {{\"n_hdvs\": 6}}, "
                         f"not {type(env_kwargs).__name__} {env_kwargs!r}")
    known = cls.Config.field_names()  # type: ignore[attr-defined]  # the task's configuration (gitsr.envs.config)
    for key in env_kwargs:
        if key == "config":  # a whole configuration (gitsr.envs.config), checked by the task itself
            continue
        if key not in known:
            close = difflib.get_close_matches(str(key), known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else f"; it takes {', '.join(known)}"
            raise ValueError(f"{env_id} ({cls.__name__}) takes no argument {key!r}{hint}")


def make(env_id: str, **env_kwargs: Any) -> Any:
    """The task ``env_id`` built with ``env_kwargs``, checked first (:func:`check_env_args`).

    Every keyword goes to the task. ``gymnasium.make`` would take ``max_episode_steps`` (and
    ``autoreset``, ``disable_env_checker``) for wrappers of its own: a ``TimeLimit`` that truncates the
    episode without the task's ``info["metrics"]``, while the task never sees the limit.
    """
    check_env_args(env_id, env_kwargs)
    return task_class(env_id)(**env_kwargs)


def __getattr__(name: str):
    if name in ("HighwayOffRampEnv", "Departure", "CavStatus"):
        from gitsr.envs import highway_offramp

        return getattr(highway_offramp, name)
    if name == "HighwayMergeEnv":
        from gitsr.envs import highway_merge

        return highway_merge.HighwayMergeEnv
    if name in ("TaskConfig", "OffRampConfig", "MergeConfig"):
        from gitsr.envs import config

        return getattr(config, name)
    if name in ("CavParallelEnv", "HighwayOffRampParallelEnv"):
        from gitsr.envs import parallel

        return getattr(parallel, name)
    raise AttributeError(f"module 'gitsr.envs' has no attribute {name!r}")
