"""speed_margin (gitsr.evaluation.GreedyPolicy, prefer_speed): a Q-learner's greedy policy taking the fastest of its
near-best allowed actions, on hand-built Q-values; and its refusals."""

import numpy as np
import pytest

from gitsr.envs.actions import LAT_KEEP, LAT_LEFT, LAT_RIGHT, LON_ACCELERATE, LON_DECELERATE, LON_MAINTAIN, compose
from gitsr.evaluation import GreedyPolicy, prefer_speed, resolve_policy

NO = -np.inf


def test_the_fastest_of_the_near_best_actions_then_the_highest_q():
    q = np.full((4, 9), NO)
    # CAV 0: keep & brake is best (10); keep & maintain is within 1% (9.95), keep & accelerate is not (9.8)
    q[0, [compose(LAT_KEEP, LON_DECELERATE), compose(LAT_KEEP, LON_MAINTAIN), compose(LAT_KEEP, LON_ACCELERATE)]] = \
        [10.0, 9.95, 9.8]
    # CAV 1: two accelerating actions within the margin: the one with the higher Q
    q[1, [compose(LAT_LEFT, LON_ACCELERATE), compose(LAT_RIGHT, LON_ACCELERATE), compose(LAT_KEEP, LON_DECELERATE)]] = \
        [-10.05, -10.02, -10.0]
    # CAV 2: only braking allowed (the mask's one action always allowed)
    q[2, compose(LAT_KEEP, LON_DECELERATE)] = 3.0
    # CAV 3: nothing else near: the argmax
    q[3, [compose(LAT_KEEP, LON_DECELERATE), compose(LAT_KEEP, LON_ACCELERATE)]] = [5.0, 4.0]
    assert prefer_speed(q, 0.01).tolist() == [compose(LAT_KEEP, LON_MAINTAIN), compose(LAT_RIGHT, LON_ACCELERATE),
                                              compose(LAT_KEEP, LON_DECELERATE), compose(LAT_KEEP, LON_DECELERATE)]
    # a wider margin reaches keep & accelerate for CAV 0 (9.8 >= 10 - 0.05 * 10) and CAV 3 (4 >= 5 - 0.25 * 5)
    assert prefer_speed(q, 0.25)[[0, 3]].tolist() == [compose(LAT_KEEP, LON_ACCELERATE)] * 2
    assert prefer_speed(q, 0.0).tolist() == q.argmax(-1).tolist()  # no ties here: the argmax


class FakeQ:
    """What GreedyPolicy reads of a value-based learner: eval() and q_values(obs)."""

    q_values_are_returns = True

    def __init__(self, q):
        self.q = q

    def eval(self):
        return self

    def q_values(self, obs):
        return self.q

    def act(self, obs, epsilon, rng):
        return self.q.argmax(-1)


def test_the_greedy_policy_prefers_speed_only_with_a_margin():
    q = np.full((1, 9), NO)
    q[0, [compose(LAT_KEEP, LON_DECELERATE), compose(LAT_KEEP, LON_MAINTAIN)]] = [10.0, 9.95]
    assert GreedyPolicy(FakeQ(q))({}).tolist() == [compose(LAT_KEEP, LON_DECELERATE)]
    assert GreedyPolicy(FakeQ(q), speed_margin=0.01)({}).tolist() == [compose(LAT_KEEP, LON_MAINTAIN)]


@pytest.mark.parametrize("bad", [-0.01, 1.0, float("nan"), float("inf"), True, "0.1"])
def test_a_margin_out_of_range_is_refused(bad):
    with pytest.raises(ValueError, match="speed_margin must be a number in \\[0, 1\\)"):
        GreedyPolicy(FakeQ(np.zeros((1, 9))), speed_margin=bad)


def test_a_margin_needs_q_values():
    class PolicyOnly:
        def eval(self):
            return self

    GreedyPolicy(PolicyOnly())  # no margin: fine
    with pytest.raises(ValueError, match="speed_margin needs a value-based learner .* PolicyOnly has none"):
        GreedyPolicy(PolicyOnly(), speed_margin=0.01)
    with pytest.raises(ValueError, match="the reference policy 'sumo' has none"):
        resolve_policy("sumo", speed_margin=0.01)


def test_a_masked_madqns_q_values_are_what_its_greedy_policy_takes_and_the_margin_keeps_to_the_mask():
    import torch

    from gitsr.encoders import SceneTransformer
    from gitsr.models import GridBranch, QNetwork
    from gitsr.rl import MADQN
    from gitsr.testing import random_obs

    torch.manual_seed(0)
    m = MADQN(QNetwork([GridBranch(SceneTransformer(153, embed_dim=16, heads=2, head_dim=8))], head_hidden=[32]),
              action_masking=True).eval()
    rng = np.random.default_rng(0)
    changed = 0
    for _ in range(50):
        obs = {k: v for k, v in random_obs(rng).items()}
        mask = rng.random((4, 9)) < 0.5
        mask[:, compose(LAT_KEEP, LON_DECELERATE)] = True  # as the env's mask: keep lane and brake always allowed
        obs["action_mask"] = mask.astype(np.int8)
        q = m.q_values(obs)
        assert q.dtype == np.float32 and q.shape == (4, 9)
        assert np.isneginf(q[~mask]).all() and np.isfinite(q[mask]).all()
        assert m.act(obs, 0.0, np.random.default_rng(1)).tolist() == q.argmax(-1).tolist()
        chosen = GreedyPolicy(m, speed_margin=0.5)(obs)
        assert mask[np.arange(4), chosen].all()  # never a forbidden action
        changed += int((chosen != q.argmax(-1)).sum())
    assert changed > 0  # the margin did choose otherwise somewhere: the comparison above meant something


def test_the_margin_is_refused_for_qmix_and_broken_q_values():
    from gitsr.encoders import TokenMLP
    from gitsr.models import FeatureListBranch, QNetwork, VDNMixer
    from gitsr.rl import QMIX

    qmix = QMIX(QNetwork([FeatureListBranch(TokenMLP(None, out_dim=8))], head_hidden=[8]), mixer=VDNMixer())
    GreedyPolicy(qmix)  # its argmax is fine: each CAV greedy on its own Q is greedy for the team
    with pytest.raises(ValueError, match="QMIX's are its mixer's inputs"):
        GreedyPolicy(qmix, speed_margin=0.01)
    for bad in (np.nan, np.inf):
        q = np.zeros((1, 9))
        q[0, 3] = bad
        with pytest.raises(ValueError, match="Q-values must be finite or -inf"):
            prefer_speed(q, 0.01)
    assert prefer_speed(np.full((1, 9), NO), 0.01).tolist() == [0]  # nothing allowed at all: as argmax
