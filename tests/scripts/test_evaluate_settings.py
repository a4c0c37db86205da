"""scripts/evaluate_settings.py's tables, on hand-made results with known answers (no SUMO)."""

import json
from pathlib import Path

import numpy as np
import pytest

from . import load_script


@pytest.fixture(scope="module")
def script():
    return load_script("evaluate_settings")


def episode(success, collisions, speed, status, goals, replaced=0):
    return {"success_rate": success, "collisions": collisions, "mean_speed": speed, "return": 10.0 * success,
            "shield_replaced": replaced, "cav_status": status, "cav_goal": goals}


def write(path, episodes):
    path.write_text(json.dumps({"per_episode": episodes}))
    return str(path)


def test_the_table_averages_runs_and_the_failures_count_cavs_by_goal_and_status(script, tmp_path):
    goals = ["exit 1", "exit 2"]
    jobs = [
        # two seeds of one recipe: per run means 0.75 and 0.25 -> 0.500 ± 0.354 over runs
        {"checkpoint": "a", "trial": "driver-seed0", "setting": "default", "output": write(tmp_path / "a.json", [
            episode(1.0, 0, 20.0, [2, 2], goals, replaced=2), episode(0.5, 1, 18.0, [2, 3], goals)])},
        {"checkpoint": "b", "trial": "driver-seed1", "setting": "default", "output": write(tmp_path / "b.json", [
            episode(0.5, 0, 16.0, [4, 2], goals), episode(0.0, 0, 14.0, [1, 4], goals)])},
        {"checkpoint": "c", "trial": "other-seed0", "setting": "default", "output": write(tmp_path / "c.json", [
            episode(0.0, 0, 10.0, [0, 5], goals)])},  # a CAV that never departed; one absent from the scenario
        {"policy": "sumo", "trial": "sumo", "setting": "default", "output": write(tmp_path / "s.json", [
            episode(1.0, 0, 17.0, [2, 2], goals)])},
    ]
    table = script.summarise(jobs)
    lines = table.splitlines()
    learned = next(line for line in lines if line.startswith("| default | driver |"))
    cells = [c.strip() for c in learned.split("|")[1:-1]]
    assert cells[2] == "2" and cells[3].startswith("0.500 ± 0.354")
    assert cells[4] == "0.250 ± 0.354"  # collisions per episode: 0.5 and 0 per run
    assert cells[5] == "17.00 ± 2.83"  # speeds 19 and 15
    assert cells[7] == "0.50 ± 0.71"  # shield replacements per episode: 1 and 0
    assert "| default | sumo | 1 | 1.000 | 0.000 | 17.00 | 10.0 | 0.00 |" in lines
    # exit 1: 4 CAVs, one missed its goal (4) and one still driving (1); exit 2: 4 CAVs, one collided (3), one missed
    assert "| default | driver | exit 1 | 4 | 0 | 1 | 0 | 1 |" in lines
    assert "| default | driver | exit 2 | 4 | 0 | 0 | 1 | 1 |" in lines
    assert not any("| sumo | exit" in line for line in lines)  # references are not in the failure table
    assert "| default | other | exit 1 | 1 | 1 | 0 | 0 | 0 |" in lines  # never departed: a failure
    assert not any(line.startswith("| default | other | exit 2") for line in lines)  # absent: not counted


def test_jobs_refuse_an_experiment_without_trained_trials(script, tmp_path):
    (tmp_path / "trials" / "x-seed0").mkdir(parents=True)
    with pytest.raises(SystemExit, match="no trial with checkpoints/last.ckpt"):
        script.jobs_for(tmp_path, 7000, 10, tmp_path / "out", script.SETTINGS)
    with pytest.raises(SystemExit, match="no trial with checkpoints/best.ckpt"):
        script.jobs_for(tmp_path, 7000, 10, tmp_path / "out", script.SETTINGS, "best")


@pytest.fixture(scope="module")
def efficiency():
    return load_script("sample_efficiency")


def test_first_reach_is_the_end_of_the_first_window_at_the_threshold(efficiency):
    module = efficiency
    curve = [0.0] * 5 + [1.0] * 4 + [0.0, 1.0, 1.0]
    # windows of 4 (episodes are 1-based): 6-9 is the first all at 1.0; 5-8, three of four, the first at 0.75
    assert module.first_reach(np.array(curve), 1.0, 4) == 9
    assert module.first_reach(np.array(curve), 0.75, 4) == 8
    assert module.first_reach(np.array(curve), 0.5, 20) is None  # fewer episodes than one window
    assert module.first_reach(np.array(curve), 1.01, 4) is None
    # windows whose mean is the threshold exactly, which means of 1/window steps round below
    assert module.first_reach(np.ones(10), 1.0, 10) == 10
    assert module.first_reach(np.array([1.0] * 8 + [0.0] * 2), 0.8, 10) == 10


