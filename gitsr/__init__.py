"""gitsr: Graph Interaction Transformer-based Scene Representation for multi-CAV decision-making in SUMO."""

from gitsr.envs import ENV_ID, MERGE_ENV_ID, register_envs

__version__ = "0.1.0"
__all__ = ["ENV_ID", "MERGE_ENV_ID", "register_envs", "__version__"]

register_envs()
