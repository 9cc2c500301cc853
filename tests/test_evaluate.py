"""The evaluator as its own process, on tiny real runs."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import imageio.v2 as imageio
import numpy as np
import pytest

from conftest import (CHEAP_VIDEO, HANG_GUARD_S, REPO, evaluate_command, run_evaluate,
                      run_module, tiny_config, trainer_here)
from gac_dmc.checkpointing import CheckpointStore, restore_path
from gac_dmc.metrics import read_rows
from gac_dmc.workdir import RunPaths, acquire_lock

# Every test here runs the evaluator as a subprocess.
pytestmark = pytest.mark.slow


@pytest.fixture
def run_copy(tiny_run, tmp_path):
    """A private copy of the finished tiny run, which the test may evaluate or damage."""
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    return workdir


def _trainer_files(workdir):
    """Every file the trainer owns, with size and mtime: must not change under evaluation."""
    out = {}
    for root, _, files in os.walk(workdir):
        rel = os.path.relpath(root, workdir)
        if rel.split(os.sep)[0] in ("eval", "plots"):
            continue
        for f in files:
            st = os.stat(os.path.join(root, f))
            out[os.path.join(rel, f)] = (st.st_size, st.st_mtime_ns)
    return out


def test_every_checkpoint_scored_once_across_a_kill_and_restart(run_copy):
    paths = RunPaths(run_copy)
    os.makedirs(os.path.join(paths.policy, "1600.orbax-checkpoint-tmp"))  # an unfinished save
    before = _trainer_files(run_copy)
    run_evaluate(f"--workdir={run_copy}", "--once", kill_at="eval:800:500")  # mid-episode
    assert [r["step"] for r in read_rows(paths.eval_scores)] == [0, 400]
    run_evaluate(f"--workdir={run_copy}", "--once")
    rows = read_rows(paths.eval_scores)
    assert [r["step"] for r in rows] == [0, 400, 800, 1200]
    assert all(r["status"] == "ok" and r["num_episodes"] == 1 for r in rows)
    assert {"return_mean", "return_std", "return_min", "return_max", "episode_length",
            "eval_seconds"} <= set(rows[0])
    assert rows[0]["episode_length"] == 1000
    best = max(rows, key=lambda r: r["return_mean"])
    assert json.load(open(paths.eval_best))["step"] == best["step"]
    assert _trainer_files(run_copy) == before  # read-only towards the trainer's folders
    run_evaluate(f"--workdir={run_copy}", "--once")  # nothing left: no row added
    assert len(read_rows(paths.eval_scores)) == 4


def test_a_second_evaluator_on_the_same_workdir_is_refused(run_copy):
    paths = RunPaths(run_copy)
    os.makedirs(paths.eval_dir)
    handle = acquire_lock(paths.eval_lock, holder="evaluator")
    try:
        proc = run_evaluate(f"--workdir={run_copy}", "--once", check=False)
    finally:
        handle.close()
    assert proc.returncode != 0
    assert f"another evaluator (pid {os.getpid()}) is running" in proc.stderr
    assert not os.path.exists(paths.eval_scores)


_MACHINE_FAULT = """
import errno, sys
from gac_dmc import cli, envs, evaluate
def make_env(*args):
    raise OSError(errno.ELOOP, "Too many levels of symbolic links", "/venv/suite/walker.xml")
envs.make_env = make_env
sys.argv = ["gac_dmc.evaluate", "--workdir=" + sys.argv[1], "--once", "--num_episodes=1",
            "--video_every=0"]
