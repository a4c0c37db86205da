import copy

import pytest
import torch
from torch_geometric.nn import DenseGCNConv

from gitsr.encoders import GraphEncoder, SceneTransformer, TokenMLP
from gitsr.models import FeatureListBranch, GraphBranch, GridBranch, NearestFeatureBranch, QNetwork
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


def _hand_built():
    """2 CAV slots, 2 HDV slots (the last absent); features (X, V)."""
    features = torch.tensor([[[0.5, 0.1], [0.3, 0.2], [0.55, 0.3], [0.0, 0.0]]])
    return {"features": features, "vehicle_mask": torch.tensor([[1, 1, 1, 0]], dtype=torch.int8),
            "agent_mask": torch.tensor([[1, 1]], dtype=torch.int8)}


def test_nearest_feature_branch_tokens_by_hand():
    tokens = NearestFeatureBranch(TokenMLP(), k=2).tokens(_hand_built())
    expected = torch.tensor([[[0.5, 0.1, 0.05, 0.3, 1.0, -0.2, 0.2, 1.0],    # CAV 0: the HDV (0.05 ahead), CAV 1
                              [0.3, 0.2, 0.2, 0.1, 1.0, 0.25, 0.3, 1.0]]])   # CAV 1: CAV 0, then the HDV
    torch.testing.assert_close(tokens, expected)


def test_nearest_feature_branch_pads_missing_neighbours():
    tokens = NearestFeatureBranch(TokenMLP(), k=5).tokens(_hand_built())
    assert tokens.shape == (1, 2, 2 + 5 * 3)
    neighbours = tokens[0, :, 2:].reshape(2, 5, 3)
    assert neighbours[:, :2, 2].eq(1).all()             # the two other present vehicles, flagged
    assert neighbours[:, 2:].abs().sum() == 0            # self, the absent slot and the padding: empty


def test_nearest_feature_branch_width_does_not_depend_on_the_vehicle_count():
    """Absent slots added, and HDV slots shuffled, leave every CAV's tokens as they were."""
    obs = obs_batch(3, seed=2)
    branch = NearestFeatureBranch(TokenMLP(None, out_dim=8), k=6)
    base = branch.tokens(obs)
    more = dict(obs)
    more["features"] = torch.cat([obs["features"], torch.zeros(3, 5, 10)], dim=1)
    more["vehicle_mask"] = torch.cat([obs["vehicle_mask"], torch.zeros(3, 5, dtype=obs["vehicle_mask"].dtype)], dim=1)
    torch.testing.assert_close(branch.tokens(more), base)
    perm = torch.cat([torch.arange(4), 4 + torch.randperm(10, generator=torch.Generator().manual_seed(0))])
    shuffled = dict(obs, features=obs["features"][:, perm], vehicle_mask=obs["vehicle_mask"][:, perm])
    torch.testing.assert_close(branch.tokens(shuffled), base)
    out = branch(more)
    assert out.shape == (3, 4, 8) and out[obs["agent_mask"] == 0].abs().sum() == 0
    with pytest.raises(ValueError, match="in_dim: 76"):
        NearestFeatureBranch(TokenMLP(150), k=6)(obs)
    with pytest.raises(ValueError, match="k must be"):
        NearestFeatureBranch(TokenMLP(), k=0)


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


@pytest.mark.parametrize("branch", ["nearest", "list"])
def test_a_network_built_on_one_traffic_runs_on_denser_traffic_only_with_the_nearest_list(branch, tmp_path):
    """Real env observations: built (the lazy first layer sized) on 10 HDVs, then given 16 and 4."""
    import gymnasium as gym
    import numpy as np

    make = NearestFeatureBranch if branch == "nearest" else FeatureListBranch
    torch.manual_seed(0)
    net = QNetwork([make(TokenMLP(None, out_dim=16))], head_hidden=[16]).eval()

    def first_obs(n_hdvs):
        env = gym.make("gitsr/HighwayOffRamp-v0", n_hdvs=n_hdvs, network_cache=str(tmp_path))
        try:
            obs, _ = env.reset(seed=0)
            for _ in range(30):  # vehicles depart over the first seconds
                obs, *_ = env.step(np.zeros(4, np.int64))
            return {k: torch.as_tensor(v).unsqueeze(0) for k, v in obs.items()}
        finally:
            env.close()

    with torch.no_grad():
        assert net(first_obs(10)).shape == (1, 4, 9)
        for n_hdvs in (16, 4):
            obs = first_obs(n_hdvs)
            if branch == "nearest":
                assert net(obs).isfinite().all()
            else:
                with pytest.raises(ValueError, match="TokenMLP"):
                    net(obs)


