"""QMIX and VDN: the mixers on hand-built inputs, the TD target by hand, and short fits on both tasks."""

import pytest
import torch
from torch import nn

from gitsr.models import QMixer, VDNMixer
from gitsr.rl.losses import QMixLoss
from gitsr.testing import obs_batch


def scene_obs(batch=5, n_vehicles=6, n_cavs=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    present = torch.rand(batch, n_vehicles, generator=g) < 0.8
    present[:, :n_cavs] = True
    return {"features": torch.randn(batch, n_vehicles, 10, generator=g) * present.unsqueeze(-1),
            "vehicle_mask": present.to(torch.int8), "agent_mask": present[:, :n_cavs].to(torch.int8)}


def test_qmix_is_monotonic_in_every_cav_q():
    torch.manual_seed(0)
    mixer = QMixer(embed_dim=8, hidden_dim=16)
    for seed in range(5):
        obs = scene_obs(seed=seed)
        q = torch.randn(5, 3, requires_grad=True)
        (grad,) = torch.autograd.grad(mixer(q, obs).sum(), q)
        assert (grad >= 0).all()
        assert (grad > 0).float().mean() > 0.9  # not vacuous: almost every CAV moves the team value


def test_qmix_ignores_absent_cavs_and_serves_any_number_of_cavs():
    torch.manual_seed(0)
    mixer = QMixer(embed_dim=8, hidden_dim=16)
    obs = scene_obs()
    obs["agent_mask"][:, 2] = 0
    q = torch.randn(5, 3)
    other = q.clone()
    other[:, 2] = 100.0  # an absent CAV's value changes nothing
    torch.testing.assert_close(mixer(q, obs), mixer(other, obs))
    assert mixer(torch.randn(5, 2), scene_obs(n_cavs=2)).shape == (5,)  # the same mixer with 2 CAVs


def test_vdn_is_the_sum_over_present_cavs():
    q = torch.tensor([[1.0, 2.0, 3.0], [4.0, -5.0, 6.0]])
    obs = {"agent_mask": torch.tensor([[1, 1, 0], [1, 1, 1]], dtype=torch.int8)}
    torch.testing.assert_close(VDNMixer()(q, obs), torch.tensor([3.0, 5.0]))


class TableQ(nn.Module):
    def forward(self, obs):
        return obs["q"]


def test_the_td_target_by_hand_with_an_absent_cav_and_a_termination():
    # two transitions of two CAVs, VDN; transition 0: CAV 1 gone from s'; transition 1: terminated
    q = torch.zeros(2, 2, 9)
    q[0, 0, 4], q[0, 1, 2], q[1, 0, 0], q[1, 1, 1] = 1.0, 2.0, 3.0, -1.0
    q_next = torch.zeros(2, 2, 9)
    q_next[0, 0, 7], q_next[0, 1, 3], q_next[1, 0, 5] = 5.0, 50.0, 9.0
    obs = {"q": q, "agent_mask": torch.ones(2, 2, dtype=torch.int8)}
    next_obs = {"q": q_next, "agent_mask": torch.tensor([[1, 0], [1, 1]], dtype=torch.int8)}
    batch = {"obs": obs, "next_obs": next_obs, "action": torch.tensor([[4, 2], [0, 1]]),
             "reward": torch.tensor([1.0, 2.0]), "terminated": torch.tensor([False, True])}
    out = QMixLoss(gamma=0.5)(TableQ(), TableQ(), VDNMixer(), VDNMixer(), batch)
    # Q_tot = 1 + 2 = 3 and 3 - 1 = 2; targets: 1 + 0.5 * 5 (CAV 1's 50 is gone) = 3.5, and 2 (terminated)
    torch.testing.assert_close(out.td_errors, torch.tensor([0.5, 0.0]))
    torch.testing.assert_close(out.loss, torch.tensor((0.5 * 0.5**2 + 0.0) / 2))


def test_a_per_cav_reward_is_refused():
    obs = obs_batch(2)
    batch = {"obs": obs, "next_obs": obs, "action": torch.zeros(2, 4, dtype=torch.long),
             "reward": torch.zeros(2, 4), "terminated": torch.tensor([False, False])}
    obs["q"] = torch.zeros(2, 4, 9)
    with pytest.raises(ValueError, match="team reward .* data.per_cav_reward: false"):
        QMixLoss(gamma=0.9)(TableQ(), TableQ(), VDNMixer(), VDNMixer(), batch)


@pytest.mark.parametrize("recipe, env_id", [("qmix", "gitsr/HighwayOffRamp-v0"), ("vdn", "gitsr/HighwayMerge-v0")])
def test_the_recipes_train_on_both_tasks_and_their_checkpoints_evaluate(recipe, env_id, tmp_path):
    import json

    from gitsr.rl.checkpoint import load_module
    from tests.test_fit_errors import TINY, gitsr

    args = [a if a != "madqn" else recipe for a in TINY]
    done = gitsr("fit", *args, f"--data.env_id={env_id}", "--trainer.max_epochs=2", "--trainer.logger=false",
                 f"--trainer.default_root_dir={tmp_path}", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    (ckpt,) = tmp_path.rglob("last.ckpt")
    learner, _ = load_module(ckpt)
    assert type(learner).__name__ == "QMIX"
    assert type(learner.mixer).__name__ == {"qmix": "QMixer", "vdn": "VDNMixer"}[recipe]
    out = gitsr("evaluate", "--checkpoint", str(ckpt), "--episodes", "1", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout)["env_id"] == env_id


def test_a_per_cav_reward_run_is_refused_before_it_starts(tmp_path):
    from tests.test_fit_errors import TINY, gitsr

    args = [a if a != "madqn" else "vdn" for a in TINY]
    done = gitsr("fit", *args, "--data.per_cav_reward=true", "--trainer.logger=false", cwd=tmp_path)
    assert done.returncode == 2 and "QMIX learns from the team reward: set data.per_cav_reward: false" in done.stderr
    assert list(tmp_path.iterdir()) == []
