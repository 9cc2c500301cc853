"""Which Slurm job holds each run of a sweep, so that a rerun never submits a queued run twice.

The sweep records `<sweep>/.submitit/jobs.json`, {workdir: job id}, at every submission, and tags
its jobs with the Slurm comment `gac_dmc:<that folder>`; the job id survives requeues. A recorded
job is queued when `squeue` lists it now, unfinished and with that comment (a job id that Slurm
has since given to another job does not count).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import subprocess
from typing import Iterator

from gac_dmc.workdir import read_json, write_json_atomic

JOBS_FILE = "jobs.json"
# States of jobs that squeue --states=all still lists (for MinJobAge) after they ended.
FINISHED_STATES = frozenset({"BOOT_FAIL", "CANCELLED", "COMPLETED", "DEADLINE", "FAILED",
                             "NODE_FAIL", "OUT_OF_MEMORY", "PREEMPTED", "REVOKED", "TIMEOUT"})


class QueueError(RuntimeError):
    """squeue did not answer, so which runs are queued is unknown."""


def job_comment(folder: str) -> str:
    """The Slurm comment that marks the jobs of the sweep whose submitit folder is `folder`."""
    return f"gac_dmc:{os.path.abspath(folder)}"


@contextlib.contextmanager
def submission_lock(folder: str) -> Iterator[None]:
    """Held from reading the queue to recording the new jobs: two sweeps at once submit in turn."""
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, JOBS_FILE + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def recorded_jobs(folder: str) -> dict[str, str]:
    """{workdir: job id} of the sweep whose submitit folder is `folder`; empty before any."""
    path = os.path.join(folder, JOBS_FILE)
    if not os.path.exists(path):
        return {}
    try:
        jobs = read_json(path)
    except ValueError as e:
        jobs = e
    if not isinstance(jobs, dict) or not all(isinstance(v, str) for v in jobs.values()):
        raise QueueError(f"{path} is not the record of this sweep's Slurm jobs ({jobs!r:.80}); "
                         "restore it, or delete it once squeue lists none of the sweep's jobs "
                         "(it keeps a rerun from submitting a queued run twice)")
    return jobs


def record_jobs(folder: str, jobs: dict[str, str]) -> None:
    """Adds `jobs` to the record, replacing older jobs of the same workdirs (hold the lock)."""
    write_json_atomic(os.path.join(folder, JOBS_FILE), {**recorded_jobs(folder), **jobs})


def queue_states() -> dict[str, tuple[str, str]]:
    """{job id: (state, comment)} of every job of this user that Slurm lists now, one line per
    array task, whatever the user's SQUEUE_* settings hide."""
    command = ["squeue", "--noheader", "--all", "--array", "--states=all",
               f"--user={os.getuid()}", "--format=%i %T %k"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("SQUEUE_")}
    try:
        out = subprocess.run(command, capture_output=True, text=True, check=True, env=env,
                             timeout=120).stdout
    except subprocess.CalledProcessError as e:
        raise QueueError(f"cannot read the Slurm queue ({' '.join(command)}: "
                         f"{' '.join((e.stderr or str(e)).split())})") from None
    except (OSError, subprocess.TimeoutExpired) as e:
        raise QueueError(f"cannot read the Slurm queue ({' '.join(command)}: {e})") from None
    states = {}
    for line in out.splitlines():
        job_id, state, comment = (line.split(None, 2) + ["", ""])[:3]
        states[job_id] = (state, comment)
    return states


def queued_runs(folder: str, workdirs: list[str]) -> dict[str, tuple[str, str]]:
    """{workdir: (job id, state)} of the given runs whose recorded job is still queued."""
    jobs = recorded_jobs(folder)
    mine = {w: jobs[w] for w in workdirs if w in jobs}
    if not mine:
        return {}
    states, comment = queue_states(), job_comment(folder)
    return {w: (j, states[j][0]) for w, j in mine.items()
            if j in states and states[j][1] == comment and states[j][0] not in FINISHED_STATES}