def test_a_result_of_another_evaluation_is_refused_not_reused(script, tmp_path):
    job = {"policy": "keep", "env_id": "gitsr/HighwayOffRamp-v0", "env_kwargs": {}, "seed": 7000, "episodes": 100,
           "output": str(tmp_path / "keep.json")}
    assert not script.reusable(job)  # nothing there yet
    Path(job["output"]).write_text(json.dumps({"job": script.identity(job), "per_episode": []}))
    assert script.reusable(job)
    with pytest.raises(SystemExit, match="holds another evaluation"):
        script.reusable({**job, "seed": 5000})


def test_the_moving_average_of_full_windows_and_from_the_first_point():
    from gitsr.experiments.report import moving_average

    y = np.array([0.0, 2.0, 4.0, 6.0])
    assert moving_average(y, 2, full_windows=True).tolist() == [1.0, 3.0, 5.0]
    assert moving_average(y, 5, full_windows=True).tolist() == []  # no whole window
    assert moving_average(y, 2).tolist() == [0.0, 1.0, 3.0, 5.0]  # the first point repeated before it
    with pytest.raises(ValueError, match="window must be >= 1"):
        moving_average(y, 0, full_windows=True)


def held_out_trial(folder, seed, successes):
    """A finished trial as the report reads it, with a validation.jsonl every 100 episodes."""
    trial = folder / "trials" / f"driver-seed{seed}"
    (trial / "csv" / "version_0").mkdir(parents=True)
    (trial / "done.json").write_text(json.dumps({"trial": trial.name, "recipe": "driver", "seed": seed}))
    per = [{"success_rate": 1.0, "collisions": 0.0, "mean_speed": 17.0, "return": 1.0}]
    (trial / "eval.json").write_text(json.dumps(
        {"policy": "checkpoint:last.ckpt", "env_id": "gitsr/HighwayOffRamp-v0", "env_kwargs": {}, "episodes": 1,
         "seed": 5000, "metrics": {m: {"mean": 1.0, "std": 0.0} for m in per[0]}, "per_episode": per}))
    rows = ["epoch,episode/return,episode/success_rate,episode/collisions,episode/mean_speed"]
    rows += [f"{k},1.0,{float(k >= 150)},0.0,15.0" for k in range(300)]
    (trial / "csv" / "version_0" / "metrics.csv").write_text("\n".join(rows) + "\n")
    (trial / "validation.jsonl").write_text("".join(json.dumps(
        {"episode": 100 * (k + 1), "val/success_rate": v, "val/collisions": 0.0, "val/mean_speed": 16.0 + k,
         "val/return": 1.0}) + "\n" for k, v in enumerate(successes)))


def test_the_held_out_table_reads_each_trials_validations(efficiency, tmp_path, capsys):
    held_out_trial(tmp_path, 0, [0.5, 0.96, 0.9])  # first at >= 0.95 after 200 episodes
    held_out_trial(tmp_path, 1, [0.2, 0.6, 0.8])  # never
    assert efficiency.first_held_out_reach([{"episode": 100, "val/success_rate": 0.95}], 0.95) == 100
    assert efficiency.main([str(tmp_path), "--window", "50", "--output", str(tmp_path / "f.png")]) == 0
    out = capsys.readouterr().out
    # training: episodes 151.. (1-based) succeed; the first window of 50 with 48 successes (>= 47.5) ends at 198
    assert "| driver | 2 | median 198 | 0: 198, 1: 198 |" in out
    assert "| driver | 2 | 1 of 2 seeds reached it | 0: 200, 1: not reached | 0.850 (min 0.800) |" in out
    assert (tmp_path / "f.png").stat().st_size > 5000


