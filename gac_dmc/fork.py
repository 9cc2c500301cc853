"""Forks a run at one of its full checkpoints into a new run folder, for paired comparisons.

  python -m gac_dmc.fork --run=runs/cheetah-run/gac/seed0 --step=50000 --workdir=runs/no-reset/seed0
  python -m gac_dmc.train --workdir=runs/no-reset/seed0 --config=<the run's config> \
      --config.reset_interval=0 --allow_config_change

The new folder holds the run as it stood at `step`: that full checkpoint, the policy checkpoints,
metric rows, evaluation scores and videos up to it, and config.json as that checkpoint trained
under; `forked_from.json` names the source. Training it resumes there, as a resume of the source
would, under whatever config the train command gives (the change is logged in
config_changes.jsonl), so the two runs share their history up to `step` bit for bit and differ
only by the change after it: half the cost of a second run from scratch, and a paired comparison.
"""

from __future__ import annotations

import datetime
import os
import shutil

from absl import flags

from gac_dmc.checkpointing import finalized_steps, read_metadata, requested_steps
from gac_dmc.cli import run_app, run_reader_main
from gac_dmc.metrics import read_rows, score_row_problem, truncate_rows
from gac_dmc.workdir import RunPaths, read_json, write_json_atomic

_PROG = "gac_dmc.fork"

_RUN = flags.DEFINE_string("run", None, "Run folder to fork (written by gac_dmc.train).")
_STEP = flags.DEFINE_integer("step", None, "Env step of the full checkpoint to fork at.")
_WORKDIR = flags.DEFINE_string("workdir", None, "New run folder; must not exist or be empty.")


def fork_run(source: str, step: int, workdir: str) -> RunPaths:
    """Writes the fork of `source` at full checkpoint `step` into `workdir`, whole or not at all
    (it is assembled beside `workdir` and renamed into place)."""
    src, dst = RunPaths(os.path.abspath(source)), RunPaths(os.path.abspath(workdir))
    if not os.path.isfile(src.config):
        raise ValueError(f"--run={source} is not a run folder (no config.json)")
    if os.path.commonpath([src.root, dst.root]) == src.root:
        raise ValueError(f"--workdir={workdir} is inside the run it forks; choose a folder outside")
    if os.path.lexists(dst.root) and (not os.path.isdir(dst.root) or os.listdir(dst.root)):
        raise ValueError(f"--workdir={workdir} exists and is not empty; a fork starts a new folder")
    requested_steps(src.checkpoints, step, "full")
    config = read_metadata(os.path.join(src.checkpoints, str(step)))["config"]

    new = RunPaths(f"{dst.root}.fork-tmp{os.getpid()}")
    shutil.rmtree(new.root, ignore_errors=True)
    try:
        shutil.copytree(os.path.join(src.checkpoints, str(step)),
                        os.path.join(new.checkpoints, str(step)))
        os.makedirs(new.policy)
        for kept in finalized_steps(src.policy):
            if kept <= step:
                shutil.copytree(os.path.join(src.policy, str(kept)),
                                os.path.join(new.policy, str(kept)))
        for folder in (src.train_tensorboard, src.eval_tensorboard):  # writers purge past `step`
            if os.path.isdir(folder):
                shutil.copytree(folder, new.root + folder[len(src.root):])
        _copy_rows(src.train_metrics, new.train_metrics, step)
        if os.path.isfile(src.first_reward) and read_json(src.first_reward)["env_steps"] <= step:
            shutil.copy2(src.first_reward, new.first_reward)
        _copy_rows(src.eval_scores, new.eval_scores, step)
        scored = read_rows(new.eval_scores, score_row_problem)
        ok = [r for r in scored if r["status"] == "ok"]
        if ok:  # as the evaluator keeps it: the best mean return so far
            best = max(ok, key=lambda r: r["return_mean"])
            write_json_atomic(new.eval_best, {"step": best["step"],
                                              "return_mean": best["return_mean"]})
        for row in scored:  # a video deleted by hand stays deleted
            if row.get("video") and os.path.isfile(os.path.join(src.eval_dir, row["video"])):
                os.makedirs(new.eval_videos, exist_ok=True)
                shutil.copy2(os.path.join(src.eval_dir, row["video"]),
                             os.path.join(new.eval_dir, row["video"]))
        write_json_atomic(new.config, config)
        write_json_atomic(os.path.join(new.root, "forked_from.json"), {
            "run": src.root, "step": step,
            "forked_at": datetime.datetime.now(datetime.timezone.utc).isoformat()})
        if os.path.isdir(dst.root):
            os.rmdir(dst.root)  # empty, checked above
        os.makedirs(os.path.dirname(dst.root), exist_ok=True)
        os.rename(new.root, dst.root)
    except BaseException:
        shutil.rmtree(new.root, ignore_errors=True)
        raise
    return dst


def _copy_rows(src: str, dst: str, step: int) -> None:
    """A JSON-lines file's rows up to `step`, if the source has the file."""
    if os.path.isfile(src):
        os.makedirs(os.path.dirname(dst), exist_ok=True)
        shutil.copy2(src, dst)
        truncate_rows(dst, step)


def _work() -> list[str]:
    if not (_RUN.value and _STEP.value is not None and _WORKDIR.value):
        raise ValueError("pass --run=<run folder>, --step=<full checkpoint step> and "
                         "--workdir=<new run folder>")
    dst = fork_run(_RUN.value, _STEP.value, _WORKDIR.value)
    return [f"forked {os.path.abspath(_RUN.value)} at env step {_STEP.value} into {dst.root}",
            f"train it with: python -m gac_dmc.train --workdir={_WORKDIR.value} --config=<config> "
            "<the changed --config.* fields> --allow_config_change"]


if __name__ == "__main__":
    run_app(run_reader_main(_PROG, _work), _PROG)
