"""update_schedule="blocks" (the authors' rlkit epochs): tiny real walker-walk trainings run in
this process. Blocks of 300 env steps after 200 of warm-up end at 500, 800 and, cut short, at the
budget's 1000."""

import contextlib
import os
import shutil
import signal
from typing import Iterator

import pytest
import torch

from conftest import assert_same
from gac_dmc import train
from gac_dmc.checkpointing import CheckpointStore, IncompatibleCheckpoint
from gac_dmc.config import base_config, validate
from gac_dmc.metrics import TIMING_KEYS, read_rows
from gac_dmc.workdir import RunPaths, prepare_workdir

BLOCK_ENDS = (500, 800, 1000)


@pytest.fixture(scope="module", autouse=True)
def _keep_torch_threads():
    """The trainer sets torch's thread count for the process; later modules get it back."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def trainer(workdir: str, schedule: str = "blocks", stop: train.StopRequest | None = None,
            **fields: float) -> train.Trainer:
    """A tiny walker-walk GAC trainer, with a reset every 400 env steps to be replayed in order."""
    c = base_config("walker-walk")
    c.agent.hidden_dims, c.agent.bf16, c.batch_size = (32, 32), False, 32
    c.warmup_steps, c.num_env_steps, c.reset_interval = 200, 1000, 400
    c.update_schedule = schedule
    if schedule == "blocks":
        c.update_block_steps = 300
    c.eval_interval = c.checkpoint_interval = 400
    c.update(fields)
    c.keep_checkpoints, c.num_threads, c.log_to_console = 10, 1, False
    validate(c)
    paths, lock, changed = prepare_workdir(c, workdir, allow_config_change=True)
    lock.close()
    return train.Trainer(c, paths, changed, stop)


def updates_by_env_step(t: train.Trainer) -> list[int]:
    """Runs t to the end; the env step counter at each of its updates."""
    steps, update = [], t.agent.update

    def counted_update(batch):
        steps.append(t.loop["env_steps"])
        return update(batch)

    t.agent.update = counted_update
    assert t.run() == 0
    return steps


@pytest.fixture(scope="module")
def blocks_run(tmp_path_factory) -> tuple[str, list[int]]:
    """The run of trainer()'s defaults to its end, and the env step at each of its updates: the
    schedule's counts and the end that a stopped run must reproduce, from one training."""
    workdir = str(tmp_path_factory.mktemp("blocks") / "run")
    return workdir, updates_by_env_step(trainer(workdir))


def test_blocks_update_only_at_block_ends_and_as_often_as_interleaved(blocks_run, tmp_path):
    """Two updates per agent step, from the last warm-up step (env step 200) on: the first block
    makes 151 agent steps' updates, then 150 and 100; none while a block is collected."""
    _, steps = blocks_run
    assert {s: steps.count(s) for s in set(steps)} == dict(zip(BLOCK_ENDS, (302, 300, 200)))
    interleaved = updates_by_env_step(trainer(str(tmp_path / "interleaved"), "interleaved"))
    assert len(steps) == len(interleaved) == 802
    assert sorted(set(interleaved)) == list(range(200, 1001, 2))


def _stop_at(step: int):
    """A kill_at hook that sends this process SIGTERM at env step `step`, as a scheduler would."""
    def hook(*parts: object) -> None:
        if parts == ("step", step):
            os.kill(os.getpid(), signal.SIGTERM)
    return hook


@contextlib.contextmanager
def installed_stop() -> Iterator[train.StopRequest]:
    """A StopRequest installed as the trainer's main installs it; the previous handlers after."""
    previous = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    request = train.StopRequest()
    request.install()
    try:
        yield request
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


@pytest.fixture(scope="module")
def stopped_run(tmp_path_factory) -> str:
    """The run of trainer()'s defaults, stopped by SIGTERM at env step 600, inside a block;
    tests resume copies of it."""
    workdir = str(tmp_path_factory.mktemp("stopped") / "run")
    with installed_stop() as stop, pytest.MonkeyPatch.context() as patch:
        patch.setattr(train, "kill_at", _stop_at(600))
        assert trainer(workdir, stop=stop).run() == 128 + signal.SIGTERM
    return workdir


def _final(workdir: str) -> tuple[dict, list[dict]]:
    paths = RunPaths(workdir)
    tree, _ = CheckpointStore(paths.checkpoints, read_only=True).restore(1000)
    rows = [{k: v for k, v in r.items() if k not in TIMING_KEYS}
            for r in read_rows(paths.train_metrics)]
    return tree, rows


def test_a_run_stopped_mid_block_resumes_bit_identically(blocks_run, stopped_run, tmp_path):
    workdir = str(tmp_path / "stopped")
    shutil.copytree(stopped_run, workdir)
    tree, _ = CheckpointStore(RunPaths(workdir).checkpoints, read_only=True).restore(600)
    assert tree["loop"]["deferred_steps"] == 50  # env steps 502..600 wait for the block's end
    assert trainer(workdir).run() == 0

    expected_tree, expected_rows = _final(blocks_run[0])
    tree, rows = _final(workdir)
    assert_same(expected_tree, tree)
    assert rows == expected_rows and [r["step"] for r in rows] == [1000]


def test_a_checkpoint_inside_a_block_refuses_the_interleaved_schedule(stopped_run, tmp_path):
    workdir = str(tmp_path / "run")
    shutil.copytree(stopped_run, workdir)
    with pytest.raises(IncompatibleCheckpoint, match="inside an update block"):
        trainer(workdir, "interleaved").run()


def test_the_eta_is_given_whole_blocks_not_episodes_without_updates(tmp_path):
    """Blocks of 1000 env steps after 200 of warm-up end at 1200 and 2200; episodes at 1000 and
    2000. The first update-phase episode holds no update, so it is timed with the next one."""
    records = {}
    for schedule in ("blocks", "interleaved"):
        block = {"update_block_steps": 1000} if schedule == "blocks" else {}
        t = trainer(str(tmp_path / schedule), schedule, num_env_steps=2400, reset_interval=0,
                    updates_per_env_step=0.5, **block)
        calls, record = [], t.remaining.record
        t.remaining.record = lambda end, steps, seconds: (calls.append((end, steps)),
                                                          record(end, steps, seconds))
        assert t.run() == 0
        records[schedule] = calls
    assert records["blocks"] == [(2000, 2000)]
    assert records["interleaved"] == [(1000, 1000), (2000, 1000)]
