"""Checkpoints: atomic writes that survive a kill, and reads that run no code from the file."""

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import torch

from gitsr.rl import checkpoint as ckpt_module
from gitsr.rl.checkpoint import AtomicCheckpointIO, NotACheckpointError, load_checkpoint
from gitsr.testing import PickleTrap


def payload(n=1000):
    return {"state_dict": {"w": torch.arange(n, dtype=torch.float32)}, "hyper_parameters": {"q_network": {}}}


def test_save_replaces_the_file_and_leaves_nothing_beside(tmp_path):
    io = AtomicCheckpointIO()
    target = tmp_path / "checkpoints" / "last.ckpt"
    io.save_checkpoint(payload(10), target)
    io.save_checkpoint(payload(20), target)
    assert load_checkpoint(target)["state_dict"]["w"].numel() == 20
    assert [p.name for p in target.parent.iterdir()] == ["last.ckpt"]


def test_a_write_that_fails_halfway_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    io = AtomicCheckpointIO()
    target = tmp_path / "last.ckpt"
    io.save_checkpoint(payload(10), target)

    def half_then_fail(obj, f):
        f.write(b"PK\x03\x04 half a checkpoint")
        raise KeyboardInterrupt  # as an interrupt in the middle of torch.save

    monkeypatch.setattr(ckpt_module.torch, "save", half_then_fail)
    with pytest.raises(KeyboardInterrupt):
        io.save_checkpoint(payload(20), target)
    monkeypatch.undo()
    assert load_checkpoint(target)["state_dict"]["w"].numel() == 10
    assert [p.name for p in tmp_path.iterdir()] == ["last.ckpt"]


WRITER = """
import sys, torch
from gitsr.rl.checkpoint import AtomicCheckpointIO
io, target = AtomicCheckpointIO(), sys.argv[1]
print("ready", flush=True)
k = 0
while True:  # ~16 MB checkpoints, one after another, until killed
    k += 1
    io.save_checkpoint({"state_dict": {"w": torch.full((4_000_000,), float(k))},
                        "hyper_parameters": {"q_network": {}}}, target)
"""


def test_sigkill_during_writes_never_leaves_a_broken_checkpoint(tmp_path):
    """Kill a process that keeps rewriting last.ckpt at several moments: the file always loads.

    TMPDIR is put on another filesystem where there is one (/dev/shm), the case in which a
    staged-then-moved checkpoint is copied, and truncated by a kill.
    """
    shm = Path("/dev/shm")
    tmpdir = Path(tempfile.mkdtemp(dir=shm if shm.is_dir() and os.access(shm, os.W_OK) else tmp_path))
    target = tmp_path / "checkpoints" / "last.ckpt"
    target.parent.mkdir()
    AtomicCheckpointIO().save_checkpoint(payload(10), target)
    env = {**os.environ, "TMPDIR": str(tmpdir), "OMP_NUM_THREADS": "1"}
    try:
        for delay in (0.05, 0.2, 0.35, 0.5, 0.8):
            proc = subprocess.Popen([sys.executable, "-c", WRITER, str(target)], stdout=subprocess.PIPE, env=env)
            assert proc.stdout.readline().strip() == b"ready"
            time.sleep(delay)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=60)
            data = load_checkpoint(target)  # a whole checkpoint, old or new
            assert data["state_dict"]["w"].numel() in (10, 4_000_000)
            assert list(tmpdir.iterdir()) == []  # nothing staged outside the checkpoint's folder
        AtomicCheckpointIO().save_checkpoint(payload(10), target)  # and the next save clears a killed one's file
        assert [p.name for p in target.parent.iterdir()] == ["last.ckpt"]
    finally:
        for p in tmpdir.iterdir():
            p.unlink()
        tmpdir.rmdir()


