"""End-to-end runs of the real trainer on walker-walk at tiny sizes; runs that only set a test up
train in this process."""

import glob
import json
import os
import shutil
import signal
import subprocess

import numpy as np
import pytest

from conftest import (HANG_GUARD_S, REPO, assert_same, run_evaluate, run_module, run_train,
                      tiny_config, train_command, train_here, trainer_here)
from gac_dmc.checkpointing import CheckpointStore, IncompatibleCheckpoint
from gac_dmc.config import ConfigError
from gac_dmc.curves import find_runs
from gac_dmc.fork import fork_run
from gac_dmc.metrics import TIMING_KEYS, read_rows
from gac_dmc.workdir import RunPaths, acquire_lock, prepare_workdir

# Every test here runs the trainer as a subprocess, or reads the tiny run it wrote.
pytestmark = pytest.mark.slow


def test_a_short_run_writes_checkpoints_metrics_and_done(tiny_run):
    paths = RunPaths(tiny_run)
    assert CheckpointStore(paths.policy, read_only=True).steps() == [0, 400, 800, 1200]
    assert CheckpointStore(paths.checkpoints, read_only=True).steps() == [800, 1200]  # keeps 2
    rows = read_rows(paths.train_metrics)
    assert [r["step"] for r in rows] == [1000]  # one finished 1000-step episode
    assert {"episode_return", "critic_loss", "alpha", "q_mean", "pi_e_entropy",
            "steps_per_second"} <= set(rows[0])
    assert glob.glob(os.path.join(paths.train_tensorboard, "events.out.tfevents.*"))
    assert json.load(open(paths.done))["env_steps"] == 1200
    assert json.load(open(paths.config))["agent"]["hidden_dims"] == [32, 32]


def test_episode_length_counts_the_control_steps_that_ran(tmp_path):
    """At action repeat 3 a 1000-step episode is 333 agent steps of 3 and one of 1: the length in
    control steps is 1000 (the step counter, in agent steps x repeat, is 1002)."""
    workdir = str(tmp_path / "run")
    assert train_here(workdir, tiny_config({
        "action_repeat": 3, "updates_per_env_step": 1, "warmup_steps": 300,
        "num_env_steps": 1200, "eval_interval": 600, "checkpoint_interval": 600})) == 0
    rows = read_rows(RunPaths(workdir).train_metrics)
    assert [(r["step"], r["episode_length"]) for r in rows] == [(1002, 1000)]
    proc = run_evaluate(f"--checkpoint={workdir}/policy/600")
    row = json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("{")))
    assert row["episode_length"] == 1000


def test_progress_lines_say_how_the_eta_was_estimated(tmp_path):
    proc = run_train(str(tmp_path / "run"), "--config.warmup_steps=2000",
                     "--config.num_env_steps=3000", "--config.eval_interval=1000",
                     "--config.checkpoint_interval=1000")
    etas = [line.rpartition("| ")[2] for line in proc.stdout.splitlines() if "ETA" in line]
    assert len(etas) == 3  # one per 1000-step episode
    assert etas[0].endswith("(update phase timed at start)")  # warm-up: the learner was timed
    assert etas[2] == "ETA 0:00:00 (update phase measured)"


def test_policy_checkpoint_holds_what_acting_needs(tiny_run):
    tree, meta = CheckpointStore(RunPaths(tiny_run).policy, read_only=True).restore(400)
    assert set(tree) == {"actor", "critic"}
    assert meta["env_steps"] == 400 and meta["config"]["task"] == "walker-walk"
    assert (meta["obs_dim"], meta["act_dim"]) == (24, 6)


def test_rerun_of_a_finished_run_does_nothing(tiny_run):
    before = sorted(os.listdir(RunPaths(tiny_run).policy))
    proc = run_train(tiny_run)
    assert "already finished" in proc.stdout
    assert sorted(os.listdir(RunPaths(tiny_run).policy)) == before


