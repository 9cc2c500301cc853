import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO

sys.path.insert(0, os.path.join(REPO, "bench"))
import learning_table as learning  # noqa: E402  (flag-free: bench/learning.py defines --config)


def test_table_puts_each_seed_beside_the_anchors(tmp_path):
    for seed, value in ((0, 700.0), (1, 800.0)):
        eval_dir = tmp_path / "walker-walk" / "gac" / f"seed{seed}" / "eval"
        eval_dir.mkdir(parents=True)
        rows = [{"step": 90000, "status": "ok", "return_mean": 1.0},
                {"step": 100000, "status": "ok", "return_mean": value}]
        (eval_dir / "scores.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    csv_path = tmp_path / "anchors.csv"  # the columns of ../shared/anchors/dmc_returns.csv
    csv_path.write_text(
        "source,agent,task,env_steps,mean_return,std_return,n_seeds,action_repeat,notes\n"
        "SAC (x),sac,walker-walk,100000,782.8,119.9,10,2,env steps\n"
        "SAC (x),sac,walker-walk,50000,500.0,10.0,10,2,env steps\n"
        '"BRO, 2 updates/step",bro,walker-walk,100000,952.8,32.1,10,1,"no repeat, env steps"\n')
    anchors = learning.read_anchors(str(csv_path), 100000)
    text = learning.table(str(tmp_path), ["walker-walk"], ["gac", "sac"], 100000, anchors)
    header, _, row = text.splitlines()
    assert header.startswith("| task | gac (ours) | sac (ours) |") and "sac (published)" in header
    assert "**750.0** ± 50.0 (2: 700, 800)" in row and "not finished" in row
    assert "782.8 ± 119.9 (10)" in row and "952.8 ± 32.1 (10)" in row  # only the 100k rows
    assert "500.0" not in row
    two_tasks = learning.table(str(tmp_path), ["walker-walk", "walker-run"], ["gac"], 100000, {})
    assert two_tasks.splitlines()[-1] == "| mean over the 2 tasks | - |"
    (tmp_path / "walker-run" / "gac" / "seed0" / "eval").mkdir(parents=True)
    (tmp_path / "walker-run" / "gac" / "seed0" / "eval" / "scores.jsonl").write_text(
        json.dumps({"step": 100000, "status": "ok", "return_mean": 250.0}) + "\n")
    two_tasks = learning.table(str(tmp_path), ["walker-walk", "walker-run"], ["gac"], 100000, {})
    assert two_tasks.splitlines()[-1] == "| mean over the 2 tasks | **500.0** |"


def test_grid_of_another_config_runs_it_and_names_it_in_the_table(tmp_path):
    script = os.path.join(REPO, "bench", "learning.py")
    common = ["--config=configs/gac_plus.py", f"--root={tmp_path}", "--tasks=walker-run"]
    dry = subprocess.run([sys.executable, script, *common, "--dry_run"], capture_output=True,
                         text=True, cwd=REPO, timeout=120)
    assert dry.returncode == 0, dry.stderr
    assert f"--config={os.path.join(REPO, 'configs', 'gac_plus.py')}" in dry.stdout
    assert "--config.num_env_steps=100000" in dry.stdout and not os.listdir(tmp_path)
    table = subprocess.run([sys.executable, script, *common, "--table_only"],
                           capture_output=True, text=True, cwd=REPO, timeout=120)
    assert "| task | gac (ours, gac_plus) | sac (ours, gac_plus) |" in table.stdout, table.stderr


def test_anchor_comparison_is_welchs_interval(tmp_path):
    from scipy import stats

    ours = np.array([406.0, 364.0, 160.0])
    anchor = (328.6, 43.4, 10)
    diff, low, high = learning.welch_interval(ours, anchor)
    assert diff == pytest.approx(ours.mean() - 328.6) and low < diff < high
    for shift in (0.0, 150.0, -150.0):  # the interval holds 0 exactly when Welch's p >= 0.05
        p = stats.ttest_ind_from_stats(ours.mean() + shift, ours.std(ddof=1), 3, *anchor,
                                       equal_var=False).pvalue
        d, lo, hi = learning.welch_interval(ours + shift, anchor)
        assert (lo <= 0 <= hi) == (p >= 0.05)
    for seed, value in enumerate(ours):
        eval_dir = tmp_path / "cheetah-run" / "gac" / f"seed{seed}" / "eval"
        eval_dir.mkdir(parents=True)
        (eval_dir / "scores.jsonl").write_text(
            json.dumps({"step": 100000, "status": "ok", "return_mean": value}) + "\n")
    text = learning.anchor_comparison(str(tmp_path), ["cheetah-run", "walker-run"], ["gac"],
                                      100000, {"cheetah-run": {"sac": anchor}})
    rows = text.splitlines()
    assert rows[0] == "| task | gac - sac (published) |"
    assert rows[2] == f"| cheetah-run | {diff:+.1f} [{low:+.1f}, {high:+.1f}] |"
    assert rows[3] == "| walker-run | - |"


def test_exploration_comparison_is_welchs_test_between_our_agents(tmp_path):
    from scipy import stats

    returns = {"gac": [503.0, 420.0, 516.0], "sac": [326.0, 192.0, 259.0]}
    for agent, values in returns.items():
        for seed, value in enumerate(values):
            eval_dir = tmp_path / "cheetah-run" / agent / f"seed{seed}" / "eval"
            eval_dir.mkdir(parents=True)
            (eval_dir / "scores.jsonl").write_text(
                json.dumps({"step": 100000, "status": "ok", "return_mean": value}) + "\n")
    rows = learning.exploration_comparison(str(tmp_path), ["cheetah-run", "walker-run"],
                                           100000).splitlines()
    assert rows[0] == "| task | gac - sac (ours, same config) |"
    gac, sac = np.array(returns["gac"]), np.array(returns["sac"])
    low, high = stats.ttest_ind(gac, sac, equal_var=False).confidence_interval(0.95)
    diff = gac.mean() - sac.mean()
    assert rows[2] == f"| cheetah-run | {diff:+.1f} [{low:+.1f}, {high:+.1f}] |"
    assert low > 0  # these seeds resolve the difference
    assert rows[3] == "| walker-run | - |"
