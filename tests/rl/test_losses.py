"""DQNLoss and the target updaters, apart from any learner: hand-built networks and batches."""

import pytest
import torch
from torch import nn

from gitsr.rl.losses import DQNLoss
from gitsr.rl.targets import HardUpdate, SoftUpdate
from tests.rl.test_madqn import batch, module


class TableQ(nn.Module):
    """Q-values read from the observation itself: ``obs["q"]`` ``(B, C, 9)``."""

    def forward(self, obs):
        return obs["q"]


def test_td_errors_are_the_mean_absolute_error_over_present_cavs():
    # two transitions of two CAVs; CAV 1 absent from the first; no bootstrapping (terminated)
    q = torch.zeros(2, 2, 9)
    q[0, 0, 3], q[1, 0, 1], q[1, 1, 2] = 2.0, -1.0, 0.5
    obs = {"q": q, "agent_mask": torch.tensor([[1, 0], [1, 1]])}
    b = {"obs": obs, "next_obs": obs, "action": torch.tensor([[3, 0], [1, 2]]), "reward": torch.tensor([1.0, 0.0]),
         "terminated": torch.tensor([True, True])}
    out = DQNLoss(gamma=0.9)(TableQ(), TableQ(), b)
    # errors: (2 - 1) for the first; (|-1 - 0| + |0.5 - 0|) / 2 for the second
    torch.testing.assert_close(out.td_errors, torch.tensor([1.0, 0.75]))
    # Huber(delta 1): 0.5 for error 1, 0.5 for error 1, 0.125 for error 0.5; over 3 present CAV rows
    torch.testing.assert_close(out.loss, torch.tensor((0.5 + 0.5 + 0.125) / 3))


def test_the_reward_scale_multiplies_the_reward_in_the_target():
    # one CAV, Q = 0 everywhere (so the bootstrapped value is 0 too, not terminated): the target is scale * r
    obs = {"q": torch.zeros(2, 1, 9), "agent_mask": torch.ones(2, 1)}
    b = {"obs": obs, "next_obs": obs, "action": torch.tensor([[0], [4]]), "reward": torch.tensor([5.0, -20.0]),
         "terminated": torch.tensor([False, False])}
    out = DQNLoss(gamma=0.9, reward_scale=0.1)(TableQ(), TableQ(), b)
    torch.testing.assert_close(out.td_errors, torch.tensor([0.5, 2.0]))
    # Huber(delta 1): 0.125 for error 0.5, 1.5 for error 2; unscaled, errors 5 and 20 would give 4.5 and 19.5
    torch.testing.assert_close(out.loss, torch.tensor((0.125 + 1.5) / 2))
    torch.testing.assert_close(DQNLoss(gamma=0.9)(TableQ(), TableQ(), b).td_errors, torch.tensor([5.0, 20.0]))


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf"), None])
def test_madqn_refuses_a_reward_scale_that_is_no_positive_number(scale):
    with pytest.raises(ValueError, match="reward_scale must be"):
        module(reward_scale=scale)


def test_madqn_uses_the_loss_part():
    m = module(double_dqn=True)
    b = batch()
    out = DQNLoss(m.gamma, double_dqn=True)(m.q_network, m.target_network, b)
    torch.testing.assert_close(m.td_loss(b), out.loss)
    torch.testing.assert_close(m.loss(b).td_errors, out.td_errors)


def test_hard_update_copies_every_n_steps():
    online, target = nn.Linear(2, 2), nn.Linear(2, 2)
    update = HardUpdate(every=3)
    update(online, target, step=2)
    assert not torch.equal(online.weight, target.weight)
    update(online, target, step=3)
    assert torch.equal(online.weight, target.weight) and torch.equal(online.bias, target.bias)
    with pytest.raises(ValueError, match="target_sync_every must be at least 1"):
        HardUpdate(0)


def test_soft_update_is_polyak_averaging():
    online, target = nn.Linear(2, 2), nn.Linear(2, 2)
    before = {k: v.clone() for k, v in target.state_dict().items()}
    SoftUpdate(0.25)(online, target, step=7)
    for k, v in target.state_dict().items():
        torch.testing.assert_close(v, 0.25 * online.state_dict()[k] + 0.75 * before[k])
    for tau in (0.0, 1.5):
        with pytest.raises(ValueError, match="tau must be in"):
            SoftUpdate(tau)
