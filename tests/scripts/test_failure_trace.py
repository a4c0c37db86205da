"""scripts/failure_trace.py's table on hand-made records with known answers (no SUMO)."""

import pytest

from . import load_script


def test_the_failure_trace_table_averages_cavs_and_skips_those_with_no_vehicle_beside():
    module = load_script("failure_trace")
    row = {"steps": 10, "speed": 8.0, "beside": 20.0, "allowed": 0.0, "chose": 0.3, "refused": 0.1, "refused_2c": 0.05,
           "accelerate": 0.2, "decelerate": 0.6}
    results = {"succeeded": [dict(row, speed=18.0, beside=float("nan"), allowed=0.5)],
               "failed": [row, dict(row, steps=20, speed=6.0, beside=22.0)]}
    lines = module.table(results, 100.0).splitlines()
    # nobody beside: no speed
    assert lines[2] == "| succeeded | 1 | 10.0 | 18.0 | nan | 0.50 | 0.30 | 0.10 | 0.05 | 0.20 | 0.60 |"
    assert lines[3] == "| failed | 2 | 15.0 | 7.0 | 21.0 | 0.00 | 0.30 | 0.10 | 0.05 | 0.20 | 0.60 |"
    assert module.table({"succeeded": [], "failed": []}, 50.0).splitlines()[2] == "| succeeded | 0 |" + " - |" * 9
    counted = {"succeeded": [dict(row, refused_steps=2, refused_2c_steps=1)],
               "failed": [dict(row, refused_steps=3, refused_2c_steps=3), dict(row, refused_steps=4, refused_2c_steps=0)]}
    assert module.table(counted, 100.0).splitlines()[-1].endswith("for every CAV): succeeded 2 (1), failed 7 (3).")


def test_the_trace_asks_the_shield_without_rule_2c_on_a_real_checkpoint(tmp_path):
    """Two merge episodes of a briefly trained driver policy (shielded): every CAV record has the new column, never
    more than the refusals it is a part of."""
    from tests import cli

    run = cli.gitsr("fit", "--config", "driver", "--data.env_id", "gitsr/HighwayMerge-v0", "--trainer.max_epochs=2",
                    "--data.warmup_steps=16", "--data.batch_size=8", "--data.buffer_size=100",
                    "--trainer.enable_progress_bar=false", "--trainer.logger=false",
                    f"--trainer.default_root_dir={tmp_path}", "--trainer.callbacks+=gitsr.rl.checkpoint.EpisodeCheckpoint",
                    f"--trainer.callbacks.dirpath={tmp_path / 'ck'}", cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    out = load_script("failure_trace").trace(str(tmp_path / "ck" / "last.ckpt"), 5000, 2, 100.0, 40.0, {})
    rows = out["succeeded"] + out["failed"]
    assert rows and all(0.0 <= r["refused_2c"] <= r["refused"] <= r["chose"] for r in rows)


def test_a_speed_margin_reaches_the_policy_and_a_bad_one_is_refused_before_the_checkpoint_is_read(tmp_path):
    # the margin goes to gitsr.evaluation.resolve_policy, which checks it first: no file, no SUMO needed
    trace = load_script("failure_trace").trace
    for bad in (1.5, float("nan"), -0.1):
        with pytest.raises(ValueError, match=r"speed_margin must be a number in \[0, 1\)"):
            trace(str(tmp_path / "absent.ckpt"), 5000, 1, 100.0, 40.0, {}, speed_margin=bad)
    with pytest.raises(FileNotFoundError):  # a good margin: on to the checkpoint
        trace(str(tmp_path / "absent.ckpt"), 5000, 1, 100.0, 40.0, {}, speed_margin=0.02)
    with pytest.raises(SystemExit, match=r"--speed-margin: speed_margin must be a number in \[0, 1\)"):
        load_script("failure_trace").main([str(tmp_path / "absent.ckpt"), "--seed", "0", "--speed-margin", "1"])
    with pytest.raises(SystemExit, match=r"^no such checkpoint: .*absent\.ckpt$"):  # one line, before any SUMO run
        load_script("failure_trace").main([str(tmp_path / "absent.ckpt"), "--seed", "0"])
