"""Reinforcement learning: the MADQN LightningModule, its replay datamodule, and transfer between runs."""

from gitsr.rl.data import EpisodeStream, ReplayDataModule
from gitsr.rl.madqn import MADQN
from gitsr.rl.replay import ReplayBuffer
from gitsr.rl.transfer import InitFromCheckpoint

__all__ = ["EpisodeStream", "InitFromCheckpoint", "MADQN", "ReplayBuffer", "ReplayDataModule"]
