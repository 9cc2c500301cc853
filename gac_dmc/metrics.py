"""Metric rows to a JSON-lines file and TensorBoard, truncated on resume so no row is repeated."""

from __future__ import annotations

import json
import math
import os
import threading
from typing import Any, Callable

from gac_dmc.workdir import open_append, open_new

# Keys that measure the machine, not the run: they differ between otherwise identical runs.
TIMING_KEYS = ("steps_per_second", "elapsed_s")


class RowsError(ValueError):
    """A line of a JSON-lines file that is not a row; the message names the file and line."""


def step_row_problem(row: Any) -> str | None:
    """What keeps `row` from being a row of any metrics file (an object with its env step)."""
    if not isinstance(row, dict):
        return f"a JSON {type(row).__name__}, not an object"
    step = row.get("step")
    if isinstance(step, bool) or not isinstance(step, int) or step < 0:
        return f"no env step (\"step\": {step!r})"
    return None


def _number_problem(row: dict[str, Any], key: str) -> str | None:
    value = row.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"no number \"{key}\" ({value!r})"
    return None


def train_row_problem(row: Any) -> str | None:
    """What keeps `row` from being a row of metrics/train.jsonl, or None."""
    return step_row_problem(row) or _number_problem(row, "episode_return")


def score_row_problem(row: Any) -> str | None:
    """What keeps `row` from being a row of eval/scores.jsonl, or None."""
    problem = step_row_problem(row)
    if problem is None and row.get("status") not in ("ok", "failed"):
        problem = f"status {row.get('status')!r} is neither ok nor failed"
    if problem is None and row["status"] == "ok":
        problem = _number_problem(row, "return_mean")
    return problem


def best_score(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The scored row with the highest mean return (best.json's), or None before one is ok."""
    return max((r for r in rows if r["status"] == "ok"), key=lambda r: r["return_mean"],
               default=None)


def first_reward_step(path: str) -> int | None:
    """The env step of a run's first-reward record; None without one or for a damaged one,
    which the results CSV reader reports."""
    try:
        with open(path) as f:
            step = json.load(f)["env_steps"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return step if isinstance(step, int) and not isinstance(step, bool) else None


def read_rows(path: str, row_problem: Callable[[Any], str | None] = step_row_problem
              ) -> list[dict[str, Any]]:
    """All rows. A torn last line (a kill during a write leaves it without its newline) is
    dropped; any other line that is not a row raises RowsError, so no good row after it is lost."""
    if not os.path.exists(path):
        return []
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = f.readlines()
    rows = []
    for number, line in enumerate(lines, 1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines) and not line.endswith("\n"):
                break
            problem = "not JSON"
        else:
            problem = row_problem(row)
        if problem:
            raise RowsError(f"{path} line {number} is not a row ({problem}); the file is left "
                            "as it is: repair or delete that line, then rerun")
        rows.append(row)
    return rows


def truncate_rows(path: str, last_step: int) -> None:
    """Keeps rows with step <= last_step, replacing the file atomically."""
    write_rows(path, [r for r in read_rows(path) if r["step"] <= last_step])


def write_rows(path: str, rows: list[dict[str, Any]]) -> None:
    """Writes `rows` as the JSON-lines file at `path`, replacing it atomically."""
    with open_new(path + ".tmp") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(path + ".tmp", path)


def _quiet_tensorboard_writer_thread(previous: Callable) -> Callable:
    """A threading.excepthook without the traceback of TensorBoard's writer thread: that thread
    keeps its error (a full disk, say) and raises it in ours at the next write or flush, where it
    ends the program in one line. Every other thread's error goes to `previous`."""

    def hook(args: threading.ExceptHookArgs) -> None:
        if type(args.thread).__name__ != "_AsyncWriterThread" or \
                not issubclass(args.exc_type, OSError):
            previous(args)

    hook.quiets_tensorboard = True
    return hook


class MetricsWriter:
    """Appends rows to `<name>.jsonl` and scalars to a TensorBoard folder, both continuing after
    `start_step` (rows and events written later by an interrupted run are discarded)."""

    def __init__(self, jsonl_path: str, tensorboard_dir: str, start_step: int):
        from torch.utils.tensorboard import SummaryWriter  # slow import; only writers need it

        os.makedirs(os.path.dirname(jsonl_path), exist_ok=True)
        truncate_rows(jsonl_path, start_step)
        self._file = open_append(jsonl_path)
        if not getattr(threading.excepthook, "quiets_tensorboard", False):
            threading.excepthook = _quiet_tensorboard_writer_thread(threading.excepthook)
        self._tb = SummaryWriter(tensorboard_dir, purge_step=start_step + 1, flush_secs=30)

    def write(self, row: dict[str, Any]) -> None:
        self._file.write(json.dumps(row) + "\n")
        self._file.flush()
        for key, value in row.items():
            if key != "step" and isinstance(value, (int, float)) and math.isfinite(value):
                self._tb.add_scalar(key, value, global_step=row["step"])

    def sync(self) -> None:
        """Forces rows to disk, before a checkpoint claims them."""
        self._file.flush()
        os.fsync(self._file.fileno())
        self._tb.flush()

    def close(self) -> None:
        self.sync()
        self._file.close()
        self._tb.close()
