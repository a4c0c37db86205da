"""Graph encoder over the vehicles' motion features (GITSR eq. 9), on PyTorch Geometric."""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor, nn
from torch_geometric.nn import DenseGCNConv
from torch_geometric.utils import to_dense_adj, to_dense_batch

__all__ = ["GraphEncoder"]


def _lazy_conv(conv: Callable[[int, int], nn.Module], out: int) -> nn.Module:
    """``conv`` whose input width is taken from its first input.

    PyG's own lazy width, ``in_channels=-1``, where the layer takes it (DenseGCNConv,
    DenseGATConv: built on PyG's ``Linear``); otherwise (DenseSAGEConv, DenseGraphConv: built
    on ``torch.nn.Linear``) the layer is built for width 1 and each of its input ``Linear``
    layers replaced by a ``torch.nn.LazyLinear`` of the same output width and bias.
    """
    try:
        return conv(-1, out)
    except (RuntimeError, ValueError):
        pass
    layer = conv(1, out)
    for name, child in list(layer.named_children()):
        if isinstance(child, nn.Linear) and child.in_features == 1:
            setattr(layer, name, nn.LazyLinear(child.out_features, bias=child.bias is not None))
    return layer


class GraphEncoder(nn.Module):
    r"""A stack of dense PyG graph convolutions, each followed by an activation.

    With the default :class:`~torch_geometric.nn.DenseGCNConv` it is GITSR's
    eq. 9, :math:`H^{(l+1)} = \sigma(\tilde D^{-1/2} \tilde A \tilde D^{-1/2} H^{(l)} W^{(l)})`
    with :math:`\tilde A = A + I` and ReLU, over the motion features ``N`` and the
    interaction graph ``E``. Any dense PyG layer with the signature
    ``conv(in_channels, out_channels)`` and ``forward(x, adj, mask)`` swaps in from a
    recipe: ``DenseGATConv`` (with ``concat: false``), ``DenseSAGEConv``, ``DenseGraphConv``.

    Dense layers on padded graphs: on these 14-vehicle scenes they measured faster than
    sparse layers fed by ``Batch.from_data_list`` (``benchmarks/graph_layers.py``). The
    sparse PyG form ``(x, edge_index, batch)`` is accepted too and padded on the fly.

    Args:
        in_dim: node features (``4 + 2 * n_lanes`` for the env's matrix N); ``None`` (default)
            infers it from the first input (a lazy first layer: PyG's ``in_channels=-1``, or
            lazy input ``Linear`` layers for convs that do not take ``-1``).
        hidden_dim: width of every layer (default ``128``).
        num_layers: convolutions (default ``2``).
        conv: the layer class or a callable ``(in_channels, out_channels) -> module``
            (default :class:`~torch_geometric.nn.DenseGCNConv`).
        activation: (default ``nn.ReLU()``).

    Shapes:
        - **input (dense):** ``x`` ``(B, N, in_dim)``, ``adj`` ``(B, N, N)``, ``mask`` ``(B, N)``
        - **output (dense):** ``(B, N, hidden_dim)``, zero on absent nodes; absent nodes (``mask``
          false) influence no present node, whatever ``adj`` and ``x`` hold for them
        - **input (sparse):** ``x`` ``(num_nodes, in_dim)``, ``edge_index`` ``(2, E)`` long,
          ``batch`` ``(num_nodes,)`` or ``None``
        - **output (sparse):** ``(num_nodes, hidden_dim)``
    """

    def __init__(self, in_dim: int | None = None, hidden_dim: int = 128, num_layers: int = 2,
                 conv: Callable[[int, int], nn.Module] = DenseGCNConv, activation: nn.Module | None = None) -> None:
        super().__init__()
        if (in_dim is not None and in_dim < 1) or hidden_dim < 1 or num_layers < 1:
            raise ValueError("in_dim, hidden_dim and num_layers must be positive")
        self.in_dim, self.out_dim = in_dim, hidden_dim
        first = conv(in_dim, hidden_dim) if in_dim is not None else _lazy_conv(conv, hidden_dim)
        self.convs = nn.ModuleList([first, *(conv(hidden_dim, hidden_dim) for _ in range(num_layers - 1))])
        self.activation = activation if activation is not None else nn.ReLU()

    def forward(self, x: Tensor, adj: Tensor, mask: Tensor | None = None) -> Tensor:
        """Dense ``(x, adj, mask)``; or sparse ``(x, edge_index, batch)`` when ``x`` is 2-D and
        ``adj`` is a ``(2, E)`` integer ``edge_index``."""
        if x.dim() == 2 and adj.dim() == 2 and adj.shape[0] == 2 and not adj.is_floating_point():
            return self._sparse(x, adj, mask)
        if self.in_dim is None:
            self.in_dim = x.shape[-1]  # the lazy first layer takes this width now
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"GraphEncoder(in_dim={self.in_dim}) got node features of {x.shape[-1]} values")
        h, adj = x, adj.to(x.dtype)
        if mask is not None:
            mask = mask.bool()
            # PyG's dense layers mask only their output: cut absent nodes' edges and features too, so
            # that an absent node has no influence on a present one whatever the adjacency holds
            m = mask.to(x.dtype)
            adj = adj * m.unsqueeze(-1) * m.unsqueeze(-2)
            h = x * m.unsqueeze(-1)
        for conv in self.convs:
            h = self.activation(conv(h, adj, mask))
        return h if mask is None else h * mask.unsqueeze(-1)

    def _sparse(self, x: Tensor, edge_index: Tensor, batch: Tensor | None) -> Tensor:
        if batch is None:
            batch = torch.zeros(x.shape[0], dtype=torch.long, device=x.device)
        dense, mask = to_dense_batch(x, batch)
        adj = to_dense_adj(edge_index, batch, max_num_nodes=dense.shape[1])
        return self.forward(dense, adj, mask)[mask]