def test_resume_with_another_config_is_refused_unless_allowed(tmp_path):
    """The run to resume and the first refusal (main's one line of a ConfigError, as for any bad
    config) in this process, then the trainer's own resumes."""
    workdir = str(tmp_path / "run")
    short = {"num_env_steps": 400, "warmup_steps": 200}
    assert train_here(workdir, tiny_config(short)) == 0
    os.remove(RunPaths(workdir).done)
    with pytest.raises(ConfigError) as refused:
        prepare_workdir(tiny_config({**short, "agent.beta": 0.5}), workdir, False)
    assert str(refused.value) == (
        f"config differs from {workdir}/config.json (agent.beta: 1.0 -> 0.5); rerun with the "
        "original config, or pass --allow_config_change to resume anyway")
    # A change that the checkpoint cannot take fails at the restore and records nothing.
    saved = open(RunPaths(workdir).config).read()
    proc = run_train(workdir, "--config.num_env_steps=400", "--config.warmup_steps=200",
                     "--config.agent.num_critics=3", "--allow_config_change", check=False)
    assert proc.returncode != 0 and "full checkpoint 400 does not fit" in proc.stderr
    assert open(RunPaths(workdir).config).read() == saved
    assert not os.path.exists(RunPaths(workdir).config_changes)
    # A metrics folder deleted by hand comes back, first-reward record included (from the replay).
    first = json.load(open(RunPaths(workdir).first_reward))
    shutil.rmtree(os.path.dirname(RunPaths(workdir).first_reward))
    proc = run_train(workdir, "--config.num_env_steps=800", "--config.warmup_steps=200",
                     "--allow_config_change")
    assert "] config changed on resume: num_env_steps: 400 -> 800\n" in proc.stdout
    assert os.path.exists(RunPaths(workdir).done)
    assert json.load(open(RunPaths(workdir).first_reward))["env_steps"] == first["env_steps"]
    changes = [json.loads(line) for line in open(RunPaths(workdir).config_changes)]
    assert changes[0]["changed"] == {"num_env_steps": [400, 800]}


@pytest.mark.slow
def test_a_change_that_would_retrain_saved_policies_is_refused_with_the_fork_to_use(
        tiny_run, tmp_path):
    """After a kill, policies lie past the newest full checkpoint; a changed config would train
    those steps again beside them, so the resume is refused in one line with nothing written; a
    finished run says that the change does not apply to it."""
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    paths = RunPaths(workdir)
    saved = open(paths.config).read()
    proc = run_train(workdir, "--config.agent.beta=2.0", "--allow_config_change")
    assert proc.stdout.strip().splitlines()[-1] == (
        f"{workdir} already finished ({paths.done}); nothing to do; the config change "
        "(agent.beta: 1.0 -> 2.0) does not apply to a finished run: fork it (python -m "
        "gac_dmc.fork) to train on under it")
    assert open(paths.config).read() == saved
    os.remove(paths.done)
    shutil.rmtree(os.path.join(paths.checkpoints, "1200"))
    with trainer_here(workdir, tiny_config({"agent.beta": 2.0}), True) as trainer:
        with pytest.raises(IncompatibleCheckpoint) as refused:
            trainer.run()
    assert str(refused.value) == (
        "the run resumes from env step 800, and policy checkpoint 1200 of the config before the "
        f"change would stay beside the new training; fork it there (python -m gac_dmc.fork "
        f"--run={workdir} --step=800 --workdir=<new folder>) and train the fork with the change")
    assert open(paths.config).read() == saved and not os.path.exists(paths.config_changes)
    assert sorted(os.listdir(paths.policy), key=int) == ["0", "400", "800", "1200"]
    # A longer budget trains the same steps again: their saved policies still fit.
    assert train_here(workdir, tiny_config({"num_env_steps": 1600}), True) == 0
    assert sorted(os.listdir(paths.policy), key=int) == ["0", "400", "800", "1200", "1600"]
    os.remove(paths.done)
    shutil.rmtree(paths.checkpoints)  # killed before its first full checkpoint, as it were
    saved = open(paths.config).read()
    with trainer_here(workdir, tiny_config({"num_env_steps": 1600, "agent.beta": 2.0}),
                      True) as trainer:
        with pytest.raises(IncompatibleCheckpoint, match="^the run has no full checkpoint to "
                           "resume from, and policy checkpoints 400-1600 of the config before"):
            trainer.run()
    assert open(paths.config).read() == saved