def test_pooled_folders_are_one_recipe_and_a_seed_in_two_is_refused(efficiency, tmp_path, capsys):
    held_out_trial(tmp_path / "pilot", 0, [0.5, 0.96, 0.9])
    held_out_trial(tmp_path / "rest", 1, [0.2, 0.6, 0.8])
    folders = [str(tmp_path / "pilot"), str(tmp_path / "rest")]
    assert efficiency.main([*folders, "--window", "50"]) == 0
    apart = capsys.readouterr().out
    assert "| driver | 1 |" in apart and "| driver (rest) | 1 |" in apart  # one row per folder
    assert efficiency.main([*folders, "--window", "50", "--pool"]) == 0
    pooled = capsys.readouterr().out
    assert "| driver | 2 | 1 of 2 seeds reached it | 0: 200, 1: not reached | 0.850 (min 0.800) |" in pooled
    assert "(rest)" not in pooled
    held_out_trial(tmp_path / "again", 1, [0.2, 0.6, 0.8])
    with pytest.raises(SystemExit, match=r"--pool: driver seeds \[1\] are in two folders"):
        efficiency.main([folders[1], str(tmp_path / "again"), "--pool"])


def test_one_evaluation_on_sumo_keeps_each_cavs_books(script, tmp_path):
    job = {"policy": "random", "env_id": "gitsr/HighwayMerge-v0", "seed": 5000, "episodes": 2, "setting": "default",
           "env_kwargs": {"n_hdvs": 2, "max_episode_steps": 30, "action_mask": True, "cav_safety": "shield"},
           "output": str(tmp_path / "random.json")}
    result = json.loads(Path(script.run_one(job)).read_text())
    assert result["job"] == json.loads(json.dumps(script.identity(job)))
    assert [e["seed"] for e in result["per_episode"]] == [5000, 5001]
    for e in result["per_episode"]:
        chosen, refused = np.array(e["cav_changes_chosen"]), np.array(e["cav_changes_refused"])
        assert len(chosen) == len(e["cav_status"]) == len(e["cav_goal"]) == 4
        assert e["cav_goal"] == ["ramp", "ramp", "main road", "main road"]
        # random actions over 9: about two thirds change lanes; the shield refuses some, never more than chosen
        assert chosen.sum() > 0 and (refused <= chosen).all() and (np.array(e["cav_changes_not_allowed"]) <= chosen).all()
        assert 0 < e["steps"] <= 30 and e["shield_replaced"] >= refused.sum()


def test_the_references_run_where_the_traffic_changes_not_where_only_the_learned_system_does(script, tmp_path,
                                                                                             monkeypatch):
    import gitsr.evaluation

    for seed in (0, 1):
        (tmp_path / "trials" / f"driver-seed{seed}" / "checkpoints").mkdir(parents=True)
        (tmp_path / "trials" / f"driver-seed{seed}" / "checkpoints" / "last.ckpt").write_text("")
    trained = {"cav_safety": "shield", "action_mask": True, "follower_gap": "idm", "w_success": 100.0, "n_hdvs": 10}
    monkeypatch.setattr(gitsr.evaluation, "resolve_policy", lambda **kw: gitsr.evaluation.ResolvedPolicy(
        "checkpoint", "gitsr/HighwayMerge-v0", trained, None))
    settings = {"default": {}, "no shield": {"cav_safety": "off"}, "no 2c": {"shield_hdv_cut_in": "none"},
                "denser": {"n_hdvs": 14}, "denser, committed": {"n_hdvs": 14, "route_commit": 80.0}}
    jobs = script.jobs_for(tmp_path, 5000, 10, tmp_path / "out", settings)
    refs = {(j["setting"], j["policy"]): j["env_kwargs"] for j in jobs if "policy" in j}
    assert sorted(refs) == sorted((s, r) for s in ("default", "denser", "denser, committed") for r in script.REFERENCES)
    # follower_gap is the mask's and the shield's rule, which the references do not have (an env refuses it alone)
    assert refs["default", "sumo"] == {"n_hdvs": 10} and refs["denser", "keep"] == {"n_hdvs": 14}
    # traffic and a policy-only layer in one setting: the references get the traffic (route_commit needs a mask
    # the references do not have, and would be refused)
    assert refs["denser, committed", "sumo"] == {"n_hdvs": 14}
    trials = {(j["setting"], j["trial"]): j["env_kwargs"] for j in jobs if "checkpoint" in j}
    assert len(trials) == 10 and ("no 2c", "driver-seed1") in trials
    assert trials["denser, committed", "driver-seed0"]["route_commit"] == 80.0
    fewer = script.jobs_for(tmp_path, 5000, 10, tmp_path / "out", settings, references=("sumo",))
    assert sorted(j["setting"] for j in fewer if "policy" in j) == ["default", "denser", "denser, committed"]
    # no "default" setting: the first that changes the learned system only carries the references of its traffic
    only_policy = {"committed": {"route_commit": 80.0}, "committed, no shield": {"route_commit": 80.0, "cav_safety": "off"}}
    refs = {(j["setting"], j["policy"]): j["env_kwargs"]
            for j in script.jobs_for(tmp_path, 5000, 10, tmp_path / "out", only_policy) if "policy" in j}
    assert sorted(refs) == sorted(("committed", r) for r in script.REFERENCES)
    assert refs["committed", "sumo"] == {"n_hdvs": 10}


