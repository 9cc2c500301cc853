"""The critics against the returns that followed, from a full checkpoint of a tiny real run."""

import json
import os
import shutil

import numpy as np
import pytest

from conftest import run_module
from gac_dmc.agents import gac
from gac_dmc.critic_bias import by_position, discounted_returns


def test_discounted_returns_sum_the_rest_of_the_episode_and_the_tail():
    reward = np.array([1.0, 0.0, 2.0])
    g = discounted_returns(reward, 0.5, tail=8.0)
    np.testing.assert_allclose(g, [1 + 0.25 * 2 + 0.125 * 8, 2 * 0.5 + 0.25 * 8, 2 + 0.5 * 8])


def test_rows_split_by_position_and_share_the_reward():
    position = np.array([0, 1, 2, 0, 1, 2])
    reward = np.array([3.0, 1.0, 0.0, 3.0, 1.0, 0.0])
    q = np.stack([np.arange(6.0), np.arange(6.0) + 2])  # two critics
    returns, returns_min = np.zeros(6), np.full(6, -1.0)
    rows = by_position(q, returns, returns_min, reward, position)
    assert [r["steps"] for r in rows] == ["0", "1-9"]
    assert [r["transitions"] for r in rows] == [2, 4]
    assert [r["reward_share"] for r in rows] == [0.75, 0.25]
    assert rows[0]["q_mean"] == np.mean([1.0, 4.0]) and rows[0]["q_min"] == np.mean([0.0, 3.0])
    assert rows[0]["bias_mean"] == 2.5 and rows[0]["bias_min"] == 1.5 + 1.0


def test_each_critic_group_is_set_beside_the_returns_of_its_own_bootstrap():
    from gac_dmc.critic_bias import format_report

    position, reward = np.array([0, 1]), np.array([1.0, 1.0])
    q = np.array([[1.0, 2.0], [3.0, 4.0], [10.0, 20.0]])  # critics 0 and 1 form one group
    groups = {"a": (np.array([0, 1]), np.array([1.0, 1.0])), "b": (np.array([2]), np.zeros(2))}
    rows = by_position(q, np.zeros(2), np.zeros(2), reward, position, groups)
    assert [r["bias_by_group"] for r in rows] == [{"a": 1.0, "b": 10.0}, {"a": 2.0, "b": 20.0}]
    assert "bias_by_group" not in by_position(q, np.zeros(2), np.zeros(2), reward, position)[0]
    assert "explore" not in by_position(q, np.zeros(2), np.zeros(2), reward, position)[0]
    report = {"task": "t", "agent": "rrs", "step": 1, "episodes": 1, "gamma": 0.9,
              "episode_return_mean": 2.0, "rows": rows}
    lines = format_report(report).splitlines()
    assert lines[-4:] == ["Q mean - G of each critic group:",
                          f"{'agent steps':>12} {'a':>12} {'b':>12}",
                          f"{'0':>12} {1:>12.4g} {10:>12.4g}", f"{'1-9':>12} {2:>12.4g} {20:>12.4g}"]


def test_exploration_numbers_are_averaged_by_position():
    from gac_dmc.critic_bias import format_report

    position, reward = np.array([0, 1, 2, 0]), np.ones(4)
    q = np.zeros((2, 4))
    explore = {"pi_e_entropy": np.array([1.0, 2.0, 4.0, 3.0]), "beta_t": np.full(4, 5.0)}
    rows = by_position(q, np.zeros(4), np.zeros(4), reward, position, explore=explore)
    assert [r["explore"] for r in rows] == [{"pi_e_entropy": 2.0, "beta_t": 5.0},
                                            {"pi_e_entropy": 3.0, "beta_t": 5.0}]
    report = {"task": "t", "agent": "gac", "step": 9, "episodes": 2, "gamma": 0.9,
              "episode_return_mean": 2.0, "rows": rows, "explore_step": 4}
    assert format_report(report).splitlines()[-4:] == [
        "exploring at these states as at the checkpoint (step 4 after warm-up):",
        f"{'agent steps':>12} {'pi_e_entropy':>12} {'beta_t':>12}",
        f"{'0':>12} {2:>12.4g} {5:>12.4g}", f"{'1-9':>12} {3:>12.4g} {5:>12.4g}"]


def test_rrs_heads_are_read_without_their_reward_shift():
    import torch

    from conftest import tiny
    from gac_dmc.agents.rrs import RRS

    agent = tiny(RRS, reward_shifts=(-0.5, 0.0, 0.5), gamma=0.99)
    q = torch.zeros(6, 4)  # 3 heads of 2 critics
    expected = torch.tensor([50.0, 50.0, 0.0, 0.0, -50.0, -50.0])[:, None].expand(6, 4)
    torch.testing.assert_close(agent.task_q(q), expected)


def test_critic_bias_without_a_run_folder_is_one_line(tmp_path):
    proc = _critic_bias(f"--workdir={tmp_path / 'nothing'}")
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        f"gac_dmc.critic_bias: error: no run folder at {tmp_path / 'nothing'}"]


def _critic_bias(*flags):
    return run_module("gac_dmc.critic_bias", *flags)


@pytest.mark.slow
def test_critic_bias_of_the_newest_full_checkpoint(tiny_run, tmp_path):
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    proc = _critic_bias(f"--workdir={workdir}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert lines[0].startswith("walker-walk gac at 1200 env steps: last 1 training episodes")
    path = os.path.join(workdir, "plots", "critic_bias_1200.json")
    assert lines[-1] == path
    with open(path) as f:
        report = json.load(f)
    assert report["episodes"] == 1 and report["gamma"] == 0.99 and report["alpha"] > 0
    assert [r["steps"] for r in report["rows"]] == ["0", "1-9", "10-49", "50-199", "200-"]
    assert sum(r["transitions"] for r in report["rows"]) == 500  # walker: 1000 env steps
    assert sum(r["reward_share"] for r in report["rows"]) == pytest.approx(1.0)
    with open(os.path.join(workdir, "config.json")) as f:
        config = json.load(f)
    assert report["explore_step"] == 1200 - config["warmup_steps"]
    beta_t = gac.beta_t(config["agent"]["beta"], report["explore_step"],
                        config["agent"]["epoch_env_steps"])
    for r in report["rows"]:
        assert r["bias_mean"] == pytest.approx(r["q_mean"] - r["return"])
        assert r["q_min"] <= r["q_mean"]
        assert r["explore"]["beta_t"] == beta_t
        assert 0 <= r["explore"]["pi_e_entropy"] <= np.log(config["agent"]["num_samples"]) + 1e-6
        assert 0 <= r["explore"]["pi_e_rank"] <= config["agent"]["num_samples"] - 1
    assert len(lines) == 2 + 2 * (len(report["rows"]) + 1) + 1
    assert lines[2 + len(report["rows"])] == (
        f"exploring at these states as at the checkpoint (step {report['explore_step']} after "
        f"warm-up):")


@pytest.mark.slow
def test_critic_bias_names_the_checkpoints_there_are(tiny_run):
    proc = _critic_bias(f"--workdir={tiny_run}", "--step=400")
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        "gac_dmc.critic_bias: error: no full checkpoint at step 400; there are: 800, 1200"]