def test_a_second_trainer_on_the_same_workdir_is_refused(tmp_path):
    workdir = tmp_path / "run"
    workdir.mkdir()
    handle = acquire_lock(RunPaths(str(workdir)).lock)
    try:
        proc = run_train(str(workdir), check=False)
    finally:
        handle.close()
    assert proc.returncode != 0
    assert f"another trainer (pid {os.getpid()}) is running" in proc.stderr


def test_a_replay_buffer_beyond_memory_is_one_line_and_closes_what_opened(tmp_path, monkeypatch):
    """The Trainer closes the checkpoint stores it opened before the allocation failed, and main
    turns the MemoryError into its one-line error, which FAILED keeps for launch/status.py."""
    too_big = {"replay_capacity": 10**15}
    closed, close = [], CheckpointStore.close
    def spied_close(store):
        closed.append(os.path.basename(store.directory))
        close(store)
    monkeypatch.setattr(CheckpointStore, "close", spied_close)
    with pytest.raises(MemoryError):
        with trainer_here(str(tmp_path / "here"), tiny_config(too_big)):
            pass
    assert closed == ["checkpoints", "policy"]
    workdir = str(tmp_path / "run")
    proc = run_train(workdir, "--config.replay_capacity=1000000000000000", check=False)
    assert proc.returncode == 1
    [line] = proc.stderr.strip().splitlines()
    assert line.startswith("gac_dmc.train: error: out of memory (Unable to allocate ")
    assert line.endswith("free memory and rerun, or start a new run with a smaller "
                         "--config.replay_capacity")
    assert json.load(open(RunPaths(workdir).failed))["error"] == line


def _final_state(workdir):
    tree, _ = CheckpointStore(RunPaths(workdir).checkpoints, read_only=True).restore(1200)
    rows = [{k: v for k, v in r.items() if k not in TIMING_KEYS}
            for r in read_rows(RunPaths(workdir).train_metrics)]
    return tree, rows


