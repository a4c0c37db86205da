"""Reinforcement learning: learners (the MADQN LightningModule), their parts (loss, target updates), the
replay datamodule, and transfer between runs."""

from gitsr.rl.data import EpisodeStream, PriorityFeedback, ReplayDataModule
from gitsr.rl.learner import Learner
from gitsr.rl.losses import DQNLoss, LossOutput, QMixLoss
from gitsr.rl.madqn import MADQN
from gitsr.rl.qmix import QMIX
from gitsr.rl.replay import ReplayBuffer
from gitsr.rl.targets import HardUpdate, SoftUpdate
from gitsr.rl.transfer import InitFromCheckpoint
from gitsr.rl.validation import Validation

__all__ = ["DQNLoss", "QMixLoss", "EpisodeStream", "HardUpdate", "InitFromCheckpoint", "Learner", "LossOutput", "MADQN",
           "PriorityFeedback", "QMIX", "ReplayBuffer", "ReplayDataModule", "SoftUpdate", "Validation"]