cli.run_app(evaluate.main, "gac_dmc.evaluate")
"""


def test_a_corrupt_checkpoint_is_reported_and_skipped_and_a_fault_of_the_machine_stops(run_copy):
    paths = RunPaths(run_copy)
    # An asset of the machine that cannot be read is no fault of the checkpoints: nothing is
    # recorded, so the rerun scores them.
    proc = subprocess.run([sys.executable, "-c", _MACHINE_FAULT, run_copy], cwd=REPO,
                          capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert proc.returncode == 1 and proc.stderr.strip().splitlines() == [
        f"gac_dmc.evaluate: error: cannot score {paths.policy}/0: /venv/suite/walker.xml: Too many "
        "levels of symbolic links; the checkpoint is not at fault: mend the machine, then rerun: "
        "what is in scores.jsonl stays, the rest is scored then"], proc.stderr
    assert read_rows(paths.eval_scores) == []
    broken = os.path.join(paths.policy, "400")
    with open(os.path.join(broken, "meta", "metadata"), "w") as f:
        f.write("{not json")
    # Whole, of a policy that acts NaN (a run of an older version could have saved one): MuJoCo
    # must not see the action.
    nan_acting = os.path.join(paths.policy, "800")
    tree, meta = restore_path(nan_acting)
    tree["actor"] = {k: np.full_like(v, np.nan) for k, v in tree["actor"].items()}
    shutil.rmtree(nan_acting)
    CheckpointStore(paths.policy).save(800, tree, meta)
    proc = run_evaluate(f"--workdir={run_copy}", "--once")
    assert f"checkpoint {broken} failed" in proc.stderr and "Traceback" not in proc.stderr
    rows = read_rows(paths.eval_scores)
    assert [(r["step"], r["status"]) for r in rows] == [
        (0, "ok"), (400, "failed"), (800, "failed"), (1200, "ok")]
    assert broken in rows[1]["error"]
    assert rows[2]["error"] == "its action became nan at env step 0 of an episode"


def test_follow_mode_scores_a_live_run_and_stops_after_done(tmp_path):
    """The evaluator starts on a run folder whose trainer, in this process, has yet to train."""
    workdir = str(tmp_path / "live")
    with trainer_here(workdir, tiny_config()) as trainer:
        evaluator = subprocess.Popen(evaluate_command(f"--workdir={workdir}"), cwd=REPO,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            assert trainer.run() == 0
        except BaseException:
            evaluator.kill()  # it would wait for the end of the run forever
            raise
    _, err = evaluator.communicate(timeout=HANG_GUARD_S)
    assert evaluator.returncode == 0, err
    assert [r["step"] for r in read_rows(RunPaths(workdir).eval_scores)] == [0, 400, 800, 1200]


def test_following_a_failed_run_says_so_once_and_goes_on_when_it_is_rerun(tiny_run, tmp_path):
    workdir = str(tmp_path / "failed")
    shutil.copytree(tiny_run, workdir)
    paths = RunPaths(workdir)
    os.remove(paths.done)
    later = tmp_path / "1200"
    os.rename(os.path.join(paths.policy, "1200"), later)  # the rerun trainer saves it
    with open(paths.failed, "w") as f:
        json.dump({"error": "gac_dmc.train: error: planted", "failed_at": "then"}, f)
    proc = subprocess.Popen(evaluate_command(f"--workdir={workdir}"), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    guard = threading.Timer(HANG_GUARD_S, proc.kill)  # a message that never comes fails, not hangs
    guard.start()
    try:
        lines = [proc.stdout.readline() for _ in range(4)]
        assert [line.split(":")[0] for line in lines[:3]] == [f"step {s}" for s in (0, 400, 800)]
        assert lines[3] == ("the trainer stopped with an error; every checkpoint it saved is "
                            "scored, and this waits for the trainer to be rerun (Ctrl-C stops "
                            "it): gac_dmc.train: error: planted\n")
        os.remove(paths.failed)  # as the rerun trainer does; it saves 1200 and finishes
        os.rename(later, os.path.join(paths.policy, "1200"))
        with open(paths.done, "w") as f:
            json.dump({"env_steps": 1200}, f)
        out, err = proc.communicate(timeout=HANG_GUARD_S)
    finally:
        guard.cancel()
        proc.kill()
    assert proc.returncode == 0 and not err, err
    assert out.split(":")[0] == "step 1200" and len(out.splitlines()) == 1  # said once
    assert [r["step"] for r in read_rows(paths.eval_scores)] == [0, 400, 800, 1200]


def test_follow_mode_refuses_a_folder_that_is_not_a_run(tmp_path):
    """An empty or foreign folder would otherwise get an eval/ folder and a silent wait forever."""
    for folder in (tmp_path / "empty", tmp_path / "foreign"):
        folder.mkdir()
        if folder.name == "foreign":
            (folder / "notes.txt").write_text("not a run\n")
        proc = run_evaluate(f"--workdir={folder}", check=False)
        assert proc.returncode != 0 and proc.stderr.strip().splitlines() == [
            f"gac_dmc.evaluate: error: {folder} is not a gac_dmc run (no config.json): check "
            "--workdir, or pass --wait_for_run to wait for a trainer to start it"]
        assert not (folder / "eval").exists()


def test_wait_for_run_says_so_once_and_scores_the_run_once_it_starts(tiny_run, tmp_path):
    workdir = tmp_path / "later"
    proc = subprocess.Popen(evaluate_command(f"--workdir={workdir}", "--wait_for_run"), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == f"waiting for a run to start in {workdir} (no config.json " \
                                     "yet)\n"
    assert not workdir.exists()  # nothing written while waiting
    staged = tmp_path / "staged"
    shutil.copytree(tiny_run, staged, ignore=shutil.ignore_patterns("eval"))
    os.rename(staged, workdir)  # the whole finished run appears at once
    out, err = proc.communicate(timeout=HANG_GUARD_S)
    assert proc.returncode == 0, err
    assert "waiting" not in out
    assert [r["step"] for r in read_rows(RunPaths(str(workdir)).eval_scores)] == [0, 400, 800, 1200]


def test_video_of_one_checkpoint_by_path(tiny_run, tmp_path):
    out = str(tmp_path / "scored")
    proc = run_evaluate(f"--checkpoint={tiny_run}/policy/800", f"--output_dir={out}",
                        "--video_every=1", "--video_height=48", "--video_width=64",
                        *CHEAP_VIDEO)
    assert '"step": 800' in proc.stdout
    reader = imageio.get_reader(os.path.join(out, "videos", "800.mp4"))
    frames = [frame for frame in reader]
    assert len(frames) == 501  # the reset frame and one per agent step of a 1000-step episode
    assert frames[0].shape == (48, 64, 3)
    assert reader.get_meta_data()["fps"] == pytest.approx(20.0)  # walker: 40 Hz control, repeat 2
    assert [r["step"] for r in read_rows(os.path.join(out, "scores.jsonl"))] == [800]
    assert not [n for n in os.listdir(os.path.join(out, "videos")) if "tmp" in n]
    atoms = _top_level_atoms(os.path.join(out, "videos", "800.mp4"))
    assert atoms.index("moov") < atoms.index("mdat")  # faststart: streams in a browser
    # Scored there already, also as a copy under another name (the step is the one it was saved
    # at): refused before any episode, the video and the row left as they are.
    video = os.stat(os.path.join(out, "videos", "800.mp4"))
    shutil.copytree(f"{tiny_run}/policy/800", tmp_path / "best")
    again = run_evaluate(f"--checkpoint={tmp_path}/best", f"--output_dir={out}",
                         "--video_every=1", check=False)
    assert again.returncode != 0 and again.stderr.strip().splitlines() == [
        f"gac_dmc.evaluate: error: {out}/scores.jsonl already holds a score of step 800; pass "
        "another --output_dir"]
    assert os.stat(os.path.join(out, "videos", "800.mp4")).st_mtime_ns == video.st_mtime_ns
    assert [r["step"] for r in read_rows(os.path.join(out, "scores.jsonl"))] == [800]
    full = run_evaluate(f"--checkpoint={tiny_run}/checkpoints/1200", check=False)
    assert full.returncode != 0 and full.stderr.strip().splitlines() == [
        f"gac_dmc.evaluate: error: {tiny_run}/checkpoints/1200 is a full checkpoint; --checkpoint "
        "takes a policy checkpoint, e.g. <run>/policy/1200"]


def test_ctrl_c_mid_video_is_one_line_and_leaves_no_partial_video(tiny_run, tmp_path):
    out = tmp_path / "scored"
    proc = subprocess.Popen(
        evaluate_command(f"--checkpoint={tiny_run}/policy/800", f"--output_dir={out}",
                         "--video_every=1", "--video_height=48", "--video_width=64", *CHEAP_VIDEO),
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + HANG_GUARD_S
    while not (out / "videos").is_dir() or not os.listdir(out / "videos"):  # mid-video
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    assert proc.returncode == 128 + signal.SIGINT
    assert err.strip().splitlines() == [
        "gac_dmc.evaluate: stopped by SIGINT (Ctrl-C); what it wrote is whole; the same command "
        "goes on from there"]
    assert not out.exists()  # made for this score, and taken away with it


def _top_level_atoms(path: str) -> list[str]:
    """The names of an mp4's top-level boxes, in file order."""
    import struct

    names = []
    with open(path, "rb") as f:
        while header := f.read(8):
            size, name = struct.unpack(">I4s", header)
            if size == 1:  # a 64-bit size follows the name
                size = struct.unpack(">Q", f.read(8))[0] - 8
            names.append(name.decode("latin-1"))
            f.seek(size - 8, os.SEEK_CUR)
    return names


