"""scripts/select_checkpoints.py: the early-stopping rule on hand-made means with known answers, and one real
selection over a tiny trained run's kept checkpoints (SUMO)."""

import json
import shutil

import pytest

from tests.test_training import fit

from . import load_script


@pytest.fixture(scope="module")
def script():
    return load_script("select_checkpoints")


def m(success, speed, collisions=0.0):
    return {"success_rate": success, "collisions": collisions, "mean_speed": speed, "return": 0.0}


def test_the_fastest_eligible_checkpoint_is_chosen(script):
    means = {1000: m(0.90, 21.0), 1100: m(0.995, 18.5), 1200: m(1.0, 18.9), 1300: m(1.0, 18.2)}
    assert script.choose(means, 0.995, 0.01) == 1200  # 1000 is faster but fails too often
    # collisions over the limit make a checkpoint ineligible, however fast and successful
    means[1200] = m(1.0, 18.9, collisions=0.02)
    assert script.choose(means, 0.995, 0.01) == 1100
    # a tie in speed: the later checkpoint
    assert script.choose({1000: m(1.0, 18.0), 1100: m(1.0, 18.0)}, 0.995, 0.01) == 1100


def test_with_none_eligible_the_last_checkpoint_is_chosen(script):
    assert script.choose({1000: m(0.9, 21.0), 2000: m(0.98, 18.0), 1500: m(0.97, 19.0)}, 0.995, 0.01) == 2000


def test_bad_means_are_refused(script):
    with pytest.raises(ValueError, match="no checkpoint"):
        script.choose({}, 0.995, 0.01)
    with pytest.raises(ValueError, match=r"episode 1100: \['mean_speed'\]"):
        script.choose({1000: m(1.0, 18.0), 1100: m(1.0, float("nan"))}, 0.995, 0.01)


def test_an_experiment_without_kept_checkpoints_is_refused(script, tmp_path):
    with pytest.raises(SystemExit, match="no trials/ folder"):
        script.jobs_for(tmp_path, 5000, 10, tmp_path / "out", {}, 0, ())
    (tmp_path / "trials" / "x-seed0" / "checkpoints").mkdir(parents=True)
    (tmp_path / "trials" / "x-seed0" / "checkpoints" / "last.ckpt").write_bytes(b"")
    with pytest.raises(SystemExit, match="save_each: true"):
        script.jobs_for(tmp_path, 5000, 10, tmp_path / "out", {}, 0, ())


def test_trials_without_kept_checkpoints_are_named_and_checkpoint_names_checked(script, tmp_path, monkeypatch):
    import gitsr.evaluation

    # the checkpoints' own env (read from one of them: what the task's reward zeroes)
    monkeypatch.setattr(gitsr.evaluation, "resolve_policy", lambda **kw: gitsr.evaluation.ResolvedPolicy(
        "checkpoint", "gitsr/HighwayOffRamp-v0", {"w_success": 1000.0, "w_progress": 20.0}, None))
    kept = tmp_path / "trials" / "a-seed0" / "checkpoints"
    kept.mkdir(parents=True)
    for e in (900, 1000, 1100):
        (kept / f"episode-{e:05d}.ckpt").write_bytes(b"")
    (tmp_path / "trials" / "a-seed1" / "resume").mkdir(parents=True)  # still training: nothing published yet
    per_trial, refs, without = script.jobs_for(tmp_path, 5000, 10, tmp_path / "out", {}, 1000, ())
    assert list(per_trial) == ["a-seed0"] and list(per_trial["a-seed0"]) == [1000, 1100]  # --from 1000
    assert without == ["a-seed1"] and refs == []
    job = per_trial["a-seed0"][1100]
    assert job["checkpoint"] == str(kept / "episode-01100.ckpt")
    assert job["env_kwargs"] == {"w_success": 0.0, "w_route": 0.0, "w_progress": 0.0}
    (kept / "episode-001100.ckpt").write_bytes(b"")  # the same episode twice
    with pytest.raises(SystemExit, match="both episode 1100's checkpoint"):
        script.checkpoints(kept.parent, 0)
    (kept / "episode-001100.ckpt").unlink()
    (kept / "episode-final.ckpt").write_bytes(b"")
    with pytest.raises(SystemExit, match="not a checkpoint name a validation writes"):
        script.checkpoints(kept.parent, 0)


def test_evaluate_settings_refuses_a_checkpoint_path():
    import argparse

    es = load_script("evaluate_settings")
    assert es.checkpoint_name("episode-01500") == "episode-01500"
    for bad in ("../last", "last.ckpt", ""):
        with pytest.raises(argparse.ArgumentTypeError, match="a checkpoint name"):
            es.checkpoint_name(bad)


def test_a_selection_over_a_trained_runs_checkpoints(script, tmp_path, capsys):
    run = fit(tmp_path / "fit", "--trainer.callbacks+=gitsr.rl.Validation", "--trainer.callbacks.every_n_episodes=1",
              "--trainer.callbacks.episodes=1", "--trainer.callbacks.save_each=true", episodes=2)
    trial = tmp_path / "exp" / "trials" / "quick-seed0"
    shutil.copytree(run / "checkpoints", trial / "checkpoints")
    stale = tmp_path / "exp" / "trials" / "quick-seed1" / "checkpoints"
    stale.mkdir(parents=True)
    (stale / "selected.ckpt").write_bytes(b"an earlier run's choice")
    out = tmp_path / "out"
    argv = [str(tmp_path / "exp"), "--seed", "5000", "--episodes", "2", "--output", str(out), "--from", "1",
            "--min-success", "0", "--references", "keep", "--jobs", "1", "--env-kwargs", '{"n_hdvs": 3}']
    assert script.main(argv) == 0
    selection = json.loads((out / "selection.json").read_text())
    entry = selection["trials"]["quick-seed0"]
    assert list(entry["checkpoints"]) == ["1", "2"]
    means = {int(e): m for e, m in entry["checkpoints"].items()}
    for e in (1, 2):  # each checkpoint's means are its own evaluation's
        evaluated = json.loads((out / f"quick-seed0--episode-{e:05d}.json").read_text())
        assert len(evaluated["per_episode"]) == 2 and evaluated["env_kwargs"]["n_hdvs"] == 3
        assert means[e]["mean_speed"] == pytest.approx(sum(x["mean_speed"] for x in evaluated["per_episode"]) / 2)
    assert entry["chosen"] == script.choose(means, 0.0, 0.01)
    source = trial / "checkpoints" / f"episode-{entry['chosen']:05d}.ckpt"
    chosen = trial / "checkpoints" / "selected.ckpt"
    assert chosen.read_bytes() == source.read_bytes()
    assert chosen.stat().st_mtime_ns == source.stat().st_mtime_ns  # evaluate_settings tells its results apart by it
    # a trial with no kept checkpoint is named, and an earlier run's choice there is removed
    assert selection["without_checkpoints"] == ["quick-seed1"] and not (stale / "selected.ckpt").exists()
    assert "keep" in selection["references"]
    assert json.loads((out / "keep.json").read_text())["env_kwargs"]["n_hdvs"] == 3  # the same traffic
    assert f"| quick-seed0 | **{entry['chosen']}** |" in (out / "selection.md").read_text()
    capsys.readouterr()
    assert script.main(argv) == 0  # a rerun evaluates nothing again
    assert "3 evaluations, 0 to run" in capsys.readouterr().out
