"""n-step returns against hand-computed cases, and their use in the TD target."""

import pytest
import torch
import torch.nn.functional as F

from gitsr.rl.nstep import NStepWindow


def run(window, rewards, end):
    """Push steps s0..s{k}: observations are their indices; ``end`` is 'terminated' or 'truncated' at the last."""
    out = []
    for t, r in enumerate(rewards):
        last = t == len(rewards) - 1
        out += window.push(t, f"a{t}", r, t + 1, last and end == "terminated", last and end == "truncated")
    return out


def test_a_3_step_return_over_a_termination():
    got = run(NStepWindow(3, 0.5), [1.0, 2.0, 3.0, 4.0], "terminated")
    assert got == [
        (0, "a0", 1 + 0.5 * 2 + 0.25 * 3, 3, False, 0.125),  # a full window: bootstrap from s3 with gamma^3
        (1, "a1", 2 + 0.5 * 3 + 0.25 * 4, 4, True, 0.125),  # the episode ended: every remaining step, from s4
        (2, "a2", 3 + 0.5 * 4, 4, True, 0.25),
        (3, "a3", 4.0, 4, True, 0.5),
    ]


def test_a_truncation_inside_the_window_bootstraps_with_gamma_to_the_steps_taken():
    got = run(NStepWindow(3, 0.9), [1.0, 1.0], "truncated")
    assert got == [(0, "a0", 1 + 0.9, 2, False, pytest.approx(0.81)), (1, "a1", 1.0, 2, False, 0.9)]


def test_one_step_is_the_plain_transition_and_clear_drops_a_cut_episode():
    w = NStepWindow(1, 0.9)
    assert w.push("s", "a", 2.0, "s'", False, False) == [("s", "a", 2.0, "s'", False, 0.9)]
    w = NStepWindow(3, 0.9)
    w.push(0, "a0", 1.0, 1, False, False)
    w.clear()
    assert run(w, [5.0], "terminated") == [(0, "a0", 5.0, 1, True, 0.9)]
    with pytest.raises(ValueError, match="n must be at least 1"):
        NStepWindow(0, 0.9)


def test_the_td_target_uses_each_transitions_discount():
    from tests.rl.test_madqn import batch, module

    m = module(gamma=0.9)
    b = batch()
    b["discount"] = torch.tensor([0.729, 0.9, 0.81])  # gamma^3, gamma^1, gamma^2
    q = m.q_network(b["obs"]).gather(-1, b["action"][..., None])[..., 0]
    v = m.target_network(b["next_obs"]).max(-1).values
    alive = b["next_obs"]["agent_mask"].bool() & ~b["terminated"][:, None]
    y = b["reward"][:, None] + b["discount"][:, None] * v * alive
    mask = b["obs"]["agent_mask"].bool()
    torch.testing.assert_close(m.td_loss(b), F.huber_loss(q[mask], y[mask].detach()))


def test_per_cav_rewards_are_summed_per_cav():
    import numpy as np

    got = run(NStepWindow(3, 0.5), [np.array([1.0, 0.0]), np.array([2.0, -9.0]), np.array([3.0, 0.0])], "terminated")
    np.testing.assert_allclose(got[0][2], [1 + 0.5 * 2 + 0.25 * 3, 0.5 * -9.0])
    np.testing.assert_allclose(got[1][2], [2 + 0.5 * 3, -9.0])
    np.testing.assert_allclose(got[2][2], [3.0, 0.0])
    assert [g[5] for g in got] == [0.125, 0.25, 0.5]
