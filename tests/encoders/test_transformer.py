import copy

import pytest
import torch

from gitsr.encoders import SceneTransformer


@pytest.fixture
def net():
    torch.manual_seed(0)
    return SceneTransformer(in_dim=6, embed_dim=16, depth=2, heads=2, head_dim=8).eval()


def test_shapes(net):
    out = net(torch.randn(3, 4, 6), torch.ones(3, 4))
    assert out.shape == (3, 4, 16) and net.out_dim == 16


def test_permutation_equivariance_over_cavs(net):
    x, mask = torch.randn(2, 5, 6), torch.tensor([[1, 1, 0, 1, 1], [1, 0, 1, 1, 1]])
    perm = torch.tensor([3, 0, 4, 1, 2])
    torch.testing.assert_close(net(x[:, perm], mask[:, perm]), net(x, mask)[:, perm])


def test_absent_cav_changes_nothing_for_the_others(net):
    x, mask = torch.randn(2, 4, 6), torch.tensor([[1, 1, 0, 1], [1, 1, 1, 0]])
    y = x.clone()
    y[0, 2] = 100.0  # garbage in the padded slots
    y[1, 3] = -7.0
    a, b = net(x, mask), net(y, mask)
    torch.testing.assert_close(a, b)
    assert a[0, 2].abs().sum() == 0 and a[1, 3].abs().sum() == 0
    # and dropping the slot altogether gives the same outputs for the present CAVs
    torch.testing.assert_close(net(x[:1, [0, 1, 3]], mask[:1, [0, 1, 3]]), a[:1, [0, 1, 3]])


def test_cavs_attend_to_each_other(net):
    x, mask = torch.randn(1, 3, 6), torch.ones(1, 3)
    y = x.clone()
    y[0, 2] += 1.0
    a, b = net(x, mask), net(y, mask)
    # CAV 0 sees CAV 2's change through attention: by far more than rounding (measured ~0.25)
    assert (a[0, 0] - b[0, 0]).abs().max() > 1e-2


def test_no_cav_at_all_gives_zeros_not_nan(net):
    out = net(torch.randn(2, 4, 6), torch.zeros(2, 4))
    assert torch.isfinite(out).all() and out.abs().sum() == 0


def test_deepcopy_and_state_dict_round_trip(net):
    x, mask = torch.randn(2, 4, 6), torch.ones(2, 4)
    twin = copy.deepcopy(net)
    torch.testing.assert_close(twin(x, mask), net(x, mask))
    fresh = SceneTransformer(in_dim=6, embed_dim=16, depth=2, heads=2, head_dim=8).eval()
    fresh.load_state_dict(net.state_dict())
    torch.testing.assert_close(fresh(x, mask), net(x, mask))


def test_gradients_reach_every_parameter(net):
    # A random projection of the output, not out.sum(): the final LayerNorm's outputs sum to a
    # constant (its bias), so every gradient upstream of it is analytically zero under .sum()
    # and only rounding noise would be left to check.
    net.train()
    out = net(torch.randn(2, 4, 6), torch.ones(2, 4))
    weights = torch.randn(out.shape, generator=torch.Generator().manual_seed(1))
    (out * weights).sum().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and p.grad.abs().max() > 1e-3, name  # measured >= 1.0 each


def test_bad_input_is_named(net):
    with pytest.raises(ValueError, match="in_dim=6"):
        net(torch.randn(1, 4, 7), torch.ones(1, 4))
    with pytest.raises(ValueError, match="positive"):
        SceneTransformer(in_dim=6, depth=0)
