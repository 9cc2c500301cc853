"""launch/sweep.py with submitit's real local executor on tiny runs; Slurm by its sbatch script."""

import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import HANG_GUARD_S, REPO, TINY
from gac_dmc.checkpointing import finalized_steps
from gac_dmc.metrics import read_rows
from gac_dmc.workdir import RunPaths

# Every test here runs launch/sweep.py as a subprocess.
pytestmark = pytest.mark.slow

EVAL_FLAGS = "--eval_flags=--num_episodes=1 --video_every=0 --poll_seconds=0.3"


def sweep_command(root, *flags):
    return [sys.executable, "launch/sweep.py", "--config=configs/base.py", "--tasks=walker-walk",
            "--agents=gac,sac", "--seeds=0", f"--root={root}", EVAL_FLAGS, *TINY, *flags]


def test_dry_run_prints_the_grid_and_writes_nothing(tmp_path):
    root = tmp_path / "sweep"
    proc = subprocess.run(sweep_command(root, "--seeds=0-2", "--dry_run"), cwd=REPO,
                          capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("  train:    ") == 6 and proc.stdout.strip().endswith("6 runs")
    assert f"walker-walk gac seed 2: {root}/walker-walk/gac/seed2" in proc.stdout
    assert f"-m gac_dmc.evaluate --workdir={root}/walker-walk/sac/seed1" in proc.stdout
    assert not root.exists()


def test_a_reader_that_closes_early_ends_the_dry_run_quietly(tmp_path):
    proc = subprocess.Popen(sweep_command(tmp_path / "sweep", "--dry_run"), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # as `| head -1` does once it has its line
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    assert proc.returncode == 1 and err == ""


def test_slurm_dry_run_shows_the_submission_submitit_would_make(tmp_path):
    root = tmp_path / "sweep"
    proc = subprocess.run(
        sweep_command(root, "--executor=slurm", "--dry_run", "--seeds=0-4", "--partition=gpu",
                      "--time_min=600", "--cpus_per_task=4", "--gpus_per_node=1", "--mem_gb=16",
                      "--array_parallelism=3", "--slurm_setup=source .venv/bin/activate",
                      "--account=rl", "--qos=high", "--constraint=a100|h100",
                      "--sbatch=reservation=paper", "--sbatch=exclude=node7"),
        cwd=REPO, capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    for line in ("#SBATCH --array=0-9%3", "#SBATCH --partition=gpu", "#SBATCH --time=600",
                 "#SBATCH --cpus-per-task=4", "#SBATCH --gpus-per-node=1", "#SBATCH --mem=16384MB",
                 "#SBATCH --signal=USR2@120", "#SBATCH --requeue", "source .venv/bin/activate",
                 f"#SBATCH --comment=gac_dmc:{root}/.submitit",
                 "#SBATCH --account=rl", "#SBATCH --qos=high", "#SBATCH --constraint='a100|h100'",
                 "#SBATCH --reservation=paper", "#SBATCH --exclude=node7",
                 "-m submitit.core._submit"):
        assert line in out, line
    assert out.count("  train:    ") == 10 and "--config.seed=4" in out
    assert f"{root}/walker-walk/sac/seed4" in out
    assert not root.exists()


def test_bad_sweep_input_is_one_line(tmp_path):
    for flags, message in (
            (("--seeds=a-b",), "--seeds='a-b' is not a list of seeds"),
            (("--agents=gac,ppo",), "unknown agent 'ppo'"),
            (("--config.seed=3",), "--config.seed is set by the sweep"),
            (("--config=configs/missing.py",), "--config=configs/missing.py: no such config file"),
            (("--eval_flags=--num_episode=3 --video_every=0",),
             "--eval_flags='--num_episode=3 --video_every=0': Unknown command line flag "
             "'num_episode'"),
            (("--config.batch_size=0",), "config.batch_size must be positive"),
            (("--executor=slurm", "--dry_run", "--sbatch=reservation"),
             "--sbatch='reservation' must be name=value"),
            (("--executor=slurm", "--dry_run", "--time_min=3"),
             "--time_min=3 is shorter than 10 x --signal_delay_s=120 (20 min)"),
            (("--executor=slurm", "--dry_run", "--signal_delay_s=10"),
             "--signal_delay_s=10 leaves too little time to write a checkpoint"),
            (("--executor=slurm", "--dry_run", "--sbatch=comment=mine"),
             "--sbatch=comment=... is taken"),
            (("--max_parallel=-1",), "flag --max_parallel=-1: -1 is not a positive integer"),
            (("--eval_flags=--checkpoint=x/policy/0",), "--checkpoint=x/policy/0 is the sweep's "
                                                         "to set"),
            (("--executor=slurm", "--dry_run", "--mem_gb=-4"), "--mem_gb must be positive"),
            (("--config.updates_per_env_step=inf",),
             "config.updates_per_env_step must be a finite number, got inf"),
            (("--tasks=finger-turn_hard,finger-turn-hard", "--seeds=0-100000000"),
             "--seeds='0-100000000' names more than 1000 seeds"),
            (("--tasks=finger-turn_hard,finger-turn-hard",), "--tasks names the same task more "
             "than once (finger-turn-hard, finger-turn_hard); name each once"),
            (("--time_min=0",), "--time_min must be positive and --max_requeues >= 0, got 0")):
        proc = subprocess.run(sweep_command(tmp_path / "s", *flags), cwd=REPO,
                              capture_output=True, text=True, timeout=HANG_GUARD_S)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode != 0 and len(lines) == 1 and message in lines[0], lines
    assert not (tmp_path / "s").exists()


def _job_processes(root):
    """The pids of processes whose command line names a run folder under `root`."""
    pids = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if str(root).encode() in f.read():
                    pids.append(int(pid))
        except OSError:  # it ended while we looked
            pass
    return pids


def _sweep_until(root, runs, step, *flags):
    """A sweep of `runs`, returned once each has a checkpoint at `step` or later."""
    proc = subprocess.Popen(sweep_command(root, *flags), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + HANG_GUARD_S
    while not all(max(finalized_steps(r.checkpoints), default=-1) >= step for r in runs):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline
        time.sleep(0.05)
    return proc


def test_local_sweep_survives_a_stop_and_a_kill_then_finishes_and_a_rerun_does_nothing(tmp_path):
    root = tmp_path / "sweep"
    one = "--agents=gac"  # one job shows it; each job is a trainer and an evaluator to start
    runs = [RunPaths(str(root / "walker-walk" / "gac" / "seed0"))]
    # SIGTERM to the sweep alone: it stops its job, whose trainer saves, and then itself.
    proc = _sweep_until(root, runs, 400, one)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    assert proc.returncode == 128 + signal.SIGTERM and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == ("sweep: stopped by SIGTERM; rerun the same command "
                                            "to resume")
    assert not _job_processes(root) and not any(os.path.exists(r.done) for r in runs)
    # Ctrl-C at a terminal: SIGINT to the sweep and every process it started, once the trainer
    # has resumed; each stops in its own line, none with a traceback, and the trainer saves.
    proc = subprocess.Popen(sweep_command(root, one), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    logs = root / ".submitit"
    deadline = time.monotonic() + HANG_GUARD_S
    while not any("resumed from full checkpoint" in p.read_text(errors="replace")
                  for p in logs.glob("*_log.out")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    assert proc.returncode == 128 + signal.SIGINT and err.strip().splitlines()[-1] == (
        "sweep: stopped by SIGINT; rerun the same command to resume"), err
    job_logs = "".join(p.read_text(errors="replace") for p in logs.glob("*_log.*"))
    assert "Traceback" not in err + job_logs, err + job_logs
    assert not _job_processes(root) and not any(os.path.exists(r.done) for r in runs)
    # Then SIGKILL to the sweep, its job, trainer and evaluator at once.
    proc = _sweep_until(root, runs, 800, one)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not any(os.path.exists(r.done) for r in runs)

    done = subprocess.run(sweep_command(root, one), cwd=REPO, capture_output=True, text=True,
                          timeout=HANG_GUARD_S)
    assert done.returncode == 0, done.stderr
    assert "1 runs: 0 finished, 1 to run" in done.stdout
    for r in runs:
        assert os.path.exists(r.done)
        assert [row["step"] for row in read_rows(r.eval_scores)] == [0, 400, 800, 1200]
        assert [row["step"] for row in read_rows(r.train_metrics)] == [1000]

    again = subprocess.run(sweep_command(root, one), cwd=REPO, capture_output=True, text=True,
                           timeout=HANG_GUARD_S)
    assert again.returncode == 0 and "1 runs: 1 finished, 0 to run" in again.stdout
    # A changed override into the same root is another grid: refused, not counted as finished.
    other = subprocess.run(sweep_command(root, one, "--config.agent.tau=0.01", "--dry_run"),
                           cwd=REPO, capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert other.returncode == 1 and other.stderr.strip().splitlines() == [
        f"sweep: error: {runs[0].root} (agent.tau: 0.005 -> 0.01) holds a run of another config; "
        "sweep with the settings they ran with, into another --root, or with "
        "--allow_config_change to resume them with this config"]

    status = subprocess.run([sys.executable, "launch/status.py", f"--root={root}"], cwd=REPO,
                            capture_output=True, text=True, timeout=HANG_GUARD_S)
    lines = status.stdout.strip().splitlines()
    assert lines[1].startswith("walker-walk/gac/seed0") and " done " in lines[1]
    assert "1200" in lines[1] and "4/4" in lines[1]


def test_a_failed_run_is_reported_with_its_own_line_and_resumes_once_fixed(tmp_path):
    root = tmp_path / "sweep"
    short = ("--agents=sac", "--config.num_env_steps=800")
    proc = subprocess.run(sweep_command(root, *short, "--config.agent.critic_lr=1e12",
                                        "--config.agent.actor_lr=1e12"),
                          cwd=REPO, capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert proc.returncode == 1
    failed, last = proc.stderr.strip().splitlines()[-2:]
    error = failed.split(": ", 1)[1].rsplit(" (log: ", 1)[0]
    assert failed.startswith(f"FAILED {root}/walker-walk/sac/seed0: gac_dmc.train: error: ") \
        and "output became non-finite at env step" in error, failed
    assert last == "sweep: 1 of 1 runs did not finish; rerun the same command to resume"
    status = subprocess.run([sys.executable, "launch/status.py", f"--root={root}"], cwd=REPO,
                            capture_output=True, text=True, timeout=HANG_GUARD_S)
    lines = status.stdout.strip().splitlines()
    assert " failed " in lines[1] and lines[2] == f"  {error}", lines
    # Fixed: the run goes on from its last finite checkpoint (here none yet) at sane rates, once
    # the sweep is told that the change is meant.
    fixed = subprocess.run(sweep_command(root, *short, "--allow_config_change"), cwd=REPO,
                           capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert fixed.returncode == 0 and fixed.stdout.count("1 runs: 0 finished, 1 to run"), fixed
    run = RunPaths(str(root / "walker-walk" / "sac" / "seed0"))
    assert os.path.exists(run.done) and not os.path.exists(run.failed)
    assert len(open(run.config_changes).read().splitlines()) == 1
