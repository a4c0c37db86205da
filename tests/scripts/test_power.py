"""scripts/power.py on a hand-made results.csv with known answers."""

import pytest

from . import load_script


@pytest.fixture(scope="module")
def power():
    return load_script("power")


def test_the_seeds_to_detect_each_pairs_difference_at_both_levels(power, tmp_path, capsys):
    path = tmp_path / "results.csv"
    path.write_text("method,seeds,success rate,return\n"
                    "gitsr,5,0.600 ± 0.100,10.0 ± 2.0\n"  # success: d = 1 against madqn (equal spreads)
                    "madqn,5,0.500 ± 0.100,10.0 ± 2.0\n"  # return: no difference
                    "sumo (reference),-,1.000 ± 0.000,20.0 ± 1.0\n")
    assert set(power.read_table(path)) == {"gitsr", "madqn"}  # the reference row has no seeds
    assert power.main([str(path), "--tests", "24"]) == 0
    out = capsys.readouterr().out
    # d = 1 at power 0.8: 17 a side at 0.05 (Student's exact, Cohen 1988); a stricter level needs more
    row = next(line for line in out.splitlines() if line.startswith("| gitsr vs madqn | success rate |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[2:5] == ["+0.100", "0.100 (5), 0.100 (5)", "1.00"] and cells[5] == "17" and int(cells[6]) > 17
    assert "| gitsr vs madqn | return | +0.000 |" in out and "more than 10000 | more than 10000 |" in out
    assert "| 1.0 | 17 |" in out
    assert not any("madqn_transformer" in line for line in out.splitlines())  # a pair with a method not there
    with pytest.raises(SystemExit, match="--tests must be at least 1"):
        power.main([str(path), "--tests", "0"])
    (tmp_path / "empty.csv").write_text("method,seeds,success rate\nkeep (reference),-,0.1 ± 0.0\n")
    with pytest.raises(SystemExit, match="no method with a spread"):
        power.main([str(tmp_path / "empty.csv"), "--tests", "3"])

