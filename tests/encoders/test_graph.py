import copy

import pytest
import torch
from torch_geometric.nn import DenseGATConv, DenseGCNConv, DenseSAGEConv
from torch_geometric.utils import dense_to_sparse

from gitsr.encoders import GraphEncoder


def tiny_graph():
    # 4 nodes, node 3 absent (padding); edges 0-1, 1-2, self loop on 0
    x = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [5.0, 5.0]]])
    adj = torch.tensor([[[1, 1, 0, 0], [1, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 0]]], dtype=torch.float)
    mask = torch.tensor([[True, True, True, False]])
    return x, adj, mask


def test_gcn_is_eq9_on_a_hand_built_graph():
    torch.manual_seed(0)
    enc = GraphEncoder(in_dim=2, hidden_dim=3, num_layers=1)
    x, adj, mask = tiny_graph()
    conv = enc.convs[0]
    a = adj[0, :3, :3].clone()
    a.fill_diagonal_(1.0)  # A + I (node 0's own loop stays 1)
    d = a.sum(1).pow(-0.5)
    want = torch.relu(d[:, None] * a * d[None, :] @ (x[0, :3] @ conv.lin.weight.T) + conv.bias)
    got = enc(x, adj, mask)[0]
    torch.testing.assert_close(got[:3], want)
    assert got[3].abs().sum() == 0


def test_shapes_and_sparse_form_matches_dense():
    torch.manual_seed(0)
    enc = GraphEncoder(in_dim=2, hidden_dim=8)
    x, adj, mask = tiny_graph()
    dense = enc(x, adj, mask)
    assert dense.shape == (1, 4, 8)
    edge_index, _ = dense_to_sparse(adj[0, :3, :3])
    sparse = enc(x[0, :3], edge_index, torch.zeros(3, dtype=torch.long))
    torch.testing.assert_close(sparse, dense[0, :3])
    # two graphs in one PyG batch
    both = enc(torch.cat([x[0, :3], x[0, :3]]), torch.cat([edge_index, edge_index + 3], 1),
               torch.tensor([0, 0, 0, 1, 1, 1]))
    torch.testing.assert_close(both, torch.cat([dense[0, :3], dense[0, :3]]))


@pytest.mark.parametrize("conv", [DenseGCNConv, DenseSAGEConv, lambda i, o: DenseGATConv(i, o, heads=2, concat=False)])
def test_permutation_equivariance_and_padding_invariance(conv):
    torch.manual_seed(0)
    enc = GraphEncoder(in_dim=5, hidden_dim=8, conv=conv)
    x = torch.randn(2, 6, 5)
    adj = (torch.rand(2, 6, 6) > 0.5).float()
    adj = ((adj + adj.transpose(1, 2)) > 0).float()
    mask = torch.tensor([[1, 1, 1, 1, 0, 0], [1, 1, 1, 1, 1, 0]], dtype=torch.bool)
    adj = adj * mask[:, :, None] * mask[:, None, :]
    out = enc(x, adj, mask)
    perm = torch.tensor([2, 0, 5, 1, 3, 4])
    torch.testing.assert_close(enc(x[:, perm], adj[:, perm][:, :, perm], mask[:, perm]), out[:, perm])
    y = x.clone()
    y[~mask] = 42.0  # padding content is irrelevant
    torch.testing.assert_close(enc(y, adj, mask), out)
    assert out[~mask].abs().sum() == 0


def test_deepcopy_and_state_dict_round_trip():
    enc = GraphEncoder(in_dim=2, hidden_dim=8)
    x, adj, mask = tiny_graph()
    torch.testing.assert_close(copy.deepcopy(enc)(x, adj, mask), enc(x, adj, mask))
    fresh = GraphEncoder(in_dim=2, hidden_dim=8)
    fresh.load_state_dict(enc.state_dict())
    torch.testing.assert_close(fresh(x, adj, mask), enc(x, adj, mask))


def test_bad_input_is_named():
    enc = GraphEncoder(in_dim=2)
    with pytest.raises(ValueError, match="in_dim=2"):
        enc(torch.randn(1, 4, 3), torch.ones(1, 4, 4))
    with pytest.raises(ValueError, match="positive"):
        GraphEncoder(in_dim=2, num_layers=0)


@pytest.mark.parametrize("conv", [DenseGCNConv, DenseSAGEConv, lambda i, o: DenseGATConv(i, o, heads=2, concat=False)])
def test_absent_nodes_have_no_influence_whatever_the_adjacency(conv):
    torch.manual_seed(0)
    enc = GraphEncoder(in_dim=2, hidden_dim=8, conv=conv)
    x, adj, mask = tiny_graph()
    linked = adj.clone()
    linked[0, 3, :3] = linked[0, :3, 3] = 1.0  # the absent node 3 linked to every present one
    out, out_linked = enc(x, adj, mask), enc(x, linked, mask)
    torch.testing.assert_close(out_linked, out)
    y = x.clone()
    y[0, 3] = -40.0
    torch.testing.assert_close(enc(y, linked, mask), out)
    torch.testing.assert_close(enc(x[:, :3], adj[:, :3, :3], mask[:, :3]), out[:, :3])  # as if not there
