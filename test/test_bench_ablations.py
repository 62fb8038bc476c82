"""bench/ablations.py: every suite's variants are valid recipes, and each changes only what it says."""
import copy

import pytest
import yaml

from gvdepth_core.training import TrainConfig

from conftest import load_bench

BENCH = load_bench("ablations")


@pytest.mark.parametrize("suite", sorted(BENCH.SUITES))
def test_every_variant_of_a_suite_is_a_valid_recipe(suite):
    base_path, _, variants = BENCH.SUITES[suite]
    base = yaml.safe_load(base_path.read_text())
    for name, (describe, change) in variants.items():
        cfg = change(copy.deepcopy(base))
        assert describe and isinstance(cfg, dict), name
        TrainConfig.from_dict({**cfg, "steps": 10, "validation": []})  # raises on a bad key or range


def suite_configs(suite: str) -> dict[str, dict]:
    """Each variant of ``suite`` as the config dict it trains."""
    base_path, _, variants = BENCH.SUITES[suite]
    base = yaml.safe_load(base_path.read_text())
    return {name: change(copy.deepcopy(base)) for name, (_, change) in variants.items()}


def test_the_final_model_probes_change_one_thing_each_from_the_final_model():
    configs = suite_configs("final_model")
    reference = configs["continue"]
    assert reference["init"] == "runs/gvdepth_lite0_stereo_long/final_mean.pt" and reference["lr"] == 1.0e-5
    changed = {name: {k for k in set(cfg) | set(reference) if cfg.get(k) != reference.get(k)}
               for name, cfg in configs.items()}
    assert changed == {"continue": set(), "narrow": {"aspect_range"}, "continue_seed8": {"seed"},
                       "narrow_seed8": {"aspect_range", "seed"}, "continue_seed9": {"seed"},
                       "narrow_seed9": {"aspect_range", "seed"}, "colour": {"photometric"},
                       "colour_seed8": {"photometric", "seed"}, "screened": {"data"},
                       "screened_seed8": {"data", "seed"}, "screened_seed9": {"data", "seed"},
                       "screened_narrow": {"data", "aspect_range"}, "screened_wide": {"data"},
                       "screened_wide_seed8": {"data", "seed"}, "screened_wide_seed9": {"data", "seed"},
                       "screened_tall": {"data"}, "screened_tall_seed8": {"data", "seed"},
                       "screened_tall_seed9": {"data", "seed"}}
    # screened: every LiDAR entry drops its hidden returns, nothing else in the entries moves
    for entry, before in zip(configs["screened"]["data"], reference["data"]):
        lidar = before["format"] != "synthetic"
        assert entry == ({**before, "drop_hidden_returns": True} if lidar else before)
    for entry, before in zip(configs["screened_wide"]["data"], reference["data"]):
        lidar = before["format"] != "synthetic"
        assert entry == ({**before, "drop_hidden_returns": {"window_px": 8}} if lidar else before)
    for entry, before in zip(configs["screened_tall"]["data"], reference["data"]):
        assert entry == ({**before, "drop_hidden_returns": {"rows_above_px": 8}}
                         if before["format"] != "synthetic" else before)


def test_a_table_names_the_commit_of_each_row_when_rows_were_added_later():
    one = {"a": {"commit": "1111111"}, "b": {"commit": "1111111"}}
    assert BENCH.measured_at(one, "9999999") == "at commit 1111111"
    assert BENCH.measured_at({"a": {}}, "9999999") == "at commit 9999999"  # stored before rows kept a commit
    added = {**one, "c": {"commit": "2222222"}, "d": {}}
    assert BENCH.measured_at(added, "1111111") == "at commits 1111111 (a, b, d), 2222222 (c)"


def test_the_scale_probes_start_from_the_candidate_and_change_only_the_views():
    configs = suite_configs("scales")
    reference = configs["continue"]
    assert reference["init"] == "runs/gvdepth_lite0_screened_long/final_mean.pt" and reference["lr"] == 1.0e-5
    changed = {name: {k: cfg[k] for k in set(cfg) | set(reference) if cfg.get(k) != reference.get(k)}
               for name, cfg in configs.items()}
    assert changed == {"continue": {}, "crops": {"crop_range": [0.45, 1.0]},
                       "scales": {"crop_range": [0.45, 1.0], "height_range": [128, 224]}}


def test_the_spread_over_heights_is_the_largest_over_the_smallest_and_a_set_without_heights_shows_a_dash():
    row = {"a": {"by_height": {"128": 0.2, "192": 0.1, "256": 0.11, "native": 0.15}}, "b": {"fused": 0.1}}
    assert BENCH.spread_cell(row, ("a", "b")) == "2.00× (0.100-0.200); -"
