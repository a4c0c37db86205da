import numpy as np
import pytest
import torch
from gymnasium import spaces

from gitsr.rl import ReplayBuffer

SPACE = spaces.Dict({"grid": spaces.Box(0, 1, (2, 3), np.float32), "mask": spaces.MultiBinary(2),
                     "unused": spaces.Box(0, 1, (100,), np.float32)})


def obs(value):
    return {"grid": np.full((2, 3), value, np.float32), "mask": np.array([1, value % 2], np.int8),
            "unused": np.zeros(100, np.float32)}


def test_ring_buffer_wraps_and_keeps_the_newest():
    buf = ReplayBuffer(3, SPACE, keys=["grid", "mask"], n_agents=2, seed=0)
    assert "unused" not in buf.obs  # only the keys a network reads are stored
    for t in range(5):
        buf.add(obs(t), np.array([t, t]), float(t), obs(t + 1), t == 4)
    assert len(buf) == 3 and buf.pos == 2
    assert sorted(buf.reward.tolist()) == [2.0, 3.0, 4.0]
    batch = buf.sample(64)
    assert batch["obs"]["grid"].shape == (64, 2, 3) and batch["obs"]["grid"].dtype == torch.float32
    assert batch["obs"]["mask"].dtype == torch.int8 and batch["action"].shape == (64, 2)
    # every sampled transition is consistent: next obs = obs + 1, action = reward
    torch.testing.assert_close(batch["next_obs"]["grid"], batch["obs"]["grid"] + 1)
    assert (batch["action"][:, 0].float() == batch["reward"]).all()
    assert (batch["terminated"] == (batch["reward"] == 4.0)).all()
    assert set(batch["reward"].tolist()) == {2.0, 3.0, 4.0}


def test_errors_are_named():
    with pytest.raises(KeyError, match="features"):
        ReplayBuffer(3, SPACE, keys=["features"], n_agents=2)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0, SPACE, keys=["grid"], n_agents=2)
    with pytest.raises(RuntimeError, match="empty"):
        ReplayBuffer(3, SPACE, keys=["grid"], n_agents=2).sample(1)
