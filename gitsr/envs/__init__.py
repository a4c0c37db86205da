"""The driving tasks on SUMO (one file each) and their building blocks (``sumo``, ``task``,
``observation``, ``actions``).

The envs are imported lazily so that ``import gitsr`` loads neither libsumo nor gymnasium's
env machinery; ``TASKS`` lists their gymnasium ids and where each is defined.
"""

from __future__ import annotations

ENV_ID = "gitsr/HighwayOffRamp-v0"
MERGE_ENV_ID = "gitsr/HighwayMerge-v0"

#: gymnasium id -> entry point of every task
TASKS = {
    ENV_ID: "gitsr.envs.highway_offramp:HighwayOffRampEnv",
    MERGE_ENV_ID: "gitsr.envs.highway_merge:HighwayMergeEnv",
}

__all__ = ["ENV_ID", "MERGE_ENV_ID", "TASKS", "HighwayOffRampEnv", "HighwayMergeEnv", "Departure", "CavStatus",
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


def __getattr__(name: str):
    if name in ("HighwayOffRampEnv", "Departure", "CavStatus"):
        from gitsr.envs import highway_offramp

        return getattr(highway_offramp, name)
    if name == "HighwayMergeEnv":
        from gitsr.envs import highway_merge

        return highway_merge.HighwayMergeEnv
    if name in ("CavParallelEnv", "HighwayOffRampParallelEnv"):
        from gitsr.envs import parallel

        return getattr(parallel, name)
    raise AttributeError(f"module 'gitsr.envs' has no attribute {name!r}")
