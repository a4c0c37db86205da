"""Compositions of encoders into Q-networks (and policy and value networks) over the env's observations, the
mixers of value factorisation, and critics."""

from gitsr.models.branches import FeatureListBranch, GraphBranch, GridBranch, NearestFeatureBranch, VectorBranch
from gitsr.models.critics import SceneCritic
from gitsr.models.heads import DuelingHead
from gitsr.models.mixers import QMixer, VDNMixer
from gitsr.models.q_network import ConcatFusion, QNetwork

__all__ = ["ConcatFusion", "DuelingHead", "FeatureListBranch", "GraphBranch", "GridBranch", "NearestFeatureBranch",
           "QMixer", "QNetwork", "SceneCritic", "VDNMixer", "VectorBranch"]
