"""The SUMO highway off-ramp environment and its building blocks.

``HighwayOffRampEnv`` is imported lazily so that ``import gitsr`` loads neither
libsumo nor gymnasium's env machinery.
"""

from __future__ import annotations

ENV_ID = "gitsr/HighwayOffRamp-v0"
MERGE_ENV_ID = "gitsr/HighwayMerge-v0"

__all__ = ["ENV_ID", "MERGE_ENV_ID", "HighwayOffRampEnv", "HighwayMergeEnv", "Departure", "CavStatus", "CavParallelEnv",
           "HighwayOffRampParallelEnv",
           "register_envs"]


def register_envs() -> None:
    """Register ``gitsr/HighwayOffRamp-v0`` and ``gitsr/HighwayMerge-v0`` with gymnasium (idempotent)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        # The env truncates by itself (max_episode_steps argument): no TimeLimit wrapper on top. No passive
        # env checker either: after one failed first reset (e.g. refused while another env owns libsumo) it
        # fails every later step with a TypeError. The tests run gymnasium's full check_env instead.
        gymnasium.register(id=ENV_ID, entry_point="gitsr.envs.highway_offramp:HighwayOffRampEnv",
                           disable_env_checker=True)
    if MERGE_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=MERGE_ENV_ID, entry_point="gitsr.envs.highway_merge:HighwayMergeEnv",
                           disable_env_checker=True)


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
