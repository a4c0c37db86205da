"""A real multi-node Ray cluster on one machine: a head with no CPUs, and worker nodes that cannot see the driver's
folder (each started inside ``unshare -m`` over a private tmpfs there, as cluster nodes have their own disks).

A grid and a search run on it end to end, their results come home and are reported, and a worker node killed
mid-trial has its trial finished on another node, resumed from the checkpoint that reached the storage.
"""

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
import pytest
import yaml

pytestmark = pytest.mark.xdist_group("ray")  # never two Ray clusters of these tests at once

RAY = str(Path(sys.executable).with_name("ray"))
PORT = 6393


def _can_unshare() -> str | None:
    """Why the cluster cannot be built here, or None."""
    if not sys.platform.startswith("linux"):
        return "unshare -m is Linux's"
    if os.geteuid() != 0:
        return "mounting a private tmpfs needs root"
    if shutil.which("unshare") is None:
        return "no unshare command"
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs none /mnt && umount /mnt"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        return f"unshare -m with a tmpfs mount failed here: {probe.stderr.strip()[:200]}"
    return None


def _wait_port(port: int, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return
        assert proc.poll() is None, "ray start --head exited"
        time.sleep(0.5)
    pytest.fail(f"the Ray head did not come up in {timeout} s")


def _cmdline(p: psutil.Process) -> list[str]:
    try:
        return p.cmdline()
    except psutil.Error:  # ended since it was listed
        return []


def _stop(proc: subprocess.Popen) -> None:
    """A node's ``ray start --block`` and every process under it (raylet, workers, their trials)."""
    if proc.poll() is not None:
        return
    try:
        tree = psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        tree = []
    for p in [psutil.Process(proc.pid), *tree]:
        try:
            p.kill()
        except psutil.NoSuchProcess:
            pass
    proc.wait(timeout=60)


class Cluster:
    """A head (no CPUs) and worker nodes of one CPU each that do not see ``home``, the driver's folder."""

    def __init__(self, home: Path, temp: str) -> None:
        self.home, self.temp, self.workers = home, temp, []
        self.address = f"127.0.0.1:{PORT}"
        # fast detection of a lost node (the kill test): about 3 s instead of Ray's 15 s
        env = {**os.environ, "RAY_health_check_period_ms": "1000", "RAY_health_check_failure_threshold": "3"}
        self.head = subprocess.Popen([RAY, "start", "--head", f"--port={PORT}", "--num-cpus=0", "--include-dashboard=false",
                                      "--disable-usage-stats", "--block", f"--temp-dir={temp}",
                                      "--object-store-memory=100000000"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, env=env)
        _wait_port(PORT, self.head)

    def add_worker(self, gpus: int = 0) -> subprocess.Popen:
        """A worker node in its own mount namespace: ``home`` is an empty tmpfs there."""
        start = (f"mount -t tmpfs none {self.home} && exec {RAY} start --address={self.address} --num-cpus=1 "
                 f"--num-gpus={gpus} --object-store-memory=100000000 --disable-usage-stats --block")
        with open(Path(self.temp) / f"worker{len(self.workers)}.log", "w") as log:
            proc = subprocess.Popen(["unshare", "-m", "sh", "-c", start], stdout=log, stderr=subprocess.STDOUT,
                                    start_new_session=True)
        self.workers.append(proc)
        return proc

    def wait_nodes(self, n: int, timeout: float = 120) -> None:
        """Until ``n`` nodes are alive (head included)."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            out = subprocess.run([RAY, "status", f"--address={self.address}"], capture_output=True, text=True)
            if out.returncode == 0 and out.stdout.count(" node_") >= n:
                return
            time.sleep(1)
        logs = "".join(p.read_text()[-1500:] for p in Path(self.temp).glob("worker*.log"))
        pytest.fail(f"{n} Ray nodes did not come up in {timeout} s: {out.stdout[-1000:]}{out.stderr[-1000:]}\n{logs}")

    def stop(self) -> None:
        for proc in [*self.workers, self.head]:
            _stop(proc)


@pytest.fixture(scope="module")
def cluster():
    why = _can_unshare()
    if why:
        pytest.skip(why)
    home = Path(tempfile.mkdtemp(prefix="gitsr-driver-", dir="/tmp"))
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # Ray's socket paths must stay under ~107 characters
    # Ray 2.61 starts a cluster with token authentication on: every node and every driver needs the same token.
    # `ray start` refuses to make one, and only a local ray.init() writes ~/.ray/auth_token, so without this the
    # cluster came up only where an earlier test had run a local Ray. The cluster's own token, for the whole module
    # (the nodes, `ray status` and the gitsr drivers below inherit it), visible inside the workers' namespaces.
    token = Path(temp) / "auth_token"
    token.write_text(secrets.token_hex(32))
    previous = os.environ.get("RAY_AUTH_TOKEN_PATH")
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    c = None
    try:
        c = Cluster(home, temp)
        for n in (2, 3):  # one at a time: two nodes joining at once on one host can race for a port
            c.add_worker(gpus=1)  # a GPU in name only (none here): what Ray assigns a trial is checked
            c.wait_nodes(n)
        yield c
    finally:
        if c is not None:
            c.stop()
        if previous is None:
            os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
        else:
            os.environ["RAY_AUTH_TOKEN_PATH"] = previous
        shutil.rmtree(temp, ignore_errors=True)
        shutil.rmtree(home, ignore_errors=True)


def gitsr(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "gitsr.cli", *args], capture_output=True, text=True, timeout=900,
                          cwd=cwd)


def write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


SMOKE = {"trainer.max_epochs": 2, "data.warmup_steps": 100, "data.buffer_size": 5000, "data.epsilon_decay_steps": 200}


def test_a_grid_on_nodes_that_do_not_see_the_driver_folder_comes_home(cluster):
    cfg = write(cluster.home / "grid.yaml", {
        "name": "grid", "recipes": ["madqn"], "seeds": [0, 1], "overrides": SMOKE, "eval_episodes": 2,
        "references": ["keep"], "root": str(cluster.home / "runs"), "gpus_per_trial": 0.5})
    proc = gitsr("experiment", "--config", str(cfg), "--address", cluster.address)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    folder = cluster.home / "runs" / "grid"
    summary = json.loads((folder / "summary.json").read_text())
    assert {summary["trials"][t]["status"] for t in ("madqn-seed0", "madqn-seed1", "reference/keep")} == {"finished"}
    for seed in (0, 1):
        trial = folder / "trials" / f"madqn-seed{seed}"
        for name in ("done.json", "eval.json", "checkpoints/last.ckpt", "csv/version_0/metrics.csv", "fit.log",
                     "recipe.yaml"):
            assert (trial / name).is_file(), name
        assert list((trial / "wandb").glob("offline-run-*")), "the trial's W&B run came home"
        done = json.loads((trial / "done.json").read_text())
        assert done["storage"] == "through the driver's node"  # the worker did not see the folder
        assert done["gpus"] == "0"  # the share of its node's GPU that Ray gave it: CUDA_VISIBLE_DEVICES
        assert not (trial / "resume").exists()  # gone once the trial finished
    assert (folder / "reference" / "keep.json").is_file()
    # the report from the driver's folder (a re-run finds finished trials there: test_grid.py)
    report = gitsr("report", str(folder), "--output", str(cluster.home / "report"))
    assert report.returncode == 0, report.stderr[-2000:]
    assert "| madqn | 2 |" in (cluster.home / "report" / "results.md").read_text()


def test_a_search_on_the_cluster_writes_the_best_recipe(cluster):
    cfg = write(cluster.home / "search.yaml", {
        "name": "search", "recipe": "madqn", "root": str(cluster.home / "searches"),
        "space": {"model.optimizer.init_args.lr": {"grid": [1.0e-4, 1.0e-3]}}, "num_samples": 1,
        "overrides": {**SMOKE, "trainer.max_epochs": 4}, "validation": {"every_n_episodes": 2, "episodes": 1},
        "grace_period": 2, "reduction_factor": 2})
    proc = gitsr("tune", "--config", str(cfg), "--address", cluster.address)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    folder = cluster.home / "searches" / "search"
    summary = json.loads((folder / "search.json").read_text())
    assert len(summary["samples"]) == 2
    assert sorted(s["values"]["model.optimizer.init_args.lr"] for s in summary["samples"]) == [1.0e-4, 1.0e-3]
    for sample in summary["samples"]:
        assert sample["validations"] and sample["validations"][0]["episode"] == 2, sample
        trial = folder / "trials" / sample["trial_id"]
        assert (trial / "validation.jsonl").is_file() and (trial / "csv" / "version_0" / "metrics.csv").is_file()
    best = yaml.safe_load((folder / "best.yaml").read_text())
    assert best["model"]["optimizer"]["init_args"]["lr"] == summary["best"]["values"]["model.optimizer.init_args.lr"]
    # the best recipe is a recipe: gitsr fit reads it
    fit = gitsr("fit", "--config", str(folder / "best.yaml"), "--print_config", cwd=cluster.home)
    assert fit.returncode == 0, fit.stderr[-2000:]
    assert yaml.safe_load(fit.stdout)["model"]["init_args"]["optimizer"]["init_args"]["lr"] == \
        summary["best"]["values"]["model.optimizer.init_args.lr"]


def test_a_trial_of_a_killed_node_finishes_on_another_resumed(cluster):
    cfg = write(cluster.home / "long.yaml", {
        "name": "long", "recipes": ["madqn"], "seeds": [0], "eval_episodes": 1, "references": [],
        "overrides": {**SMOKE, "trainer.max_epochs": 8}, "checkpoint_every": 1, "max_retries": 2,
        "root": str(cluster.home / "runs")})
    driver = subprocess.Popen([sys.executable, "-m", "gitsr.cli", "experiment", "--config", str(cfg), "--address",
                               cluster.address], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    resume = cluster.home / "runs" / "long" / "trials" / "madqn-seed0" / "resume"
    try:
        deadline = time.time() + 300
        # meta.json is written after last.ckpt (a sync's last write): waiting on last.ckpt raced the sync
        while not (resume / "meta.json").is_file():  # the first checkpoint came home, whole
            assert driver.poll() is None, driver.communicate()
            assert time.time() < deadline, "no resume checkpoint in 300 s"
            time.sleep(0.5)
        assert (resume / "last.ckpt").is_file()
        first = json.loads((resume / "meta.json").read_text())["node"]
        running = [w for w in cluster.workers if w.poll() is None and any(
            "gitsr.cli" in " ".join(_cmdline(p)) for p in psutil.Process(w.pid).children(recursive=True))]
        assert len(running) == 1, "one worker node runs the trial"
        _stop(running[0])
        out, err = driver.communicate(timeout=600)
    finally:
        if driver.poll() is None:
            driver.kill()
    assert driver.returncode == 0, out[-3000:] + err[-3000:]
    trial = cluster.home / "runs" / "long" / "trials" / "madqn-seed0"
    done = json.loads((trial / "done.json").read_text())
    assert done["node"] != first and done["resumed_from_episode"] >= 1, done
    assert "resuming from the checkpoint of episode" in (trial / "fit.log").read_text()
    # one metrics file for the whole trial: the episodes before the kill, then the resumed ones
    import csv

    with open(trial / "csv" / "version_0" / "metrics.csv") as f:
        epochs = {int(float(r["epoch"])) for r in csv.DictReader(f) if r.get("epoch")}
    assert epochs == set(range(8)), epochs
    cluster.add_worker(gpus=1)  # the cluster as the fixture made it, for any later test
    cluster.wait_nodes(3)


def test_no_address_starts_a_local_ray_beside_a_running_cluster(cluster):
    """``address: null`` means a Ray of this process's own, over this machine's cores, even where ``RAY_ADDRESS``
    names a running cluster (or ``ray start`` left its address file): plain ``ray.init`` would join that cluster and
    refuse the core count."""
    probe = ("import os, ray\nfrom gitsr.experiments.grid import start_local_ray\nstart_local_ray()\n"
             "print(int(ray.cluster_resources()['CPU']), ray.get_runtime_context().gcs_address)\nray.shutdown()")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "RAY_ADDRESS": cluster.address})
    assert out.returncode == 0, out.stderr[-2000:]
    cpus, gcs = out.stdout.split()[-2:]
    assert int(cpus) == os.cpu_count() and not gcs.endswith(f":{PORT}")  # not the cluster's (0 + 1 + 1 CPUs)
