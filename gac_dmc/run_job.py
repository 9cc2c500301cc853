"""One sweep job: a trainer and the evaluator following its workdir, as a submitit Checkpointable.

Two ways a Slurm job is interrupted, both ending in a resume from the trainer's checkpoint:
- At the time limit Slurm sends USR2 (`--signal_delay_s` before it): submitit calls `checkpoint`,
  which stops both children with SIGTERM (the trainer saves a full checkpoint first) and asks
  submitit to requeue this job.
- On preemption, `scontrol requeue` or `scancel`, Slurm sends SIGTERM to every process of the job:
  the trainer saves and exits with 143, and the job ends with one line; Slurm requeues it or not.
  A SIGTERM to the job's own process alone (a local sweep that is stopping) is passed on to the
  trainer, with the same end.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import submitit

from gac_dmc.workdir import RunPaths, open_append

_CHILDREN: dict[str, subprocess.Popen] = {}  # live processes of this job; never pickled
# The trainer's exit on SIGTERM or SIGINT (Ctrl-C): saved and exited, or killed before.
_STOPPED_BY = {code: sig.name for sig in (signal.SIGTERM, signal.SIGINT)
               for code in (128 + sig, -sig)}
# Of the warning window, what is left after the trainer's save: pickling and requeueing the job.
_REQUEUE_MARGIN_S = 20
_EVAL_STOP_S = 20  # the evaluator saves nothing; it only finishes the line it writes


def _error_line(log_path: str, start: int) -> str:
    """': <the evaluator's one-line error>' from what this attempt wrote to its log, or ''."""
    try:
        with open(log_path, "rb") as f:
            f.seek(start)
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return ""
    errors = [line for line in lines if line.startswith("gac_dmc.evaluate: error: ")]
    return f": {errors[-1]}" if errors else ""


def _ignore_usr2() -> None:
    # Slurm's --signal=USR2 reaches every process of the step; only this job acts on it, by
    # calling `checkpoint`, which stops the trainer with SIGTERM.
    signal.signal(signal.SIGUSR2, signal.SIG_IGN)


class TrainAndEvaluate(submitit.helpers.Checkpointable):
    """Runs `train_command` to completion with `eval_command` beside it."""

    signal_delay_s: float = 120  # also for jobs pickled before it was an argument

    def __init__(self, train_command: list[str], eval_command: list[str], workdir: str,
                 signal_delay_s: float = 120):
        self.train_command, self.eval_command, self.workdir = train_command, eval_command, workdir
        self.signal_delay_s = signal_delay_s

    def __call__(self) -> str:
        paths = RunPaths(self.workdir)
        os.makedirs(paths.eval_dir, exist_ok=True)
        log_path = paths.eval_log
        with open_append(log_path) as log:
            log_start = os.fstat(log.fileno()).st_size  # earlier attempts wrote before it
            _CHILDREN["eval"] = subprocess.Popen(self.eval_command, stdout=log, stderr=log,
                                                 preexec_fn=_ignore_usr2)
        # submitit's own handler ignores a SIGTERM to this process alone; it is the trainer's.
        previous = signal.signal(signal.SIGTERM, _pass_sigterm_to_the_trainer)
        try:
            _CHILDREN["train"] = subprocess.Popen(self.train_command, preexec_fn=_ignore_usr2)
            code = _CHILDREN["train"].wait()
            if code in _STOPPED_BY:
                _stop(("eval",), _EVAL_STOP_S)
                # SystemExit, not an exception: no traceback and no error result for the sweep.
                sys.exit(f"gac_dmc: the trainer in {self.workdir} was stopped by "
                         f"{_STOPPED_BY[code]} (a preemption, requeue or cancel of this job, or "
                         "Ctrl-C); it resumes from its newest checkpoint when the job or the "
                         "sweep runs again")
            if code != 0:
                _stop(("eval",), _EVAL_STOP_S)
                raise RuntimeError(f"trainer in {self.workdir} exited with code {code}")
            code = _CHILDREN["eval"].wait()  # it stops once DONE is there and all are scored
            if code != 0:
                raise RuntimeError(f"evaluator in {self.workdir} exited with code {code}"
                                   f"{_error_line(log_path, log_start)} (see {log_path})")
            return self.workdir
        finally:
            signal.signal(signal.SIGTERM, previous)

    def checkpoint(self, *args, **kwargs) -> submitit.helpers.DelayedSubmission:
        """Lets the trainer save, then asks submitit to requeue this job."""
        _stop(("train", "eval"), max(self.signal_delay_s - _REQUEUE_MARGIN_S, 1))
        return super().checkpoint(*args, **kwargs)


def _pass_sigterm_to_the_trainer(signum: int, frame: object) -> None:
    proc = _CHILDREN.get("train")
    if proc is not None and not _exited(proc):
        proc.send_signal(signal.SIGTERM)


def _exited(proc: subprocess.Popen) -> bool:
    """Whether `proc` has exited, asked without Popen's lock: `checkpoint` runs in a signal handler
    that interrupted `proc.wait()`, which holds it, so `poll` would say "running" until timeout."""
    if proc.returncode is not None:
        return True
    try:
        return os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
    except ChildProcessError:  # reaped already
        return True


def _stop(names: tuple[str, ...], timeout_s: float) -> None:
    """SIGTERM to each child, then wait for all within `timeout_s`; the trainer saves first."""
    procs = [p for p in (_CHILDREN.get(n) for n in names) if p is not None and not _exited(p)]
    for proc in procs:
        proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    while not all(_exited(p) for p in procs) and time.monotonic() < deadline:
        time.sleep(0.05)
    for name in names:
        proc = _CHILDREN.get(name)
        if proc is not None and not _exited(proc):
            print(f"gac_dmc: {name} did not stop within {timeout_s:.0f} s of SIGTERM; killing "
                  "it", file=sys.stderr)
            proc.kill()
