"""Reads where a run folder stands, for sweeps and status tables; reads only, never writes."""

from __future__ import annotations

import dataclasses
import fcntl
import os

from gac_dmc.checkpointing import finalized_steps
from gac_dmc.metrics import RowsError, read_rows, score_row_problem
from gac_dmc.workdir import RunPaths, read_json


@dataclasses.dataclass
class RunStatus:
    state: str  # pending | running | stopped | failed | evaluating | done
    env_steps: int
    last_return: float | None
    best_return: float | None
    scored: int
    policy_checkpoints: int
    error: str | None = None  # a failed trainer's one-line error


def _locked(path: str) -> bool:
    """Whether a live process holds the flock at `path`."""
    if not os.path.exists(path):
        return False
    with open(path) as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(handle, fcntl.LOCK_UN)
    return False


def run_status(workdir: str) -> RunStatus:
    """State of training and evaluation of one run; RowsError for a damaged metrics file."""
    paths = RunPaths(workdir)
    policy_steps = finalized_steps(paths.policy)
    rows = read_rows(paths.eval_scores, score_row_problem)
    scored = {r["step"] for r in rows}
    ok = [r for r in rows if r["status"] == "ok"]
    done = os.path.exists(paths.done)
    if done:
        env_steps = _finished_steps(paths.done)
    else:
        train_rows = read_rows(paths.train_metrics)
        env_steps = max([*finalized_steps(paths.checkpoints),
                         *(r["step"] for r in train_rows[-1:])], default=0)
    if done and scored >= set(policy_steps):
        state = "done"
    elif done:
        state = "evaluating"
    elif _locked(paths.lock):
        state = "running"
    elif os.path.exists(paths.failed):
        state = "failed"
    elif policy_steps:
        state = "stopped"
    else:
        state = "pending"
    return RunStatus(state=state, env_steps=env_steps,
                     last_return=ok[-1]["return_mean"] if ok else None,
                     best_return=max((r["return_mean"] for r in ok), default=None),
                     scored=len(scored), policy_checkpoints=len(policy_steps),
                     error=recorded_error(paths.failed) if state == "failed" else None)


def _finished_steps(path: str) -> int:
    """The env steps a DONE file records (written whole, but a person may have edited it)."""
    try:
        steps = read_json(path)["env_steps"]
    except (ValueError, KeyError, TypeError) as e:
        steps = e
    if isinstance(steps, bool) or not isinstance(steps, int):
        raise RowsError(f"{path} is not the record a finished trainer writes ({steps!r}); delete "
                        "it and rerun the run's trainer, which finishes the run from its "
                        "checkpoints")
    return steps


def recorded_error(path: str) -> str:
    """The error a FAILED file records (written whole, but a person may have edited it)."""
    try:
        content = read_json(path)
    except (OSError, ValueError):
        content = None
    error = content.get("error") if isinstance(content, dict) else None
    return error if isinstance(error, str) else f"{path} holds no error line"
