import copy

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from gitsr.encoders import SceneTransformer
from gitsr.models import GridBranch, QNetwork
from gitsr.rl import MADQN
from gitsr.testing import obs_batch


def module(**kwargs):
    torch.manual_seed(0)
    net = QNetwork([GridBranch(SceneTransformer(153, embed_dim=16, heads=2, head_dim=8))], head_hidden=[32])
    return MADQN(net, **kwargs)


def batch(seed=0, terminated=(False, True, False)):
    obs, next_obs = obs_batch(3, seed=seed), obs_batch(3, seed=seed + 100)
    next_obs["agent_mask"][2, 1] = 0  # CAV 1 left the road in the third transition
    return {"obs": obs, "next_obs": next_obs, "action": torch.tensor([[0, 1, 2, 3], [4, 5, 6, 7], [8, 0, 1, 2]]),
            "reward": torch.tensor([1.0, -9.0, 3.0]), "terminated": torch.tensor(terminated)}


@pytest.mark.parametrize("double", [False, True])
def test_td_loss_matches_the_formula(double):
    m = module(gamma=0.9, double_dqn=double)
    with torch.no_grad():  # make the target network differ from the online one
        for p in m.target_network.parameters():
            p.mul_(0.5)
    b = batch()
    q = m.q_network(b["obs"]).gather(-1, b["action"][..., None])[..., 0]
    q_next = m.target_network(b["next_obs"])
    if double:
        v = q_next.gather(-1, m.q_network(b["next_obs"]).argmax(-1, keepdim=True))[..., 0]
    else:
        v = q_next.max(-1).values
    alive = b["next_obs"]["agent_mask"].bool() & ~b["terminated"][:, None]
    y = b["reward"][:, None] + 0.9 * v * alive
    mask = b["obs"]["agent_mask"].bool()
    want = F.huber_loss(q[mask], y[mask].detach())
    torch.testing.assert_close(m.td_loss(b), want)


def test_terminated_does_not_bootstrap_but_truncated_does():
    m = module(gamma=0.9)
    b_term, b_trunc = batch(terminated=(True, True, True)), batch(terminated=(False, False, False))
    # with gamma = 0 both equal the one-step loss; with bootstrapping only the truncated one changes
    m0 = module(gamma=0.0)
    torch.testing.assert_close(m.td_loss(b_term), m0.td_loss(b_term))
    assert not torch.allclose(m.td_loss(b_trunc), m0.td_loss(b_trunc))


def test_absent_cavs_do_not_count():
    m = module()
    b = batch()
    b["obs"]["agent_mask"][:, 3] = 0
    loss = m.td_loss(b)
    b["action"][:, 3] = (b["action"][:, 3] + 4) % 9  # another action for the absent CAV
    torch.testing.assert_close(m.td_loss(b), loss)
    b["obs"]["agent_mask"][:] = 0
    assert m.td_loss(b) == 0  # no CAV anywhere: no loss (and no NaN)


def test_target_network_is_a_copy_synced_on_demand():
    m = module()
    b = batch()
    torch.testing.assert_close(m.target_network(b["obs"]), m.q_network(b["obs"]))
    assert all(not p.requires_grad for p in m.target_network.parameters())
    opt = torch.optim.Adam(m.q_network.parameters(), lr=1e-2)
    m.td_loss(b).backward()
    opt.step()
    assert not torch.allclose(m.target_network(b["obs"]), m.q_network(b["obs"]))
    m.sync_target()
    torch.testing.assert_close(m.target_network(b["obs"]), m.q_network(b["obs"]))


def test_state_dict_and_deepcopy_round_trip():
    m, b = module(), batch()
    twin = copy.deepcopy(m)
    torch.testing.assert_close(twin.td_loss(b), m.td_loss(b))
    other = module()
    with torch.no_grad():
        for p in other.parameters():
            p.add_(0.3)
    other.load_state_dict(m.state_dict())
    torch.testing.assert_close(other.td_loss(b), m.td_loss(b))


def test_act_is_greedy_at_zero_and_random_at_one():
    m = module()
    obs = {k: v[0].numpy() for k, v in obs_batch(1).items()}
    greedy = m.q_network({k: torch.as_tensor(v)[None] for k, v in obs.items()})[0].argmax(-1).numpy()
    rng = np.random.default_rng(0)
    assert (m.act(obs, 0.0, rng) == greedy).all()
    draws = np.stack([m.act(obs, 1.0, rng) for _ in range(300)])
    assert set(np.unique(draws)) == set(range(9))


def test_bad_arguments():
    with pytest.raises(ValueError, match="gamma"):
        module(gamma=1.5)
    with pytest.raises(ValueError, match="target_sync_every"):
        module(target_sync_every=0)


