"""An experiment's storage (pyarrow.fs): a local folder, a file:// URI, and the driver's folder served through Ray."""

import json
from pathlib import Path

import pytest

from gitsr.experiments.grid import _up_to_epoch
from gitsr.experiments.storage import TOKEN_FILE, Storage, StorageSpec


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def make_outputs(folder: Path) -> Path:
    (folder / "checkpoints").mkdir(parents=True)
    (folder / "checkpoints" / "last.ckpt").write_bytes(b"\0" * 300_000)
    (folder / "csv" / "version_0").mkdir(parents=True)
    (folder / "csv" / "version_0" / "metrics.csv").write_text("epoch,step\n0,1\n")
    (folder / "wandb" / "offline-run-1").mkdir(parents=True)
    (folder / "wandb" / "offline-run-1" / "run.wandb").write_text("w")
    (folder / "eval.json").write_text('{"a": 1}')
    return folder


def roundtrip(store: Storage, local: Path) -> None:
    """What a trial and the driver do with a storage, checked file by file."""
    outputs = make_outputs(local / "out")
    store.upload(outputs, "trials/t")
    store.write_text("trials/t/done.json", json.dumps({"ok": True}))
    assert store.read_json("trials/t/done.json") == {"ok": True}
    assert store.read_json("trials/none.json") is None and store.read_bytes("nope") is None
    assert store.listdir("trials/t") == ["checkpoints", "csv", "done.json", "eval.json", "wandb"]
    assert store.listdir("missing") == []
    back = local / "back"
    store.download("trials/t", back)
    assert tree(back) == {**tree(outputs), "done.json": b'{"ok": true}'}
    fetched = local / "fetched"
    assert store.fetch(fetched) == 3  # a report's files: not the checkpoint, not the W&B run
    assert sorted(tree(fetched)) == ["trials/t/csv/version_0/metrics.csv", "trials/t/done.json", "trials/t/eval.json"]
    store.delete("trials/t/checkpoints")
    store.delete("trials/t/eval.json")
    store.delete("trials/t/never")  # nothing there: nothing to do
    assert store.listdir("trials/t") == ["csv", "done.json", "wandb"]


def test_a_local_folder_and_a_file_uri(tmp_path):
    roundtrip(Storage.open(str(tmp_path / "a")), tmp_path / "la")
    roundtrip(Storage.open(f"file://{tmp_path / 'b'}"), tmp_path / "lb")
    assert not list((tmp_path / "a").rglob("*.part"))  # every write was moved into place


def test_a_storage_pyarrow_cannot_open_is_one_line():
    with pytest.raises(ValueError, match="storage 'nope://bucket/x': pyarrow.fs cannot open it"):
        Storage.open("nope://bucket/x")


def test_a_node_sees_the_folder_only_with_this_runs_token(tmp_path):
    spec = StorageSpec.for_driver(str(tmp_path / "exp"))
    assert spec.sees_folder() and spec.open().via == "direct"
    other = StorageSpec(spec.location, token="another run's")  # a node with a folder of the same path, not this one
    assert not other.sees_folder()
    with pytest.raises(RuntimeError, match="cannot see the experiment folder .* and no server of it was started"):
        other.open()
    assert (tmp_path / "exp" / TOKEN_FILE).read_text() == spec.token


def test_a_resumed_trial_keeps_the_rows_its_checkpoint_holds():
    rows = [{"epoch": "0", "step": "1"}, {"epoch": "1", "step": "2"}, {"epoch": "2", "step": "3"}, {"step": "4"}]
    assert _up_to_epoch(rows, 1) == [rows[0], rows[1], rows[3]]  # a row without an epoch is kept (epoch 0)


