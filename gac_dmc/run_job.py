"""One sweep job: a trainer and the evaluator following its workdir, as a submitit Checkpointable.

On a time limit or preemption submitit calls `checkpoint`: the trainer gets SIGTERM, writes a full
checkpoint and exits, and the same job is requeued; it then resumes from that checkpoint.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import submitit

from gac_dmc.workdir import open_append

_CHILDREN: dict[str, subprocess.Popen] = {}  # live processes of this job; never pickled


def _ignore_usr2() -> None:
    # Slurm's --signal=USR2 reaches every process of the step; only this job acts on it, by
    # calling `checkpoint`, which stops the trainer with SIGTERM.
    signal.signal(signal.SIGUSR2, signal.SIG_IGN)


class TrainAndEvaluate(submitit.helpers.Checkpointable):
    """Runs `train_command` to completion with `eval_command` beside it."""

    def __init__(self, train_command: list[str], eval_command: list[str], workdir: str):
        self.train_command, self.eval_command, self.workdir = train_command, eval_command, workdir

    def __call__(self) -> str:
        os.makedirs(os.path.join(self.workdir, "eval"), exist_ok=True)
        with open_append(os.path.join(self.workdir, "eval", "evaluator.log")) as log:
            _CHILDREN["eval"] = subprocess.Popen(self.eval_command, stdout=log, stderr=log,
                                                 preexec_fn=_ignore_usr2)
        _CHILDREN["train"] = subprocess.Popen(self.train_command, preexec_fn=_ignore_usr2)
        code = _CHILDREN["train"].wait()
        if code != 0:
            _stop("eval")
            raise RuntimeError(f"trainer in {self.workdir} exited with code {code}")
        code = _CHILDREN["eval"].wait()  # it stops by itself once DONE is there and all are scored
        if code != 0:
            raise RuntimeError(f"evaluator in {self.workdir} exited with code {code}; see "
                               f"{self.workdir}/eval/evaluator.log")
        return self.workdir

    def checkpoint(self, *args, **kwargs) -> submitit.helpers.DelayedSubmission:
        """Lets the trainer save, then asks submitit to requeue this job."""
        _stop("train")
        _stop("eval")
        return super().checkpoint(*args, **kwargs)


def _stop(name: str, timeout: float = 100) -> None:
    """SIGTERM, then wait: the trainer saves a full checkpoint before it exits."""
    proc = _CHILDREN.get(name)
    if proc is not None and proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            print(f"{name} did not stop within {timeout} s (Slurm's signal_delay_s is 120); "
                  "killing it", file=sys.stderr)
            proc.kill()
