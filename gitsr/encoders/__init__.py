"""Reusable scene encoders: plain ``nn.Module``s over tensors, with no knowledge of the env.

Each takes a batch of per-agent (or per-vehicle) inputs with a presence mask and
returns embeddings of width ``out_dim``, zero where absent.
"""

from gitsr.encoders.graph import GraphEncoder
from gitsr.encoders.mlp import TokenMLP
from gitsr.encoders.transformer import SceneTransformer, TransformerBlock

__all__ = ["GraphEncoder", "SceneTransformer", "TokenMLP", "TransformerBlock"]