def test_a_lazy_network_is_materialized_and_its_target_is_a_copy():
    from gitsr.encoders import GraphEncoder
    from gitsr.models import GraphBranch

    torch.manual_seed(0)
    m = MADQN(QNetwork([GridBranch(SceneTransformer(embed_dim=16, heads=2, head_dim=8)),
                        GraphBranch(GraphEncoder(hidden_dim=8))], head_hidden=[8]))
    obs = obs_batch(2)
    m.materialize(obs)
    assert not any(torch.nn.parameter.is_lazy(p) for p in m.parameters())
    torch.testing.assert_close(m.target_network(obs), m.q_network(obs))
    assert all(not p.requires_grad for p in m.target_network.parameters())
    assert all(p.requires_grad for p in m.q_network.parameters())
    m.configure_optimizers()  # every parameter has its shape now


def test_soft_target_update_is_the_weighted_average():
    m = module(tau=0.25)
    with torch.no_grad():
        for p in m.q_network.parameters():
            p.add_(1.0)  # online moved away from the target copy
    before = {k: v.clone() for k, v in m.target_network.state_dict().items()}
    online = m.q_network.state_dict()
    m.soft_update(0.25)
    for k, v in m.target_network.state_dict().items():
        torch.testing.assert_close(v, 0.25 * online[k] + 0.75 * before[k])
    with pytest.raises(ValueError, match="tau"):
        module(tau=1.5)


def masked_batch(seed=0):
    b = batch(seed)
    rng = np.random.default_rng(seed)
    for key in ("obs", "next_obs"):
        allowed = torch.from_numpy((rng.random((3, 4, 9)) < 0.4).astype(np.int8))
        allowed[..., 8] = 1  # at least one allowed action per CAV, as the env guarantees
        b[key]["action_mask"] = allowed
    return b


@pytest.mark.parametrize("double", [False, True])
def test_masked_targets_take_the_max_over_allowed_actions(double):
    m = module(gamma=0.9, double_dqn=double, action_masking=True)
    with torch.no_grad():
        for p in m.target_network.parameters():
            p.mul_(0.5)
    b = masked_batch()
    allowed = b["next_obs"]["action_mask"].bool()
    q = m.q_network(b["obs"]).gather(-1, b["action"][..., None])[..., 0]
    q_next = m.target_network(b["next_obs"])
    v = torch.zeros(3, 4)
    for t in range(3):  # by hand: the best allowed action of each CAV
        for c in range(4):
            ok = torch.nonzero(allowed[t, c])[:, 0]
            if double:
                best = ok[m.q_network(b["next_obs"])[t, c, ok].argmax()]
                v[t, c] = q_next[t, c, best]
            else:
                v[t, c] = q_next[t, c, ok].max()
    alive = b["next_obs"]["agent_mask"].bool() & ~b["terminated"][:, None]
    y = b["reward"][:, None] + 0.9 * v * alive
    mask = b["obs"]["agent_mask"].bool()
    torch.testing.assert_close(m.td_loss(b), F.huber_loss(q[mask], y[mask].detach()))
    unmasked = module(gamma=0.9, double_dqn=double)
    unmasked.load_state_dict(m.state_dict())
    assert abs((unmasked.td_loss(b) - m.td_loss(b)).item()) > 1e-3  # the mask changed the targets


def test_masked_act_picks_only_allowed_actions():
    m = module(action_masking=True)
    assert m.obs_keys[-1] == "action_mask"
    b = masked_batch(seed=1)
    obs = {k: v[0].numpy() for k, v in b["obs"].items()}
    allowed = obs["action_mask"].astype(bool)
    q = m.q_network({k: torch.as_tensor(v)[None] for k, v in obs.items()})[0].detach().numpy()
    want = np.where(allowed, q, -np.inf).argmax(-1)
    rng = np.random.default_rng(0)
    assert (m.act(obs, 0.0, rng) == want).all()
    assert (want != q.argmax(-1)).any()  # the mask mattered for this draw
    draws = np.stack([m.act(obs, 1.0, rng) for _ in range(400)])  # (400, 4)
    for c in range(4):  # exploration: uniform over the allowed actions, never a masked one
        assert set(np.unique(draws[:, c])) == set(np.flatnonzero(allowed[c]))


def test_per_cav_rewards_enter_each_cavs_own_target():
    m = module(gamma=0.9)
    b = batch()
    b["reward"] = torch.tensor([[1.0, 0.0, 2.0, -9.0], [0.5, 0.5, 0.5, 0.5], [3.0, 0.0, 0.0, 1.0]])
    q = m.q_network(b["obs"]).gather(-1, b["action"][..., None])[..., 0]
    v = m.target_network(b["next_obs"]).max(-1).values
    alive = b["next_obs"]["agent_mask"].bool() & ~b["terminated"][:, None]
    y = b["reward"] + 0.9 * v * alive  # CAV i's target uses its own reward r_i
    mask = b["obs"]["agent_mask"].bool()
    torch.testing.assert_close(m.td_loss(b), F.huber_loss(q[mask], y[mask].detach()))
    shared = dict(b, reward=b["reward"].mean(-1))
    assert abs((m.td_loss(shared) - m.td_loss(b)).item()) > 1e-3