def test_relative_lane_features_by_hand():
    """3 lanes: rows in the right, middle and left lane, and an absent row."""
    from gitsr.models.branches import relative_lane_features

    #                 X    V    lane type  ahead l0 l1 l2    behind l0 l1 l2
    n = torch.tensor([[[0.5, 0.4, 1.0, 1.0, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60],
                       [0.3, 0.2, 2.0, 4.0, 0.11, 0.21, 0.31, 0.41, 0.51, 0.61],
                       [0.2, 0.1, 3.0, 4.0, 0.12, 0.22, 0.32, 0.42, 0.52, 0.62],
                       [0.0, 0.0, 0.0, 0.0, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00]]])
    present = torch.tensor([[True, True, True, False]])
    out = relative_lane_features(n, present)
    #                 X    V    lane type  ahead r own l       behind r own l     right left
    expected = torch.tensor([[[0.5, 0.4, 1.0, 1.0, 0.00, 0.10, 0.20, 0.00, 0.40, 0.50, 0.0, 1.0],
                              [0.3, 0.2, 2.0, 4.0, 0.11, 0.21, 0.31, 0.41, 0.51, 0.61, 1.0, 1.0],
                              [0.2, 0.1, 3.0, 4.0, 0.22, 0.32, 0.00, 0.52, 0.62, 0.00, 1.0, 0.0],
                              [0.0] * 12]])
    torch.testing.assert_close(out, expected)
    with pytest.raises(ValueError, match="4 \\+ 2 \\* n_lanes"):
        relative_lane_features(n[..., :9], present)


def test_relative_lanes_see_the_same_scene_on_a_road_with_an_empty_lane_more():
    """The same vehicles observed on 3 lanes and on 4 (the fourth, on the left, empty): with relative lanes every
    token is the same but the left-lane columns of the rows in lane 2, which now have an empty lane to their left."""
    import dataclasses

    import numpy as np

    from gitsr.envs.observation import ObservationBuilder, VehicleState
    from gitsr.testing import GEO, N_VEHICLES

    rng = np.random.default_rng(5)
    s = VehicleState.empty(N_VEHICLES)
    s.present[:] = rng.random(N_VEHICLES) < 0.8
    s.present[:4] = True
    s.x[:] = rng.uniform(5, 395, N_VEHICLES)
    s.v[:] = rng.uniform(0, 25, N_VEHICLES)
    s.lane[:] = rng.integers(0, 3, N_VEHICLES)
    s.lane[:3] = [0, 1, 2]
    s.vtype[:] = [1, 1, 2, 2] + [3] * 10

    def tokens(n_lanes):
        obs = ObservationBuilder(dataclasses.replace(GEO, n_lanes=n_lanes))(s)
        obs = {k: torch.as_tensor(v).unsqueeze(0) for k, v in obs.items()}
        return NearestFeatureBranch(TokenMLP(), k=5, lanes="relative").tokens(obs)[0]

    three, four = tokens(3), tokens(4)
    assert three.shape == four.shape == (4, 12 + 5 * 13)
    rows = lambda t: torch.cat([t[:, None, :12], t[:, 12:].reshape(4, 5, 13)[..., :12]], dim=1)  # (CAV, row, 12)
    a, b = rows(three), rows(four)
    in_lane_2 = (a[..., 2] == 3) & (a[..., 3] > 0)
    assert in_lane_2.any() and (~in_lane_2 & (a[..., 3] > 0)).any()
    left = [6, 9, 11]  # the headways ahead and behind in the lane to the left, and whether it exists
    same = [c for c in range(12) if c not in left]
    torch.testing.assert_close(a[..., same], b[..., same])
    torch.testing.assert_close(a[..., left][~in_lane_2], b[..., left][~in_lane_2])
    assert (a[..., left][in_lane_2] == 0).all()  # no lane there
    assert (b[..., left][in_lane_2] == 1).all()  # an empty lane: no vehicle ahead or behind (1 = x_road), and it exists
    with pytest.raises(ValueError, match="lanes must be"):
        NearestFeatureBranch(TokenMLP(), lanes="left")


@pytest.mark.parametrize("env_id", ["gitsr/HighwayOffRamp-v0", "gitsr/HighwayMerge-v0"])
def test_a_network_built_on_three_lanes_runs_on_two_and_four_only_with_relative_lanes(env_id, tmp_path):
    """Real env observations: built (the lazy first layer sized) on the default 3 lanes, then given 2 and 4."""
    import gymnasium as gym
    import numpy as np

    def first_obs(n_lanes):
        env = gym.make(env_id, n_lanes=n_lanes, network_cache=str(tmp_path))
        try:
            obs, _ = env.reset(seed=0)
            for _ in range(30):  # vehicles depart over the first seconds
                obs, *_ = env.step(np.full(4, 4, np.int64))
            return {k: torch.as_tensor(v).unsqueeze(0) for k, v in obs.items()}
        finally:
            env.close()

    torch.manual_seed(0)
    relative = QNetwork([NearestFeatureBranch(TokenMLP(None, out_dim=16), lanes="relative")], head_hidden=[16]).eval()
    absolute = QNetwork([NearestFeatureBranch(TokenMLP(None, out_dim=16))], head_hidden=[16]).eval()
    with torch.no_grad():
        obs = first_obs(3)
        assert relative(obs).shape == absolute(obs).shape == (1, 4, 9)
        for n_lanes in (2, 4):
            obs = first_obs(n_lanes)
            assert relative(obs).isfinite().all()
            with pytest.raises(ValueError, match="in_dim"):
                absolute(obs)
