"""The sweep job's handling of its children under signals, with stand-in children (no Slurm)."""

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from gac_dmc import run_job

SLEEPER = [sys.executable, "-c", "import time; time.sleep(1000)"]


@pytest.fixture(autouse=True)
def no_children():
    yield
    for proc in run_job._CHILDREN.values():
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    run_job._CHILDREN.clear()


def test_stop_in_a_signal_handler_sees_the_child_exit_while_the_main_thread_waits(capfd):
    # Slurm's USR2 runs submitit's handler, hence `checkpoint`, inside the job's wait on its
    # trainer; that wait holds the Popen's lock.
    child = run_job._CHILDREN["train"] = subprocess.Popen(SLEEPER)
    previous = signal.signal(signal.SIGUSR2, lambda *_: run_job._stop(("train",), 60))

    def signal_once_waiting():
        while not child._waitpid_lock.locked():  # the main thread is inside child.wait()
            time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGUSR2)

    threading.Thread(target=signal_once_waiting).start()
    try:
        code = child.wait()
    finally:
        signal.signal(signal.SIGUSR2, previous)
    assert code == -signal.SIGTERM  # stopped by our SIGTERM, not killed after a timeout
    assert "did not stop" not in capfd.readouterr().err


def test_a_trainer_stopped_by_sigterm_ends_the_job_in_one_line_and_stops_the_evaluator(tmp_path):
    saved_and_exited = [sys.executable, "-c", "raise SystemExit(143)"]
    job = run_job.TrainAndEvaluate(saved_and_exited, SLEEPER, str(tmp_path))
    with pytest.raises(SystemExit) as stop:
        job()
    message = str(stop.value.code)
    assert "was stopped by SIGTERM" in message and "\n" not in message
    assert run_job._CHILDREN["eval"].wait() == -signal.SIGTERM


def test_any_other_trainer_failure_is_an_error_and_stops_the_evaluator(tmp_path):
    job = run_job.TrainAndEvaluate([sys.executable, "-c", "raise SystemExit(3)"], SLEEPER,
                                   str(tmp_path))
    with pytest.raises(RuntimeError, match="exited with code 3"):
        job()
    assert run_job._CHILDREN["eval"].wait() == -signal.SIGTERM