@pytest.mark.parametrize("mode", ["checkpoint", "workdir"])
def test_unavailable_gl_backend_is_one_clear_line(tiny_run, tmp_path, mode):
    if mode == "checkpoint":
        target, made = (f"--checkpoint={tiny_run}/policy/0", f"--output_dir={tmp_path}/x"), \
            f"{tmp_path}/x"
    else:
        shutil.copytree(tiny_run, tmp_path / "run")
        shutil.rmtree(tmp_path / "run" / "eval", ignore_errors=True)
        target, made = (f"--workdir={tmp_path}/run", "--once"), f"{tmp_path}/run/eval"
    proc = run_evaluate(*target, "--video_every=1", check=False,
                        env={"MUJOCO_GL": "glfw", "DISPLAY": ""})
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot render offscreen with MUJOCO_GL='glfw'" in lines[0]
    assert not os.path.exists(made)  # made for the scores, and taken away with them


@pytest.mark.parametrize("flags, message", [
    (("--workdir=/nonexistent/run", "--once"), "workdir /nonexistent/run does not exist"),
    (("--checkpoint=/nonexistent/policy/0",), "cannot score /nonexistent/policy/0: no "
                                               "checkpoint folder at /nonexistent/policy/0"),
    (("--checkpoint=50000",), "--checkpoint=50000 names no folder; it takes a policy checkpoint "
                              "folder, e.g. <run>/policy/50000"),
    (("--num_episodes=0",), "--num_episodes and --poll_seconds must be positive"),
    ((), "pass --workdir=<run folder>"),
    (("--workdir=x", "--once", "--wait_for_run"), "--wait_for_run is for following a run"),
    (("--workdir=x", "--video_height=15"), "--video_height and --video_width must be even and "
                                           "positive (H.264 halves the colour planes), got 15"),
    (("--workdir=x", "--video_samples=-1"), "--video_samples must be >= 0"),
    (("--workdir=x", "--video_shadow_size=0"), "--video_samples must be >= 0 and "
                                               "--video_shadow_size >= 1, got None and 0"),
    (("--workdir=x", "--video_fps=-5"), "--video_fps must be >= 0 (0: real time) and "
                                        "--camera_id >= -1 (-1: the free camera), got -5.0 and 0"),
    (("--workdir=x", "--checkpoint=x/policy/0"), "--checkpoint scores one policy checkpoint, "
                                                 "--workdir a run's: pass one of them"),
    (("--workdir=x", "--output_dir=y"), "--output_dir goes with --checkpoint"),
])
def test_bad_input_is_one_line(flags, message):
    proc = run_evaluate(*flags, check=False)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"gac_dmc.evaluate: error: {message}"), lines


