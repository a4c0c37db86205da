"""scripts/gap_acceptance.py: its table on hand-made records, and SUMO's own lane changes judged by both rules."""

import pytest

from . import load_script


def test_the_table_counts_each_refusal_by_the_rule_that_failed():
    module = load_script("gap_acceptance")
    records = [
        {"type": 1, "v": 17.0, "allowed": True, "follower_gap": 30.0, "follower_need": 20.0, "follower_v": 15.0},
        {"type": 1, "v": 17.0, "allowed": False, "follower_gap": 10.0, "follower_need": 20.0, "follower_v": 14.0},
        {"type": 2, "v": 16.0, "allowed": False, "follower_gap": 8.0, "follower_need": 16.0, "follower_v": 12.0},
        {"type": 2, "v": 18.0, "allowed": False, "leader_gap": 3.0, "leader_need": 9.0},
        {"type": 2, "v": 18.0, "allowed": False},  # refused by neither gap: the route mask or a junction
    ]
    lines = module.table(records).splitlines()
    assert lines[2] == "| 1 | 2 | 1 | 1 | 0 | 0 |"
    assert lines[3] == "| 2 | 3 | 0 | 1 | 1 | 1 |"
    assert lines[4] == "| all | 5 | 1 | 2 | 1 | 1 |"
    # the two follower refusals: gaps 10 and 8 against 20 and 16, both at half the need
    assert lines[6] == ("The 2 changes refused for the follower (medians): gap 9.0 m against the rule's 18.0 m; "
                        "follower 13.0 m/s, CAV 16.5 m/s; gap / need 0.50 (quartiles 0.50-0.50).")


def test_bad_arguments_are_refused():
    with pytest.raises(SystemExit):
        load_script("gap_acceptance").main(["--episodes", "0"])


def test_sumos_changes_are_refused_for_the_follower_less_often_under_the_idm_rule():
    """SUMO's driver on 5 off-ramp episodes: every CAV change is recorded once, the same under both rules (the mask
    does not steer SUMO's driver), and fewer of them are refused for the follower under "idm"."""
    module = load_script("gap_acceptance")
    brake = module.changes("gitsr/HighwayOffRamp-v0", 5000, 5, {})
    idm = module.changes("gitsr/HighwayOffRamp-v0", 5000, 5, {"follower_gap": "idm"})
    assert brake and [(r["seed"], r["cav"], r["x"]) for r in brake] == [(r["seed"], r["cav"], r["x"]) for r in idm]

    def by_follower(records):
        return sum(1 for r in records if not r["allowed"] and r.get("follower_gap", 1e9) < r.get("follower_need", -1))

    assert by_follower(idm) < by_follower(brake)
    # the env's mask itself judged by the rule (not only the script's own figure of the need)
    assert sum(r["allowed"] for r in idm) > sum(r["allowed"] for r in brake)


def test_the_hdvs_changes_are_counted_by_direction_on_the_merge_task():
    """SUMO's driver on 3 merge episodes: the ramp's HDVs must change left onto the main road, so there are left
    changes; the counts cover the HDV-steps watched, and counting them changes nothing of the CAVs' records."""
    module = load_script("gap_acceptance")
    counts: dict[str, int] = {}
    with_hdvs = module.changes("gitsr/HighwayMerge-v0", 5000, 3, {}, counts)
    assert counts["hdv_steps"] > 0 and counts.get("left", 0) > 0
    assert counts.get("left", 0) + counts.get("right", 0) < counts["hdv_steps"]
    assert with_hdvs == module.changes("gitsr/HighwayMerge-v0", 5000, 3, {})
