"""The sweep's records of Slurm jobs and of finished runs, without a cluster (tests/test_slurm.py
 runs one)."""

import fcntl
import os
import subprocess
import sys

import pytest

from conftest import HANG_GUARD_S, REPO
from gac_dmc import slurm_queue


def test_records_merge_and_a_resubmission_replaces_the_old_job(tmp_path):
    folder = str(tmp_path / ".submitit")
    assert slurm_queue.recorded_jobs(folder) == {}
    with slurm_queue.submission_lock(folder):
        slurm_queue.record_jobs(folder, {"/r/a": "7_0", "/r/b": "7_1"})
    with slurm_queue.submission_lock(folder):
        slurm_queue.record_jobs(folder, {"/r/b": "9_0"})
    assert slurm_queue.recorded_jobs(folder) == {"/r/a": "7_0", "/r/b": "9_0"}


@pytest.mark.parametrize("content", ["", "[1", '["7_0"]', '{"/r/a": 7}'])
def test_a_damaged_record_is_one_line_naming_the_file(tmp_path, content):
    folder = tmp_path / ".submitit"
    folder.mkdir()
    (folder / slurm_queue.JOBS_FILE).write_text(content)
    with pytest.raises(slurm_queue.QueueError) as e:
        slurm_queue.recorded_jobs(str(folder))
    message = str(e.value)
    assert message.startswith(f"{folder / slurm_queue.JOBS_FILE} is not the record of this "
                              "sweep's Slurm jobs") and "\n" not in message


def test_a_damaged_done_file_is_one_line_naming_the_file(tmp_path):
    from gac_dmc.metrics import RowsError
    from gac_dmc.run_status import run_status
    from gac_dmc.workdir import RunPaths

    paths = RunPaths(str(tmp_path / "run"))
    os.makedirs(paths.root)
    for content in ("", '{"env_steps": "1200"}', "[]"):
        with open(paths.done, "w") as f:
            f.write(content)
        with pytest.raises(RowsError, match=f"^{paths.done} is not the record a finished trainer"):
            run_status(paths.root)
    with open(paths.done, "w") as f:
        f.write('{"env_steps": 1200}')
    assert run_status(paths.root).env_steps == 1200


def test_a_second_sweep_waits_for_the_first_to_record_its_jobs(tmp_path):
    folder = str(tmp_path / ".submitit")
    holder = subprocess.Popen(  # the first sweep, between reading the queue and recording
        [sys.executable, "-c", "import sys\nfrom gac_dmc import slurm_queue\n"
         f"with slurm_queue.submission_lock({folder!r}):\n"
         "    print('held', flush=True)\n    sys.stdin.readline()\n"
         f"    slurm_queue.record_jobs({folder!r}, {{'/r/a': '7_0'}})\n"],
        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n"
        with open(os.path.join(folder, slurm_queue.JOBS_FILE + ".lock"), "a") as lock:
            with pytest.raises(BlockingIOError):
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        holder.stdin.write("\n")
        holder.stdin.flush()
        with slurm_queue.submission_lock(folder):  # granted once the first has recorded
            assert slurm_queue.recorded_jobs(folder) == {"/r/a": "7_0"}
    finally:
        holder.stdin.close()
        assert holder.wait(timeout=HANG_GUARD_S) == 0


def test_runs_never_submitted_need_no_queue(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # no squeue: it must not be asked
    slurm_queue.record_jobs(str(tmp_path), {"/r/a": "7_0"})
    assert slurm_queue.queued_runs(str(tmp_path), ["/r/b"]) == {}


def test_an_unreadable_queue_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))
    slurm_queue.record_jobs(str(tmp_path), {"/r/a": "7_0"})
    with pytest.raises(slurm_queue.QueueError) as error:
        slurm_queue.queued_runs(str(tmp_path), ["/r/a"])
    assert str(error.value).startswith("cannot read the Slurm queue (squeue ")
    assert "\n" not in str(error.value)
