"""InitFromCheckpoint: chosen submodules copied from another run, frozen or not, shapes checked."""

import shutil
import subprocess
import sys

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


def test_with_strict_false_and_freeze_only_the_copied_tensors_are_frozen(tmp_path):
    source, target = module(0, lanes=4), module(1)  # embed.weight differs in shape: kept fresh
    cb = InitFromCheckpoint(save(source, tmp_path / "s.ckpt"), strict=False, freeze=True)
    cb.setup(None, target, "fit")
    fresh = "q_network.branches.0.encoder.embed.weight"
    assert fresh not in cb.copied and "q_network.branches.0.encoder.embed.bias" in cb.copied
    for name, p in target.named_parameters():
        if name.startswith("q_network.branches."):
            assert p.requires_grad == (name not in cb.copied), name  # fresh: trains; copied: frozen
    assert fresh not in cb.frozen and "q_network.branches.0.encoder.embed.bias" in cb.frozen
    params = dict(target.named_parameters())
    optimizer = target.configure_optimizers()
    assert any(p is params[fresh] for g in optimizer.param_groups for p in g["params"])  # and it is optimized
    before = {k: v.detach().clone() for k, v in params.items()}
    b = {"obs": obs_batch(3, seed=1), "next_obs": obs_batch(3, seed=2), "action": torch.zeros(3, 4, dtype=torch.long),
         "reward": torch.ones(3), "terminated": torch.zeros(3, dtype=torch.bool)}
    target.td_loss(b).backward()
    optimizer.step()
    assert not torch.equal(params[fresh], before[fresh])  # the fresh tensor moved
    torch.testing.assert_close(params["q_network.branches.0.encoder.embed.bias"],
                               before["q_network.branches.0.encoder.embed.bias"])  # a copied one did not
    cb.on_train_start(None, target)
    encoder = target.q_network.branches[0].encoder
    assert encoder.training and encoder.embed.training  # it has a tensor that trains: not put in eval mode
    assert not encoder.blocks[0].training  # every tensor of it frozen: eval mode (dropout off)
    graph = target.q_network.branches[1].encoder  # its first layer reads the features: of other width too
    assert "q_network.branches.1.encoder.convs.0.lin.weight" not in cb.copied
    assert graph.training and graph.convs[0].training and not graph.convs[1].training


def test_a_missing_source_is_one_line_naming_the_file(tmp_path):
    missing = tmp_path / "moved" / "s.ckpt"
    with pytest.raises(FileNotFoundError, match=f"InitFromCheckpoint: no checkpoint at {missing}$"):
        InitFromCheckpoint(str(missing)).setup(None, module(1), "fit")
    with pytest.raises(ValueError):  # also a ValueError: gitsr fit reports it in one line
        InitFromCheckpoint(str(missing)).setup(None, module(1), "fit")


RECIPE = "quick"
SMALL = ["--data.warmup_steps=64", "--data.buffer_size=4000", "--data.epsilon_decay_steps=200",
         "--trainer.enable_progress_bar=false", "--trainer.logger=false"]


def fit(cwd, *args, episodes=1):
    cwd.mkdir(parents=True, exist_ok=True)
    return subprocess.run([sys.executable, "-m", "gitsr.cli", "fit", "--config", RECIPE,
                           f"--trainer.max_epochs={episodes}", f"--trainer.default_root_dir={cwd}", *SMALL, *args],
                          capture_output=True, text=True, timeout=600, cwd=cwd)


def transfer_args(source, checkpoints):
    return ["--trainer.callbacks+=gitsr.rl.InitFromCheckpoint", f"--trainer.callbacks.checkpoint={source}",
            "--trainer.callbacks.freeze=true",
            "--trainer.callbacks+=gitsr.rl.checkpoint.EpisodeCheckpoint", f"--trainer.callbacks.dirpath={checkpoints}"]


def test_gitsr_fit_names_a_missing_source_in_one_line(tmp_path):
    missing = tmp_path / "nope.ckpt"
    proc = fit(tmp_path / "run", *transfer_args(missing, tmp_path / "run" / "checkpoints"))
    assert proc.returncode == 2, proc.stderr[-3000:]
    # Lightning's own lines ("Seed set to 0", ...) come first; the error is one line, no traceback
    assert proc.stderr.strip().splitlines()[-1] == f"gitsr fit: error: InitFromCheckpoint: no checkpoint at {missing}"
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]


def test_a_resumed_transfer_run_does_not_need_its_source(tmp_path):
    source = tmp_path / "source"
    proc = fit(source, "--trainer.callbacks+=gitsr.rl.checkpoint.EpisodeCheckpoint",
               f"--trainer.callbacks.dirpath={source / 'checkpoints'}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = tmp_path / "transfer"
    proc = fit(run, *transfer_args(source / "checkpoints" / "last.ckpt", run / "checkpoints"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    first = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    (state,) = [v for k, v in first["callbacks"].items() if k.startswith("InitFromCheckpoint")]
    assert "q_network.branches.0.encoder.embed.weight" in state["frozen"]  # what was frozen is in the checkpoint
    shutil.rmtree(source)  # the source is gone: the resumed run must not need it
    proc = fit(run, *transfer_args(source / "checkpoints" / "last.ckpt", run / "checkpoints"),
               f"--ckpt_path={run / 'checkpoints' / 'last.ckpt'}", episodes=2)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "resuming from" in proc.stderr and "nothing is copied" in proc.stderr and "(not there)" in proc.stderr
    resumed = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert resumed["ReplayDataModule"]["episodes"] == 2 and resumed["global_step"] > first["global_step"]
    weights, before = resumed["state_dict"], first["state_dict"]
    for key in state["frozen"]:  # still frozen after resuming
        torch.testing.assert_close(weights[key], before[key])
    head = [k for k in weights if k.startswith("q_network.head") and k.endswith("weight")]
    assert head and any(not torch.equal(weights[k], before[k]) for k in head)  # the rest trained on
