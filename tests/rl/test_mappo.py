import math

import numpy as np
import pytest
import torch
from torch import nn

from gitsr.rl.losses import PPOLoss


class Table(nn.Module):
    """A 'network' whose output is a parameter: logits or values by hand."""

    def __init__(self, out: torch.Tensor) -> None:
        super().__init__()
        self.out = nn.Parameter(out.clone())

    def forward(self, obs):
        return self.out


def _batch(present, action, log_prob, advantage, value=None, ret=None, action_mask=None):
    present = torch.tensor(present, dtype=torch.float32)
    shape = present.shape
    obs = {"agent_mask": present}
    if action_mask is not None:
        obs["action_mask"] = torch.tensor(action_mask)
    return {"obs": obs, "action": torch.tensor(action), "log_prob": torch.tensor(log_prob, dtype=torch.float32),
            "advantage": torch.tensor(advantage, dtype=torch.float32),
            "value": torch.zeros(shape) if value is None else torch.tensor(value, dtype=torch.float32),
            "return": torch.zeros(shape) if ret is None else torch.tensor(ret, dtype=torch.float32)}


def test_the_clipped_objective_by_hand():
    """Three present CAVs with 2 actions and logits 0 (each action p = 1/2); the stored old probabilities make
    the ratios 1.5 (advantage +2: clipped to 1.2), 0.5 (advantage -1: clipped to 0.8) and 1.1 (advantage +1:
    inside the clip). Only the third has a gradient."""
    old = [[math.log(0.5 / 1.5), math.log(0.5 / 0.5), math.log(0.5 / 1.1)]]
    batch = _batch([[1, 1, 1]], [[0, 1, 0]], old, [[2.0, -1.0, 1.0]])
    actor = Table(torch.zeros(1, 3, 2))
    out = PPOLoss(clip=0.2, value_coef=0.0, entropy_coef=0.0, normalize_advantages=False)(
        actor, Table(torch.zeros(1, 3, 1)), batch)
    # min(1.5 * 2, 1.2 * 2) = 2.4; min(0.5 * -1, 0.8 * -1) = -0.8; min(1.1, 1.1) = 1.1; the loss is minus their mean
    assert float(out.policy_loss) == pytest.approx(-(2.4 - 0.8 + 1.1) / 3, rel=1e-6)
    assert float(out.clip_fraction) == pytest.approx(2 / 3)
    out.loss.backward()
    # d ratio / d logit_j = ratio (1[j = a] - p_j): for CAV 2 (a = 0) -(1/3) * 1 * 1.1 * (+-1/2)
    torch.testing.assert_close(actor.out.grad[0], torch.tensor([[0.0, 0.0], [0.0, 0.0], [-1.1 / 6, 1.1 / 6]]))


def test_the_clipped_value_loss_and_the_entropy_by_hand():
    batch = _batch([[1, 1]], [[0, 0]], [[math.log(0.5)] * 2], [[0.0, 0.0]], value=[[1.0, 0.4]], ret=[[2.0, 1.0]])
    loss = PPOLoss(value_clip=0.2, value_coef=1.0, entropy_coef=0.0, normalize_advantages=False)
    actor = Table(torch.zeros(1, 2, 2))
    # CAV 0: V = 3 (old 1: clipped to 1.2): max((3 - 2)^2, (1.2 - 2)^2) = 1; CAV 1: V = 0.5, inside: 0.25
    out = loss(actor, Table(torch.tensor([[[3.0], [0.5]]])), batch)
    assert float(out.value_loss) == pytest.approx(0.5 * (1.0 + 0.25) / 2, rel=1e-6)
    # CAV 0 at V = 1.5 (clipped to 1.2): max((1.5 - 2)^2, (1.2 - 2)^2) = 0.64
    out = loss(actor, Table(torch.tensor([[[1.5], [0.5]]])), batch)
    assert float(out.value_loss) == pytest.approx(0.5 * (0.64 + 0.25) / 2, rel=1e-6)
    assert float(out.entropy) == pytest.approx(math.log(2), rel=1e-6)


