"""What a run's exploration did over training: `python -m gac_dmc.exploration_report
--workdir=<run>`.

From the replay of a full checkpoint (the newest, or --step), per --window env steps of training:
the executed actions' mean magnitude, their share at the bounds (|a| > 0.95), their mean change
from one agent step to the next within an episode (uniform random actions: 2/3), the episodes'
return and the part of it earned from agent step --from_position on, and with --observation (one
of the task's one-number observations, such as the humanoid's head_height) its mean and 99th
percentile from that position on. Two agents that learn from the same rewards can explore very
differently; this shows how, before their returns tell them apart.
Writes `<workdir>/plots/exploration_<step>.json` and prints the table.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from absl import flags

from gac_dmc.cli import run_app, run_reader_main
from gac_dmc.workdir import RunPaths, write_json_atomic

_PROG = "gac_dmc.exploration_report"

_WORKDIR = flags.DEFINE_string("workdir", None, "Run folder written by gac_dmc.train.")
_STEP = flags.DEFINE_integer("step", None, "Full checkpoint (env step) to read; default: newest.")
_WINDOW = flags.DEFINE_integer("window", 50_000, "Env steps of training per row.")
_FROM = flags.DEFINE_integer(
    "from_position", 50, "Agent step of an episode from which its late return and --observation "
                         "count (humanoid: 50, after the fall from the upright start).")
_OBSERVATION = flags.DEFINE_string(
    "observation", None, "A one-number observation of the task to follow, e.g. head_height.")


def exploration_report(workdir: str, step: int | None, window: int, from_position: int,
                       observation: str | None) -> tuple[dict[str, Any], str]:
    """Reads one full checkpoint's replay; returns the report and the JSON's path."""
    from gac_dmc.envs import observation_column
    from gac_dmc.policy import load_full
    from gac_dmc.stats import window_rows

    full = load_full(workdir, step)
    config, data = full.config, full.tree["replay"]["data"]
    column = (None if observation is None
              else observation_column(config.task, full.meta["obs_dim"], observation))
    slots = np.concatenate(full.episodes)
    position = np.concatenate([np.arange(len(e)) for e in full.episodes])
    rows = window_rows(np.asarray(data["action"])[slots],
                       np.asarray(data["reward"])[slots].astype(np.float64), position,
                       position == 0, full.acted_at(slots) // window, from_position,
                       None if column is None else np.asarray(data["obs"])[slots, column])
    report = {"task": config.task, "agent": config.agent.name, "step": full.step,
              "window": window, "warmup_steps": config.warmup_steps,
              "from_position": from_position, "observation": observation, "rows": rows}
    path = RunPaths(os.path.abspath(workdir)).plot(f"exploration_{full.step}.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_json_atomic(path, report)
    return report, path


def format_report(report: dict[str, Any]) -> str:
    """The report as a text table, one row per window of env steps."""
    from gac_dmc.stats import window_table

    window = report["window"]
    title = (f"{report['task']} {report['agent']} at {report['step']} env steps: "
             f"{sum(r['episodes'] for r in report['rows'])} complete training episodes in the "
             f"replay (warm-up: the first {report['warmup_steps']} env steps)")
    spans = [f"{_steps(r['window'] * window)}-{_steps((r['window'] + 1) * window)}"
             for r in report["rows"]]
    return "\n".join([title, window_table("env steps", spans, report["rows"],
                                          report["from_position"], report["observation"])])


def _steps(n: int) -> str:
    return f"{n // 1000}k" if n and n % 1000 == 0 else str(n)


def _report() -> list[str]:
    if not _WORKDIR.value:
        raise ValueError("pass --workdir=<run folder>")
    if _WINDOW.value < 1:
        raise ValueError(f"--window must be at least 1 env step, got {_WINDOW.value}")
    if _FROM.value < 0:
        raise ValueError(f"--from_position must be at least 0, got {_FROM.value}")
    report, path = exploration_report(_WORKDIR.value, _STEP.value, _WINDOW.value, _FROM.value,
                                      _OBSERVATION.value)
    return [format_report(report), path]


if __name__ == "__main__":
    run_app(run_reader_main(_PROG, _report), _PROG)
