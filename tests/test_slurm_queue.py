"""The sweep's record of Slurm jobs, without a cluster (tests/test_slurm.py runs one)."""

import pytest

from gac_dmc import slurm_queue


def test_records_merge_and_a_resubmission_replaces_the_old_job(tmp_path):
    folder = str(tmp_path / ".submitit")
    assert slurm_queue.recorded_jobs(folder) == {}
    with slurm_queue.submission_lock(folder):
        slurm_queue.record_jobs(folder, {"/r/a": "7_0", "/r/b": "7_1"})
    with slurm_queue.submission_lock(folder):
        slurm_queue.record_jobs(folder, {"/r/b": "9_0"})
    assert slurm_queue.recorded_jobs(folder) == {"/r/a": "7_0", "/r/b": "9_0"}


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
