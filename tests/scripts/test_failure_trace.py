"""scripts/failure_trace.py's table on hand-made records with known answers (no SUMO)."""

from . import load_script


def test_the_failure_trace_table_averages_cavs_and_skips_those_with_no_vehicle_beside():
    module = load_script("failure_trace")
    row = {"steps": 10, "speed": 8.0, "beside": 20.0, "allowed": 0.0, "chose": 0.3, "refused": 0.1, "accelerate": 0.2,
           "decelerate": 0.6}
    results = {"succeeded": [dict(row, speed=18.0, beside=float("nan"), allowed=0.5)],
               "failed": [row, dict(row, steps=20, speed=6.0, beside=22.0)]}
    lines = module.table(results, 100.0).splitlines()
    assert lines[2] == "| succeeded | 1 | 10.0 | 18.0 | nan | 0.50 | 0.30 | 0.10 | 0.20 | 0.60 |"  # nobody beside: no speed
    assert lines[3] == "| failed | 2 | 15.0 | 7.0 | 21.0 | 0.00 | 0.30 | 0.10 | 0.20 | 0.60 |"
    assert module.table({"succeeded": [], "failed": []}, 50.0).splitlines()[2] == "| succeeded | 0 |" + " - |" * 8
