"""InitFromCheckpoint: chosen submodules copied from another run, frozen or not, shapes checked."""

import pytest
import torch

from gitsr.encoders import GraphEncoder, SceneTransformer
from gitsr.models import GraphBranch, GridBranch, QNetwork
from gitsr.rl import MADQN, InitFromCheckpoint
from gitsr.testing import obs_batch


def module(seed, lanes=3):
    torch.manual_seed(seed)
    m = MADQN(QNetwork([GridBranch(SceneTransformer(embed_dim=16, heads=2, head_dim=8)),
                        GraphBranch(GraphEncoder(hidden_dim=8))], head_hidden=[8]))
    obs = obs_batch(2)
    if lanes != 3:  # other widths: more grid rows and features
        obs["agent_grid"] = torch.zeros(2, 4, lanes, 51)
        obs["features"] = torch.zeros(2, 14, 4 + 2 * lanes)
    m.materialize(obs)
    return m


def save(m, path):
    torch.save({"state_dict": m.state_dict(), "hyper_parameters": {"q_network": {}}}, path)
    return str(path)


def weights(m, prefix):
    return {k: v.clone() for k, v in m.state_dict().items() if k.startswith(prefix)}


@pytest.mark.parametrize("freeze", [False, True])
def test_the_encoders_are_copied_and_the_rest_is_not(tmp_path, freeze):
    source, target = module(0), module(1)
    head_before = weights(target, "q_network.head")
    cb = InitFromCheckpoint(save(source, tmp_path / "s.ckpt"), freeze=freeze)
    cb.setup(None, target, "fit")
    for i in (0, 1):
        prefix = f"q_network.branches.{i}.encoder"
        for k, v in weights(source, prefix).items():
            torch.testing.assert_close(target.state_dict()[k], v)
        assert all(p.requires_grad != freeze for p in target.q_network.branches[i].encoder.parameters())
    for k, v in head_before.items():
        torch.testing.assert_close(target.state_dict()[k], v)  # the head keeps its own weights
    assert all(p.requires_grad for p in target.q_network.head.parameters())
    obs = obs_batch(2)
    torch.testing.assert_close(target.target_network(obs), target.q_network(obs))  # the target copies the online


def test_frozen_encoders_do_not_move_in_training(tmp_path):
    source, target = module(0), module(1)
    InitFromCheckpoint(save(source, tmp_path / "s.ckpt"), modules=["q_network.branches.1.encoder"],
                       freeze=True).setup(None, target, "fit")
    frozen = weights(target, "q_network.branches.1.encoder")
    opt = torch.optim.Adam(target.q_network.parameters(), lr=0.1)
    b = {"obs": obs_batch(3, seed=1), "next_obs": obs_batch(3, seed=2), "action": torch.zeros(3, 4, dtype=torch.long),
         "reward": torch.ones(3), "terminated": torch.zeros(3, dtype=torch.bool)}
    target.td_loss(b).backward()
    opt.step()
    for k, v in frozen.items():
        torch.testing.assert_close(target.state_dict()[k], v)
    key = "q_network.branches.0.encoder.embed.weight"  # not frozen: it moved away from the source's
    assert not torch.equal(target.state_dict()[key], source.state_dict()[key])


def test_shapes_that_do_not_fit_are_named_or_skipped(tmp_path):
    source, target = module(0, lanes=4), module(1)
    path = save(source, tmp_path / "s.ckpt")
    with pytest.raises(ValueError, match=r"embed.weight has shape \(16, 204\) .* but \(16, 153\) here"):
        InitFromCheckpoint(path).setup(None, target, "fit")
    key = "q_network.branches.0.encoder.embed.weight"
    fresh = target.state_dict()[key].clone()
    cb = InitFromCheckpoint(path, strict=False)
    cb.setup(None, target, "fit")
    torch.testing.assert_close(target.state_dict()[key], fresh)  # kept fresh
    assert key not in cb.copied and "q_network.branches.0.encoder.embed.bias" in cb.copied  # same shape: copied
    assert "q_network.branches.0.encoder.blocks.0.qkv.weight" in cb.copied  # the rest came over


def test_unknown_modules_and_files_are_named(tmp_path):
    source, target = module(0), module(1)
    path = save(source, tmp_path / "s.ckpt")
    with pytest.raises(ValueError, match="no submodule 'q_network.nope'"):
        InitFromCheckpoint(path, modules=["q_network.nope"]).setup(None, target, "fit")
    with pytest.raises(FileNotFoundError):
        InitFromCheckpoint(str(tmp_path / "missing.ckpt")).setup(None, target, "fit")
