"""scripts/speed_profile.py's table on hand-made cells with known answers (no SUMO)."""

import pytest

from . import load_script


def test_the_speed_profile_table_means_each_cell_and_weights_the_total_by_cav_steps():
    module = load_script("speed_profile")
    learned = {(1, 0, 1): [30.0, 10], (1, 1, 0): [220.0, 10]}  # 3 m/s in row 1, then 22 m/s in row 0
    sumo = {(1, 0, 1): [130.0, 10], (2, 3, 0): [40.0, 2]}
    lines = module.table(learned, sumo, 100.0).splitlines()
    assert lines[2] == "| 1 | 0-100 | 1 | 3.00 | 10 | 13.00 | 10 |"
    assert lines[3] == "| 1 | 100-200 | 0 | 22.00 | 10 | - | 0 |"  # a cell only one policy visited
    assert lines[4] == "| 2 | 300-400 | 0 | - | 0 | 20.00 | 2 |"
    assert lines[5] == "| all | all | all | 12.50 | 20 | 14.17 | 12 |"  # 250 / 20 and 170 / 12
    assert len(lines) == 6


@pytest.mark.parametrize("argv", [["x.ckpt", "--seed", "0", "--bin", "0"], ["x.ckpt", "--seed", "0", "--bin", "nan"],
                                  ["x.ckpt", "--seed", "0", "--episodes", "0"]])
def test_bad_arguments_are_refused_before_anything_runs(argv):
    with pytest.raises(SystemExit, match="--episodes must be at least 1"):
        load_script("speed_profile").main(argv)


def test_keep_lane_drives_its_depart_speed_in_every_cell_of_a_real_episode():
    """SUMO: ``keep`` holds each CAV's lane and its depart speed (10 m/s), so every cell reads 10, in the lane rows
    the CAVs departed in, along the whole road."""
    env_id, cells, waits = load_script("speed_profile").profile("keep", None, "gitsr/HighwayOffRamp-v0", 3, 1, 100.0, {})
    assert not any(waits.values())  # no --slow: nothing counted
    assert env_id == "gitsr/HighwayOffRamp-v0" and cells
    assert all(steps > 0 and total == pytest.approx(10.0 * steps) for total, steps in cells.values())
    assert len({stretch for _, stretch, _ in cells}) >= 3  # the CAVs drove past several stretches


def test_slow_counts_the_steps_short_of_the_goal_lane_and_what_the_mask_and_the_policy_made_of_them():
    """SUMO, keep lane with the mask observed: every CAV drives 10 m/s, so under 11 m/s every CAV-step with a lane
    still to cross counts; keep lane never chooses a change, and the mask allows one toward the goal lane on some of
    those steps but not all (traffic in the lane beside)."""
    module = load_script("speed_profile")
    _, cells, waits = module.profile("keep", None, "gitsr/HighwayOffRamp-v0", 3, 2, 100.0, {"action_mask": True},
                                     slow=11.0)
    assert waits["steps"] > 0 and waits["chosen"] == 0 and waits["executed"] == 0
    assert 0 < waits["allowed"] < waits["steps"]
    assert waits["fast_steps"] == 0 and waits["braked"] == 0  # keep lane drives 10 m/s: never at 11 or more
    line = module.slow_line(waits, 11.0)
    assert line.startswith(f"Learned CAV-steps under 11 m/s with a lane still to cross to the goal lane: {waits['steps']}")
    _, _, none = module.profile("keep", None, "gitsr/HighwayOffRamp-v0", 3, 1, 100.0, {}, slow=11.0)
    assert none["steps"] == 0  # no mask in the observation: nothing to judge by


def test_a_negative_or_nan_slow_is_refused():
    for bad in ("-1", "nan"):
        with pytest.raises(SystemExit, match="--slow must be a speed of at least 0 m/s"):
            load_script("speed_profile").main(["x.ckpt", "--seed", "0", "--slow", bad])


def test_a_speed_margin_is_a_learned_policys_and_reaches_resolve_policy():
    module = load_script("speed_profile")
    with pytest.raises(ValueError, match="speed_margin is a learned policy's"):
        module.profile("keep", None, "gitsr/HighwayOffRamp-v0", 3, 1, 100.0, {}, speed_margin=0.02)
    for bad in ("1.5", "nan", "-0.1"):
        with pytest.raises(SystemExit, match=r"--speed-margin: speed_margin must be a number in \[0, 1\)"):
            module.main(["x.ckpt", "--seed", "0", "--speed-margin", bad])
    with pytest.raises(SystemExit, match=r"^no such checkpoint: x\.ckpt$"):  # a good margin: one line, before SUMO
        module.main(["x.ckpt", "--seed", "0", "--speed-margin", "0.02"])

def test_braking_in_lane_is_counted_at_speed(monkeypatch):
    """SUMO, 1 m/s and above: a policy that keeps its lane and brakes on every step (always allowed) is counted
    braking on every step with a lane to cross; keep lane (10 m/s, no braking) on none. The forced share is only
    bounded here: which steps had a leader too close is the kernel's, tested in tests/envs/test_masking.py."""
    import numpy as np

    import gitsr.evaluation
    from gitsr.envs.actions import LAT_KEEP, LON_DECELERATE, compose

    module = load_script("speed_profile")
    _, _, keep = module.profile("keep", None, "gitsr/HighwayOffRamp-v0", 3, 1, 100.0, {"action_mask": True}, slow=1.0)
    assert keep["fast_steps"] > 0 and keep["braked"] == 0 == keep["braked_forced"]

    resolve = gitsr.evaluation.resolve_policy

    def braking(*args, **kwargs):
        def make(n_cavs, seed):
            return lambda obs: np.full(n_cavs, compose(LAT_KEEP, LON_DECELERATE))
        return resolve(*args, **kwargs)._replace(make_policy=make)

    monkeypatch.setattr(gitsr.evaluation, "resolve_policy", braking)
    _, _, brake = module.profile("keep", None, "gitsr/HighwayOffRamp-v0", 3, 1, 100.0, {"action_mask": True}, slow=1.0)
    assert brake["fast_steps"] > 0 and brake["braked"] == brake["fast_steps"]
    assert 0 <= brake["braked_forced"] <= brake["braked"]
    assert "kept its lane and braked on" in module.slow_line(brake, 1.0)