def test_plot_and_comparison_report_write_their_files(run_copy, tmp_path):
    out = str(tmp_path / "curves.png")
    os.rename(RunPaths(run_copy).train_metrics, tmp_path / "train.jsonl")  # no episode, no score
    proc = run_module("gac_dmc.plot", run_copy, f"--output={out}")
    assert proc.returncode == 1 and proc.stderr.strip().splitlines() == [
        f"gac_dmc.plot: error: nothing to plot in {run_copy}: no evaluation scores or training "
        "episodes yet (python -m gac_dmc.evaluate --workdir=<run> scores a run)"]
    assert not os.path.exists(out)
    os.rename(tmp_path / "train.jsonl", RunPaths(run_copy).train_metrics)
    run_evaluate(f"--workdir={run_copy}", "--once")
    proc = run_module("gac_dmc.plot", run_copy, f"--output={out}")
    assert proc.returncode == 0, proc.stderr
    with open(out, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert os.path.getsize(out) > 10_000

    report_dir = tmp_path / "report"
    proc = run_module("gac_dmc.compare", os.path.dirname(run_copy), f"--output_dir={report_dir}")
    assert proc.returncode == 0, proc.stderr
    table = (report_dir / "comparison.md").read_text().splitlines()
    assert table[0].startswith("| task | agent | runs | final step | final return IQM")
    assert table[2].startswith("| walker-walk | gac | 1 | 1200 |")
    assert (report_dir / "comparison.png").stat().st_size > 10_000


def test_on_a_cpu_the_default_renders_only_the_final_checkpoint_of_a_short_run(run_copy):
    proc = run_module("gac_dmc.evaluate", f"--workdir={run_copy}", "--once", "--num_episodes=1",
                      "--video_height=48", "--video_width=64", *CHEAP_VIDEO,
                      env={"MUJOCO_GL": "osmesa"})
    assert proc.returncode == 0, proc.stderr
    rows = read_rows(os.path.join(run_copy, "eval", "scores.jsonl"))
    assert [(r["step"], r["video"]) for r in rows] == [
        (0, None), (400, None), (800, None), (1200, "videos/1200.mp4")]  # 1200: num_env_steps
    assert os.listdir(os.path.join(run_copy, "eval", "videos")) == ["1200.mp4"]
