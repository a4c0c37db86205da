"""Reinforcement learning: learners (MADQN, QMIX/VDN, MAPPO/IPPO: LightningModules), their parts (losses, target
updates, advantages), the collector and the datamodules over it (replay, on-policy rollouts), evaluation during
training, and transfer between runs."""

from gitsr.rl.collector import Collector, LinearEpsilon
from gitsr.rl.data import EpisodeStream, PriorityFeedback, ReplayDataModule
from gitsr.rl.learner import Learner
from gitsr.rl.losses import DQNLoss, LossOutput, PPOLoss, QMixLoss
from gitsr.rl.madqn import MADQN
from gitsr.rl.mappo import MAPPO
from gitsr.rl.qmix import QMIX
from gitsr.rl.replay import ReplayBuffer
from gitsr.rl.rollout import RolloutDataModule
from gitsr.rl.targets import HardUpdate, SoftUpdate
from gitsr.rl.transfer import InitFromCheckpoint
from gitsr.rl.validation import Validation

__all__ = ["Collector", "DQNLoss", "EpisodeStream", "HardUpdate", "InitFromCheckpoint", "Learner", "LinearEpsilon",
           "LossOutput", "MADQN", "MAPPO", "PPOLoss", "PriorityFeedback", "QMIX", "QMixLoss", "ReplayBuffer",
           "ReplayDataModule", "RolloutDataModule", "SoftUpdate", "Validation"]