@pytest.mark.xdist_group("ray")
def test_the_driver_folder_served_through_ray_and_what_no_node_can_run(tmp_path):
    """A node that does not see the folder writes it through the DriverFolder actor: the same files land; and a
    trial asking for more CPUs or GPUs than any node has is refused at once, not queued forever."""
    ray = pytest.importorskip("ray")
    from gitsr.experiments.grid import check_resources, storage_spec

    # a Ray of this test's own (address="local"), not one another process of this machine started
    ray.init(address="local", num_cpus=1, num_gpus=0, include_dashboard=False, log_to_driver=False)
    try:
        spec = storage_spec(str(tmp_path / "exp"))
        spec.token = "not this node's"  # as on a node with its own disk
        store = spec.open()
        assert store.via == "through the driver's node"
        roundtrip(store, tmp_path / "local")
        assert (tmp_path / "exp" / "trials" / "t" / "done.json").is_file()  # in the driver's folder itself

        @ray.remote(num_cpus=0)
        def from_a_task(spec):  # the handle travels with a task, as a trial's does
            spec.open().write_text("from_task.txt", "hello")

        ray.get(from_a_task.remote(spec))
        assert (tmp_path / "exp" / "from_task.txt").read_text() == "hello"
        with pytest.raises(ValueError, match="not a filesystem operation"):
            ray.get(spec.server.call.remote("open_output_stream", "x"))
        check_resources(1, 0)
        with pytest.raises(RuntimeError, match=r"no node of the Ray cluster has 1 CPUs and 0.5 GPUs for a trial \(this "
                                               r"machine has no GPU Ray can see\)"):
            check_resources(1, 0.5)
        with pytest.raises(RuntimeError, match="no node of the Ray cluster has 3 CPUs for a trial: the nodes have 1 CPUs"):
            check_resources(3, 0)
    finally:
        ray.shutdown()


def test_scratch_folders_of_dead_processes_are_removed(tmp_path, monkeypatch):
    import os
    import subprocess
    import tempfile

    from gitsr.experiments.grid import SCRATCH_PREFIX, scratch_folder

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dead = subprocess.Popen(["true"])
    dead.wait()
    (tmp_path / f"{SCRATCH_PREFIX}{dead.pid}-t-abc").mkdir()  # a killed attempt's
    (tmp_path / f"{SCRATCH_PREFIX}1-t-abc").mkdir()  # a live process's (init)
    with scratch_folder("trial") as folder:
        assert folder.is_dir() and folder.name.startswith(f"{SCRATCH_PREFIX}{os.getpid()}-trial-")
        left = sorted(p.name for p in tmp_path.glob(f"{SCRATCH_PREFIX}*"))
        assert left == sorted([f"{SCRATCH_PREFIX}1-t-abc", folder.name])
    assert not folder.exists()


def test_a_retry_resumes_from_the_storage_and_keeps_one_metrics_file(tmp_path, monkeypatch):
    """What a retry on another node does, with gitsr fit and the evaluation stood in for: the earlier attempt's
    checkpoint, metrics (up to its episode) and log are taken over, stale files of a cut-short publish go, and a
    retry of the finished trial returns its result."""
    import csv

    import torch

    from gitsr.experiments import ExperimentConfig, Trial, grid

    cfg = ExperimentConfig(name="e", recipes=["madqn"], seeds=[0], root=str(tmp_path / "runs"), references=[])
    trial = Trial("madqn", 0)
    fingerprint = grid.trial_fingerprint(cfg, trial)
    spec = StorageSpec.for_driver(cfg.location)
    store, rel = spec.open(), "trials/madqn-seed0"
    checkpoint = tmp_path / "c.ckpt"  # the end of episode index 1: two episodes trained
    torch.save({"epoch": 1, "state_dict": {}, "hyper_parameters": {"_class_path": "gitsr.rl.MADQN"}}, checkpoint)
    store.upload(checkpoint, f"{rel}/resume/last.ckpt")
    store.write_text(f"{rel}/resume/metrics.csv", "epoch,step,loss\n0,1,0.5\n1,2,0.4\n2,3,0.3\n")  # 2: after it
    store.write_text(f"{rel}/resume/fit.log", "attempt 1 died\n")
    store.write_text(f"{rel}/resume/meta.json", json.dumps({"config": fingerprint}))
    store.write_text(f"{rel}/stale.txt", "a file of a publish cut short")
    runs = []

    def fake_fit(self, args, env):
        runs.append(args)
        self.metrics.parent.mkdir(parents=True)
        self.metrics.write_text("epoch,step,loss\n2,3,0.25\n3,4,0.2\n")  # the resumed episodes
        if not self.last.is_file():  # a run from the start writes its own
            self.last.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"epoch": 3, "state_dict": {}, "hyper_parameters": {"_class_path": "gitsr.rl.MADQN"}}, self.last)
        return 0

    monkeypatch.setattr(grid._Attempt, "run", fake_fit)
    monkeypatch.setattr(grid, "_evaluate", lambda cfg, who, out, what, env=None: out.write_text("{}"))
    recipe = cfg.recipe_path("madqn").read_text()
    done = grid.run_trial(cfg, trial, spec, recipe, fingerprint)
    folder = tmp_path / "runs" / "e" / "trials" / "madqn-seed0"
    assert done["resumed_from_episode"] == 2 and any(a.startswith("--ckpt_path=") for a in runs[0])
    with open(folder / "csv" / "version_0" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["epoch"], r["loss"]) for r in rows] == [("0", "0.5"), ("1", "0.4"), ("2", "0.25"), ("3", "0.2")]
    assert (folder / "fit.log").read_text().startswith(
        "attempt 1 died\n[gitsr experiment] resuming from the checkpoint of episode 2\n")
    assert not (folder / "resume").exists() and not (folder / "stale.txt").exists()
    assert json.loads((folder / "done.json").read_text()) == done
    assert grid.run_trial(cfg, trial, spec, recipe, fingerprint) == done and len(runs) == 1  # not trained again
    # a resume folder of another configuration: removed, and the trial trains from the start
    (folder / "done.json").unlink()
    store.upload(checkpoint, f"{rel}/resume/last.ckpt")
    store.write_text(f"{rel}/resume/meta.json", json.dumps({"config": {**fingerprint, "seed": 1}}))
    assert grid.run_trial(cfg, trial, spec, recipe, fingerprint)["resumed_from_episode"] is None
    assert not any(a.startswith("--ckpt_path=") for a in runs[1])


