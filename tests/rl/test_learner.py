"""The learner seam: recipes name the learner by class path, checkpoints are rebuilt by the class they recorded."""

import pytest
import torch

from gitsr.rl import MADQN, Learner
from gitsr.rl.checkpoint import NotACheckpointError, load_module
from gitsr.rl.learner import learner_class
from tests.rl.test_madqn import module


class Renamed(MADQN):
    """A learner of its own (here: MADQN under another name), as a user's would be."""


def test_madqn_is_a_learner():
    assert isinstance(module(), Learner)
    assert learner_class("gitsr.rl.MADQN") is MADQN
    assert module().encoder_names() == ["q_network.branches.0.encoder"]


@pytest.mark.parametrize("path, message", [
    ("torch.nn.Linear", "not a LightningModule class"),
    ("lightning.LightningModule", r"it lacks \['obs_keys', 'act', 'act_batch', 'materialize', 'encoder_names'\]"),
    ("gitsr.rl.NoSuchLearner", "no learner 'gitsr.rl.NoSuchLearner'"),
    ("nosuchpackage.Learner", "no learner 'nosuchpackage.Learner'"),
])
def test_a_class_that_is_no_learner_is_refused(path, message):
    with pytest.raises(ValueError, match=message):
        learner_class(path)


def _checkpoint(tmp_path, learner, class_path):
    """A checkpoint file recording ``class_path`` as its learner."""
    path = tmp_path / "learner.ckpt"
    hparams = {"_class_path": class_path, "gamma": 0.5}
    torch.save({"state_dict": learner.state_dict(), "hyper_parameters": hparams, "pytorch-lightning_version": "2.6.6"},
               path)
    return path


def test_a_recipe_names_the_learner_and_its_checkpoint_is_rebuilt_by_it(tmp_path):
    """gitsr fit with another learner class (only class_path swapped: the base file's init_args stay), then the
    checkpoint rebuilt as that class and evaluated by gitsr evaluate."""
    import json
    import os
    from pathlib import Path

    from tests.test_fit_errors import TINY, gitsr

    root = str(Path(__file__).resolve().parents[2])  # the repo: tests.rl.test_learner is importable
    env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
    done = gitsr("fit", *TINY, "--model.class_path=tests.rl.test_learner.Renamed", "--trainer.logger=false",
                 f"--trainer.default_root_dir={tmp_path}", cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    (ckpt,) = tmp_path.rglob("last.ckpt")
    learner, data = load_module(ckpt)
    assert type(learner).__name__ == "Renamed" and type(learner).__module__ == "tests.rl.test_learner"
    assert isinstance(learner, MADQN) and data["env_id"] == "gitsr/HighwayOffRamp-v0"
    out = gitsr("evaluate", "--checkpoint", str(ckpt), "--episodes", "1", "--seed", "5", cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout)["episodes"] == 1


def test_a_checkpoint_naming_no_learner_is_refused(tmp_path):
    path = _checkpoint(tmp_path, module(), "torch.nn.Linear")
    with pytest.raises(NotACheckpointError, match=r"learner.ckpt: 'torch.nn.Linear' is not a learner"):
        load_module(path)


def test_config_error_keeps_a_plain_message_and_unwraps_jsonargparse():
    from gitsr.rl.learner import config_error

    plain = ValueError('Parser key "data.num_envs":\n  Expected a <class \'int\'>. Got value: two')
    assert config_error(plain) == str(plain)  # the key stays named
    try:
        try:
            raise ValueError("gamma must be in [0, 1], got 2.0")
        except ValueError as inner:
            raise ValueError("Does not validate against any of the Union subtypes\nSubtypes: ...") from inner
    except ValueError as wrapped:
        assert config_error(wrapped) == "gamma must be in [0, 1], got 2.0"
