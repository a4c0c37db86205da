import numpy as np
import pytest
import torch

from gitsr.rl.advantages import ValueNorm, gae
from gitsr.rl.rollout import Rollout


def test_gae_by_hand():
    # one trajectory of 3 steps then a termination: r = 1, 2, 3; V = 0.5, 1.0, 1.5; gamma 0.9, lambda 0.8
    r, v = np.array([1.0, 2.0, 3.0]), np.array([0.5, 1.0, 1.5])
    next_v = np.array([1.0, 1.5, 0.0])  # nothing after the termination
    cont = np.array([True, True, False])
    d2 = 3.0 + 0.0 - 1.5
    d1 = 2.0 + 0.9 * 1.5 - 1.0
    d0 = 1.0 + 0.9 * 1.0 - 0.5
    a2 = d2
    a1 = d1 + 0.9 * 0.8 * a2
    a0 = d0 + 0.9 * 0.8 * a1
    adv, ret = gae(r, v, next_v, cont, gamma=0.9, lam=0.8)
    np.testing.assert_allclose(adv, [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(ret, np.array([a0, a1, a2]) + v, rtol=1e-6)


def test_gae_lambda_zero_is_the_td_error_and_one_is_the_discounted_return():
    r, v = np.array([1.0, 1.0, 1.0]), np.array([0.3, 0.2, 0.1])
    next_v, cont = np.array([0.2, 0.1, 0.0]), np.array([True, True, False])
    adv0, _ = gae(r, v, next_v, cont, 0.5, 0.0)
    np.testing.assert_allclose(adv0, r + 0.5 * next_v - v, rtol=1e-6)
    _, ret1 = gae(r, v, next_v, cont, 0.5, 1.0)
    np.testing.assert_allclose(ret1, [1 + 0.5 + 0.25, 1 + 0.5, 1.0], rtol=1e-6)


def test_gae_refuses_a_discount_out_of_range():
    with pytest.raises(ValueError, match="gamma and lambda must be in"):
        gae(np.zeros(2), np.zeros(2), np.zeros(2), np.ones(2, bool), 1.5, 0.9)


def _rollout(steps, per_cav=False):
    ro = Rollout(steps, n_envs=1, per_cav_reward=per_cav)
    return ro


def _add(ro, present, value, reward, terminated=False, truncated=False, bootstrap=None, bootstrap_present=None):
    """One step of one env, as RolloutDataModule records it; a truncation's bootstrap (the critic's outputs
    for the last observation) with the CAVs present in it."""
    obs = {"agent_mask": np.array([present], np.float32)}
    ro.add_policy(obs, ("agent_mask",), np.zeros((1, 2), np.int64), np.zeros((1, 2), np.float32),
                  np.array([value], np.float32))
    ro.add_outcome(0, reward, terminated, truncated)
    if bootstrap is not None:
        ro.arrays["bootstrap"][ro.t, 0] = bootstrap
        ro.arrays["bootstrap_present"][ro.t, 0] = bootstrap_present
    ro.t += 1


def test_rollout_advantages_end_each_cav_where_it_leaves_and_bootstrap_a_truncation():
    """Two CAVs, gamma 0.5, lambda 1. CAV 1 leaves the scene after step 0 (its trajectory ends there with
    nothing after it); the episode is truncated at step 1 (CAV 0 bootstraps from its value of the last
    observation, 4.0); step 2 starts the next episode and the rollout ends there (bootstrap: the last value)."""
    ro = _rollout(3)
    _add(ro, [1, 1], [1.0, 2.0], 1.0)
    _add(ro, [1, 0], [1.5, 9.0], 2.0, truncated=True, bootstrap=[4.0, 0.0], bootstrap_present=[True, False])
    _add(ro, [1, 1], [0.5, 0.5], 3.0)
    adv, ret = ro.advantages(last_values=np.array([[6.0, 8.0]]), last_present=np.array([[1, 0]]), gamma=0.5, lam=1.0)
    # CAV 0: step 1 returns 2 + 0.5 * 4 = 4; step 0 returns 1 + 0.5 * 4 = 3; step 2: 3 + 0.5 * 6 = 6
    np.testing.assert_allclose(ret[:, 0, 0], [3.0, 4.0, 6.0], rtol=1e-6)
    # CAV 1: step 0 is its last (absent at step 1): its return is its reward alone; step 2: it is gone at the end
    np.testing.assert_allclose(ret[[0, 2], 0, 1], [1.0, 3.0], rtol=1e-6)
    np.testing.assert_allclose(adv[:, 0, 0], ret[:, 0, 0] - [1.0, 1.5, 0.5], rtol=1e-6)


def test_rollout_per_cav_rewards_and_a_step_without_outcome():
    """Step 1 gets no outcome (its worker died): it is out (advantage 0), and step 0, which it follows,
    bootstraps from step 1's value, as at a truncation."""
    ro = _rollout(2, per_cav=True)
    _add(ro, [1, 1], [0.0, 0.0], [1.0, -1.0])
    obs = {"agent_mask": np.array([[1, 1]], np.float32)}
    ro.add_policy(obs, ("agent_mask",), np.zeros((1, 2), np.int64), np.zeros((1, 2), np.float32),
                  np.array([[2.0, 3.0]], np.float32))
    ro.t += 1
    adv, ret = ro.advantages(np.array([[5.0, 5.0]]), np.array([[1, 1]]), gamma=1.0, lam=1.0)
    np.testing.assert_allclose(ret[0, 0], [1.0 + 2.0, -1.0 + 3.0])
    np.testing.assert_allclose(adv[1, 0], [0.0, 0.0])
    assert ro.arrays["valid"][:, 0].tolist() == [True, False]


def test_rollout_values_go_through_the_learners_scale():
    """The stored critic outputs (normalised values) are mapped back before GAE: here values = 10 x output."""
    ro = _rollout(1)
    _add(ro, [1, 1], [0.5, 1.0], 1.0)
    _, ret = ro.advantages(np.array([[0.2, 0.3]]), np.array([[1, 1]]), gamma=0.5, lam=1.0, to_value=lambda x: 10 * x)
    np.testing.assert_allclose(ret[0, 0], [1.0 + 0.5 * 2.0, 1.0 + 0.5 * 3.0])


def test_a_cav_gone_at_a_truncation_bootstraps_nothing_on_any_value_scale():
    """Both CAVs are there at the truncated step; only CAV 0 is in its last observation. With values = 2 x
    output + 100 (a value normalisation undone), CAV 0's return is 1 + 0.5 * (2 * 4 + 100) and CAV 1's is its
    reward alone (its stored 0 output is not a value of 100)."""
    ro = _rollout(1)
    _add(ro, [1, 1], [0.0, 0.0], 1.0, truncated=True, bootstrap=[4.0, 0.0], bootstrap_present=[True, False])
    _, ret = ro.advantages(np.array([[0.0, 0.0]]), np.array([[1, 1]]), gamma=0.5, lam=1.0,
                           to_value=lambda x: 2 * x + 100)
    np.testing.assert_allclose(ret[0, 0], [1.0 + 0.5 * 108.0, 1.0])


def test_gae_leaves_invalid_steps_out():
    r, v = np.array([1.0, 7.0, 1.0]), np.array([0.0, 4.0, 0.0])
    adv, _ = gae(r, v, np.array([4.0, 0.0, 0.0]), np.array([True, True, False]), 1.0, 1.0,
                 valid=np.array([True, False, True]))
    np.testing.assert_allclose(adv, [1.0 + 4.0, 0.0, 1.0])


def test_value_norm_learns_the_scale_and_round_trips():
    norm = ValueNorm(beta=0.9)
    torch.manual_seed(0)
    for _ in range(300):
        norm.update(torch.randn(512) * 20.0 + 100.0)
    mean, std = norm.stats()
    assert abs(float(mean) - 100.0) < 2.0 and abs(float(std) - 20.0) < 2.0
    x = torch.tensor([50.0, 100.0, 150.0])
    torch.testing.assert_close(norm.denormalize(norm.normalize(x)), x)
    assert abs(float(norm.normalize(torch.tensor([100.0])))) < 0.1


def test_value_norm_floors_the_variance():
    """Before any update and for targets that have not spread, the std is sqrt(min_var), not ~0: normalised
    targets stay of the order of the returns over 0.1, not over 0.003."""
    norm = ValueNorm()
    assert float(norm.stats()[1]) == pytest.approx(0.1)
    norm.update(torch.full((64,), 5.0))
    mean, std = norm.stats()
    assert float(mean) == pytest.approx(5.0) and float(std) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="min_var and eps must be finite"):
        ValueNorm(min_var=float("nan"))
