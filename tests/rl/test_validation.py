"""Evaluation during training: val/* every K episodes on the validation seeds, best.ckpt by the chosen metric."""

import json

import pytest

from gitsr.rl import Validation
from gitsr.rl.checkpoint import load_module
from tests.test_training import column, fit, gitsr, metrics


def test_a_fit_validates_every_k_episodes_and_keeps_the_best(tmp_path):
    run = fit(tmp_path, "--trainer.callbacks+=gitsr.rl.Validation", "--trainer.callbacks.every_n_episodes=2",
              "--trainer.callbacks.episodes=2", "--trainer.callbacks.monitor=return",
              f"--trainer.callbacks.log_file={tmp_path / 'val.jsonl'}", episodes=3)
    rows = metrics(run)
    values = column(rows, "val/return")
    assert len(values) == 2  # after episode 2 and after the last (3)
    lines = [json.loads(line) for line in (tmp_path / "val.jsonl").read_text().splitlines()]
    assert [line["episode"] for line in lines] == [2, 3]
    assert [line["val/return"] for line in lines] == pytest.approx(values)
    for name in ("val/success_rate", "val/collisions", "val/mean_speed"):
        assert len(column(rows, name)) == 2
    best = run / "checkpoints" / "best.ckpt"
    assert best.is_file() and (run / "checkpoints" / "last.ckpt").is_file()
    learner, _ = load_module(best)
    # the validation figures are the greedy policy's on seeds 5000, 5001: evaluate gives the same
    out = gitsr("evaluate", "--checkpoint", str(best), "--episodes", "2", "--seed", "5000", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout)["metrics"]["return"]["mean"] == pytest.approx(max(values))


@pytest.mark.parametrize("kwargs, message", [
    ({"every_n_episodes": 0}, "every_n_episodes >= 1"),
    ({"seed": 2**30 - 1, "episodes": 2}, r"must lie in \[0, 2\*\*30\)"),
    ({"monitor": "speed"}, "monitor must be one of"),
    ({"mode": "best"}, "mode must be 'max' or 'min'"),
    ({"save_each": "yes"}, "save_each must be true or false"),
    ({"save_best": 1}, "save_best must be true or false"),
])
def test_bad_arguments_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Validation(**kwargs)


def test_a_validation_on_a_test_range_warns():
    with pytest.warns(UserWarning, match=r"overlap the test range\(s\) \['0-49'\]"):
        Validation(seed=40, episodes=20)


def test_save_each_keeps_every_validations_checkpoint(tmp_path):
    run = fit(tmp_path, "--trainer.callbacks+=gitsr.rl.Validation", "--trainer.callbacks.every_n_episodes=2",
              "--trainer.callbacks.episodes=2", "--trainer.callbacks.monitor=return",
              "--trainer.callbacks.save_each=true", f"--trainer.callbacks.log_file={tmp_path / 'val.jsonl'}",
              episodes=3)
    folder = run / "checkpoints"
    assert sorted(p.name for p in folder.glob("episode-*.ckpt")) == ["episode-00002.ckpt", "episode-00003.ckpt"]
    lines = [json.loads(line) for line in (tmp_path / "val.jsonl").read_text().splitlines()]
    assert [line["episode"] for line in lines] == [2, 3]
    for line in lines:  # each checkpoint is the policy its validation scored: evaluate gives the same return
        path = folder / f"episode-{line['episode']:05d}.ckpt"
        out = gitsr("evaluate", "--checkpoint", str(path), "--episodes", "2", "--seed", "5000", cwd=tmp_path)
        assert out.returncode == 0, out.stderr[-2000:]
        assert json.loads(out.stdout)["metrics"]["return"]["mean"] == pytest.approx(line["val/return"])
    # the last one is the end of training: the same weights as last.ckpt
    import torch

    end, _ = load_module(folder / "episode-00003.ckpt")
    last, _ = load_module(folder / "last.ckpt")
    assert list(end.state_dict()) == list(last.state_dict()) and len(end.state_dict()) > 0
    for name, a in end.state_dict().items():
        assert torch.equal(a, last.state_dict()[name]), name


def test_without_save_each_no_episode_checkpoint_is_kept(tmp_path):
    run = fit(tmp_path, "--trainer.callbacks+=gitsr.rl.Validation", "--trainer.callbacks.every_n_episodes=2",
              "--trainer.callbacks.episodes=1", episodes=2)
    assert (run / "checkpoints" / "best.ckpt").is_file()
    assert not list((run / "checkpoints").glob("episode-*.ckpt"))
