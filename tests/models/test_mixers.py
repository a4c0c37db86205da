import torch

from gitsr.models.mixers import masked_mean_max


def test_masked_mean_max_of_the_present_rows_by_hand():
    x = torch.tensor([[[1.0, 5.0], [3.0, -1.0], [100.0, 100.0]]])  # (1, 3, 2); row 2 absent
    mean, top = masked_mean_max(x, torch.tensor([[1, 1, 0]]))
    torch.testing.assert_close(mean, torch.tensor([[2.0, 2.0]]))
    torch.testing.assert_close(top, torch.tensor([[3.0, 5.0]]))
    mean, top = masked_mean_max(x, torch.zeros(1, 3))  # none present: zeros, not nan or -inf
    assert (mean == 0).all() and (top == 0).all()
