"""Injected faults on tiny real runs: kills, corruption, a full disk, divergence, pickles, bad input."""

import glob
import json
import os
import pickle
import random
import shutil
import subprocess
import sys
import textwrap

import imageio.v2 as imageio
import numpy as np
import pytest
import torch

from conftest import (CHEAP_VIDEO, HANG_GUARD_S, REPO, assert_same, run_evaluate, run_train,
                      tiny_config, train_command, train_here)
from gac_dmc.checkpointing import CheckpointError, CheckpointStore, finalized_steps, restore_path
from gac_dmc.config import ConfigError, read_saved
from gac_dmc.metrics import TIMING_KEYS, RowsError, read_rows, score_row_problem, truncate_rows
from gac_dmc.train import Diverged
from gac_dmc.video import mp4_is_whole
from gac_dmc.workdir import LockHeld, RunPaths, acquire_lock, prepare_workdir


def final_state(workdir, step=1200):
    paths = RunPaths(workdir)
    tree, _ = restore_path(os.path.join(paths.checkpoints, str(step)))
    rows = [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in
            read_rows(paths.train_metrics)]
    return tree, rows


def leftovers(workdir):
    return glob.glob(os.path.join(workdir, "*", "*tmp*"))


def arrays(tree):
    """Every float array of a saved tree."""
    if isinstance(tree, dict):
        for value in tree.values():
            yield from arrays(value)
    elif isinstance(tree, np.ndarray) and tree.dtype.kind == "f":
        yield tree


@pytest.mark.slow
def test_kill_9_at_random_moments_and_during_saves_loses_nothing(tiny_run, tmp_path):
    """Three kills at points drawn with a seeded RNG (WORKSPACE.md's kill points, saves every 200
    env steps): at an env step, inside a full save, inside a policy save. Each rerun cleans up
    the torn save, and the run ends bit-identical to the uninterrupted one (the shared tiny run:
    how often a run saves changes nothing it computes)."""
    frequent = ("--config.checkpoint_interval=200", "--config.eval_interval=200")
    workdir = str(tmp_path / "killed")
    rng = random.Random(0)
    phases = ("after_arrays", "before_commit")
    # Steps increase from kill to kill, so each point lies beyond the step the rerun resumes from.
    points = [f"step:{rng.randrange(2, 400, 2)}",
              f"save:checkpoints/{rng.choice((400, 600))}:{rng.choice(phases)}",
              f"save:policy/{rng.choice((800, 1000))}:{rng.choice(phases)}"]
    for point in points:
        run_train(workdir, *frequent, kill_at=point)
        if point.startswith("save:"):
            assert leftovers(workdir), f"no torn save after the kill at {point}"
    run_train(workdir, *frequent)
    assert leftovers(workdir) == []
    expected_tree, expected_rows = final_state(tiny_run)
    tree, rows = final_state(workdir)
    assert_same(expected_tree, tree)
    assert rows == expected_rows


