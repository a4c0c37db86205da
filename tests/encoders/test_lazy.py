"""Encoders without in_dim take the width of their first input, and round-trip like fixed ones."""

import copy

import pytest
import torch
from torch_geometric.nn import DenseGATConv, DenseGCNConv, DenseSAGEConv

from gitsr.encoders import GraphEncoder, SceneTransformer, TokenMLP


def run(enc, width, seed=0):
    g = torch.Generator().manual_seed(seed)
    if isinstance(enc, GraphEncoder):
        x, adj = torch.randn(2, 5, width, generator=g), torch.ones(2, 5, 5)
        return enc(x, adj, torch.ones(2, 5, dtype=torch.bool))
    return enc(torch.randn(2, 4, width, generator=g), torch.ones(2, 4))


ENCODERS = {
    "transformer": lambda: SceneTransformer(embed_dim=16, heads=2, head_dim=8),
    "mlp": lambda: TokenMLP(hidden_dims=[8], out_dim=6),
    "gcn": lambda: GraphEncoder(hidden_dim=8),
    "sage": lambda: GraphEncoder(hidden_dim=8, conv=DenseSAGEConv),
    "gat": lambda: GraphEncoder(hidden_dim=8, conv=lambda i, o: DenseGATConv(i, o, heads=2, concat=False)),
}


@pytest.mark.parametrize("name", ENCODERS)
@pytest.mark.parametrize("width", [3, 12])
def test_the_first_input_sets_the_width(name, width):
    torch.manual_seed(0)
    enc = ENCODERS[name]()
    assert enc.in_dim is None
    out = run(enc, width)
    assert out.shape[-1] == enc.out_dim and enc.in_dim == width and torch.isfinite(out).all()
    with pytest.raises(ValueError, match=f"in_dim={width}"):
        run(enc, width + 1)


@pytest.mark.parametrize("name", ENCODERS)
def test_state_dict_into_a_fresh_lazy_encoder_and_deepcopy(name):
    torch.manual_seed(0)
    enc = ENCODERS[name]()
    want = run(enc, 7)
    fresh = ENCODERS[name]()  # never run: its lazy layers take their shapes from the state dict
    fresh.load_state_dict(enc.state_dict())
    torch.testing.assert_close(run(fresh, 7), want)
    torch.testing.assert_close(run(copy.deepcopy(enc), 7), want)


def test_a_given_width_still_builds_eagerly():
    enc = GraphEncoder(in_dim=10, conv=DenseGCNConv)
    assert not any(isinstance(p, torch.nn.parameter.UninitializedParameter) for p in enc.parameters())
