"""Every numeric argument of both tasks and of Departure: finite, of its kind and in range, refused in one
line naming it before any road is built or SUMO started (NaN passes every ``x <= 0`` test and hangs libsumo)."""

import inspect
import math
import subprocess
import sys

import pytest

from gitsr.envs import Departure, HighwayMergeEnv, HighwayOffRampEnv
from gitsr.envs.arguments import Number, check_number

TASKS = {"offramp": HighwayOffRampEnv, "merge": HighwayMergeEnv}


def _numeric_parameters(cls) -> set[str]:
    sig = inspect.signature(cls)  # the constructor's: every field of the task's configuration
    return {name for name, p in sig.parameters.items() if any(t in str(p.annotation) for t in ("int", "float"))}


@pytest.mark.parametrize("task", TASKS)
def test_every_numeric_argument_has_a_rule(task):
    cls = TASKS[task]
    assert _numeric_parameters(cls) == set(cls.Config.numbers())


def _bad_values(rule: Number):
    yield from (math.nan, math.inf, -math.inf, "1", True)
    if rule.low > -math.inf:
        yield rule.low if rule.low_open else rule.low - 1
    if rule.high < math.inf:
        yield rule.high + 1
    if rule.integer:
        yield 2.5
    if not rule.optional:
        yield None


CASES = [(task, name, value) for task, cls in TASKS.items() for name, rule in cls.Config.numbers().items()
         for value in _bad_values(rule)]


@pytest.mark.parametrize("task, name, value", CASES, ids=[f"{t}-{n}-{v!r}" for t, n, v in CASES])
def test_a_bad_number_is_refused_naming_it_before_anything_is_built(task, name, value, tmp_path):
    rule = TASKS[task].Config.numbers()[name]
    if rule.each:
        value = [value]
    cache = tmp_path / "networks"
    with pytest.raises(ValueError, match=rf"^{name}(\[0\])? must be ") as err:
        TASKS[task](**{name: value}, network_cache=cache)
    assert "\n" not in str(err.value) and repr(value if not rule.each else value[0]) in str(err.value)
    assert not cache.exists()  # refused before netconvert ran (and so before SUMO could start)


def test_a_scalar_for_a_list_and_a_list_for_a_scalar_are_refused():
    with pytest.raises(ValueError, match="exits must be a list of numbers"):
        HighwayOffRampEnv(exits=250.0)
    with pytest.raises(ValueError, match=r"n_hdvs must be an integer >= 0, got \[1, 2\]"):
        HighwayOffRampEnv(n_hdvs=[1, 2])


def test_depart_speeds_above_the_speed_limit_are_refused():
    for cls in TASKS.values():
        with pytest.raises(ValueError, match="cav_depart_speed must be at most v_max=20"):
            cls(v_max=20.0, cav_depart_speed=21.0)


@pytest.mark.parametrize("field, value", [("index", 1.5), ("index", -1), ("time", math.nan), ("time", -0.5),
                                          ("lane", 1.0), ("x", math.inf), ("speed", math.nan), ("speed", -1.0)])
def test_departure_numbers_are_checked_where_it_is_made(field, value):
    with pytest.raises(ValueError, match=rf"Departure\('cav', \.\.\.\): {field} must be "):
        Departure(**{"kind": "cav", "index": 0, field: value})
    with pytest.raises(ValueError, match="kind must be 'cav' or 'hdv'"):
        Departure("car", 0)


def test_check_number_accepts_numpy_numbers_and_converts():
    import numpy as np

    assert check_number("a", np.int64(3), Number(integer=True)) == 3
    assert check_number("a", np.float32(0.5), Number(low=0.0, low_open=True)) == 0.5
    assert check_number("a", 2, Number()) == 2.0 and isinstance(check_number("a", 2, Number()), float)


@pytest.mark.parametrize("env, kwargs, message", [
    ("gitsr/HighwayOffRamp-v0", '{"cav_depart_speed": NaN}', "cav_depart_speed must be a finite number >= 0, got nan"),
    ("gitsr/HighwayMerge-v0", '{"v_max": NaN}', "v_max must be a finite number > 0, got nan"),
    ("gitsr/HighwayOffRamp-v0", '{"exits": [NaN, 300]}', "exits[0] must be a finite number > 0, got nan"),
    ("gitsr/HighwayMerge-v0", '{"step_length": Infinity}',
     "step_length must be a finite number >= 0.001 and <= 60, got inf"),
])
def test_nan_on_the_command_line_is_one_line_not_a_hang_or_a_crash(env, kwargs, message, tmp_path):
    # these hung inside libsumo's step, crashed SUMO (exit 139) or failed deep inside netconvert
    proc = subprocess.run([sys.executable, "-m", "gitsr.cli", "evaluate", "--policy", "keep", "--episodes", "1",
                           "--env", env, "--env-kwargs", kwargs], capture_output=True, text=True, timeout=120,
                          cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines() == [f"gitsr evaluate: error: {message}"]
