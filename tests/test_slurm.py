"""launch/sweep.py on a real single-node Slurm cluster: submission, USR2 at the time limit,
`scontrol requeue`, no second submission of a queued run, and the finished grid."""

import os
import signal
import subprocess
import sys
import time
from typing import Any, Callable

import pytest

from conftest import HANG_GUARD_S, REPO, TINY
from gac_dmc.checkpointing import finalized_steps
from gac_dmc.metrics import read_rows
from gac_dmc.run_status import run_status
from gac_dmc.slurm_queue import (job_comment, queue_states, queued_runs, record_jobs,
                                  recorded_jobs, submission_lock)
from gac_dmc.workdir import RunPaths
from slurm_cluster import Unavailable, local_cluster

pytestmark = pytest.mark.slow

# The default warning window, so that a busy machine has the usual 100 s to save in.
SLURM_FLAGS = ("--executor=slurm", "--cpus_per_task=1", "--mem_gb=1", "--time_min=20",
               "--signal_delay_s=120",
               "--eval_flags=--num_episodes=1 --video_every=0 --poll_seconds=0.3")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    try:
        with local_cluster(str(tmp_path_factory.mktemp("slurm"))) as env:
            saved = os.environ.get("SLURM_CONF")
            os.environ["SLURM_CONF"] = env["SLURM_CONF"]  # for gac_dmc.slurm_queue in this test
            yield env
            if saved is None:
                del os.environ["SLURM_CONF"]
            else:
                os.environ["SLURM_CONF"] = saved
    except Unavailable as e:
        if os.environ.get("CI"):  # CI installs Slurm: there the test must run
            pytest.fail(f"no local Slurm cluster: {e}")
        pytest.skip(f"no local Slurm cluster: {e}")


def sweep(root: str, env: dict[str, str], *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "launch/sweep.py", "--config=configs/base.py", "--tasks=walker-walk",
         "--agents=gac,sac", "--seeds=0", f"--root={root}", *SLURM_FLAGS, *TINY, *flags],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=HANG_GUARD_S)


def slurm(env: dict[str, str], *args: str) -> str:
    return subprocess.run(args, env=env, capture_output=True, text=True, check=True,
                          timeout=HANG_GUARD_S).stdout


def wait_until(check: Callable[[], Any], what: str) -> Any:
    deadline = time.monotonic() + HANG_GUARD_S
    while not (value := check()):
        assert time.monotonic() < deadline, f"hang guard: {what}"
        time.sleep(0.02)
    return value


def stopped_trainer(paths: RunPaths) -> int:
    """The run's trainer, frozen once training (step-0 policy saved: its handlers are set)."""
    wait_until(lambda: 0 in finalized_steps(paths.policy), f"training in {paths.root}")
    with open(paths.lock) as f:
        pid = int(f.read())
    os.kill(pid, signal.SIGSTOP)
    return pid


def sigterm_pending(pid: int) -> bool:
    with open(f"/proc/{pid}/status") as f:
        pending = dict(line.split(":", 1) for line in f)["ShdPnd"]
    return bool(int(pending, 16) & (1 << (signal.SIGTERM - 1)))


def job_state(job_id: str) -> str | None:
    return queue_states().get(job_id, (None,))[0]


def log(root: str, job_id: str, kind: str) -> str:
    with open(os.path.join(root, ".submitit", f"{job_id}_0_log.{kind}")) as f:
        return f.read()


