"""bench/speed.py's flags: a bad one is one line before anything is measured."""

import os
import subprocess
import sys

import pytest

from conftest import HANG_GUARD_S, REPO

pytestmark = pytest.mark.slow  # each case starts the script


@pytest.mark.parametrize("flag, message", [
    ("--agents=ppo", "unknown agent 'ppo'; valid agents: gac, oac, rrs, sac, td3"),
    ("--width=0", "--width=0: sizes, counts and threads must be positive (--warmup_steps >= 0)"),
    ("--tasks=walker-fly", "unknown task 'walker-fly'; valid tasks: "),
])
def test_a_bad_flag_is_one_line_before_any_measurement(flag, message):
    proc = subprocess.run([sys.executable, os.path.join(REPO, "bench", "speed.py"),
                           "--parts=learner,end_to_end", "--repeats=1", "--updates=1", flag],
                          capture_output=True, text=True, cwd=REPO, timeout=HANG_GUARD_S)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and proc.stdout == "" and len(lines) == 1, proc.stderr[-2000:]
    assert lines[0].startswith(f"bench/speed.py: error: {message}")


def test_sb3_without_the_bench_extra_is_one_line_before_any_measurement(tmp_path):
    """A missing Stable-Baselines3 used to surface as a traceback after the learner's timings."""
    hidden = tmp_path / "stable_baselines3"
    hidden.mkdir()  # shadows the installed package, as an install without the extra lacks it
    (hidden / "__init__.py").write_text(
        "raise ImportError(\"No module named 'stable_baselines3'\")\n")
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.run([sys.executable, os.path.join(REPO, "bench", "speed.py"),
                           "--parts=learner,sb3", "--repeats=1", "--updates=1"],
                          capture_output=True, text=True, cwd=REPO, env=env, timeout=HANG_GUARD_S)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and proc.stdout == "" and len(lines) == 1, proc.stderr[-2000:]
    assert lines[0].startswith("bench/speed.py: error: --parts=sb3 needs the bench extra"), lines
    assert "pip install -c constraints.txt -e '.[bench]'" in lines[0]