def test_trials_of_several_experiments_are_one_population_only_if_they_ran_one_configuration(script, tmp_path,
                                                                                             monkeypatch):
    import torch

    import gitsr.evaluation

    def trial(experiment, seed, **data):
        folder = tmp_path / experiment / "trials" / f"driver-seed{seed}" / "checkpoints"
        folder.mkdir(parents=True)
        torch.save({"state_dict": {}, "hyper_parameters": {"_class_path": "gitsr.rl.MADQN", "gamma": 0.98},
                    "datamodule_hyper_parameters": {"env_id": "gitsr/HighwayMerge-v0", "seed": seed, **data}},
                   folder / "last.ckpt")

    monkeypatch.setattr(gitsr.evaluation, "resolve_policy", lambda **kw: gitsr.evaluation.ResolvedPolicy(
        "checkpoint", "gitsr/HighwayMerge-v0", {}, None))
    trial("pilot", 0), trial("pilot", 1), trial("rest", 2), trial("rest", 3)
    settings = {"default": {}}
    jobs = script.jobs_for([tmp_path / "pilot", tmp_path / "rest"], 7000, 10, tmp_path / "out", settings,
                           references=())
    assert sorted(j["trial"] for j in jobs) == [f"driver-seed{k}" for k in range(4)]
    assert {Path(j["checkpoint"]).parents[3].name for j in jobs} == {"pilot", "rest"}
    trial("other", 4, batch_size=64)  # another data configuration
    with pytest.raises(SystemExit, match=r"trained otherwise \(data.batch_size differ\)"):
        script.jobs_for([tmp_path / "pilot", tmp_path / "other"], 7000, 10, tmp_path / "out", settings)
    trial("again", 1)  # driver-seed1 twice: one result file would overwrite the other
    with pytest.raises(SystemExit, match="trial names repeat"):
        script.jobs_for([tmp_path / "pilot", tmp_path / "again"], 7000, 10, tmp_path / "out", settings)


@pytest.mark.parametrize("trained_progress", [0.0, 20.0])
def test_the_task_reward_zeroes_the_progress_term_only_where_the_checkpoint_trained_with_it(script, tmp_path,
                                                                                           monkeypatch, trained_progress):
    # an evaluation's identity (what a result on disk is reused by) stays what it was for every checkpoint without
    # the term; one trained with it is scored without it, and the references never get it
    import gitsr.evaluation

    (tmp_path / "trials" / "driver-seed0" / "checkpoints").mkdir(parents=True)
    (tmp_path / "trials" / "driver-seed0" / "checkpoints" / "last.ckpt").write_text("")
    trained = {"w_success": 1000.0, "w_route": 10.0, "route_gamma": 0.98, "n_hdvs": 10}
    if trained_progress:
        trained["w_progress"] = trained_progress
    monkeypatch.setattr(gitsr.evaluation, "resolve_policy", lambda **kw: gitsr.evaluation.ResolvedPolicy(
        "checkpoint", "gitsr/HighwayOffRamp-v0", trained, None))
    jobs = script.jobs_for(tmp_path, 5000, 10, tmp_path / "out", {"default": {}})
    (learned,) = [j["env_kwargs"] for j in jobs if "checkpoint" in j]
    expected = {"w_success": 0.0, "w_route": 0.0, **({"w_progress": 0.0} if trained_progress else {})}
    assert learned == expected
    assert all(j["env_kwargs"] == {"n_hdvs": 10} for j in jobs if "policy" in j)