def test_absent_cav_rows_are_out_of_every_term():
    """Whatever the rows of an absent CAV hold (inf or nan advantages, returns and values, an action of a
    zero-probability logit), the loss and every gradient are those of the batch without them, and the gradient
    on the absent rows' outputs is exactly 0 (what keeps shared weights clean)."""
    torch.manual_seed(0)
    logits, values = torch.randn(4, 3, 5), torch.randn(4, 3, 1)
    present = [[1, 1, 0]] * 4
    base = _batch(present, torch.randint(0, 5, (4, 3)).tolist(), (torch.randn(4, 3) - 1.6).tolist(),
                  torch.randn(4, 3).tolist(), value=torch.randn(4, 3).tolist(), ret=torch.randn(4, 3).tolist())
    loss = PPOLoss(entropy_coef=0.05)

    def run(batch, logits):
        actor, critic = Table(logits), Table(values)
        out = loss(actor, critic, batch)
        out.loss.backward()
        for grad in (actor.out.grad, critic.out.grad):
            assert torch.isfinite(grad).all() and (grad[:, 2] == 0).all()
        return out, actor.out.grad[:, :2], critic.out.grad[:, :2]

    out_a, ga, gc = run(base, logits)
    spoiled = {**base, "advantage": base["advantage"].clone(), "return": base["return"].clone(),
               "value": base["value"].clone(), "log_prob": base["log_prob"].clone()}
    for k, v in (("advantage", math.inf), ("return", -math.inf), ("value", math.nan), ("log_prob", -1e4)):
        spoiled[k][:, 2] = v
    bad_logits = logits.clone()
    bad_logits[:, 2] = torch.tensor([1e4, -1e4, 0.0, 0.0, 0.0])
    out_b, gb, gcb = run(spoiled, bad_logits)
    for name in ("loss", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"):
        a, b = float(getattr(out_a, name).detach()), float(getattr(out_b, name).detach())
        assert a == pytest.approx(b, rel=1e-5, abs=1e-7), name
    torch.testing.assert_close(ga, gb)
    torch.testing.assert_close(gc, gcb)


def test_masked_log_probabilities_are_those_of_the_allowed_actions():
    """Logits 0 over 4 actions with 2 allowed: each allowed action has probability 1/2, entropy log 2."""
    mask = [[[True, False, True, False]]]
    batch = _batch([[1]], [[2]], [[math.log(0.5)]], [[1.0]], action_mask=mask)
    out = PPOLoss(normalize_advantages=False, action_masking=True)(Table(torch.zeros(1, 1, 4)),
                                                                  Table(torch.zeros(1, 1, 1)), batch)
    assert float(out.approx_kl) == pytest.approx(0.0, abs=1e-7)  # the stored log-prob was log 1/2: ratio 1
    assert float(out.entropy) == pytest.approx(math.log(2), rel=1e-6)


class KeyedTable(Table):
    obs_keys = ("agent_mask",)

    def __init__(self, out: torch.Tensor) -> None:
        super().__init__(out)
        self.n_actions = out.shape[-1]

    def forward(self, obs):
        return self.out.expand(obs["agent_mask"].shape[0], -1, -1)


def _learner(logits, **kwargs):
    from gitsr.rl import MAPPO

    return MAPPO(KeyedTable(logits), KeyedTable(torch.zeros(1, logits.shape[1], 1)), **kwargs)


def test_a_masked_action_is_never_sampled_nor_chosen():
    """The forbidden action has by far the largest logit; over 4000 draws it never comes, the two allowed
    ones come about equally, and greedy picks an allowed one."""
    learner = _learner(torch.tensor([[[10.0, 0.0, 0.0, -10.0]]]), action_masking=True)
    obs = {"agent_mask": np.ones((4000, 1), np.float32),
           "action_mask": np.tile(np.array([[[False, True, True, False]]]), (4000, 1, 1))}
    action, log_prob, value = learner.sample_batch(obs, np.random.default_rng(0))
    counts = np.bincount(action.ravel(), minlength=4)
    assert counts[0] == 0 and counts[3] == 0 and abs(counts[1] - counts[2]) < 300
    np.testing.assert_allclose(log_prob, math.log(0.5), rtol=1e-5)
    assert set(learner.act_batch(obs, 0.0, np.random.default_rng(0)).ravel()) <= {1, 2}
    explore = learner.act_batch(obs, 1.0, np.random.default_rng(0))
    assert set(np.unique(explore)) == {1, 2}


def test_without_masking_samples_follow_the_policy_and_absent_cavs_log_nothing():
    learner = _learner(torch.log(torch.tensor([[[0.7, 0.2, 0.1], [0.5, 0.25, 0.25]]])))
    obs = {"agent_mask": np.tile(np.array([[1.0, 0.0]], np.float32), (20000, 1))}
    action, log_prob, _ = learner.sample_batch(obs, np.random.default_rng(1))
    freq = np.bincount(action[:, 0], minlength=3) / 20000
    np.testing.assert_allclose(freq, [0.7, 0.2, 0.1], atol=0.015)
    assert (log_prob[:, 1] == 0).all()  # an absent CAV's row holds no log-probability


def test_learners_and_datamodules_of_the_wrong_kind_are_refused():
    from gitsr.rl import MADQN, ReplayDataModule, RolloutDataModule
    from gitsr.encoders import TokenMLP
    from gitsr.models import FeatureListBranch, QNetwork

    learner = _learner(torch.zeros(1, 4, 9))
    with pytest.raises(ValueError, match="MAPPO learns on-policy.*data.class_path: gitsr.rl.RolloutDataModule"):
        ReplayDataModule().check_model(learner)
    madqn = MADQN(QNetwork([FeatureListBranch(TokenMLP(None, out_dim=8))], head_hidden=[8]))
    with pytest.raises(ValueError, match="MADQN does not learn on-policy.*gitsr.rl.ReplayDataModule"):
        RolloutDataModule().check_model(madqn)
    with pytest.raises(ValueError, match="rollout_steps .* multiple of num_envs"):
        RolloutDataModule(rollout_steps=15, num_envs=2)
    with pytest.raises(ValueError, match="minibatch_size"):
        RolloutDataModule(rollout_steps=16, minibatch_size=32)
    with pytest.raises(ValueError, match="the critic gives one value per CAV"):
        from gitsr.rl import MAPPO

        MAPPO(KeyedTable(torch.zeros(1, 4, 9)), KeyedTable(torch.zeros(1, 4, 9)))
    with pytest.raises(ValueError, match="gae_lambda must be a number"):
        _learner(torch.zeros(1, 4, 9), gae_lambda=None)


@pytest.mark.parametrize("recipe, env_id", [("mappo_quick", "gitsr/HighwayMerge-v0"),
                                            ("ippo_quick", "gitsr/HighwayOffRamp-v0")])
def test_the_recipes_train_on_both_tasks_and_their_checkpoints_evaluate(recipe, env_id, tmp_path):
    """A real fit with updates (rollouts of 32 steps), its checkpoint rebuilt as MAPPO and evaluated greedily."""
    import json

    from gitsr.rl.checkpoint import load_checkpoint, load_module
    from tests.test_fit_errors import gitsr

    done = gitsr("fit", "--config", recipe, f"--data.env_id={env_id}", "--trainer.max_epochs=2",
                 "--data.rollout_steps=32", "--data.minibatch_size=16", "--data.epochs=2", "--trainer.logger=false",
                 "--trainer.enable_progress_bar=false", f"--trainer.default_root_dir={tmp_path}", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    (ckpt,) = tmp_path.rglob("last.ckpt")
    learner, _ = load_module(ckpt)
    assert type(learner).__name__ == "MAPPO" and load_checkpoint(ckpt)["global_step"] > 0  # it made updates
    critic = {"mappo_quick": "SceneCritic", "ippo_quick": "QNetwork"}[recipe]
    assert type(learner.critic).__name__ == critic
    out = gitsr("evaluate", "--checkpoint", str(ckpt), "--episodes", "1", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout)["env_id"] == env_id


def test_each_rollout_is_collected_by_the_policy_that_then_updates_on_it(tmp_path):
    """On every rollout's first update the policy and the critic are exactly those that acted: the stored
    log-probabilities and critic outputs are theirs (the PPO ratio is 1, the value clip sits on the critic's
    output). Lightning fetches a batch ahead of the update; without the stream's pause after a rollout's
    last minibatch the next rollout would start on the weights before that update."""
    from gitsr.cli import lightning_cli

    cli = lightning_cli(["--config", "mappo_quick", "--trainer.logger=false", f"--trainer.default_root_dir={tmp_path}",
                         "--trainer.max_epochs=3", "--trainer.enable_progress_bar=false",
                         "--trainer.enable_checkpointing=false", "--data.rollout_steps=32", "--data.minibatch_size=32",
                         "--data.epochs=3"], run=False)
    dm, model = cli.datamodule, cli.model
    minibatches, loss = dm.minibatches, model.loss

    def tagged():
        for k, batch in enumerate(minibatches()):
            yield {**batch, "first": k == 0}

    gaps = []

    def checked(batch):
        if batch["first"]:
            with torch.no_grad():
                log_prob = torch.log_softmax(model(batch["obs"]), -1).gather(-1, batch["action"].unsqueeze(-1))[..., 0]
                critic = model.critic(batch["obs"])[..., 0]
            rows = batch["obs"]["agent_mask"].bool() & batch["valid"].unsqueeze(-1)
            gaps.append((float((log_prob - batch["log_prob"])[rows].abs().max()),
                         float((critic - batch["value"])[rows].abs().max())))
        return loss(batch)

    dm.minibatches, model.loss = tagged, checked
    cli.trainer.fit(model, datamodule=dm)
    # per rollout 3 updates and the pause after them (Lightning counts a skipped batch in global_step too)
    assert len(gaps) >= 3 and cli.trainer.global_step == 4 * len(gaps)
    assert all(p < 1e-5 and v < 1e-5 for p, v in gaps), gaps
