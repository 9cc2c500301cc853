"""Scores policy checkpoints in a process of its own: `python -m gac_dmc.evaluate --workdir=<run>`.

Follows the run (default) and scores every policy checkpoint once, in step order, until the trainer's
DONE marker is there and all are scored (a folder that is not a run yet is refused, or with
`--wait_for_run` waited for); `--once` scores what exists and exits; `--checkpoint=<step
folder>` scores one checkpoint from anywhere. Writes only `<workdir>/eval/` (see WORKSPACE.md).
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import sys
import time
from typing import Any

from absl import flags, logging

from gac_dmc.checkpointing import IncompatibleCheckpoint, finalized_steps
from gac_dmc.cli import run_app
from gac_dmc.episode import CtrlC, run_episode
from gac_dmc.gl import nvidia_gpu_visible, select_mujoco_gl
from gac_dmc.metrics import RowsError
from gac_dmc.policy import EVAL_SEED_BASE, load_policy
from gac_dmc.video import RenderError, VideoWriteError
from gac_dmc.workdir import LinkInRunFolder, LockHeld, RunPaths, acquire_lock, write_json_atomic

_WORKDIR = flags.DEFINE_string("workdir", None, "Run folder written by gac_dmc.train.")
_CHECKPOINT = flags.DEFINE_string(
    "checkpoint", None, "Score this one policy checkpoint folder (e.g. <run>/policy/50000) instead.")
_OUTPUT_DIR = flags.DEFINE_string(
    "output_dir", None, "With --checkpoint: where to write scores and video (default: print only).")
_ONCE = flags.DEFINE_bool("once", False, "Score the checkpoints that exist now, then exit.")
_NUM_EPISODES = flags.DEFINE_integer("num_episodes", 10, "Deterministic episodes per checkpoint.")
_VIDEO_EVERY = flags.DEFINE_integer(
    "video_every", None, "Render the first episode of every k-th checkpoint (0: no videos). "
    "Default: every checkpoint when rendering on an NVIDIA GPU (MUJOCO_GL=egl); on a CPU, whose "
    "renders take minutes, the checkpoints at multiples of 200k env steps and the final one. "
    "--checkpoint with --output_dir renders its one checkpoint unless this is 0.")
# On a CPU a 1000-step episode takes tens of seconds to minutes to render (BENCHMARKS.md): a video
# per 200k env steps keeps rendering a few percent of the trainer's time at humanoid speeds.
CPU_VIDEO_INTERVAL = 200_000
_CAMERA = flags.DEFINE_integer("camera_id", 0, "MuJoCo camera of the videos.")
_HEIGHT = flags.DEFINE_integer("video_height", 240, "Video height in pixels.")
_WIDTH = flags.DEFINE_integer("video_width", 320, "Video width in pixels.")
_SAMPLES = flags.DEFINE_integer(
    "video_samples", None, "Anti-aliasing samples per pixel of the videos; default: the task "
    "model's (4 on DMC). 0 renders about twice as fast on a CPU (BENCHMARKS.md).")
_SHADOW_SIZE = flags.DEFINE_integer(
    "video_shadow_size", None, "Shadow map size in pixels; default: the task model's (2048 on "
    "DMC). 512 renders faster on a CPU, with coarser shadow edges.")
_FPS = flags.DEFINE_float("video_fps", 0.0, "Video frame rate; 0 plays in real time (one frame "
                          "per agent step, so fps = 1 / (control timestep * action repeat)).")
_POLL = flags.DEFINE_float("poll_seconds", 10.0, "How often to look for new checkpoints.")
_WAIT_FOR_RUN = flags.DEFINE_bool(
    "wait_for_run", False, "Following: wait for a trainer to start the run (write its config.json) "
    "instead of refusing a folder that is not a run yet.")
_CHECK_FLAGS = flags.DEFINE_bool(
    "check_flags", False, "Check the flags' values and exit, scoring nothing: what a sweep does "
    "with its --eval_flags before it starts any job.")


class EvalError(RuntimeError):
    """The evaluator cannot start; the message says why and what to do."""


def score_checkpoint(path: str, step: int, video_path: str | None) -> dict[str, Any]:
    """Scores one checkpoint: a row of return statistics, and the first episode as mp4."""
    import numpy as np
    import torch

    from gac_dmc.envs import check_observation_size, make_env
    from gac_dmc.video import Mp4Writer, set_render_quality

    torch.set_num_threads(1)  # acting with one small MLP gains nothing from more; the trainer does
    start = time.time()
    agent, meta = load_policy(path)
    config = meta["config"]
    returns, lengths, video_frames = [], [], None
    for episode in range(_NUM_EPISODES.value):
        env = make_env(config["task"], EVAL_SEED_BASE + episode, config["action_repeat"])
        check_observation_size(env, config["task"], meta["obs_dim"], path)
        video = None
        with CtrlC.deferred():
            try:
                if episode == 0 and video_path is not None:
                    video = Mp4Writer(video_path, _FPS.value or 1.0 / env.control_timestep())
                    set_render_quality(env.physics, _SAMPLES.value, _SHADOW_SIZE.value)
                ret, length = run_episode(env, agent, video, _CAMERA.value, _HEIGHT.value,
                                          _WIDTH.value, step)
            except BaseException:
                if video is not None:
                    video.abort()
                raise
            finally:
                env.physics.free()  # closes the GL context now, not in interpreter teardown
            if video is not None:
                video.close()
                video_frames = video.frames
        returns.append(ret)
        lengths.append(length)
    r = np.asarray(returns)
    return {"step": step, "status": "ok", "return_mean": float(r.mean()),
            "return_std": float(r.std()), "return_min": float(r.min()),
            "return_max": float(r.max()), "episode_length": float(np.mean(lengths)),
            "num_episodes": len(returns), "returns": returns,
            "video": os.path.join("videos", os.path.basename(video_path)) if video_path else None,
            "video_frames": video_frames, "eval_seconds": time.time() - start,
            "evaluated_at": time.time()}


class Evaluator:
    """Scores a run's policy checkpoints into <workdir>/eval, resuming from its own rows."""

    def __init__(self, paths: RunPaths):
        from gac_dmc.config import read_saved
        from gac_dmc.metrics import best_score, read_rows, score_row_problem
        from gac_dmc.video import remove_partial_videos

        self.paths = paths
        config = read_saved(paths.config) if os.path.exists(paths.config) else {}
        self.final_step = config.get("num_env_steps")  # the trainer's last policy checkpoint
        os.makedirs(paths.eval_dir, exist_ok=True)
        self._lock = acquire_lock(paths.eval_lock, holder="evaluator")
        rows = read_rows(paths.eval_scores, score_row_problem)
        self.scored = {r["step"] for r in rows}
        self.best = best_score(rows)
        remove_partial_videos(paths.eval_videos)
        self._writer = None  # opened by the first score, so a failed start leaves no empty logs

    def wants_video(self, step: int, index: int) -> bool:
        """--video_every's choice, or by default: all on a GPU, a few on a CPU."""
        if _VIDEO_EVERY.value is not None:
            return bool(_VIDEO_EVERY.value) and index % _VIDEO_EVERY.value == 0
        if os.environ.get("MUJOCO_GL") == "egl" and nvidia_gpu_visible():
            return True
        return (step > 0 and step % CPU_VIDEO_INTERVAL == 0) or step == self.final_step

    def score(self, step: int, index: int) -> None:
        from gac_dmc.checkpointing import CheckpointError, IncompatibleCheckpoint

        path = os.path.join(self.paths.policy, str(step))
        video_path = (os.path.join(self.paths.eval_videos, f"{step}.mp4")
                      if self.wants_video(step, index) else None)
        try:
            row = score_checkpoint(path, step, video_path)
        except (IncompatibleCheckpoint, VideoWriteError):
            raise  # every checkpoint of the run would fail alike, or another could not be written
        except OSError as e:  # restore_path turns the checkpoint's own into CheckpointError
            where = f"{e.filename}: " if e.filename else ""
            raise EvalError(f"cannot score {path}: {where}{e.strerror or e}; the checkpoint is "
                            f"not at fault: mend the machine, {_RERUN}") from None
        except (CheckpointError, ValueError) as e:
            print(f"gac_dmc.evaluate: checkpoint {path} failed: {e}", file=sys.stderr, flush=True)
            row = {"step": step, "status": "failed", "error": str(e), "evaluated_at": time.time()}
        self._write(row)
        self.scored.add(step)
        if row["status"] == "ok":
            if self.best is None or row["return_mean"] > self.best["return_mean"]:
                self.best = row
                write_json_atomic(self.paths.eval_best,
                                  {"step": step, "return_mean": row["return_mean"]})
            print(f"step {step}: return {row['return_mean']:.1f} +- {row['return_std']:.1f} "
                  f"({row['eval_seconds']:.1f} s)", flush=True)

    def _write(self, row: dict) -> None:
        from gac_dmc.metrics import MetricsWriter

        if self._writer is None:  # rewrites the rows read so far without one torn by a kill
            self._writer = MetricsWriter(self.paths.eval_scores, self.paths.eval_tensorboard,
                                         max(self.scored, default=-1))
        self._writer.write(row)

    def run(self, once: bool, poll_seconds: float) -> None:
        reported = None
        while True:
            done = os.path.exists(self.paths.done)  # read before listing: then the list is final
            failed = os.path.exists(self.paths.failed)  # likewise: all it saved is in the list
            steps = finalized_steps(self.paths.policy)
            for index, step in enumerate(steps):
                if step not in self.scored:
                    self.score(step, index)
            if once or done:
                break
            reported = self._report_failure(reported) if failed else None
            time.sleep(poll_seconds)
        if self._writer is not None:
            self._writer.close()

    def _report_failure(self, reported: str | None) -> str:
        """Says once that the trainer stopped with an error, and goes on following: rerunning
        the trainer's command resumes the run, and this scores the rest."""
        from gac_dmc.run_status import recorded_error

        error = recorded_error(self.paths.failed)
        if error != reported:
            print(f"the trainer stopped with an error; every checkpoint it saved is scored, and "
                  f"this waits for the trainer to be rerun (Ctrl-C stops it): {error}", flush=True)
        return error


