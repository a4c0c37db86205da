"""The run's progress bar, on a real short fit (in this process: one env, closed after)."""

import io
import re
from types import SimpleNamespace

import lightning as L
import pytest

from gitsr.cli import lightning_cli
from gitsr.rl import progress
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
    for field in ("steps/s=", "return=", "success=", "coll="):
        assert field in final[-1], field
    # the rate in episodes: tqdm writes "1.3s/episode" below one a second, "4.7 episode/s" above
    assert re.search(r"\d(s/episode| ?episode/s)", final[-1]), final[-1]


def test_gitsr_fit_uses_it_instead_of_lightnings_bar_per_episode(tmp_path):
    cli = lightning_cli([*QUICK, f"--trainer.default_root_dir={tmp_path}"], run=False)
    assert isinstance(cli.trainer.progress_bar_callback, RunProgressBar)
    off = lightning_cli([*QUICK, "--trainer.enable_progress_bar=false"], run=False)
    assert off.trainer.progress_bar_callback is None


def test_plain_lines_when_not_on_a_terminal(tmp_path):
    stream = io.StringIO()  # isatty() is False: a log file, CI
    bar = RunProgressBar(stream=stream, every_episodes=1, every_seconds=1e9)  # no timed line: runs at any speed
    fit_with(bar, tmp_path, episodes=2)
    assert not bar.active and bar.logs_lines
    text = stream.getvalue()
    assert "\r" not in text and "|█" not in text  # no bar drawn
    lines = text.splitlines()
    assert lines[0].startswith("warm-up: 300/300 steps | elapsed ")
    train = [line for line in lines if line.startswith("train: ")]
    assert [line.split(" | ")[0] for line in train] == ["train: episode 1/2 (50%)", "train: episode 2/2 (100%)"]
    for field in ("elapsed ", "ETA ", "steps/s ", "return ", "success ", "coll "):
        assert f"| {field}" in train[-1], field


class FakeClock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


def fake_trainer(max_epochs, current_epoch=0):
    episode = {"env_steps_per_s": 212.4, "return": 183.44, "success_rate": 0.75, "collisions": 1.0}
    dm = SimpleNamespace(last_episode=episode, warmup_progress=None)
    return SimpleNamespace(max_epochs=max_epochs, current_epoch=current_epoch, datamodule=dm, is_global_zero=True)


def run(bar, trainer, clock, episodes, seconds_each, warmup=None):
    bar.setup(trainer, None, "fit")
    if warmup is not None and trainer.datamodule.warmup_progress is not None:  # as ReplayDataModule.warm_up
        for done in range(250, warmup + 1, 250):
            clock.now += 5.0
            trainer.datamodule.warmup_progress(done, warmup)
    bar.on_train_start(trainer, None)
    for _ in range(episodes):
        bar.on_train_epoch_start(trainer, None)
        clock.now += seconds_each
        bar.on_train_epoch_end(trainer, None)
        trainer.current_epoch += 1
    bar.on_train_end(trainer, None)


def test_a_line_every_n_episodes_or_m_seconds_whichever_comes_first(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(progress, "_clock", clock)
    stream = io.StringIO()
    # 2 s episodes: every 10 episodes (20 s) comes before every 60 s
    run(RunProgressBar(stream=stream, every_episodes=10, every_seconds=60), fake_trainer(25), clock, 25, 2.0,
        warmup=1000)
    lines = stream.getvalue().splitlines()
    assert lines[:2] == ["warm-up: 1000/1000 steps | elapsed 00:20 | ETA 00:00",
                         "train: episode 10/25 (40%) | elapsed 00:20 | ETA 00:30 | steps/s 212 | return 183.4 | "
                         "success 0.75 | coll 1"]
    assert [line.split(" | ")[0] for line in lines[1:]] == [
        "train: episode 10/25 (40%)", "train: episode 20/25 (80%)", "train: episode 25/25 (100%)"]  # and the end
    assert lines[-1].split(" | ")[1:3] == ["elapsed 00:50", "ETA 00:00"]

    # 25 s episodes: every 60 s (after 3 episodes, 75 s) comes before every 10 episodes; the warm-up's 5 s
    # per 250 steps: a line after 60 s and at its end
    stream = io.StringIO()
    run(RunProgressBar(stream=stream, every_episodes=10, every_seconds=60), fake_trainer(7), clock, 7, 25.0,
        warmup=5000)
    lines = stream.getvalue().splitlines()
    assert lines[:2] == ["warm-up: 3000/5000 steps | elapsed 01:00 | ETA 00:40",
                         "warm-up: 5000/5000 steps | elapsed 01:40 | ETA 00:00"]
    assert [line.split(" | ")[:3] for line in lines[2:]] == [
        ["train: episode 3/7 (43%)", "elapsed 01:15", "ETA 01:40"],
        ["train: episode 6/7 (86%)", "elapsed 02:30", "ETA 00:25"],
        ["train: episode 7/7 (100%)", "elapsed 02:55", "ETA 00:00"]]


def test_lines_of_a_resumed_run_and_of_a_run_without_total(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(progress, "_clock", clock)
    stream = io.StringIO()
    # resumed at episode 100 of 110: its ETA from its own 10 s episodes, not from the 100 before
    run(RunProgressBar(stream=stream, every_episodes=5), fake_trainer(110, current_epoch=100), clock, 10, 10.0)
    assert [line.split(" | ")[:3] for line in stream.getvalue().splitlines()] == [
        ["train: episode 105/110 (95%)", "elapsed 00:50", "ETA 00:50"],
        ["train: episode 110/110 (100%)", "elapsed 01:40", "ETA 00:00"]]
    stream = io.StringIO()
    run(RunProgressBar(stream=stream, every_episodes=2), fake_trainer(-1), clock, 3, 1.0)  # max_epochs=-1
    assert [line.split(" | ")[:3] for line in stream.getvalue().splitlines()] == [
        ["train: episode 2", "elapsed 00:02", "ETA ?"], ["train: episode 3", "elapsed 00:03", "ETA ?"]]


def test_nothing_while_lightning_has_it_disabled_and_arguments_checked(monkeypatch):
    monkeypatch.setattr(progress, "_clock", FakeClock())
    stream = io.StringIO()
    bar = RunProgressBar(stream=stream, every_episodes=1)
    bar.disable()  # enable_progress_bar=False, or a rank other than 0
    run(bar, fake_trainer(3), progress._clock, 3, 1.0, warmup=500)
    assert stream.getvalue() == "" and not bar.logs_lines
    for bad in ({"every_episodes": 0}, {"every_episodes": 2.5}, {"every_seconds": 0}, {"every_seconds": -1.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            RunProgressBar(**bad)