@pytest.mark.parametrize("best_epoch, kept", [(1, True), (2, False)])
def test_a_retry_keeps_the_validations_its_checkpoint_holds_and_scores_best_ckpt(best_epoch, kept, tmp_path,
                                                                                  monkeypatch):
    """An experiment's validation across a retry: the records up to the resume checkpoint's episode, and
    best.ckpt only where it is of that episode or before (a later one is of episodes trained again)."""
    import torch

    from gitsr.experiments import ExperimentConfig, Trial, grid

    cfg = ExperimentConfig(name="e", recipes=["madqn"], seeds=[0], root=str(tmp_path / "runs"), references=[],
                           validation={"every_n_episodes": 1, "episodes": 1}, eval_checkpoint="best")
    trial = Trial("madqn", 0)
    fingerprint = grid.trial_fingerprint(cfg, trial)
    assert fingerprint["eval_checkpoint"] == "best" and fingerprint["validation"]["every_n_episodes"] == 1
    spec = StorageSpec.for_driver(cfg.location)
    store, rel = spec.open(), "trials/madqn-seed0"

    def checkpoint(epoch: int) -> bytes:
        path = tmp_path / f"c{epoch}.ckpt"
        torch.save({"epoch": epoch, "state_dict": {}, "hyper_parameters": {"_class_path": "gitsr.rl.MADQN"}}, path)
        return path.read_bytes()

    store.write_bytes(f"{rel}/resume/last.ckpt", checkpoint(1))  # two episodes trained
    store.write_bytes(f"{rel}/resume/best.ckpt", checkpoint(best_epoch))
    store.write_text(f"{rel}/resume/validation.jsonl", "".join(json.dumps({"episode": e, "val/success_rate": 0.1 * e})
                                                                + "\n" for e in (1, 2, 3)) + '{"episode": 2, "val/su')
    store.write_text(f"{rel}/resume/meta.json", json.dumps({"config": fingerprint}))
    seen, scored = {}, []

    def fake_fit(self, args, env):
        seen["validations"] = self.validations.read_text()
        seen["best"] = self.best.is_file()
        with open(self.validations, "a") as f:  # as gitsr.rl.Validation appends
            f.write(json.dumps({"episode": 3, "val/success_rate": 0.9}) + "\n")
        self.best.write_bytes(checkpoint(2))
        return 0

    monkeypatch.setattr(grid._Attempt, "run", fake_fit)
    monkeypatch.setattr(grid, "_evaluate", lambda cfg, who, out, what, env=None: (scored.append(who),
                                                                                  out.write_text("{}")))
    grid.run_trial(cfg, trial, spec, cfg.recipe_path("madqn").read_text(), fingerprint)
    assert [json.loads(line)["episode"] for line in seen["validations"].splitlines()] == [1, 2]  # not episode 3
    assert seen["best"] is kept
    assert scored[0][0] == "--checkpoint" and scored[0][1].endswith("checkpoints/best.ckpt")
    folder = tmp_path / "runs" / "e" / "trials" / "madqn-seed0"
    assert [json.loads(line)["episode"] for line in (folder / "validation.jsonl").read_text().splitlines()] == [1, 2, 3]
    assert (folder / "checkpoints" / "best.ckpt").is_file()
