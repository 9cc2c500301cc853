"""Prints where each run of a sweep stands, and its Slurm job: launch/status.py --root=<sweep>."""

from __future__ import annotations

import os
import sys

from absl import flags, logging

from gac_dmc.cli import run_app
from gac_dmc.curves import find_runs
from gac_dmc.metrics import RowsError
from gac_dmc.run_status import run_status
from gac_dmc.slurm_queue import QueueError, job_comment, queue_states, recorded_jobs

_ROOT = flags.DEFINE_string("root", None, "Sweep folder (or any folder holding runs).")


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def slurm_jobs(root: str) -> dict[str, str] | None:
    """{workdir: "job id STATE"} of a Slurm sweep at `root`; None for a sweep that never used it."""
    folder = os.path.join(root, ".submitit")
    jobs = recorded_jobs(folder)
    if not jobs:
        return None
    try:
        states = queue_states()
    except QueueError as e:
        print(f"status: warning: {e}; job states unknown", file=sys.stderr)
        states = {}
    ours = {j: state for j, (state, comment) in states.items() if comment == job_comment(folder)}
    return {w: f"{j} {ours.get(j, '-')}" for w, j in jobs.items()}


def main(argv: list[str]) -> None:
    logging.set_verbosity(logging.WARNING)
    if len(argv) > 1 or not _ROOT.value:
        sys.exit("status: error: usage: python launch/status.py --root=<sweep folder>")
    if not os.path.isdir(_ROOT.value):
        sys.exit(f"status: error: no such folder: {_ROOT.value}")
    root = os.path.abspath(_ROOT.value)
    try:
        jobs = slurm_jobs(root)
    except QueueError as e:
        sys.exit(f"status: error: {e}")
    # A submitted run whose trainer has not started yet has no config.json.
    runs = sorted({*find_runs([root]), *(jobs or {})})
    if not runs:
        sys.exit(f"status: error: no runs under {_ROOT.value}")
    header = f"{'run':<40} {'state':<11} {'env steps':>10} {'scored':>7} {'last':>8} {'best':>8}"
    print(header + ("  slurm job" if jobs is not None else ""))
    for run in runs:
        try:
            s = run_status(run)
        except RowsError as e:
            sys.exit(f"status: error: {e}")
        line = (f"{os.path.relpath(run, root):<40} {s.state:<11} {s.env_steps:>10} "
                f"{s.scored:>3}/{s.policy_checkpoints:<3} {_fmt(s.last_return):>8} "
                f"{_fmt(s.best_return):>8}")
        if jobs is not None:
            line += f"  {jobs.get(run, '-')}"
        print(line)
        if s.error:
            print(f"  {s.error}")


if __name__ == "__main__":
    run_app(main, "status")