@pytest.mark.slow
def test_corrupt_newest_full_checkpoint_falls_back_to_the_previous(tiny_run, tmp_path):
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    paths = RunPaths(workdir)
    os.remove(paths.done)
    newest = os.path.join(paths.checkpoints, "1200")
    data = max(glob.glob(os.path.join(newest, "arrays", "**", "*"), recursive=True),
               key=lambda p: os.path.getsize(p) if os.path.isfile(p) else -1)
    with open(data, "r+b") as f:  # a copy cut half-way
        f.truncate(os.path.getsize(data) // 2)
    proc = run_train(workdir)
    assert proc.stderr.strip().splitlines() == [
        f"warning: cannot read {newest}/arrays: " + proc.stderr.split(f"{newest}/arrays: ")[1]
        .split("; moved it to")[0] + f"; moved it to {newest}.corrupt and falling back to the "
        "previous full checkpoint"]
    assert "resumed from full checkpoint at env step 800" in proc.stdout
    assert os.path.isdir(newest + ".corrupt")
    expected_tree, expected_rows = final_state(tiny_run)
    tree, rows = final_state(workdir)
    assert_same(expected_tree, tree)
    assert rows == expected_rows


ABANDONED_READS = """
import asyncio, gc, logging, sys
from gac_dmc.checkpointing import CheckpointError, restore_path
try:
    restore_path(sys.argv[1])
except CheckpointError as e:
    print(f"warning: {e}", file=sys.stderr)

async def fail():
    raise ValueError("OUT_OF_RANGE: a sibling read")

async def abandon():
    loop = asyncio.get_running_loop()
    loop.create_task(fail())
    loop.create_task(asyncio.sleep(60))
    await asyncio.sleep(0.01)

loop = asyncio.new_event_loop()
loop.run_until_complete(abandon())
loop.close()
gc.collect()
logging.getLogger("asyncio").error("an unrelated asyncio error")
"""


@pytest.mark.slow
def test_reads_abandoned_by_a_failed_restore_print_nothing(tmp_path):
    """Which sibling reads of a corrupt checkpoint fail before asyncio collects them varies from
    run to run; none of them may add to the one-line warning."""
    store = CheckpointStore(str(tmp_path / "ck"))
    store.save(1, {"w": np.arange(100_000, dtype=np.float32)}, {})
    store.close()
    data = max(glob.glob(str(tmp_path / "ck" / "1" / "arrays" / "**" / "*"), recursive=True),
               key=lambda p: os.path.getsize(p) if os.path.isfile(p) else -1)
    with open(data, "r+b") as f:
        f.truncate(os.path.getsize(data) // 2)
    proc = subprocess.run([sys.executable, "-c", ABANDONED_READS, str(tmp_path / "ck" / "1")],
                          cwd=REPO, capture_output=True, text=True, check=True,
                          timeout=HANG_GUARD_S)
    warning, *rest = proc.stderr.strip().splitlines()
    assert warning.startswith(f"warning: cannot read {tmp_path / 'ck' / '1'}/arrays: ")
    assert len(rest) == 1 and rest[0].endswith("an unrelated asyncio error")


def test_a_flipped_byte_is_caught_by_the_checksum(tmp_path):
    store = CheckpointStore(str(tmp_path / "ck"))
    big = {"w": np.arange(100_000, dtype=np.float32)}
    store.save(1, big, {})
    files = [p for p in glob.glob(str(tmp_path / "ck" / "1" / "arrays" / "**" / "*"),
                                  recursive=True) if os.path.isfile(p)]
    data = max(files, key=os.path.getsize)
    with open(data, "r+b") as f:
        f.seek(os.path.getsize(data) // 2)
        byte = f.read(1)
        f.seek(-1, 1)
        f.write(bytes([byte[0] ^ 0xFF]))
    with pytest.raises(CheckpointError, match=str(tmp_path / "ck" / "1")):
        store.restore(1)


@pytest.fixture
def small_disk(tmp_path):
    """A 6 MB tmpfs: a real filesystem that runs out of space."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(mount)]).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield mount
    subprocess.run(["umount", str(mount)])


@pytest.mark.slow
def test_disk_full_during_a_save_is_a_clear_error_and_keeps_the_previous(small_disk, tmp_path):
    workdir = str(small_disk / "run")
    paths = RunPaths(workdir)
    run_train(workdir, kill_at="step:800")
    previous = max(finalized_steps(paths.checkpoints))
    assert previous == 800
    free = os.statvfs(small_disk).f_bavail * os.statvfs(small_disk).f_frsize
    with open(small_disk / "filler", "wb") as f:  # leave ~40 KB: logs fit, a checkpoint does not
        f.write(b"\0" * max(0, free - 40_000))
    proc = run_train(workdir, check=False)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gac_dmc.train: error:"), lines
    assert "No space left on device" in lines[0] and "earlier checkpoints are intact" in lines[0]
    assert max(finalized_steps(paths.checkpoints)) == previous
    restore_path(os.path.join(paths.checkpoints, str(previous)))  # still whole
    os.remove(small_disk / "filler")
    run_train(workdir)
    assert os.path.exists(paths.done) and leftovers(workdir) == []


@pytest.mark.slow
def test_a_disk_full_under_the_evaluator_is_one_line_and_leaves_no_torn_video(small_disk,
                                                                            tiny_run):
    workdir = str(small_disk / "run")
    shutil.copytree(tiny_run, workdir)
    paths = RunPaths(workdir)
    flags = (f"--workdir={workdir}", "--once", "--video_every=4", "--video_height=48",
             "--video_width=64", *CHEAP_VIDEO)
    free = os.statvfs(small_disk).f_bavail * os.statvfs(small_disk).f_frsize
    with open(small_disk / "filler", "wb") as f:  # the scores fit, a video (about 34 KB) does not
        f.write(b"\0" * max(0, free - 16_000))
    proc = run_evaluate(*flags, check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1, lines
    assert lines[0].startswith("gac_dmc.evaluate: error: ") and "free space" in lines[0], lines
    assert not os.path.exists(paths.eval_dir)  # made for scores that never came: taken away
    os.remove(small_disk / "filler")
    run_evaluate(*flags)
    assert [r["step"] for r in read_rows(paths.eval_scores)] == [0, 400, 800, 1200]
    assert os.listdir(paths.eval_videos) == ["0.mp4"]
    assert mp4_is_whole(os.path.join(paths.eval_videos, "0.mp4"))


# The config fields that make each agent diverge, and the first non-finite quantity it reports.
DIVERGENCES = [
    # the first update broke the networks, and the checkpoints at 400 would have kept them
    ({"agent.name": "sac"}, "the actor's output became non-finite at env step 400"),
    # a warm-up long enough for an episode: the ETA's timing on a copy diverges first, silently
    ({"agent.name": "gac", "warmup_steps": 1100},
     "pi_E's candidate score became inf at env step 1100"),
    ({"agent.name": "td3"}, "the critic's output became non-finite at env step 400"),
    # no save at 400 to look first: the next update's loss
    ({"agent.name": "td3", "eval_interval": 1200, "checkpoint_interval": 1200},
     "critic_loss became nan at env step 402")]
HUGE_LR = {"agent.critic_lr": 1e12, "agent.actor_lr": 1e12}


def assert_saved_networks_finite(workdir):
    """The checkpoints a diverged run did write are of finite networks."""
    paths = RunPaths(workdir)
    for folder in (paths.checkpoints, paths.policy):
        for step in finalized_steps(folder):
            tree, _ = restore_path(os.path.join(folder, str(step)))
            assert all(np.isfinite(a).all() for a in arrays(tree))


@pytest.mark.slow
def test_divergence_stops_the_trainer_with_one_line_that_failed_keeps(tmp_path):
    """The trainer's end of a divergence, for the first of DIVERGENCES; the others are caught in
    this process below."""
    fields, what = DIVERGENCES[0]
    workdir = str(tmp_path / "run")
    proc = run_train(workdir, *(f"--config.{k}={v}" for k, v in {**fields, **HUGE_LR}.items()),
                     check=False)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{what};" in lines[0], lines
    assert json.load(open(RunPaths(workdir).failed))["error"] == lines[0]
    assert_saved_networks_finite(workdir)


@pytest.mark.slow
@pytest.mark.parametrize("fields, what", DIVERGENCES[1:])
def test_divergence_names_the_quantity_and_step_and_writes_no_bad_checkpoint(
        tmp_path, fields, what):
    workdir = str(tmp_path / "run")
    with pytest.raises(Diverged) as diverged:
        train_here(workdir, tiny_config({**fields, **HUGE_LR}))
    assert f"{what};" in str(diverged.value)
    assert_saved_networks_finite(workdir)


@pytest.mark.slow
def test_evaluator_killed_mid_video_restarts_without_duplicates_or_torn_videos(tiny_run, tmp_path):
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    paths = RunPaths(workdir)
    # Videos of steps 0 and 1200 only, at the CPU-cheap quality, killed inside 1200's.
    flags = (f"--workdir={workdir}", "--once", "--video_every=3", "--video_height=48",
             "--video_width=64", *CHEAP_VIDEO)
    run_evaluate(*flags, kill_at="eval:1200:40")  # mid-episode, 21 frames into 1200's video
    assert [r["step"] for r in read_rows(paths.eval_scores)] == [0, 400, 800]
    assert sorted(os.listdir(paths.eval_videos)) == ["0.mp4", "1200.tmp.mp4"]
    finished = os.stat(os.path.join(paths.eval_videos, "0.mp4"))
    run_evaluate(*flags)
    rows = read_rows(paths.eval_scores)
    assert [r["step"] for r in rows] == [0, 400, 800, 1200]
    assert sorted(os.listdir(paths.eval_videos)) == ["0.mp4", "1200.mp4"]
    again = os.stat(os.path.join(paths.eval_videos, "0.mp4"))
    assert (again.st_ino, again.st_mtime_ns) == (finished.st_ino, finished.st_mtime_ns)
    for name in os.listdir(paths.eval_videos):
        reader = imageio.get_reader(os.path.join(paths.eval_videos, name))
        assert sum(1 for _ in reader) == 501  # len() of an ffmpeg reader is inf


class _Payload:
    def __reduce__(self):
        return (os.system, (f"touch {os.environ['PWNED']}",))


@pytest.mark.slow
def test_a_pickle_planted_as_a_checkpoint_never_runs(tiny_run, tmp_path):
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    marker = tmp_path / "pwned"
    os.environ["PWNED"] = str(marker)
    payload = pickle.dumps(_Payload())
    planted = os.path.join(RunPaths(workdir).policy, "1600")
    for sub in ("meta", "arrays"):
        os.makedirs(os.path.join(planted, sub))
    for name in ("meta/metadata", "arrays/_METADATA", "arrays/checkpoint", "_CHECKPOINT_METADATA"):
        with open(os.path.join(planted, name), "wb") as f:
            f.write(payload)
    proc = run_evaluate(f"--workdir={workdir}", "--once")
    assert f"checkpoint {planted} failed" in proc.stderr
    assert not marker.exists()
    rows = read_rows(RunPaths(workdir).eval_scores)
    assert rows[-1]["step"] == 1600 and rows[-1]["status"] == "failed"


def test_the_package_has_no_pickle_or_torch_load():
    for path in glob.glob(os.path.join(REPO, "gac_dmc", "**", "*.py"), recursive=True):
        source = open(path).read()
        for banned in ("import pickle", "torch.load", "allow_pickle=True", "cloudpickle"):
            assert banned not in source, f"{banned} in {path}"


@pytest.mark.slow
def test_an_incompatible_checkpoint_format_stops_the_evaluator_with_one_line(tiny_run, tmp_path):
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    meta = os.path.join(RunPaths(workdir).policy, "400", "meta", "metadata")
    content = json.load(open(meta))
    content["format_version"] = 99
    json.dump(content, open(meta, "w"))
    proc = run_evaluate(f"--workdir={workdir}", "--once", check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode != 0 and len(lines) == 1, lines
    assert "has checkpoint format 99, this gac_dmc reads formats 1, 2" in lines[0]
    assert [r["step"] for r in read_rows(RunPaths(workdir).eval_scores)] == [0]


@pytest.mark.slow
@pytest.mark.parametrize("args, env, message", [
    (("--config.batch_size=abc",), {}, "invalid literal for int() with base 10: 'abc'"),
    (("--config.agent.nope=1",), {}, "unknown config field 'nope' in the --config.<field> "
                                     "overrides; see gac_dmc/config.py"),
    (("--config.agent.num_sampels=8",), {}, "unknown config field 'num_sampels' in the "
     "--config.<field> overrides (did you mean \"num_samples\" instead of \"num_sampels\"?)"),
    (("--config=configs/missing.py",), {}, "--config=configs/missing.py: no such config file; "
                                           "configs/ holds base.py, gac_plus.py"),
    (("--config=gac_dmc/__init__.py",), {}, "--config=gac_dmc/__init__.py: "
                                            "gac_dmc/__init__.py defines no get_config()"),
    (("--config.agent.name=ppo",), {}, "unknown agent 'ppo'"),
    (("--config.agent.num_samples=-3",), {}, "config.agent.num_samples must be positive"),
    ((), {"MUJOCO_GL": "vulkan"}, "MUJOCO_GL='vulkan' is not a MuJoCo rendering backend"),
    (("--config.seed=4294967296",), {}, "config.seed must be in [0, 2**32 - 1], got 4294967296"),
    # TINY gives hidden_dims=32,32 first: a second value would be joined to it, () ignored.
    (("--config.agent.hidden_dims=(16,)",), {}, "--config.agent.hidden_dims is given 2 times"),
    (("--config.agent.hidden_dims=()",), {}, "--config.agent.hidden_dims is given 2 times"),
    pytest.param(("--config.device=cuda",), {}, "config.device=cuda, but ",
                 marks=pytest.mark.skipif(torch.cuda.is_available(), reason="it has a GPU")),
])
def test_bad_trainer_input_is_one_line_and_writes_nothing(tmp_path, args, env, message):
    workdir = tmp_path / "run"
    proc = subprocess.run(train_command(str(workdir), *args), capture_output=True, text=True,
                          cwd=REPO, timeout=HANG_GUARD_S, env={**os.environ, **env})
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode != 0 and len(lines) == 1 and message in lines[0], lines
    assert not workdir.exists()


@pytest.mark.slow
def test_a_ctrl_c_while_a_program_imports_is_one_line():
    """`python -m gac_dmc.<program>` imports the package with sys.argv[0] still "-m"; a SIGINT
    then, inside a library's import, is one line and 130, not a traceback."""
    # Python's own SIGINT handling, as a program started at a terminal has it (pytest-xdist's
    # workers pass an ignored SIGINT on, which gac_dmc keeps ignored). The signal is sent from
    # inside the import machinery, as torch's import begins, so it lands there on any machine.
    code = textwrap.dedent("""
        import signal, sys
        signal.signal(signal.SIGINT, signal.default_int_handler)
        sys.argv = ["-m"]
        import gac_dmc, os

        class InterruptTorchsImport:
            def find_spec(self, name, path=None, target=None):
                if name == "torch":
                    os.kill(os.getpid(), signal.SIGINT)
                return None  # the import goes on, to the next finder

        sys.meta_path.insert(0, InterruptTorchsImport())
        import torch
        print("torch imported")
        """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=REPO, timeout=HANG_GUARD_S)
    assert proc.returncode == 128 + 2 and proc.stderr.strip().splitlines() == [
        "gac_dmc: stopped by SIGINT (Ctrl-C) while starting; nothing was written"], proc.stderr
    assert "torch imported" not in proc.stdout


@pytest.mark.slow
def test_unwritable_workdir_and_empty_evaluation_are_one_line(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    proc = subprocess.run(train_command(str(blocker / "run")), capture_output=True, text=True,
                          cwd=REPO, timeout=HANG_GUARD_S)
    assert proc.returncode != 0
    assert proc.stderr.strip() == f"gac_dmc.train: error: cannot write to workdir {blocker}/run: " \
                                  "Not a directory"
    (tmp_path / "empty" / "policy").mkdir(parents=True)
    proc = run_evaluate(f"--workdir={tmp_path / 'empty'}", "--once", check=False)
    assert proc.returncode != 0 and proc.stderr.strip().splitlines() == [
        f"gac_dmc.evaluate: error: {tmp_path / 'empty'} has no policy checkpoints in "
        f"{tmp_path / 'empty' / 'policy'}"]
    assert not (tmp_path / "empty" / "eval").exists()


def test_a_workdir_inside_or_around_a_run_folder_is_refused(tmp_path):
    """What the trainer checks before it writes anything; its one line is the refusal above's."""
    outer = tmp_path / "outer"
    outer.mkdir()
    (outer / "config.json").write_text("{}")
    (outer / "trainer.lock").write_text("")
    with pytest.raises(ConfigError) as inside:
        prepare_workdir(tiny_config(), str(outer / "eval" / "run"), False)
    assert str(inside.value) == (
        f"workdir {outer}/eval/run is inside the run folder {outer}, where no tool would find it; "
        "choose a folder outside it")
    assert sorted(os.listdir(outer)) == ["config.json", "trainer.lock"]
    with pytest.raises(ConfigError) as around:
        prepare_workdir(tiny_config(), str(tmp_path), False)
    assert str(around.value) == (
        f"workdir {tmp_path} holds the run folder {outer}: a run there would hide it from the "
        "sweep, status and plots; choose a folder of its own")
    assert not (tmp_path / "config.json").exists()


def _failed_score(step):
    return {"step": step, "status": "failed", "error": "planted", "evaluated_at": 0.0}


# Lines that are no row, and what the readers say of each.
BAD_LINES = [("GARBAGE", "not JSON"), ('{"foo": 1}', 'no env step ("step": None)'),
             ("[1, 2]", "a JSON list, not an object")]


@pytest.mark.slow
@pytest.mark.parametrize("program, bad", [("train", BAD_LINES[0][0]), ("evaluate", BAD_LINES[1][0])])
def test_a_bad_line_in_a_metrics_file_is_one_line_and_loses_no_row(tiny_run, tmp_path, program,
                                                                   bad):
    """Neither the rows after a damaged line are dropped nor a traceback printed; the file stays
    as it was, for the user to repair. The other bad lines are read in this process below."""
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    paths = RunPaths(workdir)
    if program == "train":
        os.remove(paths.done)
        path = paths.train_metrics
        row = read_rows(path)[0]
        good = [{**row, "step": 400}, row]
    else:
        path = paths.eval_scores
        os.makedirs(paths.eval_dir)
        good = [_failed_score(0), _failed_score(800)]
    content = f"{json.dumps(good[0])}\n{bad}\n{json.dumps(good[1])}\n"
    with open(path, "w") as f:
        f.write(content)
    proc = (run_train(workdir, check=False) if program == "train" else
            run_evaluate(f"--workdir={workdir}", "--once", check=False))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode != 0 and len(lines) == 1, lines
    assert lines[0].startswith(f"gac_dmc.{program}: error: {path} line 2 is not a row (")
    assert lines[0].endswith("repair or delete that line, then rerun")
    assert open(path).read() == content


@pytest.mark.parametrize("bad, problem", BAD_LINES)
def test_a_bad_line_stops_the_trainers_and_the_evaluators_reader_and_stays(tmp_path, bad,
                                                                           problem):
    """The trainer's resume truncates train.jsonl, the evaluator reads its scores: neither may
    drop the rows after a damaged line or change the file."""
    for path, read in ((tmp_path / "train.jsonl", lambda p: truncate_rows(p, 1200)),
                       (tmp_path / "scores.jsonl", lambda p: read_rows(p, score_row_problem))):
        content = f"{json.dumps(_failed_score(0))}\n{bad}\n{json.dumps(_failed_score(800))}\n"
        path.write_text(content)
        with pytest.raises(RowsError) as error:
            read(str(path))
        assert str(error.value) == (f"{path} line 2 is not a row ({problem}); the file is left as "
                                    "it is: repair or delete that line, then rerun")
        assert path.read_text() == content


DAMAGED_CONFIGS = [("{not json", "is not JSON (Expecting property name"),
                   ("[1, 2]", "is not a JSON object holding the run's task and agent")]


@pytest.mark.slow
def test_a_damaged_config_json_is_one_line(tiny_run, tmp_path):
    """The trainer's end of the first of DAMAGED_CONFIGS; each is read in this process below."""
    content, problem = DAMAGED_CONFIGS[0]
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    paths = RunPaths(workdir)
    with open(paths.config, "w") as f:
        f.write(content)
    proc = run_train(workdir, check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode != 0 and len(lines) == 1, lines
    assert lines[0].startswith(f"gac_dmc.train: error: {paths.config} {problem}")
    assert open(paths.config).read() == content


@pytest.mark.parametrize("content, problem", DAMAGED_CONFIGS)
def test_a_damaged_config_json_is_named_with_its_problem(tmp_path, content, problem):
    path = tmp_path / "config.json"
    path.write_text(content)
    with pytest.raises(ConfigError) as error:
        read_saved(str(path))
    assert str(error.value).startswith(f"{path} {problem}")
    assert path.read_text() == content


def _plant_link(path, target):
    target.write_text("precious\n")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    if os.path.lexists(path):
        os.remove(path)
    os.symlink(target, path)


@pytest.mark.slow
@pytest.mark.parametrize("name, refused", [
    ("trainer.lock", True), ("metrics/train.jsonl.tmp", False),
    ("eval/evaluator.lock", True), ("eval/scores.jsonl.tmp", False),
])
def test_a_symlink_in_a_run_folder_is_never_written_through(tiny_run, tmp_path, name, refused):
    """A lock that is a link is refused in one line; a temporary file that is a link is replaced
    by a file of the run's own. The target outside the folder is never touched."""
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    paths = RunPaths(workdir)
    os.remove(paths.done)  # the trainer resumes at 1200 and finishes: it rewrites train.jsonl
    target = tmp_path / "outside"
    link = os.path.join(workdir, name)
    _plant_link(link, target)
    proc = (run_evaluate(f"--workdir={workdir}", "--once", check=False) if name.startswith("eval")
            else run_train(workdir, check=False))
    assert target.read_text() == "precious\n"
    if refused:
        program = "evaluate" if name.startswith("eval") else "train"
        assert proc.returncode != 0 and proc.stderr.strip().splitlines() == [
            f"gac_dmc.{program}: error: {link} is a symbolic link; gac_dmc never writes through "
            "a link in a run folder: remove the link (put the real file there if it was one), "
            "then rerun"]
        assert os.path.islink(link)
    else:
        assert proc.returncode == 0, proc.stderr
        assert not os.path.lexists(link)


def test_a_folder_where_a_lock_goes_is_one_line(tmp_path):
    """A LockHeld, which the trainer and the evaluator end in one line, as for a second one."""
    os.makedirs(tmp_path / "trainer.lock")
    with pytest.raises(LockHeld) as e:
        acquire_lock(str(tmp_path / "trainer.lock"))
    assert str(e.value) == (f"{tmp_path}/trainer.lock is a folder where the trainer's lock file "
                            "goes; remove it, then rerun")


def _edit_meta(step_folder, edit):
    path = os.path.join(step_folder, "meta", "metadata")
    meta = json.load(open(path))
    edit(meta)
    json.dump(meta, open(path, "w"))


@pytest.mark.slow
def test_an_edited_json_value_in_a_checkpoint_is_corrupt_and_falls_back(tiny_run, tmp_path, capfd):
    """The episode counter is a JSON scalar of the full checkpoint, not an array: the checksum of
    meta catches it, and the trainer, here in this process (its one-line warning as a program is
    the damaged array's above), quarantines the step as for a damaged array."""
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    paths = RunPaths(workdir)
    os.remove(paths.done)
    newest = os.path.join(paths.checkpoints, "1200")
    _edit_meta(newest, lambda meta: meta["tree"]["loop"].update(episode=7))
    capfd.readouterr()
    assert train_here(workdir, tiny_config()) == 0
    out, err = capfd.readouterr()
    assert err.strip().splitlines() == [
        f"warning: {newest} is corrupt: meta fails its checksum; moved it to {newest}.corrupt and "
        "falling back to the previous full checkpoint"]
    assert "resumed from full checkpoint at env step 800" in out
    expected_tree, expected_rows = final_state(tiny_run)
    tree, rows = final_state(workdir)
    assert_same(expected_tree, tree)
    assert rows == expected_rows


@pytest.mark.slow
def test_with_every_full_checkpoint_corrupt_the_run_says_it_trains_from_zero(tiny_run, tmp_path,
                                                                               capfd):
    """The last warning says that no checkpoint is left to fall back to, and the run, deterministic,
    retraces its history to the same end."""
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    paths = RunPaths(workdir)
    os.remove(paths.done)
    steps = CheckpointStore(paths.checkpoints, read_only=True).steps()
    for step in steps:
        _edit_meta(os.path.join(paths.checkpoints, str(step)),
                   lambda meta: meta["tree"]["loop"].update(episode=7))
    capfd.readouterr()
    assert train_here(workdir, tiny_config()) == 0
    out, err = capfd.readouterr()
    oldest = os.path.join(paths.checkpoints, str(steps[0]))
    assert err.strip().splitlines()[-1] == (
        f"warning: {oldest} is corrupt: meta fails its checksum; moved it to {oldest}.corrupt; no "
        "full checkpoint is left to resume from: training from env step 0 again")
    assert len(err.strip().splitlines()) == len(steps) and "resumed" not in out
    expected_tree, expected_rows = final_state(tiny_run)
    tree, rows = final_state(workdir)
    assert_same(expected_tree, tree)
    assert rows == expected_rows


def test_a_format_1_checkpoint_still_restores(tmp_path):
    """Format 1 (arrays checksummed, meta not) is what earlier gac_dmc wrote."""
    store = CheckpointStore(str(tmp_path / "ck"))
    tree = {"w": np.arange(5, dtype=np.float32), "loop": {"episode": 3}}
    store.save(1, tree, {"kind": "full"})

    def as_format_1(meta):
        meta["format_version"] = 1
        del meta["crc32"]

    _edit_meta(str(tmp_path / "ck" / "1"), as_format_1)
    restored, metadata = store.restore(1)
    assert_same(tree, restored)
    assert metadata == {"kind": "full"}
