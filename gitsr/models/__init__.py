"""Compositions of encoders into Q-networks over the env's observations, and the mixers of value factorisation."""

from gitsr.models.branches import FeatureListBranch, GraphBranch, GridBranch
from gitsr.models.heads import DuelingHead
from gitsr.models.mixers import QMixer, VDNMixer
from gitsr.models.q_network import ConcatFusion, QNetwork

__all__ = ["ConcatFusion", "DuelingHead", "FeatureListBranch", "GraphBranch", "GridBranch", "QMixer", "QNetwork",
           "VDNMixer"]
