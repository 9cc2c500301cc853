"""Whether a run's critics agree on actions, from the policy checkpoints of a tiny real run."""

import json
import os
import shutil

import numpy as np
import pytest

from conftest import run_module, tiny
from gac_dmc.agents import RRS, TD3
from gac_dmc.stats import agreement, pair_means


def test_agreement_is_one_for_critics_apart_by_a_constant_and_minus_one_for_mirrored():
    rng = np.random.default_rng(0)
    base, grads = rng.normal(size=(4, 8)), rng.normal(size=(4, 3))
    q = np.stack([base, base + 50.0, -base])  # [critics, states, actions]
    a = agreement(q, np.stack([grads, 2 * grads, -grads]))
    np.testing.assert_allclose(a["correlation"], [[1, 1, -1], [1, 1, -1], [-1, -1, 1]], atol=1e-12)
    np.testing.assert_allclose(a["grad_cosine"], a["correlation"], atol=1e-12)
    np.testing.assert_allclose(a["spread"], [base.std(-1).mean()] * 3)
    np.testing.assert_allclose(a["grad_norm"][1], 2 * a["grad_norm"][0])


def test_pair_means_split_pairs_within_and_across_groups():
    matrix = np.array([[1.0, 0.5, 0.1, 0.2], [0.5, 1.0, 0.3, 0.4],
                       [0.1, 0.3, 1.0, 0.7], [0.2, 0.4, 0.7, 1.0]])
    assert pair_means(matrix, ["a", "a", "b", "b"]) == pytest.approx((0.6, 0.25))
    within, across = pair_means(matrix, ["all"] * 4)
    assert within == pytest.approx(np.mean([0.5, 0.1, 0.2, 0.3, 0.4, 0.7])) and np.isnan(across)


def test_rrs_groups_its_critics_by_head_and_others_are_one_group():
    assert tiny(RRS, reward_shifts=(-0.5, 0.0, 0.5)).critic_groups() == [
        "shift -0.5", "shift -0.5", "shift +0", "shift +0", "shift +0.5", "shift +0.5"]
    assert tiny(TD3).critic_groups() == ["all", "all"]


def _critic_agreement(*flags):
    return run_module("gac_dmc.critic_agreement", *flags)


@pytest.mark.slow
def test_critic_agreement_measures_every_policy_checkpoint(tiny_run, tmp_path):
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    proc = _critic_agreement(f"--workdir={workdir}", "--states=6", "--actions=4")
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    path = os.path.join(workdir, "plots", "critic_agreement.json")
    assert lines[-1] == path and lines[0].startswith("step | spread all | corr within")
    with open(path) as f:
        report = json.load(f)
    assert [r["step"] for r in report["rows"]] == [0, 400, 800, 1200]
    for row in report["rows"]:
        assert row["groups"] == ["all", "all"] and len(row["q_mean"]) == 2 and row["states"] == 6
        assert np.allclose(np.diag(row["grad_cosine"]), 1.0)
        assert row["correlation"][0][1] == pytest.approx(row["correlation_within"])
        assert row["correlation_across"] is None and row["grad_cosine_across"] is None
    assert os.listdir(os.path.join(workdir, "plots")) == ["critic_agreement.json"]
    proc = _critic_agreement(f"--workdir={workdir}", "--step=800", "--states=600", "--actions=4")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == os.path.join(
        workdir, "plots", "critic_agreement_800.json")
    with open(os.path.join(workdir, "plots", "critic_agreement_800.json")) as f:
        assert json.load(f)["rows"][0]["states"] == 500  # all of an episode: 1000 / action repeat
    assert sorted(os.listdir(os.path.join(workdir, "plots"))) == [
        "critic_agreement.json", "critic_agreement_800.json"]


@pytest.mark.slow
def test_critic_agreement_of_a_missing_step_is_one_line(tiny_run):
    proc = _critic_agreement(f"--workdir={tiny_run}", "--step=500")
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        "gac_dmc.critic_agreement: error: no policy checkpoint at step 500; there are: "
        "0, 400, 800, 1200"]