_RERUN = "then rerun: what is in scores.jsonl stays, the rest is scored then"



def check_flags() -> None:
    """Flag values that cannot work, as an EvalError, before anything is loaded or written."""
    if _NUM_EPISODES.value <= 0 or (_VIDEO_EVERY.value or 0) < 0 or _POLL.value <= 0:
        raise EvalError("--num_episodes and --poll_seconds must be positive, --video_every >= 0")
    if _HEIGHT.value < 2 or _WIDTH.value < 2 or _HEIGHT.value % 2 or _WIDTH.value % 2:
        raise EvalError(f"--video_height and --video_width must be even and positive (H.264 "
                        f"halves the colour planes), got {_HEIGHT.value} and {_WIDTH.value}")
    if (_SAMPLES.value or 0) < 0 or (_SHADOW_SIZE.value is not None and _SHADOW_SIZE.value < 1):
        raise EvalError("--video_samples must be >= 0 and --video_shadow_size >= 1, got "
                        f"{_SAMPLES.value} and {_SHADOW_SIZE.value}")
    if _WAIT_FOR_RUN.value and _ONCE.value:
        raise EvalError("--wait_for_run is for following a run; it does not go with --once")
    if not (_FPS.value >= 0 and math.isfinite(_FPS.value)) or _CAMERA.value < -1:
        raise EvalError(f"--video_fps must be >= 0 (0: real time) and --camera_id >= -1 (-1: the "
                        f"free camera), got {_FPS.value} and {_CAMERA.value}")
    if _CHECKPOINT.value and _WORKDIR.value:
        raise EvalError("--checkpoint scores one policy checkpoint, --workdir a run's: pass one "
                        "of them")
    if _OUTPUT_DIR.value and not _CHECKPOINT.value:
        raise EvalError("--output_dir goes with --checkpoint; a run's scores and videos go to "
                        "<run>/eval")


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        sys.exit(f"gac_dmc.evaluate: error: unexpected arguments {argv[1:]}; use --flag=value")
    try:
        check_flags()
    except EvalError as e:
        sys.exit(f"gac_dmc.evaluate: error: {e}")
    if _CHECK_FLAGS.value:
        return
    logging.set_verbosity(logging.WARNING)
    signal.signal(signal.SIGINT, CtrlC.handle)
    select_mujoco_gl()  # a bad MUJOCO_GL: run_app's one line
    from gac_dmc.config import ConfigError

    try:
        if _CHECKPOINT.value and _CHECKPOINT.value.isdigit() and not os.path.exists(
                _CHECKPOINT.value):
            raise EvalError(f"--checkpoint={_CHECKPOINT.value} names no folder; it takes a policy "
                            f"checkpoint folder, e.g. <run>/policy/{_CHECKPOINT.value}")
        if _CHECKPOINT.value:
            _score_one(_CHECKPOINT.value, _OUTPUT_DIR.value)
            return
        if not _WORKDIR.value:
            raise EvalError("pass --workdir=<run folder> (or --checkpoint=<policy checkpoint>)")
        paths = RunPaths(os.path.abspath(_WORKDIR.value))
        if _WAIT_FOR_RUN.value and not os.path.exists(paths.config):
            print(f"waiting for a run to start in {_WORKDIR.value} (no config.json yet)", flush=True)
            while not os.path.exists(paths.config):
                time.sleep(_POLL.value)
        if not os.path.isdir(paths.root):
            raise EvalError(f"workdir {_WORKDIR.value} does not exist")
        if _ONCE.value and not finalized_steps(paths.policy):
            raise EvalError(f"{_WORKDIR.value} has no policy checkpoints in {paths.policy}")
        if not _ONCE.value and not os.path.exists(paths.config):
            raise EvalError(f"{_WORKDIR.value} is not a gac_dmc run (no config.json): check "
                            "--workdir, or pass --wait_for_run to wait for a trainer to start it")
        made_eval_dir = not os.path.exists(paths.eval_dir)
        evaluator = None
        try:
            evaluator = Evaluator(paths)  # holds eval/'s lock from here
            evaluator.run(_ONCE.value, _POLL.value)
        except BrokenPipeError:
            raise  # a reader of stdout that stopped: run_app ends the program quietly
        except VideoWriteError as e:
            raise EvalError(f"{e}; {_RERUN}") from None
        except OSError as e:  # the scores, best.json, TensorBoard's events, the run's files
            raise EvalError(f"{e.filename or paths.eval_dir}: {e.strerror or e}; free space or "
                            f"fix permissions, {_RERUN}") from None
        finally:
            if made_eval_dir and evaluator is not None:  # made here, for scores that never came
                _remove_if_unscored(paths.eval_dir)
    except (EvalError, LockHeld, RenderError, IncompatibleCheckpoint, RowsError,
            LinkInRunFolder, ConfigError) as e:
        sys.exit(f"gac_dmc.evaluate: error: {e}")


