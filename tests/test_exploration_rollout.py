"""Exploring with a checkpoint's networks, as the run does or changed, in fresh episodes of a tiny
real run's task."""

import json
import os
import re
import shutil

import pytest

from conftest import run_module


def test_agent_overrides_are_parsed_as_config_values():
    from gac_dmc.config import parse_agent_overrides

    assert parse_agent_overrides("sample_range=2, num_samples=8,greedy=false,name=sac") == {
        "sample_range": 2, "num_samples": 8, "greedy": False, "name": "sac"}
    assert parse_agent_overrides("beta=0.5,target_entropy=None") == {"beta": 0.5,
                                                                     "target_entropy": None}
    with pytest.raises(ValueError, match="field=value"):
        parse_agent_overrides("sample_range")


def _policy(run: str, step: int) -> str:
    return os.path.join(run, "policy", str(step))


@pytest.mark.slow
def test_a_policy_loads_as_another_agent_or_with_changed_fields(tiny_run):
    from gac_dmc.agents import GAC, SAC
    from gac_dmc.policy import load_policy

    gac, _ = load_policy(_policy(tiny_run, 800))
    narrow, _ = load_policy(_policy(tiny_run, 800), {"sample_range": 1, "num_samples": 8})
    sac, _ = load_policy(_policy(tiny_run, 800), {"name": "sac"})
    assert type(gac) is GAC and (gac.sample_range, gac.num_samples) == (7.0, 32)
    assert type(narrow) is GAC and (narrow.sample_range, narrow.num_samples) == (1.0, 8)
    assert type(sac) is SAC
    for agent in (narrow, sac):  # the same networks
        for net in ("actor", "critic"):
            mine, saved = getattr(agent, net).parameters(), getattr(gac, net).parameters()
            assert all(a.equal(b) for a, b in zip(mine, saved, strict=True))


@pytest.mark.slow
@pytest.mark.parametrize("overrides, message", [
    ({"num_samples": 0}, "config.agent.num_samples must be positive, got 0"),
    ({"sample_range": "wide"}, "config.agent.sample_range takes a float, got 'wide'"),
    ({"samples": 4}, "config.agent has no field 'samples'"),
    ({"name": "sac", "num_samples": 8}, "config.agent.num_samples=8 is not read by sac"),
    ({"sample_range": None}, "config.agent.sample_range takes a finite float, got None"),
    ({"beta": float("inf")}, "config.agent.beta takes a finite float, got inf"),
    ({"num_samples": True}, "config.agent.num_samples takes an int, got True"),
    ({"target_entropy": "high"}, "config.agent.target_entropy takes a float, got 'high'"),
    ({"hidden_dims": 64}, "config.agent.hidden_dims is fixed by the run's saved networks"),
    ({"normalize_obs": True}, "config.agent.normalize_obs is fixed by the run's saved networks"),
    ({"name": "td3"}, "td3 cannot act with this run's gac networks: parameter "),
])
def test_changed_fields_are_validated_as_a_config_is(tiny_run, overrides, message):
    from gac_dmc.policy import load_policy

    with pytest.raises(ValueError, match=re.escape(message)):
        load_policy(_policy(tiny_run, 800), overrides)


@pytest.mark.slow
def test_a_none_field_takes_none_or_its_type(tiny_run):
    from gac_dmc.policy import load_policy

    assert load_policy(_policy(tiny_run, 800), {"target_entropy": -3})[0].target_entropy == -3.0
    assert load_policy(_policy(tiny_run, 800), {"target_entropy": None})[0].target_entropy == -6.0


def test_a_saved_config_is_typed_as_the_base_config():
    from gac_dmc.config import base_config, config_to_dict, saved_config

    config = base_config("walker-walk")
    config.agent.hidden_dims = (32, 32)
    config.agent.target_entropy = -3.0
    restored = saved_config(config_to_dict(config))
    assert restored == config and restored.agent.hidden_dims == (32, 32)
    assert restored.agent.get_type("target_entropy") is float
    with pytest.raises(ValueError, match="the saved config's config.agent.num_samples='many' "
                                         "is not an int"):
        saved_config({**config_to_dict(config), "agent": {"num_samples": "many"}})


def _rollout(workdir, *flags):
    return run_module("gac_dmc.exploration_rollout", f"--workdir={workdir}", *flags)


@pytest.mark.slow
def test_rows_per_behaviour_on_the_same_episodes_and_draws(tiny_run, tmp_path):
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    flags = ("--step=800", "--episodes=1", "--from_position=10", "--observation=height",
             "--explore_with=as_run", "--explore_with=name=sac", "--explore_with=as_run")
    proc = _rollout(workdir, *flags)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert lines[0].startswith("walker-walk gac's networks at 800 env steps (step 400 after "
                               "warm-up), 1 training-mode episodes per row")
    path = os.path.join(workdir, "plots", "exploration_rollout_800.json")
    assert lines[-1] == path
    with open(path) as f:
        report = json.load(f)
    gac, sac, again = report["rows"]
    assert [r["agent"] for r in report["rows"]] == ["gac", "sac", "gac"]
    assert gac["explore"]["beta_t"] == 1.0  # beta 1, epoch 0 at 400 env steps after warm-up
    assert 0 <= gac["explore"]["pi_e_entropy"] <= 3.466  # at most log(32)
    assert "explore" not in sac and lines[3].split()[-3:] == ["-", "-", "-"]
    assert again == gac  # each row from the same seed, on the same episode
    assert len(gac["late_returns"]) == len(gac["observed_means"]) == 1
    versus_sac, versus_itself = report["paired_differences"]
    late = sac["late_returns"][0] - gac["late_returns"][0]
    assert versus_sac["late_returns"] == pytest.approx([late, late, late])
    assert versus_itself["observed_means"] == [0.0, 0.0, 0.0]
    assert lines[-2] == ("as_run minus as_run, paired over episodes (95% bootstrap): return from "
                         "step 10 +0 [+0, +0]; height from step 10 +0 [+0, +0]")
    assert gac["returns"] != sac["returns"]
    assert gac["episodes"] == 1 and 0 < gac["observed_mean"] <= gac["observed_p99"]


@pytest.mark.slow
@pytest.mark.parametrize("flags, message", [
    (("--step=400", "--explore_with=sample_range"),
     "--explore_with takes as_run or field=value[,field=value] of config.agent, got "
     "'sample_range'"),
    (("--step=0",), "step 0 is in the run's warm-up (its first 400 env steps), where no "
                    "exploration acts yet; pass a later --step (policy checkpoints since: 400, "
                    "800, 1200)"),
    (("--step=400", "--explore_with=pi_e_from=reward"),
     "--explore_with=pi_e_from=reward: with agent.pi_e_from=reward, pi_E starts at the first "
     "update on a reward, which a policy checkpoint does not record; add pi_e_from=warmup to "
     "count beta_t's epochs from the end of warm-up"),
])
def test_what_cannot_be_explored_is_refused_in_one_line_writing_nothing(tiny_run, tmp_path,
                                                                          flags, message):
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    proc = _rollout(workdir, *flags)
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [f"gac_dmc.exploration_rollout: error: {message}"]
    assert not os.path.exists(os.path.join(workdir, "plots"))


def test_frozen_statistics_stay_as_loaded_while_exploring():
    import numpy as np

    from gac_dmc.agents import GAC

    agent = GAC(3, 2, hidden_dims=(8, 8), normalize_obs=True)
    agent.act(np.ones(3, np.float32), "explore", 0)
    agent.statistics_frozen = True
    agent.act(np.zeros(3, np.float32), "explore", 0)
    assert agent.obs_norm.count == 1