def test_a_speed_margin_goes_to_the_learned_jobs_and_their_identity_only(script, tmp_path, monkeypatch):
    import gitsr.evaluation

    (tmp_path / "trials" / "driver-seed0" / "checkpoints").mkdir(parents=True)
    (tmp_path / "trials" / "driver-seed0" / "checkpoints" / "last.ckpt").write_text("")
    monkeypatch.setattr(gitsr.evaluation, "resolve_policy", lambda **kw: gitsr.evaluation.ResolvedPolicy(
        "checkpoint", "gitsr/HighwayOffRamp-v0", {"n_hdvs": 10}, None))
    plain = script.jobs_for(tmp_path, 5000, 10, tmp_path / "out", {"default": {}}, references=("sumo",))
    assert all("speed_margin" not in j and "speed_margin" not in script.identity(j) for j in plain)
    jobs = script.jobs_for(tmp_path, 5000, 10, tmp_path / "out", {"default": {}}, references=("sumo",),
                           speed_margin=0.02)
    (learned,) = [j for j in jobs if "checkpoint" in j]
    (ref,) = [j for j in jobs if "policy" in j]
    assert learned["speed_margin"] == 0.02 and script.identity(learned)["speed_margin"] == 0.02
    assert "speed_margin" not in ref  # SUMO's driver has no Q-values
    with pytest.raises(ValueError, match="speed_margin must be"):
        script.jobs_for(tmp_path, 5000, 10, tmp_path / "out", {"default": {}}, speed_margin=-1.0)
    for bad in ("1", "nan", "-0.1"):  # the command line: one line naming the flag, before any folder is made
        with pytest.raises(SystemExit, match=r"^--speed-margin: speed_margin must be a number in \[0, 1\)"):
            script.main([str(tmp_path), "--seed", "0", "--output", str(tmp_path / "new"), "--speed-margin", bad])
    with pytest.raises(SystemExit, match=r"^--seed/--episodes: episodes must be at least 1"):
        script.main([str(tmp_path), "--seed", "0", "--output", str(tmp_path / "new"), "--episodes", "0"])
    assert not (tmp_path / "new").exists()
    # a result written before the margin existed is reused without one, and refused with one
    (tmp_path / "out").mkdir()
    (old_job,) = [j for j in plain if "checkpoint" in j]
    old_identity = {k: old_job.get(k) for k in ("policy", "checkpoint", "env_id", "env_kwargs", "seed", "episodes")}
    old_identity["checkpoint_stat"] = script.identity(old_job)["checkpoint_stat"]
    Path(old_job["output"]).write_text(json.dumps({"job": old_identity, "per_episode": []}))
    assert script.reusable(old_job)
    with pytest.raises(SystemExit, match="holds another evaluation"):
        script.reusable(learned)


def test_against_sumo_pairs_each_run_with_sumos_episode_and_names_a_run_it_cannot_pair(script, tmp_path):
    goals = ["exit 1"]

    def eps(values, seeds=(7000, 7001)):
        return [dict(episode(s, 0, v, [2], goals), seed=seed) for (s, v), seed in zip(values, seeds)]

    jobs = [  # speeds less SUMO's: run 0 +1 and +3, run 1 +1 and -1 -> mean +1; success: 0, -0.5, 0, 0 -> -0.125
        {"checkpoint": "a", "trial": "driver-seed0", "setting": "default",
         "output": write(tmp_path / "a.json", eps([(1.0, 18.0), (0.5, 19.0)]))},
        {"checkpoint": "b", "trial": "driver-seed1", "setting": "default",
         "output": write(tmp_path / "b.json", eps([(1.0, 18.0), (1.0, 15.0)]))},
        {"checkpoint": "c", "trial": "other-seed0", "setting": "default",  # other episodes: not SUMO's
         "output": write(tmp_path / "c.json", eps([(1.0, 18.0), (1.0, 15.0)], seeds=(8000, 8001)))},
        {"policy": "sumo", "trial": "sumo", "setting": "default",
         "output": write(tmp_path / "s.json", eps([(1.0, 17.0), (1.0, 16.0)]))},
        {"checkpoint": "d", "trial": "driver-seed0", "setting": "no sumo here",
         "output": write(tmp_path / "d.json", eps([(1.0, 18.0), (1.0, 15.0)]))},
    ]
    lines = script.summarise(jobs).splitlines()
    (row,) = [line for line in lines if line.startswith("| default | driver | 2 x 2 |")]
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[3].startswith("-0.125 [") and cells[4].startswith("+1.00 [")
    lo, hi = (float(v) for v in cells[4][len("+1.00 ["):-1].split(", "))
    assert -1.0 <= lo < 1.0 < hi <= 3.0  # inside the range of the differences, around their mean
    assert cells[5] == "2 of 2"  # the runs' mean speed: 18 > 17 and 17 > 16
    assert "| default | other | not paired: its episodes are not SUMO's driver's | - | - | - |" in lines
    # no SUMO run on that setting's traffic (jobs_for never makes one; a hand-made table can): named, not paired
    assert "| no sumo here | driver | not paired: no SUMO run on this setting's traffic | - | - | - |" in lines
    # every difference the same: the interval is that one value
    same = [dict(jobs[0], output=write(tmp_path / "e.json", eps([(1.0, 18.0), (1.0, 17.0)]))), jobs[3]]
    (row,) = [line for line in script.summarise(same).splitlines() if line.startswith("| default | driver | 1 x 2 |")]
    assert "+0.000 [+0.000, +0.000]" in row and "+1.00 [+1.00, +1.00]" in row
    # a tie is not faster: the runs' mean equals SUMO's on episode 0 (17.5 and 16.5 against 17) and is above on 1
    tie = [dict(jobs[0], output=write(tmp_path / "t0.json", eps([(1.0, 17.5), (1.0, 17.0)]))),
           dict(jobs[1], output=write(tmp_path / "t1.json", eps([(1.0, 16.5), (1.0, 17.0)]))), jobs[3]]
    (row,) = [line for line in script.summarise(tie).splitlines() if line.startswith("| default | driver | 2 x 2 |")]
    assert row.endswith("| 1 of 2 |"), row