def _remove_if_unscored(folder: str) -> None:
    """A folder made for scores that never came, and what it held by then (a lock, a
    half-rendered video's temporary file)."""
    if not os.path.exists(os.path.join(folder, "scores.jsonl")):
        shutil.rmtree(folder, ignore_errors=True)


def _score_one(path: str, output_dir: str | None) -> None:
    """Scores one policy checkpoint; with output_dir, under its lock, appends the score (a step
    it has not scored) and writes the video there."""
    import json

    from gac_dmc.checkpointing import CheckpointError, read_metadata
    from gac_dmc.metrics import MetricsWriter, read_rows, score_row_problem

    path = os.path.abspath(path)
    try:  # the step it was saved at: a copied folder may have any name
        meta = read_metadata(path)
    except CheckpointError as e:
        raise EvalError(f"cannot score {path}: {e}") from e
    if meta.get("kind") == "full":
        raise EvalError(f"{path} is a full checkpoint; --checkpoint takes a policy checkpoint, "
                        f"e.g. <run>/policy/{meta.get('env_steps')}")
    step = meta.get("env_steps")
    if isinstance(step, bool) or not isinstance(step, int):
        raise EvalError(f"cannot score {path}: its metadata holds no env step")
    with contextlib.ExitStack() as stack:
        if output_dir:
            if not os.path.exists(output_dir):  # made here: a scoring that fails takes it away
                os.makedirs(output_dir)
                stack.callback(_remove_if_unscored, output_dir)
            stack.enter_context(acquire_lock(os.path.join(output_dir, "evaluator.lock"),
                                             holder="evaluator"))
            scores = os.path.join(output_dir, "scores.jsonl")
            steps = [r["step"] for r in read_rows(scores, score_row_problem)]
            if step in steps:
                raise EvalError(f"{scores} already holds a score of step {step}; pass another "
                                "--output_dir")
        video = os.path.join(output_dir, "videos", f"{step}.mp4") if output_dir and \
            _VIDEO_EVERY.value != 0 else None
        try:
            row = score_checkpoint(path, step, video)
        except (CheckpointError, ValueError, OSError) as e:
            raise EvalError(f"cannot score {path}: {e}") from e
        print(json.dumps(row))
        if output_dir:
            writer = MetricsWriter(scores, os.path.join(output_dir, "tensorboard"),
                                   max(steps, default=-1))
            writer.write(row)
            writer.close()


if __name__ == "__main__":
    run_app(main, "gac_dmc.evaluate")
