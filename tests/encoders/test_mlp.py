import pytest
import torch

from gitsr.encoders import TokenMLP


def test_shapes_mask_and_shared_weights():
    torch.manual_seed(0)
    mlp = TokenMLP(in_dim=5, hidden_dims=[7], out_dim=3)
    x = torch.randn(2, 4, 5)
    mask = torch.tensor([[1, 0, 1, 1], [1, 1, 1, 1]])
    out = mlp(x, mask)
    assert out.shape == (2, 4, 3) and mlp.out_dim == 3
    assert out[0, 1].abs().sum() == 0
    # the same token in another slot gives the same embedding
    x[1, 2] = x[0, 0]
    torch.testing.assert_close(mlp(x, mask)[1, 2], out[0, 0])


def test_bad_width_is_named():
    with pytest.raises(ValueError, match="in_dim=5"):
        TokenMLP(in_dim=5)(torch.randn(1, 2, 4), torch.ones(1, 2))