def test_a_setting_of_the_learned_system_only_is_paired_with_the_sumo_run_on_its_traffic(script, tmp_path, monkeypatch):
    """jobs_for runs the references once for "default" and not for "no shield" (their traffic is the same): the
    no-shield runs are paired with default's SUMO run, and say so."""
    import gitsr.evaluation

    for seed in (0, 1):
        (tmp_path / "trials" / f"driver-seed{seed}" / "checkpoints").mkdir(parents=True)
        (tmp_path / "trials" / f"driver-seed{seed}" / "checkpoints" / "last.ckpt").write_text("")
    monkeypatch.setattr(gitsr.evaluation, "resolve_policy", lambda **kw: gitsr.evaluation.ResolvedPolicy(
        "checkpoint", "gitsr/HighwayOffRamp-v0", {"n_hdvs": 10}, None))
    settings = {"no shield": {"cav_safety": "off"}, "default": {}, "denser": {"n_hdvs": 14}}
    jobs = script.jobs_for(tmp_path, 5000, 2, tmp_path / "out", settings, references=("sumo",))
    assert sorted(j["setting"] for j in jobs if "policy" in j) == ["default", "denser"]
    assert {j["setting"]: j["reference_setting"] for j in jobs if "checkpoint" in j} == {
        "no shield": "default", "default": "default", "denser": "denser"}
    (tmp_path / "out").mkdir()
    speeds = {"sumo": (17.0, 16.0), "driver-seed0": (18.0, 17.0), "driver-seed1": (18.0, 16.0)}
    for job in jobs:
        v = speeds[job["trial"]]
        write(Path(job["output"]), [dict(episode(1.0, 0, x, [2], ["exit 1"]), seed=5000 + i) for i, x in enumerate(v)])
    lines = script.summarise(jobs).splitlines()
    for shown in ("default", "no shield (SUMO's run: default)", "denser"):  # +1, +1, +1, 0: mean +0.75
        (row,) = [line for line in lines if line.startswith(f"| {shown} | driver | 2 x 2 |")]
        assert "+0.75 [" in row and row.endswith("| 2 of 2 |")


def test_a_single_run_not_on_sumos_episodes_unpairs_its_policy(script, tmp_path):
    goals = ["exit 1"]
    on = [dict(episode(1.0, 0, 18.0, [2], goals), seed=s) for s in (7000, 7001)]
    jobs = [{"checkpoint": "a", "trial": "driver-seed0", "setting": "default", "output": write(tmp_path / "a.json", on)},
            {"checkpoint": "b", "trial": "driver-seed1", "setting": "default",
             "output": write(tmp_path / "b.json", on[:1])},  # one episode short
            {"policy": "sumo", "trial": "sumo", "setting": "default", "output": write(tmp_path / "s.json", on)}]
    lines = script.summarise(jobs).splitlines()
    assert "| default | driver | not paired: its episodes are not SUMO's driver's | - | - | - |" in lines
    assert not any("| default | driver | 2 x 2 |" in line for line in lines)
    no_sumo = script.summarise([j for j in jobs if "policy" not in j]).splitlines()  # SUMO's driver ran nowhere
    assert not any(line.startswith("Against SUMO's driver") for line in no_sumo)
    assert "SUMO's driver was not run here (--references without sumo)." in no_sumo[no_sumo.index("") + 1]
