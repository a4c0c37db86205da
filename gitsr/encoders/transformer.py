"""Scene Transformer over per-CAV tokens (GITSR eq. 4-6)."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["SceneTransformer", "TransformerBlock"]


class TransformerBlock(nn.Module):
    """Pre-LayerNorm block: ``x + MHA(LN(x))``, then ``x + MLP(LN(x))``.

    Args:
        dim: token width.
        heads: attention heads (default ``4``).
        head_dim: width of each head (default ``32``).
        mlp_ratio: hidden width of the MLP over ``dim`` (default ``2.0``).
        dropout: dropout on attention weights and MLP (default ``0.0``).
    """

    def __init__(self, dim: int, heads: int = 4, head_dim: int = 32, mlp_ratio: float = 2.0,
                 dropout: float = 0.0) -> None:
        super().__init__()
        self.heads, self.head_dim, self.dropout = heads, head_dim, dropout
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * heads * head_dim)  # W_q, W_k, W_v of every head
        self.out = nn.Linear(heads * head_dim, dim)  # W^o
        self.norm2 = nn.LayerNorm(dim)
        hidden = int(round(dim * mlp_ratio))
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden, dim))

    def forward(self, x: Tensor, attend: Tensor) -> Tensor:
        """``x`` ``(B, T, dim)``; ``attend`` ``(B, 1, 1, T)`` bool, keys that may be attended to."""
        B, T, _ = x.shape
        q, k, v = self.qkv(self.norm1(x)).view(B, T, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)
        a = F.scaled_dot_product_attention(q, k, v, attn_mask=attend,
                                           dropout_p=self.dropout if self.training else 0.0)
        x = x + self.out(a.transpose(1, 2).reshape(B, T, self.heads * self.head_dim))
        return x + self.mlp(self.norm2(x))


class SceneTransformer(nn.Module):
    r"""The scene-representation Transformer of GITSR (Hu et al., eq. 4-6).

    Each CAV's flattened occupancy grid ``SR_i`` is one token; a linear embedding
    maps it to ``embed_dim``, then ``depth`` pre-LayerNorm blocks of multi-head
    self-attention across the CAV tokens and an MLP, with residuals, and a final
    LayerNorm. Absent CAVs are masked out of attention (they influence no other
    token) and their outputs are zero. It takes any per-agent grid, agent-centric
    or scene-centric: only ``in_dim`` differs.

    Args:
        in_dim: values per token, e.g. ``3 * 51 = 153`` for an agent-centric grid; ``None``
            (default) infers it from the first input (a lazy embedding).
        embed_dim: token width (default ``128``, Table II).
        depth: number of blocks ``L`` (default ``2``).
        heads: attention heads (default ``4``).
        head_dim: width of each head (default ``32``).
        mlp_ratio: MLP hidden width over ``embed_dim`` (default ``2.0``).
        dropout: (default ``0.0``).

    Shapes:
        - **input:** tokens ``(B, T, in_dim)``, mask ``(B, T)`` (bool or 0/1; ``True`` = present)
        - **output:** ``(B, T, embed_dim)``, zero on absent tokens
    """

    def __init__(self, in_dim: int | None = None, embed_dim: int = 128, depth: int = 2, heads: int = 4, head_dim: int = 32,
                 mlp_ratio: float = 2.0, dropout: float = 0.0) -> None:
        super().__init__()
        if min(in_dim or 1, embed_dim, depth, heads, head_dim) < 1:
            raise ValueError("in_dim, embed_dim, depth, heads and head_dim must all be positive")
        self.in_dim, self.out_dim = in_dim, embed_dim
        self.embed = nn.Linear(in_dim, embed_dim) if in_dim is not None else nn.LazyLinear(embed_dim)
        self.blocks = nn.ModuleList(TransformerBlock(embed_dim, heads, head_dim, mlp_ratio, dropout)
                                    for _ in range(depth))
        self.norm = nn.LayerNorm(embed_dim)

    def forward(self, tokens: Tensor, mask: Tensor) -> Tensor:
        if self.in_dim is None:
            self.in_dim = tokens.shape[-1]  # the lazy embedding takes this width now
        if tokens.shape[-1] != self.in_dim:
            raise ValueError(f"SceneTransformer(in_dim={self.in_dim}) got tokens of {tokens.shape[-1]} values")
        mask = mask.bool()
        # a sample with no CAV at all would softmax over nothing (NaN): let it attend, its output is zeroed
        attend = (mask | ~mask.any(-1, keepdim=True))[:, None, None, :]
        x = self.embed(tokens)
        for block in self.blocks:
            x = block(x, attend)
        return self.norm(x) * mask.unsqueeze(-1)
