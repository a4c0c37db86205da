"""gitsr tune's config: every bad value a one-line error before Tune starts; the best recipe as gitsr fit reads it.
(The search itself runs on a real cluster in test_cluster.py.)"""

import pytest
import yaml

from gitsr.experiments.search import SearchConfig, _read_validations, best_recipe, check_search

BASE = {"name": "s", "recipe": "madqn", "space": {"model.optimizer.init_args.lr": {"loguniform": [1.0e-4, 1.0e-3]}},
        "overrides": {"trainer.max_epochs": 20}}


def load(tmp_path, **changes):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({**BASE, **changes}))
    return SearchConfig.from_yaml(path)


@pytest.mark.parametrize("changes, match", [
    ({"space": {"model.gamma": {"normal": [0, 1]}}}, "space model.gamma: unknown distribution 'normal'"),
    ({"space": {"model.gamma": {"uniform": [0.9, 0.5]}}}, r"uniform needs low < high, got \[0.9, 0.5\]"),
    ({"space": {"model.optimizer.init_args.lr": {"loguniform": [0, 1]}}}, "loguniform needs low < high and low > 0"),
    ({"space": {"data.batch_size": {"choice": []}}}, "choice takes a non-empty list"),
    ({"space": {"data.batch_size": [32, 64]}}, "a mapping of one distribution to its arguments"),
    ({"space": {}}, "space must be a non-empty mapping"),
    ({"metric": "speed"}, "metric is not one of"),
    ({"reduction_factor": 1}, "reduction_factor is not valid: 1"),
    ({"recipe": "nope"}, "no recipe 'nope'"),
    ({"validation": {"monitor": "return"}}, r"validation \['monitor'\]: the search sets these itself"),
    ({"overrides": {"model.optimizer.init_args.lr": 0.1, "trainer.max_epochs": 20}}, "both searched"),
    ({"seeds": [0, 1]}, r"unknown keys \['seeds'\]"),
])
def test_bad_search_files_are_one_line(changes, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        load(tmp_path, **changes)


def test_a_space_key_gitsr_fit_does_not_take_is_named_before_tune_starts(tmp_path):
    check_search(load(tmp_path))  # the valid one passes
    with pytest.raises(ValueError, match=r"space model.nope=1: .*nope"):
        check_search(load(tmp_path, space={"model.nope": {"choice": [1, 2]}}))
    with pytest.raises(ValueError, match=r"space data.batch_size='big'"):
        check_search(load(tmp_path, space={"data.batch_size": {"choice": [32, "big"]}}))


def test_the_best_recipe_is_the_recipe_with_the_values_nested(tmp_path):
    cfg = load(tmp_path, space={"model.optimizer.init_args.lr": {"choice": [1.0e-3]}, "data.batch_size": {"choice": [64]}})
    text = best_recipe(cfg, {"model.optimizer.init_args.lr": 1.0e-3, "data.batch_size": 64}, 0.75)
    assert text.startswith("# The best sample of gitsr tune search 's': val/success_rate 0.75 (max)")
    recipe = yaml.safe_load(text)
    assert recipe["model"]["optimizer"]["init_args"]["lr"] == 1.0e-3 and recipe["data"]["batch_size"] == 64
    assert recipe["model"]["q_network"]["class_path"] == "gitsr.models.QNetwork"  # the recipe's own, kept
    assert recipe["trainer"]["max_epochs"] == 20  # the search's overrides too


def test_validations_are_read_line_by_line_never_a_half_written_one(tmp_path):
    log = tmp_path / "validation.jsonl"
    assert _read_validations(log, 0) == []
    log.write_text('{"episode": 2, "val/return": 1.0}\n{"episode": 4, "val/ret')
    assert _read_validations(log, 0) == [{"episode": 2, "val/return": 1.0}]
    log.write_text('{"episode": 2, "val/return": 1.0}\n{"episode": 4, "val/return": 2.0}\n')
    assert _read_validations(log, 1) == [{"episode": 4, "val/return": 2.0}]


def test_the_shipped_search_is_valid():
    cfg = SearchConfig.from_yaml("search_quick")
    check_search(cfg)
    assert cfg.max_episodes == 300 and cfg.recipe == "quick"
