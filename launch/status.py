"""Prints where each run of a sweep stands: python launch/status.py --root=runs/<sweep>."""

from __future__ import annotations

import os
import sys

from absl import app, flags, logging

from gac_dmc.cli import one_line_flags_parser
from gac_dmc.curves import find_runs
from gac_dmc.metrics import RowsError
from gac_dmc.run_status import run_status

_ROOT = flags.DEFINE_string("root", None, "Sweep folder (or any folder holding runs).")


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def main(argv: list[str]) -> None:
    logging.set_verbosity(logging.WARNING)
    if len(argv) > 1 or not _ROOT.value:
        sys.exit("status: error: usage: python launch/status.py --root=<sweep folder>")
    if not os.path.isdir(_ROOT.value):
        sys.exit(f"status: error: no such folder: {_ROOT.value}")
    runs = find_runs([_ROOT.value])
    if not runs:
        sys.exit(f"status: error: no runs under {_ROOT.value}")
    root = os.path.abspath(_ROOT.value)
    print(f"{'run':<40} {'state':<11} {'env steps':>10} {'scored':>7} {'last':>8} {'best':>8}")
    for run in runs:
        try:
            s = run_status(run)
        except RowsError as e:
            sys.exit(f"status: error: {e}")
        print(f"{os.path.relpath(run, root):<40} {s.state:<11} {s.env_steps:>10} "
              f"{s.scored:>3}/{s.policy_checkpoints:<3} {_fmt(s.last_return):>8} "
              f"{_fmt(s.best_return):>8}")


if __name__ == "__main__":
    app.run(main, flags_parser=one_line_flags_parser("status"))
