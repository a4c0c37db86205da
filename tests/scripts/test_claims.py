"""scripts/claims.py on hand-made evaluation files with known answers."""

import json

import pytest

from gitsr.experiments.stats import holm, welch

from . import load_script

SAME = {"env_id": "gitsr/HighwayOffRamp-v0", "env_kwargs": {"w_success": 0.0}, "seed": 7000, "episodes": 4}


@pytest.fixture(scope="module")
def claims():
    return load_script("claims")


def write(folder, name, seed_means, **same):
    """One file per seed, 4 episodes each: success the seed's mean, speed 10 + the mean, no collision."""
    folder.mkdir(parents=True, exist_ok=True)
    for k, m in enumerate(seed_means):
        episodes = [{"success_rate": m, "collisions": 0.0, "mean_speed": 10.0 + m, "return": 100.0 * m}] * 4
        (folder / f"{name}-seed{k}.json").write_text(json.dumps({**SAME, **same, "per_episode": episodes}))


def test_the_table_has_the_seeds_means_and_holm_over_every_test(claims, tmp_path, capsys):
    good, bad = [0.9, 0.95, 1.0], [0.2, 0.3, 0.25]
    write(tmp_path / "a", "good", good)
    write(tmp_path / "b", "bad", bad)
    write(tmp_path / "c", "same", bad)
    assert claims.main(["--method", f"good={tmp_path}/a/*.json", "--method", f"bad={tmp_path}/b/*.json",
                        "--method", f"same={tmp_path}/c/*.json"]) == 0
    out = capsys.readouterr().out
    assert "seeds per method: good 3, bad 3, same 3" in out and "from seed 7000" in out
    rows = {tuple(c.strip() for c in line.split("|")[1:3]): [c.strip() for c in line.split("|")[3:-1]]
            for line in out.splitlines() if " vs " in line}
    # every pair (3), every metric (4); collisions are 0 everywhere, and Welch's p of 1 stays in the family
    assert len(rows) == 12
    # the family, in the table's order: the pairs as the methods are given, then the metrics
    def metrics(means):
        return [means, [0.0] * len(means), [10.0 + m for m in means], [100.0 * m for m in means]]

    raw = [welch(x, y)[1] for a, b in [(good, bad), (good, bad), (bad, bad)] for x, y in zip(metrics(a), metrics(b))]
    assert "Holm-Bonferroni over the 12 tests" in out
    adjusted = holm(raw)
    cells = [rows[(pair, metric)][:2] for pair in ("good vs bad", "good vs same", "bad vs same")
             for metric in ("success rate", "collisions / episode", "mean CAV speed (m/s)", "return")]
    assert cells == [[f"{p:.3f}", f"{q:.3f}"] for p, q in zip(raw, adjusted)]
    assert adjusted[0] > raw[0]  # the correction is there: 12 tests, each p multiplied up
    assert rows[("good vs bad", "success rate")][-1] == "*" and rows[("bad vs same", "success rate")][-1] == ""


def test_only_the_pairs_asked_for(claims, tmp_path, capsys):
    write(tmp_path / "a", "x", [0.5, 0.6])
    write(tmp_path / "b", "y", [0.5, 0.7])
    write(tmp_path / "c", "z", [0.1, 0.2])
    out_file = tmp_path / "out" / "claims.md"
    assert claims.main(["--method", f"x={tmp_path}/a/*", "--method", f"y={tmp_path}/b/*", "--method",
                        f"z={tmp_path}/c/*", "--compare", "x:z", "--output", str(out_file)]) == 0
    text = out_file.read_text()
    assert "| x vs z |" in text and "| x vs y |" not in text and "| y vs z |" not in text
    assert capsys.readouterr().out == ""


def test_files_on_other_episodes_and_bad_arguments_are_named(claims, tmp_path):
    write(tmp_path / "a", "x", [0.5, 0.6])
    write(tmp_path / "b", "y", [0.5, 0.7], seed=8000)
    with pytest.raises(SystemExit, match=r"y-seed0.json and .*x-seed0.json are not the same episodes: seed 8000 vs 7000"):
        claims.main(["--method", f"x={tmp_path}/a/*", "--method", f"y={tmp_path}/b/*"])
    with pytest.raises(SystemExit, match="no file matches"):
        claims.main(["--method", f"x={tmp_path}/a/*", "--method", f"y={tmp_path}/nothing/*"])
    with pytest.raises(SystemExit, match="NAME=GLOB"):
        claims.main(["--method", f"{tmp_path}/a/*"])
    with pytest.raises(SystemExit, match="given twice"):
        claims.main(["--method", f"x={tmp_path}/a/*", "--method", f"x={tmp_path}/a/*"])
    with pytest.raises(SystemExit, match="two different methods"):
        claims.main(["--method", f"x={tmp_path}/a/*", "--method", f"z={tmp_path}/a/*", "--compare", "x:w"])
    (tmp_path / "bad.json").write_text(json.dumps({**SAME, "per_episode": [{"success_rate": 1.0}]}))
    with pytest.raises(SystemExit, match="no per_episode list"):
        claims.main(["--method", f"x={tmp_path}/bad.json", "--method", f"y={tmp_path}/a/*"])
