"""metrics/first_reward.json: tiny real trainings on reacher-easy (sparse: reward only with the
finger in the target), run in this process, and its rows in a results CSV."""

import json
import math
import os
import shutil

import numpy as np
import pytest

from conftest import assert_same
from gac_dmc import results
from gac_dmc.checkpointing import CheckpointStore
from gac_dmc.config import base_config, validate
from gac_dmc.train import Trainer
from gac_dmc.workdir import RunPaths, prepare_workdir


def train(workdir: str, num_env_steps: int, agent: str = "gac", seed: int = 3,
          replay_capacity: int = 1_000_000) -> RunPaths:
    """Trains (or resumes) a tiny reacher-easy run to num_env_steps, as the trainer's main does.
    Seed 3 of GAC first scores at env step 678, after the 200 of warm-up."""
    c = base_config("reacher-easy")
    c.seed, c.agent.name, c.agent.hidden_dims, c.agent.bf16 = seed, agent, (32, 32), False
    c.batch_size, c.warmup_steps, c.num_env_steps = 32, 200, num_env_steps
    c.eval_interval = c.checkpoint_interval = 400
    c.keep_checkpoints, c.num_threads, c.log_to_console = 10, 1, False
    c.replay_capacity = replay_capacity
    validate(c)
    paths, lock, changed = prepare_workdir(c, workdir, allow_config_change=True)
    try:
        assert Trainer(c, paths, changed).run() == 0
    finally:
        lock.close()
    return paths


def first_reward_in_replay(paths: RunPaths, step: int) -> tuple[int, int, float]:
    """(env steps, episode, reward) of the first rewarded transition, from the replay buffer of
    the full checkpoint at `step`: one transition per agent step of 2 env steps, in order."""
    replay = CheckpointStore(paths.checkpoints, read_only=True).restore(step)[0]["replay"]
    rewards = replay["data"]["reward"]
    i = int(np.flatnonzero(rewards)[0])
    return 2 * (i + 1), 1 + int(replay["last"][:i].sum()), float(rewards[i])


def test_the_first_reward_is_recorded_once_with_pi_e_and_survives_resume(tmp_path):
    workdir = str(tmp_path / "run")
    paths = train(workdir, 400)  # no reward yet: nothing recorded
    assert not os.path.exists(paths.first_reward)
    os.remove(paths.done)
    train(workdir, 1200)  # resumed with a longer budget, it records the reward when it comes
    record = json.load(open(paths.first_reward))
    env_steps, episode, reward = first_reward_in_replay(paths, 1200)
    assert (record["env_steps"], record["episode"]) == (env_steps, episode) == (678, 1)
    assert np.float32(record["reward"]) == reward > 0 and record["warmup"] is False
    assert set(record) == {"env_steps", "episode", "reward", "warmup", "beta_t", "pi_e_entropy",
                           "pi_e_rank"}
    assert record["beta_t"] == 1.0 and 0 <= record["pi_e_rank"] < 32
    assert 0 <= record["pi_e_entropy"] <= math.log(32)

    # As after a kill -9 between the reward and the next checkpoint, or a resume on other threads
    # that went another way: resumed from before the reward, the rerun drops the record of the
    # discarded history, records the reward of its own and ends bitwise where it ended before.
    expected, _ = CheckpointStore(paths.checkpoints, read_only=True).restore(1200)
    for step in (800, 1200):
        shutil.rmtree(os.path.join(paths.checkpoints, str(step)))
    os.remove(paths.done)
    with open(paths.first_reward, "w") as f:
        json.dump({**record, "env_steps": 1000, "reward": 0.5}, f)  # another history's
    train(workdir, 1200)
    assert json.load(open(paths.first_reward)) == record
    assert_same(expected, CheckpointStore(paths.checkpoints, read_only=True).restore(1200)[0])

    # Resumed from after the reward, the run leaves the record alone.
    before = os.stat(paths.first_reward)
    shutil.rmtree(os.path.join(paths.checkpoints, "1200"))
    os.remove(paths.done)
    train(workdir, 1200)
    after = os.stat(paths.first_reward)
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)

    # A history restored with its reward and no record (a run from before records were kept)
    # gets the record from the replay, without pi_E's state.
    os.remove(paths.first_reward)
    shutil.rmtree(os.path.join(paths.checkpoints, "1200"))
    os.remove(paths.done)
    train(workdir, 1200)
    assert json.load(open(paths.first_reward)) == {
        "env_steps": 678, "episode": 1, "reward": record["reward"], "warmup": False,
        "from_replay": True}


