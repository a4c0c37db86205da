"""The run's progress bar, on a real short fit (in this process: one env, closed after)."""

import io

import lightning as L
import pytest

from gitsr.cli import lightning_cli
from gitsr.rl.progress import RunProgressBar

QUICK = ["--config", "recipes/quick.yaml", "--trainer.logger=false", "--data.warmup_steps=300",
         "--data.buffer_size=2000", "--data.epsilon_decay_steps=100"]


def fit_with(bar, tmp_path, episodes=3):
    cli = lightning_cli([*QUICK, f"--trainer.default_root_dir={tmp_path}"], run=False)
    trainer = L.Trainer(max_epochs=episodes, logger=False, enable_checkpointing=False, enable_model_summary=False,
                        callbacks=[bar], default_root_dir=tmp_path)
    trainer.fit(cli.model, datamodule=cli.datamodule)


@pytest.fixture(autouse=True)
def repo_root(monkeypatch):
    from pathlib import Path

    monkeypatch.chdir(Path(__file__).parents[2])


def test_one_bar_over_the_run_with_the_latest_figures(tmp_path):
    stream = io.StringIO()
    fit_with(RunProgressBar(stream=stream, force=True), tmp_path)
    lines = stream.getvalue().replace("\r", "\n").splitlines()
    assert any(line.startswith("warm-up: 100%") and "300/300" in line for line in lines)
    final = [line for line in lines if line.startswith("train: 100%")]
    assert final and "3/3" in final[-1]
    for field in ("steps/s=", "return=", "success=", "coll=", "episode/s"):
        assert field in final[-1], field


def test_gitsr_fit_uses_it_instead_of_lightnings_bar_per_episode(tmp_path):
    cli = lightning_cli([*QUICK, f"--trainer.default_root_dir={tmp_path}"], run=False)
    assert isinstance(cli.trainer.progress_bar_callback, RunProgressBar)
    off = lightning_cli([*QUICK, "--trainer.enable_progress_bar=false"], run=False)
    assert off.trainer.progress_bar_callback is None


def test_quiet_when_not_on_a_terminal(tmp_path):
    stream = io.StringIO()  # isatty() is False
    bar = RunProgressBar(stream=stream)
    fit_with(bar, tmp_path, episodes=1)
    assert stream.getvalue() == "" and not bar.active