@pytest.mark.parametrize("kind", ["text", "empty", "list", "zip-without-model", "exploit"])
def test_what_is_not_a_checkpoint_is_named_in_one_line(tmp_path, kind):
    path, marker = tmp_path / "x.ckpt", tmp_path / "pwned"
    if kind == "text":
        path.write_text("hello, I am not a checkpoint\n")
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "list":
        torch.save([1], path)
    elif kind == "zip-without-model":
        torch.save({"state_dict": {}}, path)
    else:
        torch.save({"state_dict": {}, "hyper_parameters": {"q_network": PickleTrap(marker)}}, path)
    with pytest.raises(NotACheckpointError, match=f"{path} is not a gitsr checkpoint") as err:
        load_checkpoint(path)
    assert "\n" not in str(err.value)
    assert not marker.exists()  # the crafted pickle ran nothing
    assert {"text": "it is not a file torch.save wrote", "empty": "it is empty",
            "list": "it holds no learner", "zip-without-model": "it holds no learner",
            "exploit": "it holds objects other than tensors and plain values"}[kind] in str(err.value)


def test_a_missing_checkpoint_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "nope.ckpt")


def test_the_exploit_would_run_under_a_plain_unpickle(tmp_path):
    """The crafted file of the test above is a real threat: weights_only=False runs it."""
    path, marker = tmp_path / "x.ckpt", tmp_path / "pwned"
    torch.save({"hyper_parameters": {"q_network": PickleTrap(marker)}}, path)
    torch.load(path, weights_only=False)
    assert marker.exists()


def test_episode_checkpoint_cadence_includes_the_last_episode(tmp_path):
    from types import SimpleNamespace

    from gitsr.rl.checkpoint import EpisodeCheckpoint

    saved = []
    cb = EpisodeCheckpoint(dirpath=str(tmp_path), every_n_episodes=3)
    trainer = SimpleNamespace(max_epochs=7, should_stop=False,
                              save_checkpoint=lambda path, weights_only: saved.append((trainer.current_epoch, path)))
    for epoch in range(7):
        trainer.current_epoch = epoch
        cb.on_train_epoch_end(trainer, None)
    assert [e + 1 for e, _ in saved] == [3, 6, 7] and {p for _, p in saved} == {str(tmp_path / "last.ckpt")}
    with pytest.raises(ValueError, match="every_n_episodes"):
        EpisodeCheckpoint(every_n_episodes=0)


def _resumable(path, state_dict, env_id="gitsr/HighwayOffRamp-v0"):
    torch.save({"state_dict": state_dict, "hyper_parameters": {"q_network": {}},
                "datamodule_hyper_parameters": {"env_id": env_id, "env_kwargs": {"n_lanes": 3}}}, path)
    return path


def test_check_resume_names_what_this_run_cannot_resume(tmp_path):
    from gitsr.rl.checkpoint import check_resume

    run = torch.nn.Sequential(torch.nn.Linear(4, 2))  # this run's network: 0.weight (2, 4)
    fits = _resumable(tmp_path / "fits.ckpt", run.state_dict())
    check_resume(fits, run, "gitsr/HighwayOffRamp-v0")
    cases = [
        (tmp_path / "missing.ckpt", "gitsr/HighwayOffRamp-v0", "ckpt_path: no checkpoint at"),
        (tmp_path / "fits.ckpt", "gitsr/HighwayMerge-v0", "was trained on gitsr/HighwayOffRamp-v0, and this run's env "
                                                          "is gitsr/HighwayMerge-v0: a run resumes on its own task"),
        (_resumable(tmp_path / "wide.ckpt", torch.nn.Sequential(torch.nn.Linear(6, 2)).state_dict()),
         "gitsr/HighwayOffRamp-v0", "network has other widths than this run's: 0.weight is (2, 6) in the checkpoint "
                                    "and (2, 4) here; resume with the env arguments it was trained with: "
                                    "data.env_kwargs={'n_lanes': 3}"),
        (_resumable(tmp_path / "other.ckpt", {"w": torch.zeros(1)}), "gitsr/HighwayOffRamp-v0",
         "holds another network than this run's (2 of this run's parameters are not in it, e.g. 0.weight; 1 of its"),
    ]
    for path, env_id, message in cases:
        with pytest.raises(ValueError) as err:
            check_resume(path, run, env_id)
        assert message in str(err.value) and "\n" not in str(err.value)