def test_a_fork_holds_the_run_up_to_its_step_and_trains_on_as_a_resume_would(tiny_run, tmp_path):
    """gac_dmc.fork at the full checkpoint 800 of the tiny run, then trained with the same config:
    the result is the tiny run's at 1200, bit for bit. Score rows and videos up to 800 come along
    (rows as the evaluator writes them; the tiny run was never scored)."""
    source = str(tmp_path / "source")
    shutil.copytree(tiny_run, source)
    paths = RunPaths(source)
    os.makedirs(paths.eval_videos)
    for step, mean, video in ((400, 5.0, "videos/400.mp4"), (800, 3.0, "../800.mp4"),
                              (1200, 9.0, "videos/1200.mp4")):  # a row's path is not trusted
        with open(paths.eval_scores, "a") as f:
            f.write(json.dumps({"step": step, "status": "ok", "return_mean": mean,
                                "video": video}) + "\n")
        with open(os.path.join(paths.eval_dir, video), "wb") as f:
            f.write(b"mp4")
    fork = str(tmp_path / "fork")
    os.makedirs(fork + ".fork-tmp")  # as a killed fork leaves it: no tool takes it for a run
    shutil.copy(paths.config, fork + ".fork-tmp")
    assert find_runs([str(tmp_path)]) == [source]
    proc = run_module("gac_dmc.fork", f"--run={source}", "--step=800", f"--workdir={fork}")
    assert proc.returncode == 0, proc.stderr
    assert find_runs([str(tmp_path)]) == [fork, source]  # the leftover replaced, then renamed
    assert proc.stdout.startswith(f"forked {source} at env step 800 into {fork}\n")
    forked = RunPaths(fork)
    assert CheckpointStore(forked.checkpoints, read_only=True).steps() == [800]
    assert CheckpointStore(forked.policy, read_only=True).steps() == [0, 400, 800]
    assert [r["step"] for r in read_rows(forked.eval_scores)] == [400, 800]
    assert os.listdir(forked.eval_videos) == ["400.mp4"]
    assert not os.path.exists(os.path.join(fork, "800.mp4"))
    assert json.load(open(forked.eval_best)) == {"step": 400, "return_mean": 5.0}
    assert json.load(open(os.path.join(fork, "forked_from.json")))["step"] == 800
    assert not os.path.exists(forked.done)
    assert train_here(fork, tiny_config()) == 0
    assert_same(_final_state(fork), _final_state(tiny_run))
    # A step the run no longer keeps, and a folder already in use, are refused with one line.
    for args, message in (
            (("--step=400", f"--workdir={tmp_path / 'other'}"),
             "gac_dmc.fork: error: no full checkpoint at step 400; there are: 800, 1200"),
            (("--step=800", f"--workdir={fork}"),
             f"gac_dmc.fork: error: --workdir={fork} exists and is not empty; a fork starts a "
             "new folder")):
        proc = run_module("gac_dmc.fork", f"--run={source}", *args)
        assert proc.returncode == 1 and proc.stderr.strip().splitlines() == [message]
    assert not os.path.exists(tmp_path / "other")
    # A checkpoint that does not read back whole (here: damaged in the source) makes no fork.
    damaged = str(tmp_path / "damaged")
    shutil.copytree(source, damaged)
    shutil.rmtree(os.path.join(damaged, "checkpoints", "1200", "arrays"))
    with pytest.raises(ValueError, match="full checkpoint 1200 of .* does not read back .*: it "
                                         "is damaged in the source"):
        fork_run(damaged, 1200, str(tmp_path / "none" / "a" / "fork"))
    assert not glob.glob(str(tmp_path / "none*"))  # nor the folders it made above the fork
    # A fork whose checkpoint is unreadable is not trained from step 0 under its copied history.
    broken = fork_run(source, 800, str(tmp_path / "broken"))
    shutil.rmtree(os.path.join(broken.checkpoints, "800", "arrays"))
    with pytest.raises(IncompatibleCheckpoint, match="this folder is a fork"):
        train_here(broken.root, tiny_config())


def test_a_checkpoint_trained_on_a_gpu_resumes_on_a_cpu_with_its_draws_reseeded(
        tiny_run, tmp_path, capfd):
    """Full checkpoint 800 of the tiny run made into a GPU run's (device cuda in its metadata and
    a CUDA generator's 16-byte Philox state, which a CPU generator cannot take) resumes on this
    CPU: with one warning, and with draws seeded from the saved state, the same on every resume."""
    finals = []
    for name in ("a", "b"):
        paths = RunPaths(shutil.copytree(tiny_run, str(tmp_path / name)))
        os.unlink(paths.done)
        shutil.rmtree(os.path.join(paths.policy, "1200"))
        saved = CheckpointStore(paths.checkpoints, read_only=True)
        tree, meta = saved.restore(800)
        saved.close()
        tree["agent"]["generator"] = np.arange(16, dtype=np.uint8)
        shutil.rmtree(paths.checkpoints)
        store = CheckpointStore(paths.checkpoints)
        store.save(800, tree, {**meta, "device": "cuda"})
        store.close()
        assert train_here(paths.root, tiny_config()) == 0
        warnings = [line for line in capfd.readouterr().err.splitlines() if "trained on" in line]
        assert warnings == ["warning: full checkpoint 800 was trained on cuda and the run goes on "
                            "on cpu, whose random generator is another algorithm: the agent's "
                            "draws from here on are seeded from the saved ones, not continued "
                            "(pin --config.device to keep one)"]
        finals.append(_final_state(paths.root))
    assert_same(finals[0], finals[1])
    assert not np.array_equal(finals[0][0]["agent"]["generator"],
                              _final_state(tiny_run)[0]["agent"]["generator"])