def test_a_reward_only_an_overwritten_start_could_date_is_not_recorded(tmp_path):
    workdir = str(tmp_path / "run")
    paths = train(workdir, 800, replay_capacity=100)  # 400 transitions: the ring holds 300-399
    assert 600 < json.load(open(paths.first_reward))["env_steps"] <= 800  # in what is held
    os.remove(paths.first_reward)  # as a run from before records were kept
    os.remove(paths.done)
    train(workdir, 1200, replay_capacity=100)  # the replay's rewards may not be the first
    assert not os.path.exists(paths.first_reward)


def test_a_reward_in_warm_up_is_recorded_without_diagnostics(tmp_path):
    paths = train(str(tmp_path / "run"), 240, agent="sac", seed=2)
    record = json.load(open(paths.first_reward))
    env_steps, episode, reward = first_reward_in_replay(paths, 240)
    assert record == {"env_steps": env_steps, "episode": episode, "reward": reward,
                      "warmup": True}


def _record_run(workdir, record: dict | None) -> None:
    """A run folder reduced to what first_reward_rows reads."""
    os.makedirs(os.path.join(workdir, "metrics"))
    with open(os.path.join(workdir, "config.json"), "w") as f:
        json.dump({"task": "reacher-easy", "seed": 3, "agent": {"name": "gac"}}, f)
    if record is not None:
        with open(RunPaths(str(workdir)).first_reward, "w") as f:
            json.dump(record, f)


def test_first_reward_rows_round_trip_once_per_run(tmp_path):
    _record_run(tmp_path / "none", None)
    assert results.first_reward_rows(str(tmp_path / "none"), "learning", "base", "abc") == []
    _record_run(tmp_path / "gac", {"env_steps": 678, "episode": 1, "reward": 1.0,
                                   "warmup": False, "beta_t": 1.0, "pi_e_entropy": 0.1 + 0.2,
                                   "pi_e_rank": 5.0})
    rows = results.first_reward_rows(str(tmp_path / "gac"), "learning", "base", "abc")
    assert rows == [{"benchmark": "learning", "task": "reacher-easy", "agent": "gac",
                     "variant": "base", "seed": 3, "env_steps": 678, "episode": 1, "reward": 1.0,
                     "warmup": False, "beta_t": 1.0, "pi_e_entropy": 0.1 + 0.2, "pi_e_rank": 5.0,
                     "commit": "abc"}]
    in_warmup = {**rows[0], "seed": 4, "env_steps": 2, "warmup": True, "beta_t": None,
                 "pi_e_entropy": None, "pi_e_rank": None}
    path = str(tmp_path / "first_reward.csv")
    columns, key = results.FIRST_REWARD_COLUMNS, results.RUN_KEY
    assert results.append(path, [*rows, in_warmup], columns, key) == 2
    before = open(path).read()
    assert before.splitlines()[0] == ",".join(columns)
    assert results.read(path, columns, key) == [*rows, in_warmup]  # floats and None round-trip
    assert results.append(path, rows, columns, key) == 0 and open(path).read() == before
    with pytest.raises(results.ResultsError, match="reacher-easy gac seed 3 of variant 'base' "
                                                   "with env_steps 678, not 1000"):
        results.append(path, [{**rows[0], "env_steps": 1000}], columns, key)
    assert open(path).read() == before
    with open(path, "a") as f:
        f.write(before.splitlines()[1].replace(",678,", ",1000,") + "\n")
    with pytest.raises(results.ResultsError, match="first_reward.csv:4 repeats the run of line 2"):
        results.read(path, columns, key)


def test_a_damaged_first_reward_record_is_one_line(tmp_path):
    _record_run(tmp_path / "run", {"env_steps": 678})
    with pytest.raises(results.ResultsError, match="first_reward.json is not a first-reward "
                                                   "record"):
        results.first_reward_rows(str(tmp_path / "run"), "learning", "base", "abc")
