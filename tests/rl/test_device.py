import torch

from gitsr.rl.device import to_device
from gitsr.testing import obs_batch


def test_one_copy_round_trip_keeps_every_tensor_exactly():
    batch = {"obs": obs_batch(3, seed=1), "next_obs": obs_batch(3, seed=2),
             "action": torch.tensor([[0, 8, 3, 4]] * 3), "reward": torch.tensor([1.5, -9.0, 0.25]),
             "terminated": torch.tensor([False, True, False]), "empty": torch.zeros(0, 3), "note": "kept"}
    out = to_device(batch, "cpu")
    assert out.keys() == batch.keys() and out["note"] == "kept"
    for group in ("obs", "next_obs"):
        for k, v in batch[group].items():
            assert out[group][k].dtype == v.dtype and out[group][k].shape == v.shape
            torch.testing.assert_close(out[group][k], v, rtol=0, atol=0)
    for k in ("action", "reward", "terminated", "empty"):
        assert out[k].dtype == batch[k].dtype
        torch.testing.assert_close(out[k], batch[k], rtol=0, atol=0)
    # one buffer behind every tensor: they share a single storage
    storages = {t.untyped_storage().data_ptr() for t in [*out["obs"].values(), out["reward"], out["action"]]}
    assert len(storages) == 1
