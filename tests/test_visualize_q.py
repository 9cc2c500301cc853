"""The Q-slice plot from a policy checkpoint of a tiny real run."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import HANG_GUARD_S, REPO, run_module
from gac_dmc.policy import load_policy
from gac_dmc.visualize_q import draw



@pytest.mark.slow
def test_visualize_q_writes_a_png_into_plots(tiny_run, tmp_path):
    workdir = str(tmp_path / "run")
    shutil.copytree(tiny_run, workdir)
    proc = run_module("gac_dmc.visualize_q", f"--workdir={workdir}", "--step=800",
                      "--rollout_steps=5", "--dims=1,3", "--resolution=21")
    assert proc.returncode == 0, proc.stderr[-3000:]
    path = os.path.join(workdir, "plots", "q_800.png")
    assert proc.stdout.strip() == path
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert os.listdir(os.path.join(workdir, "plots")) == ["q_800.png"]  # no temporary left


@pytest.mark.slow
def test_visualize_q_rejects_bad_dims_with_one_line(tiny_run):
    proc = run_module("gac_dmc.visualize_q", f"--workdir={tiny_run}", "--step=800", "--dims=0,6")
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        "gac_dmc.visualize_q: error: --dims must be two different action dims in [0, 6)"]
    proc = run_module("gac_dmc.visualize_q", f"--workdir={tiny_run}", "--step=800", "--dims=a,b")
    assert proc.returncode != 0 and proc.stderr.strip().splitlines() == [
        "gac_dmc.visualize_q: error: --dims takes two action dims (0,1), --resolution >= 2, "
        "--rollout_steps >= 0"]


@pytest.mark.slow
def test_a_bad_gl_backend_is_one_line_and_reading_tools_need_none(tiny_run):
    """Tools that build a task report a bad MUJOCO_GL in one line; those that only read the run's
    files (status, plots) run without importing mujoco."""
    bogus = {"MUJOCO_GL": "bogus"}
    proc = run_module("gac_dmc.visualize_q", f"--workdir={tiny_run}", "--step=800", env=bogus)
    assert proc.returncode == 1 and proc.stderr.strip().splitlines() == [
        "gac_dmc.visualize_q: error: MUJOCO_GL='bogus' is not a MuJoCo rendering backend; use "
        "osmesa (CPU), egl (GPU or Mesa) or glfw (a display), or unset it"]
    status = subprocess.run([sys.executable, "launch/status.py", f"--root={tiny_run}"], cwd=REPO,
                            capture_output=True, text=True, timeout=HANG_GUARD_S,
                            env={**os.environ, **bogus})
    assert status.returncode == 0 and " 1200 " in status.stdout, status.stderr[-2000:]


def test_draw_takes_a_single_critic(tmp_path):
    grid = np.linspace(-1.0, 1.0, 5)
    q = np.zeros((1, 5, 5))  # num_critics=1, SimBa's recipe: no second critic, no max or min
    path = str(tmp_path / "plots" / "q.png")
    draw(path, "one critic", grid, q, np.zeros(2), np.full((5, 5), 1 / 25), None, (0, 1))
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("greedy", [True, False])
def test_pi_e_weights_are_the_agents_own(tiny_run, monkeypatch, greedy):
    """The weights drawn are pi_E's at that step: beta_t's schedule, or uniform where the run
    explored without re-weighting (greedy=False)."""
    import gac_dmc.visualize_q as visualize_q

    drawn = {}

    def loaded(path):
        agent, meta = load_policy(path)
        agent.greedy = greedy
        return agent, meta

    monkeypatch.setattr(visualize_q, "load_policy", loaded)
    monkeypatch.setattr(visualize_q, "draw", lambda *args: drawn.update(title=args[1],
                                                                        weights=args[5]))
    visualize_q.visualize(tiny_run, 800, 5, (1, 3), 11, 0)
    agent, meta = load_policy(os.path.join(tiny_run, "policy", "800"))
    beta = agent.beta_at(800 - meta["config"]["warmup_steps"]) if greedy else 0.0
    assert drawn["title"].endswith(f"beta_t {beta:g}") and (beta > 0) == greedy
    assert np.allclose(drawn["weights"].sum(), 1.0)
    assert np.allclose(drawn["weights"], 1 / 121) != greedy