def test_a_grid_survives_usr2_and_requeue_and_is_never_submitted_twice(cluster, tmp_path):
    root = tmp_path / "sweep"
    first = sweep(root, cluster)
    assert first.returncode == 0, first.stderr
    assert "2 runs: 0 finished, 0 queued on Slurm, 2 to submit" in first.stdout
    jobs = recorded_jobs(str(root / ".submitit"))
    gac, sac = (RunPaths(str(root / "walker-walk" / a / "seed0")) for a in ("gac", "sac"))
    assert set(jobs) == {gac.root, sac.root}

    # The time limit's warning: USR2 to the job; its trainer saves, and submitit requeues it.
    pid = stopped_trainer(gac)
    slurm(cluster, "scancel", "--signal=USR2", jobs[gac.root])
    wait_until(lambda: sigterm_pending(pid), "the job's SIGTERM to its trainer")
    os.kill(pid, signal.SIGCONT)
    wait_until(lambda: job_state(jobs[gac.root]) == "PENDING", "submitit's requeue")
    slurm(cluster, "scontrol", "hold", jobs[gac.root])  # pending until this test releases it

    # Preemption or an admin's requeue: SIGTERM to every process of the job.
    stopped_trainer(sac)
    slurm(cluster, "scontrol", "requeue", jobs[sac.root])
    wait_until(lambda: job_state(jobs[sac.root]) == "PENDING", "Slurm's requeue")
    slurm(cluster, "scontrol", "hold", jobs[sac.root])

    again = sweep(root, cluster)
    assert again.returncode == 0, again.stderr
    assert "2 runs: 0 finished, 2 queued on Slurm, 0 to submit" in again.stdout
    assert f"(job {jobs[gac.root]}, PENDING)" in again.stdout
    assert recorded_jobs(str(root / ".submitit")) == jobs
    status = subprocess.run([sys.executable, "launch/status.py", f"--root={root}"], cwd=REPO,
                            env=cluster, capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert status.returncode == 0, status.stderr
    lines = status.stdout.splitlines()
    assert lines[0].endswith("slurm job")
    assert lines[1].startswith("walker-walk/gac/seed0") and " stopped " in lines[1]
    assert lines[1].endswith(f"{jobs[gac.root]} PENDING")

    for job_id in jobs.values():  # Slurm holds a requeued job back for two minutes
        slurm(cluster, "scontrol", "release", job_id)
        slurm(cluster, "scontrol", "update", f"JobId={job_id}", "StartTime=now")
    wait_until(lambda: all(run_status(p.root).state == "done" for p in (gac, sac)),
               "both runs trained and evaluated")

    for paths in (gac, sac):
        assert [r["step"] for r in read_rows(paths.eval_scores)] == [0, 400, 800, 1200]
        job_id = jobs[paths.root]
        out, err = log(root, job_id, "out"), log(root, job_id, "err")
        assert "stopped by signal 15 at env step" in out and "resumed from full checkpoint" in out
        assert "Traceback" not in err and "did not stop within" not in err
    assert "Requeued job" in log(root, jobs[gac.root], "out")  # by submitit, at once
    requeued = [line for line in log(root, jobs[sac.root], "err").splitlines()
                if "was stopped by SIGTERM" in line]
    assert len(requeued) == 1 and "it resumes from its newest checkpoint" in requeued[0]

    done = sweep(root, cluster)
    assert done.returncode == 0 and "2 runs: 2 finished, 0 to run" in done.stdout


def test_a_recorded_job_id_counts_only_while_that_job_is_the_sweeps(cluster, tmp_path):
    folder = str(tmp_path / ".submitit")
    os.makedirs(folder)
    hold = ("sbatch", "--parsable", "--hold", f"--output={tmp_path}/%j.out", "--wrap=true")
    ours = slurm(cluster, *hold, f"--comment={job_comment(folder)}").strip()
    other = slurm(cluster, *hold).strip()  # e.g. the id reused after a controller restart
    with submission_lock(folder):
        record_jobs(folder, {"/runs/a": ours, "/runs/b": other, "/runs/c": "999999"})
    assert queued_runs(folder, ["/runs/a", "/runs/b", "/runs/c"]) == {"/runs/a": (ours, "PENDING")}
    slurm(cluster, "scancel", ours, other)
    wait_until(lambda: job_state(ours) == "CANCELLED", "the cancel")
    assert queued_runs(folder, ["/runs/a"]) == {}
