"""Reinforcement learning: the MADQN LightningModule and its replay datamodule."""

from gitsr.rl.data import EpisodeStream, ReplayDataModule
from gitsr.rl.madqn import MADQN
from gitsr.rl.replay import ReplayBuffer

__all__ = ["EpisodeStream", "MADQN", "ReplayBuffer", "ReplayDataModule"]
