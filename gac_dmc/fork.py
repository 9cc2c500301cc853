"""Forks a run at one of its full checkpoints into a new run folder, for paired comparisons.

  python -m gac_dmc.fork --run=runs/cheetah-run/gac/seed0 --step=50000 --workdir=runs/no-reset/seed0
  python -m gac_dmc.train --workdir=runs/no-reset/seed0 --config=<the run's config> \
      --config.reset_interval=0 --allow_config_change

The new folder holds the run as it stood at `step`: that full checkpoint, the policy checkpoints,
metric rows, evaluation scores and videos up to it, and config.json as that checkpoint trained
under; `forked_from.json` names the source. Training it resumes there, as a resume of the source
would, under whatever config the train command gives (the change is logged in
config_changes.jsonl), so the two runs share their history up to `step` bit for bit and differ
only by the change after it: a paired comparison that costs only the steps after `step`.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import shutil

from absl import flags

from gac_dmc.checkpointing import CheckpointError, finalized_steps, requested_steps, restore_path
from gac_dmc.cli import run_app, run_reader_main
from gac_dmc.metrics import (best_score, first_reward_step, read_rows, score_row_problem,
                             train_row_problem, write_rows)
from gac_dmc.workdir import FORK_TMP_SUFFIX, RunPaths, run_folder_above, write_json_atomic

_PROG = "gac_dmc.fork"


def fork_run(source: str, step: int, workdir: str) -> RunPaths:
    """Writes the fork of `source` at full checkpoint `step` into `workdir`, whole or not at all:
    it is assembled in `<workdir>.fork-tmp` (a leftover of a killed fork is replaced) and renamed
    into place once its checkpoint reads back intact."""
    src, dst = RunPaths(os.path.abspath(source)), RunPaths(os.path.abspath(workdir))
    if not os.path.isfile(src.config):
        raise ValueError(f"--run={source} is not a run folder (no config.json)")
    above = run_folder_above(dst.root)
    if above:
        raise ValueError(f"--workdir={workdir} is inside the run folder {above}; choose a folder "
                         "outside it")
    if os.path.lexists(dst.root) and (not os.path.isdir(dst.root) or os.listdir(dst.root)):
        raise ValueError(f"--workdir={workdir} exists and is not empty; a fork starts a new folder")
    requested_steps(src.checkpoints, step, "full")
    # Read before anything is copied: a damaged line is reported in the source, where it is fixed.
    train_rows = [r for r in read_rows(src.train_metrics, train_row_problem) if r["step"] <= step]
    scores = [r for r in read_rows(src.eval_scores, score_row_problem) if r["step"] <= step]
    videos = [r["video"] for r in scores if _is_video(r.get("video"))]

    new = RunPaths(dst.root + FORK_TMP_SUFFIX)
    shutil.rmtree(new.root, ignore_errors=True)
    missing = []  # the folders above the fork that it creates, lowest first
    parent = os.path.dirname(dst.root)
    while not os.path.exists(parent):
        missing.append(parent)
        parent = os.path.dirname(parent)
    try:
        checkpoint = os.path.join(new.checkpoints, str(step))
        shutil.copytree(os.path.join(src.checkpoints, str(step)), checkpoint)
        try:  # the source's trainer may have deleted it, file by file, while it was copied
            _, metadata = restore_path(checkpoint)
        except CheckpointError as e:
            raise ValueError(f"full checkpoint {step} of {source} does not read back ({e}): it "
                             "is damaged in the source or was deleted while it was copied; fork "
                             "another step") from None
        os.makedirs(new.policy)
        for kept in finalized_steps(src.policy):
            if kept <= step:
                shutil.copytree(os.path.join(src.policy, str(kept)),
                                os.path.join(new.policy, str(kept)))
        for folder in (src.train_tensorboard, src.eval_tensorboard):  # writers purge past `step`
            if os.path.isdir(folder):
                shutil.copytree(folder, new.root + folder[len(src.root):])
        for path, rows in ((new.train_metrics, train_rows), (new.eval_scores, scores)):
            if rows:
                os.makedirs(os.path.dirname(path), exist_ok=True)
                write_rows(path, rows)
        reward_step = first_reward_step(src.first_reward)
        if reward_step is not None and reward_step <= step:
            os.makedirs(os.path.dirname(new.first_reward), exist_ok=True)
            shutil.copy2(src.first_reward, new.first_reward)
        best = best_score(scores)
        if best:
            write_json_atomic(new.eval_best, {"step": best["step"],
                                              "return_mean": best["return_mean"]})
        for video in videos:
            if os.path.isfile(os.path.join(src.eval_dir, video)):  # one deleted by hand stays so
                os.makedirs(new.eval_videos, exist_ok=True)
                shutil.copy2(os.path.join(src.eval_dir, video), os.path.join(new.eval_dir, video))
        write_json_atomic(new.config, metadata["config"])
        write_json_atomic(new.forked_from, {
            "run": src.root, "step": step,
            "forked_at": datetime.datetime.now(datetime.timezone.utc).isoformat()})
        if os.path.isdir(dst.root):
            os.rmdir(dst.root)  # empty, checked above
        os.rename(new.root, dst.root)
    except BaseException:
        shutil.rmtree(new.root, ignore_errors=True)
        for folder in missing:  # each while empty: another run may have come to share it
            with contextlib.suppress(OSError):
                os.rmdir(folder)
        raise
    return dst


def _is_video(path: object) -> bool:
    """Whether a score row's `video` names a file of eval/videos (rows are read, not trusted)."""
    return (isinstance(path, str) and os.path.dirname(path) == "videos"
            and os.path.basename(path) not in ("", ".", ".."))


def _work() -> list[str]:
    run, step, workdir = (flags.FLAGS[name].value for name in ("run", "step", "workdir"))
    if not (run and step is not None and workdir):
        raise ValueError("pass --run=<run folder>, --step=<full checkpoint step> and "
                         "--workdir=<new run folder>")
    dst = fork_run(run, step, workdir)
    return [f"forked {os.path.abspath(run)} at env step {step} into {dst.root}",
            f"train it with the source's command and the change: python -m gac_dmc.train "
            f"--workdir={workdir} --config=<its config> <its --config.* overrides> "
            "<the changed fields> --allow_config_change (the trainer prints what changed)"]


if __name__ == "__main__":  # the flags only here: bench/learning.py imports fork_run
    flags.DEFINE_string("run", None, "Run folder to fork (written by gac_dmc.train).")
    flags.DEFINE_integer("step", None, "Env step of the full checkpoint to fork at.")
    flags.DEFINE_string("workdir", None, "New run folder; must not exist or be empty.")
    run_app(run_reader_main(_PROG, _work), _PROG)
