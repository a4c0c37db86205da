import copy

import pytest
import torch
from torch_geometric.nn import DenseGCNConv

from gitsr.encoders import GraphEncoder, SceneTransformer, TokenMLP
from gitsr.models import FeatureListBranch, GraphBranch, GridBranch, QNetwork
from gitsr.testing import obs_batch, permute_cavs


def gitsr_net(frame="agent"):
    torch.manual_seed(0)
    dim = 153 if frame == "agent" else 1200
    return QNetwork([GridBranch(SceneTransformer(dim, embed_dim=32, heads=2, head_dim=16), frame=frame),
                     GraphBranch(GraphEncoder(10, hidden_dim=32, conv=DenseGCNConv))], head_hidden=[64]).eval()


def test_gitsr_q_values_for_every_cav():
    net = gitsr_net()
    obs = obs_batch(5)
    q = net(obs)
    assert q.shape == (5, 4, 9)
    assert net.obs_keys == ("adjacency", "agent_grid", "agent_mask", "cav_mask", "features", "vehicle_mask")


@pytest.mark.parametrize("frame", ["agent", "scene"])
def test_cav_permutation_equivariance(frame):
    net = gitsr_net(frame)
    obs = obs_batch(3, p_present=1.0)
    perm = [2, 0, 3, 1]
    torch.testing.assert_close(net(permute_cavs(obs, perm)), net(obs)[:, perm])


def test_absent_cav_slot_content_is_ignored():
    net = gitsr_net()
    obs = obs_batch(2, seed=1)
    obs["agent_mask"][:, 3] = 0
    obs["cav_mask"][:, 3] = 0
    obs["vehicle_mask"][:, 3] = 0
    obs["adjacency"][:, 3, :] = 0
    obs["adjacency"][:, :, 3] = 0
    noisy = {k: v.clone() for k, v in obs.items()}
    noisy["agent_grid"][:, 3] = 0.7
    noisy["features"][:, 3] = 3.0
    torch.testing.assert_close(net(noisy)[:, :3], net(obs)[:, :3])


def test_scene_tokens_mark_each_cavs_own_cell():
    obs = obs_batch(2)
    branch = GridBranch(TokenMLP(1200), frame="scene")
    tokens = branch.tokens(obs)
    assert tokens.shape == (2, 4, 1200)
    torch.testing.assert_close(tokens[:, :, :600], obs["scene_grid"].flatten(1)[:, None].expand(2, 4, 600))
    for b in range(2):
        for i in range(4):
            ego = tokens[b, i, 600:].view(3, 200)
            if obs["agent_mask"][b, i]:
                lane, col = obs["scene_ego"][b, i].tolist()
                assert ego.sum() == 1 and ego[lane, col] == 1
            else:
                assert ego.sum() == 0


def test_graph_branch_keeps_the_cav_rows():
    torch.manual_seed(0)
    enc = GraphEncoder(10, hidden_dim=8)
    obs = obs_batch(2, seed=3)
    obs["cav_mask"][0, 1] = 0
    out = GraphBranch(enc)(obs)
    full = enc(obs["features"], obs["adjacency"], obs["vehicle_mask"])
    assert out.shape == (2, 4, 8)
    torch.testing.assert_close(out[1], full[1, :4])
    assert out[0, 1].abs().sum() == 0


def test_feature_list_branch():
    obs = obs_batch(2)
    out = FeatureListBranch(TokenMLP(150, out_dim=16))(obs)
    assert out.shape == (2, 4, 16)


def test_deepcopy_and_state_dict_round_trip():
    net, obs = gitsr_net(), obs_batch(2)
    torch.testing.assert_close(copy.deepcopy(net)(obs), net(obs))
    other = gitsr_net()
    with torch.no_grad():
        for p in other.parameters():
            p.add_(1.0)
    other.load_state_dict(net.state_dict())
    torch.testing.assert_close(other(obs), net(obs))


def test_mismatched_widths_and_bad_config_are_named():
    obs = obs_batch(1)
    with pytest.raises(ValueError, match="in_dim: 153"):
        GridBranch(SceneTransformer(150))(obs)
    with pytest.raises(ValueError, match="in_dim: 150"):
        FeatureListBranch(TokenMLP(10))(obs)
    with pytest.raises(ValueError, match="frame"):
        GridBranch(TokenMLP(153), frame="bird")
    with pytest.raises(ValueError, match="at least one branch"):
        QNetwork([])
    with pytest.raises(ValueError, match="not a branch"):
        QNetwork([TokenMLP(3)])
    with pytest.raises(KeyError, match="agent_grid"):
        gitsr_net()({k: v for k, v in obs.items() if k != "agent_grid"})


def test_dueling_head_identities():
    from gitsr.models import DuelingHead

    torch.manual_seed(0)
    head = DuelingHead(hidden=[16])
    x = torch.randn(3, 4, 24)
    q = head(x)
    v, a = head.value(x), head.advantage(x)
    assert q.shape == (3, 4, 9) and v.shape == (3, 4, 1)
    torch.testing.assert_close(q.mean(-1, keepdim=True), v)  # the mean over actions is the value
    torch.testing.assert_close(q - q.mean(-1, keepdim=True), a - a.mean(-1, keepdim=True))
    assert (q.argmax(-1) == a.argmax(-1)).all()  # the greedy action is the advantage's


def test_a_recipe_selects_the_dueling_head_by_class_path(tmp_path):
    from gitsr.cli import lightning_cli
    from gitsr.models import DuelingHead

    recipe = tmp_path / "dueling.yaml"
    recipe.write_text("model:\n  q_network:\n    class_path: gitsr.models.QNetwork\n    init_args:\n"
                      "      branches:\n        - class_path: gitsr.models.FeatureListBranch\n"
                      "          init_args:\n            encoder: {class_path: gitsr.encoders.TokenMLP}\n"
                      "      head: {class_path: gitsr.models.DuelingHead, init_args: {hidden: [32]}}\n")
    cli = lightning_cli(["--config", str(recipe), "--trainer.logger=false"], run=False)
    assert isinstance(cli.model.q_network.head, DuelingHead)
    assert cli.model(obs_batch(2)).shape == (2, 4, 9)
    with pytest.raises(ValueError, match="the head gives 5 actions"):
        QNetwork([FeatureListBranch(TokenMLP())], head=DuelingHead(n_actions=5))


def test_vector_branch_embeds_a_per_cav_key_and_names_a_missing_one():
    from gitsr.encoders import TokenMLP
    from gitsr.models import VectorBranch

    branch = VectorBranch(TokenMLP(in_dim=2, hidden_dims=[8], out_dim=4))
    obs = {"route": torch.rand(3, 5, 2), "agent_mask": torch.tensor([[1, 1, 0, 1, 0]] * 3)}
    out = branch(obs)
    assert out.shape == (3, 5, 4) and branch.obs_keys == ("route", "agent_mask")
    assert torch.all(out[:, 2] == 0) and torch.all(out[:, 4] == 0)  # absent CAVs
    with pytest.raises(KeyError, match="route_observation: true"):
        branch({"agent_mask": obs["agent_mask"]})
    with pytest.raises(ValueError, match="in_dim: 3"):
        VectorBranch(TokenMLP(in_dim=2, out_dim=4))({"route": torch.rand(1, 5, 3), "agent_mask": obs["agent_mask"][:1]})
