"""What a run's exploration did, from the replay of a full checkpoint of a tiny real run."""

import json
import os
import shutil

import numpy as np
import pytest

from conftest import run_module
from gac_dmc.stats import window_rows


def test_rows_count_each_episode_in_the_window_where_it_starts():
    action = np.array([[1.0, 0.0], [-1.0, 0.5], [0.5, 0.5], [0.0, 0.0], [0.2, 0.2]])
    reward = np.array([1.0, 2.0, 4.0, 8.0, 16.0])
    position = np.array([0, 1, 2, 0, 1])
    start = position == 0
    window = np.array([0, 0, 1, 1, 1])  # the first episode runs into window 1
    observed = np.array([9.0, 1.0, 3.0, 9.0, 5.0])
    rows = window_rows(action, reward, position, start, window, 1, observed)
    assert [(r["window"], r["episodes"]) for r in rows] == [(0, 1), (1, 1)]
    first, second = rows
    assert first["action_magnitude"] == pytest.approx(np.abs(action[:3]).mean())
    assert first["at_bounds"] == pytest.approx(2 / 6)
    assert first["action_change"] == pytest.approx(np.mean([2.0, 0.5, 1.5, 0.0]))
    assert second["action_change"] == pytest.approx(0.2)  # not from the first episode's end
    assert (first["episode_return"], first["late_return"]) == (7.0, 6.0)
    assert (second["episode_return"], second["late_return"]) == (24.0, 16.0)
    assert first["observed_mean"] == 2.0 and second["observed_mean"] == 5.0
    assert "observed_mean" not in window_rows(action, reward, position, start, window, 1)[0]


def test_a_row_without_late_steps_has_no_late_values():
    position = np.array([0, 1])
    rows = window_rows(np.zeros((2, 1)), np.ones(2), position, position == 0, np.zeros(2, int),
                       5, np.ones(2))
    assert rows[0]["observed_mean"] is None and rows[0]["observed_p99"] is None


def test_each_transition_is_dated_by_the_env_step_of_its_action_after_the_ring_wraps():
    from ml_collections import ConfigDict

    from gac_dmc.policy import FullCheckpoint
    from gac_dmc.replay import ReplayBuffer

    replay = ReplayBuffer(5, 1, 1, seed=0)
    for t in range(8):  # actions at env steps 0, 2, ..., 14; the ring keeps the last five
        replay.add(np.zeros(1), np.zeros(1), float(t), 1.0, np.zeros(1), False)
    full = FullCheckpoint(16, {}, {}, ConfigDict({"action_repeat": 2}), replay, [])
    slots = np.arange(5)
    held = replay.state()["data"]["reward"][slots]  # which addition each slot holds
    np.testing.assert_array_equal(full.acted_at(slots), 2 * held)
    assert sorted(full.acted_at(slots)) == [6, 8, 10, 12, 14]


def test_observation_layout_places_each_named_observation():
    from gac_dmc.envs import make_env, observation_layout

    layout = observation_layout("walker-walk")
    assert list(layout) == ["orientations", "height", "velocity"]
    env = make_env("walker-walk", seed=0)
    obs = env.reset().observation
    assert layout["velocity"].stop == obs.shape[0]
    np.testing.assert_allclose(obs[layout["height"]], [env.physics.torso_height()], rtol=1e-6)


def _report(*flags):
    return run_module("gac_dmc.exploration_report", *flags)


@pytest.mark.slow
def test_exploration_report_of_the_newest_full_checkpoint(tiny_run, tmp_path):
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    proc = _report(f"--workdir={workdir}", "--window=500", "--from_position=10",
                   "--observation=height")
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert lines[0] == ("walker-walk gac at 1200 env steps: 1 complete training episodes in the "
                        "replay (warm-up: the first 400 env steps)")
    path = os.path.join(workdir, "plots", "exploration_1200.json")
    assert lines[-1] == path
    with open(path) as f:
        report = json.load(f)
    (row,) = report["rows"]  # 1000 env steps, the one complete episode, start in window 0
    assert (row["window"], row["episodes"]) == (0, 1)
    assert 0 < row["late_return"] <= row["episode_return"] <= 1000
    assert 0 <= row["at_bounds"] <= 1 and 0 < row["action_magnitude"] <= 1
    assert 0 < row["observed_mean"] <= row["observed_p99"]
    assert lines[2].split()[0] == "0-500"


@pytest.mark.slow
def test_values_past_the_episodes_end_are_null_and_printed_as_a_dash(tiny_run, tmp_path):
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    proc = _report(f"--workdir={workdir}", "--from_position=500", "--observation=height")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.splitlines()[2].split()[-2:] == ["-", "-"]  # 500 agent steps an episode
    with open(os.path.join(workdir, "plots", "exploration_1200.json")) as f:
        (row,) = json.load(f)["rows"]
    assert row["observed_mean"] is None and row["late_return"] == 0.0


@pytest.mark.slow
def test_an_observation_of_several_numbers_is_refused_in_one_line(tiny_run):
    proc = _report(f"--workdir={tiny_run}", "--observation=orientations")
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        "gac_dmc.exploration_report: error: --observation must be one of walker-walk's "
        "one-number observations (height), got 'orientations'"]
