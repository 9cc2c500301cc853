import os

import numpy as np
import pytest

from conftest import assert_same
from gac_dmc.checkpointing import (CheckpointError, CheckpointStore, restore_path,
                                   tree_differences)


def tree():
    return {"net": {"w": np.arange(6, dtype=np.float32).reshape(2, 3),
                    "layer.0.bias": np.ones(2, np.float64)},
            "empty_opt": {}, "empty_replay": np.zeros((0, 4), np.float32),
            "rng": np.arange(5, dtype=np.uint8), "count": 3, "name": "x", "none": None,
            "big": str(2 ** 100), "mixed": [1, np.int64(2), {"a": 0.5}]}


def test_round_trip_keeps_values_dtypes_and_structure(tmp_path):
    store = CheckpointStore(str(tmp_path / "ck"))
    store.save(7, tree(), {"config": {"seed": 1}})
    restored, meta = store.restore(7)
    assert_same(tree(), restored)
    assert meta == {"config": {"seed": 1}}


def test_tree_differences_are_bitwise_and_name_the_keys_only_one_tree_has(tmp_path):
    store = CheckpointStore(str(tmp_path / "ck"))
    store.save(7, tree(), {})
    restored = store.restore(7)[0]
    assert tree_differences(tree(), restored) == ([], [], [])
    other = tree()
    other["net"]["w"][0, 0] = -0.0  # equal as a number, not as bits
    other["rng"] = other["rng"].astype(np.int8)
    other["mixed"][2]["a"] = 0.25
    other["count"] = 3.0
    del other["name"]
    other["net"]["extra"] = np.zeros(1)
    assert tree_differences(restored, other) == (
        ["net/w", "rng", "count", "mixed/2/a"], ["name"], ["net/extra"])


def test_keeps_only_the_newest_and_never_lists_unfinished_steps(tmp_path):
    store = CheckpointStore(str(tmp_path / "ck"), max_to_keep=2)
    for step in (10, 20, 30):
        store.save(step, tree(), {})
    os.makedirs(tmp_path / "ck" / "40.orbax-checkpoint-tmp")
    assert store.steps() == [20, 30]


def test_a_folder_that_is_no_checkpoint_is_reported(tmp_path):
    (tmp_path / "junk").mkdir()
    with pytest.raises(CheckpointError, match="not a gac_dmc checkpoint"):
        restore_path(str(tmp_path / "junk"))


def test_a_policy_saved_before_later_config_fields_still_loads(tmp_path):
    """Checkpoint metadata written before fields such as warmup_actions or bf16 existed loads
    with those fields at their defaults, which is what the run used."""
    from gac_dmc.agents import make_agent
    from gac_dmc.config import base_config, config_to_dict
    from gac_dmc.policy import load_policy

    config = base_config()
    agent = make_agent(config.agent, 24, 6, device="cpu", seed=0)
    old = config_to_dict(config)
    for field in ("warmup_actions", "init", "bf16", "target_pessimism"):
        del old["agent"][field]
    old["agent"]["target_min"] = True
    store = CheckpointStore(str(tmp_path / "policy"))
    store.save(0, agent.policy_state(), {"config": old, "obs_dim": 24, "act_dim": 6})
    store.close()
    loaded, _ = load_policy(str(tmp_path / "policy" / "0"))
    obs = np.zeros(24, np.float32)
    np.testing.assert_array_equal(loaded.act(obs, "eval")[0], agent.act(obs, "eval")[0])
