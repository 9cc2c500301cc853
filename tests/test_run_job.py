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


@pytest.mark.parametrize("code, name", [(143, "SIGTERM"), (130, "SIGINT")])
def test_a_trainer_stopped_by_a_signal_ends_the_job_in_one_line_and_stops_the_evaluator(
        tmp_path, code, name):
    saved_and_exited = [sys.executable, "-c", f"raise SystemExit({code})"]
    job = run_job.TrainAndEvaluate(saved_and_exited, SLEEPER, str(tmp_path))
    handler = signal.getsignal(signal.SIGTERM)
    with pytest.raises(SystemExit) as stop:
        job()
    message = str(stop.value.code)
    assert f"was stopped by {name}" in message and "\n" not in message
    assert run_job._CHILDREN["eval"].wait() == -signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is handler  # the job's own is gone with it


def test_any_other_trainer_failure_is_an_error_and_stops_the_evaluator(tmp_path):
    job = run_job.TrainAndEvaluate([sys.executable, "-c", "raise SystemExit(3)"], SLEEPER,
                                   str(tmp_path))
    with pytest.raises(RuntimeError, match="exited with code 3"):
        job()
    assert run_job._CHILDREN["eval"].wait() == -signal.SIGTERM


def test_an_evaluator_failure_names_the_evaluators_own_error_line(tmp_path):
    evaluator = [sys.executable, "-c", "import sys; print('step 0'); sys.exit('gac_dmc.evaluate: "
                 "error: planted')"]
    job = run_job.TrainAndEvaluate([sys.executable, "-c", "pass"], evaluator, str(tmp_path))
    with pytest.raises(RuntimeError, match="exited with code 1: gac_dmc.evaluate: error: planted"):
        job()