def _signalled_at(point: str, workdir: str, *overrides: str) -> subprocess.CompletedProcess:
    """The trainer run to its end with a signal it sends itself at a kill point (`<point>@TERM`)."""
    return subprocess.run(train_command(workdir, *overrides), cwd=REPO, capture_output=True,
                          text=True, timeout=HANG_GUARD_S,
                          env={**os.environ, "GAC_DMC_KILL_AT": point})


def test_a_kill_point_with_an_unknown_signal_is_refused_before_any_work(tmp_path):
    workdir = str(tmp_path / "run")
    proc = _signalled_at("start@HUP", workdir)
    assert proc.returncode == 1 and proc.stderr.strip().splitlines() == [
        "GAC_DMC_KILL_AT=start@HUP: the signal after '@' is TERM or INT, or leave '@' out for "
        "SIGKILL"]
    assert not os.path.exists(workdir)


@pytest.mark.parametrize("schedule", [
    (), ("--config.update_schedule=blocks", "--config.update_block_steps=600")],
    ids=["interleaved", "blocks"])
def test_kill_9_and_sigterm_then_resume_reproduce_the_uninterrupted_run(tiny_run, tmp_path,
                                                                        schedule):
    """Bitwise-identical parameters, optimizer, replay, RNGs and metric rows after two faults:
    kill -9 at env step 1100, after the episode row at 1000 that the full checkpoint at 800 does
    not hold, then SIGTERM at 900, once the trainer has resumed, mid-episode. With update blocks
    (ending at 1000 and 1200) both checkpoints lie inside one."""
    reference = tiny_run  # the uninterrupted run of the interleaved schedule
    if schedule:
        reference = str(tmp_path / "reference")
        run_train(reference, *schedule)

    workdir = str(tmp_path / "interrupted")
    paths = RunPaths(workdir)
    run_train(workdir, *schedule, kill_at="step:1100")
    assert [r["step"] for r in read_rows(paths.train_metrics)] == [1000]
    assert not os.path.exists(paths.done)
    if schedule:  # the updates of env steps 400..800 still wait for the block's end
        loop = CheckpointStore(paths.checkpoints, read_only=True).restore(800)[0]["loop"]
        assert loop["deferred_steps"] == 201

    proc = _signalled_at("step:900@TERM", workdir, *schedule)
    assert proc.returncode == 128 + signal.SIGTERM, proc.stderr[-3000:]
    assert "resumed from full checkpoint at env step 800" in proc.stdout
    assert "stopped by signal 15 at env step 900" in proc.stdout
    assert max(CheckpointStore(paths.checkpoints, read_only=True).steps()) == 900
    if not schedule:  # Ctrl-C while it starts: kept until it has restored, then nothing to save
        proc = _signalled_at("start@INT", workdir)
        assert proc.returncode == 128 + signal.SIGINT and not proc.stderr, proc.stderr[-3000:]
        assert proc.stdout.strip().splitlines()[-1].endswith(
            "] stopped by signal 2 at env step 900; rerun the same command to resume")
        assert max(CheckpointStore(paths.checkpoints, read_only=True).steps()) == 900
    else:  # and on a fresh run, which then holds no checkpoint and no metrics
        fresh = RunPaths(str(tmp_path / "fresh"))
        proc = _signalled_at("start@INT", fresh.root, *schedule)
        assert proc.returncode == 128 + signal.SIGINT and not proc.stderr, proc.stderr[-3000:]
        assert "stopped by signal 2 at env step 0" in proc.stdout
        assert not os.listdir(fresh.policy) and not os.listdir(fresh.checkpoints)
        assert not os.path.exists(fresh.train_metrics)

    run_train(workdir, *schedule)
    expected_tree, expected_rows = _final_state(reference)
    tree, rows = _final_state(workdir)
    assert_same(expected_tree, tree)
    assert rows == expected_rows and [r["step"] for r in rows] == [1000]
    for name in ("actor", "critic"):
        a = CheckpointStore(RunPaths(reference).policy, read_only=True).restore(1200)[0][name]
        b = CheckpointStore(paths.policy, read_only=True).restore(1200)[0][name]
        assert all(np.array_equal(a[k], b[k]) for k in a)
