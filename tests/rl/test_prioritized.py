"""Prioritized replay: the sum tree, sampling frequencies and weights on a tiny buffer, the loss."""

import numpy as np
import pytest
import torch
from gymnasium import spaces

from gitsr.rl.prioritized import PrioritizedReplayBuffer, SumTree


def test_sum_tree_sums_and_finds():
    tree = SumTree(5)
    tree.update(np.arange(5), np.array([1.0, 2.0, 3.0, 4.0, 0.0]))
    assert tree.total == 10.0
    # cumulative sums 1, 3, 6, 10: a mass falls into the leaf whose interval holds it
    assert tree.find(np.array([0.0, 0.99, 1.0, 2.99, 3.0, 5.99, 6.0, 9.99])).tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    tree.update(np.array([1, 1]), np.array([7.0, 5.0]))  # a repeated index keeps the last
    assert tree.total == 13.0 and tree.get(np.array([1]))[0] == 5.0


def tiny(priorities, alpha=1.0):
    space = spaces.Dict({"x": spaces.Box(0, 10, (1,), np.float32), "agent_mask": spaces.MultiBinary(1)})
    buf = PrioritizedReplayBuffer(8, space, ["x", "agent_mask"], n_agents=1, seed=0, alpha=alpha)
    for i in range(len(priorities)):
        o = {"x": np.array([i], np.float32), "agent_mask": np.ones(1, np.int8)}
        buf.add(o, np.zeros(1, np.int64), 0.0, o, False)
    buf.update_priorities(np.arange(len(priorities)), np.array(priorities) - buf.eps)
    return buf


def test_sampling_frequencies_follow_the_priorities():
    buf = tiny([1.0, 2.0, 3.0, 4.0])
    counts = np.zeros(4)
    for _ in range(500):
        idx = buf.sample(40)["indices"].numpy()
        counts += np.bincount(idx, minlength=4)
    np.testing.assert_allclose(counts / counts.sum(), [0.1, 0.2, 0.3, 0.4], atol=0.01)
    flat = tiny([1.0, 2.0, 3.0, 4.0], alpha=0.0)  # alpha 0: uniform
    counts = np.bincount(np.concatenate([flat.sample(40)["indices"].numpy() for _ in range(500)]), minlength=4)
    np.testing.assert_allclose(counts / counts.sum(), [0.25] * 4, atol=0.01)


def test_weights_are_the_normalized_importance_ratios():
    buf = tiny([1.0, 2.0, 3.0, 4.0])
    buf.beta = 0.5
    batch = buf.sample(64)
    idx, w = batch["indices"].numpy(), batch["weights"].numpy()
    p = np.array([0.1, 0.2, 0.3, 0.4])[idx]
    want = (4 * p) ** -0.5
    np.testing.assert_allclose(w, want / want.max(), rtol=1e-6)
    assert batch["obs"]["x"][:, 0].tolist() == idx.tolist()  # the batch holds the transitions drawn


def test_new_transitions_get_the_largest_priority_so_far():
    buf = tiny([1.0, 9.0])
    o = {"x": np.array([2], np.float32), "agent_mask": np.ones(1, np.int8)}
    buf.add(o, np.zeros(1, np.int64), 0.0, o, False)
    assert buf.tree.get(np.array([2]))[0] == pytest.approx(9.0)


def test_the_loss_weights_transitions_and_reports_their_td_errors():
    from tests.rl.test_madqn import batch, module

    m = module()
    b = batch()
    plain = m.td_loss(b)
    b["weights"] = torch.ones(3)
    torch.testing.assert_close(m.td_loss(b), plain)  # weights of 1: the plain loss
    td_errors = m.loss(b).td_errors
    assert td_errors.shape == (3,) and (td_errors > 0).all() and not td_errors.requires_grad
    b["weights"] = torch.tensor([1.0, 0.0, 0.0])
    only_first = dict(b, obs={k: v[:1] for k, v in b["obs"].items()}, next_obs={k: v[:1] for k, v in b["next_obs"].items()},
                      action=b["action"][:1], reward=b["reward"][:1], terminated=b["terminated"][:1])
    del only_first["weights"]
    mask = b["obs"]["agent_mask"].float()
    torch.testing.assert_close(m.td_loss(b), m.td_loss(only_first) * mask[0].sum() / mask.sum())
