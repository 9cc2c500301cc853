"""Which Slurm job holds each run of a sweep, so that a rerun never submits a queued run twice.

The sweep records `<sweep>/.submitit/jobs.json`, {workdir: job id}, at every submission; the job
id survives requeues. Whether a recorded job is still queued is what `squeue` says now.
"""

from __future__ import annotations

import fcntl
import getpass
import os
import subprocess

from gac_dmc.workdir import read_json, write_json_atomic

JOBS_FILE = "jobs.json"
# squeue lists finished jobs for a while (MinJobAge) in these states; any other state is queued.
FINISHED_STATES = frozenset({"BOOT_FAIL", "CANCELLED", "COMPLETED", "DEADLINE", "FAILED",
                             "NODE_FAIL", "OUT_OF_MEMORY", "PREEMPTED", "TIMEOUT"})


class QueueError(RuntimeError):
    """squeue did not answer, so which runs are queued is unknown."""


def recorded_jobs(folder: str) -> dict[str, str]:
    """{workdir: job id} of the sweep whose submitit folder is `folder`; empty before any."""
    path = os.path.join(folder, JOBS_FILE)
    return read_json(path) if os.path.exists(path) else {}


def record_jobs(folder: str, jobs: dict[str, str]) -> None:
    """Adds `jobs` to the record, replacing older jobs of the same workdirs."""
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, JOBS_FILE + ".lock"), "a") as lock:  # two sweeps at once
        fcntl.flock(lock, fcntl.LOCK_EX)
        write_json_atomic(os.path.join(folder, JOBS_FILE), {**recorded_jobs(folder), **jobs})


def queue_states() -> dict[str, str]:
    """{job id: state} of this user's jobs that Slurm lists now, one line per array task."""
    command = ["squeue", "--noheader", "--array", f"--user={getpass.getuser()}",
               "--format=%i %T"]
    try:
        out = subprocess.run(command, capture_output=True, text=True, check=True,
                             timeout=120).stdout
    except (OSError, subprocess.SubprocessError) as e:
        detail = getattr(e, "stderr", None) or str(e)
        raise QueueError(f"cannot read the Slurm queue ({' '.join(command)}: "
                         f"{' '.join(detail.split())})") from None
    return dict(line.split(None, 1) for line in out.splitlines() if line.strip())


def queued_runs(folder: str, workdirs: list[str]) -> dict[str, tuple[str, str]]:
    """{workdir: (job id, state)} of the given runs whose recorded job is still queued."""
    jobs = recorded_jobs(folder)
    mine = {w: jobs[w] for w in workdirs if w in jobs}
    if not mine:
        return {}
    states = queue_states()
    return {w: (j, states[j]) for w, j in mine.items()
            if j in states and states[j] not in FINISHED_STATES}
