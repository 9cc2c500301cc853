import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import HANG_GUARD_S, REPO, TINY, run_module
from gac_dmc.checkpointing import finalized_steps
from gac_dmc.metrics import read_rows
from gac_dmc.workdir import RunPaths, acquire_lock

sys.path.insert(0, os.path.join(REPO, "bench"))
import learning_table as learning  # noqa: E402  (flag-free: bench/learning.py defines --config)


def _row(task: str, agent: str, seed: int, env_steps: int, value: float,
         variant: str = "base") -> dict:
    return {"benchmark": "learning", "task": task, "agent": agent, "variant": variant,
            "seed": seed, "env_steps": env_steps, "eval_return": value, "eval_return_std": 0.0,
            "num_episodes": 10, "commit": "abc"}


def test_table_puts_each_seed_beside_the_anchors(tmp_path):
    rows = [_row("walker-walk", "gac", seed, step, value)
            for seed, value in ((0, 700.0), (1, 800.0))
            for step, value in ((90000, 1.0), (100000, value))]
    rows.append(_row("walker-walk", "sac", 0, 100000, 5.0, variant="other"))
    csv_path = tmp_path / "anchors.csv"  # the columns of ../shared/anchors/dmc_returns.csv
    csv_path.write_text(
        "source,agent,task,env_steps,mean_return,std_return,n_seeds,action_repeat,notes\n"
        "SAC (x),sac,walker-walk,100000,782.8,119.9,10,2,env steps\n"
        "SAC (x),sac,walker-walk,50000,500.0,10.0,10,2,env steps\n"
        '"BRO, 2 updates/step",bro,walker-walk,100000,952.8,32.1,10,1,"no repeat, env steps"\n')
    anchors = learning.anchors_at(str(csv_path), 100000)
    text = learning.table(rows, ["walker-walk"], ["gac", "sac"], "base", 100000, anchors)
    header, _, row = text.splitlines()
    assert header.startswith("| task | gac (ours) | sac (ours) |") and "sac (published)" in header
    assert "**750.0** ± 50.0 (2: 700, 800)" in row and "not finished" in row  # not variant other
    assert "782.8 ± 119.9 (10)" in row and "952.8 ± 32.1 (10)" in row  # only the 100k rows
    assert "500.0" not in row
    two_tasks = learning.table(rows, ["walker-walk", "walker-run"], ["gac"], "base", 100000, {})
    assert two_tasks.splitlines()[-1] == "| mean over the 2 tasks | - |"
    rows.append(_row("walker-run", "gac", 0, 100000, 250.0))
    two_tasks = learning.table(rows, ["walker-walk", "walker-run"], ["gac"], "base", 100000, {})
    assert two_tasks.splitlines()[-1] == "| mean over the 2 tasks | **500.0** |"
    named = learning.table(rows, ["walker-walk"], ["sac"], "other", 100000, {})
    assert named.splitlines()[0] == "| task | sac (ours, other) |"


@pytest.mark.slow
def test_grid_of_another_config_runs_it_and_names_it_in_its_variant(tmp_path):
    script = os.path.join(REPO, "bench", "learning.py")
    common = ["--config=configs/gac_plus.py", f"--root={tmp_path / 'runs'}",
              "--tasks=walker-run", f"--results={tmp_path / 'learning.csv'}",
              "--override=--config.agent.critic_width=64"]
    dry = subprocess.run([sys.executable, script, *common, "--dry_run"], capture_output=True,
                         text=True, cwd=REPO, timeout=HANG_GUARD_S)
    assert dry.returncode == 0, dry.stderr
    assert f"--config={os.path.join(REPO, 'configs', 'gac_plus.py')}" in dry.stdout
    assert "--config.num_env_steps=100000" in dry.stdout and not os.listdir(tmp_path)
    assert "--allow_config_change" not in dry.stdout
    # A grid of forks: each run not yet in --root is forked from the other grid's, then resumed
    # under this config; the step goes with the grid.
    forks = subprocess.run([sys.executable, script, *common, "--dry_run", "--seeds=0",
                            "--fork_from=other", "--fork_step=50000"],
                           capture_output=True, text=True, cwd=REPO, timeout=HANG_GUARD_S)
    assert forks.returncode == 0, forks.stderr
    assert [line for line in forks.stdout.splitlines() if line.startswith("fork ")] == [
        f"fork {os.path.join(REPO, 'other', 'walker-run', agent, 'seed0')} at env step 50000 "
        f"into {tmp_path / 'runs' / 'walker-run' / agent / 'seed0'}" for agent in ("gac", "sac")]
    trainers = [line for line in forks.stdout.splitlines() if "gac_dmc.train" in line]
    assert len(trainers) == 2 and all(t.endswith(" --allow_config_change") for t in trainers)
    alone = subprocess.run([sys.executable, script, *common, "--dry_run", "--fork_from=other"],
                           capture_output=True, text=True, cwd=REPO, timeout=HANG_GUARD_S)
    assert alone.returncode == 1 and alone.stderr.strip().splitlines() == [
        "bench/learning.py: error: --fork_from and --fork_step go together: the grid to fork and "
        "the step"]
    # Precision follows the hardware unless given; the variant names bf16 exactly when it is on.
    from gac_dmc.device import native_bf16, resolve_device

    auto = " agent.bf16=true" if native_bf16(resolve_device("auto")) else ""
    for extra, named in ((["--override=--config.agent.bf16=false"], ""), ([], auto),
                         (["--override=--config.agent.bf16=true"], " agent.bf16=true")):
        table = subprocess.run([sys.executable, script, *common, *extra, "--table_only"],
                               capture_output=True, text=True, cwd=REPO, timeout=HANG_GUARD_S)
        variant = f"gac_plus{named} agent.critic_width=64"  # no rows of it yet: named, refused
        assert table.returncode == 1 and table.stderr.startswith(
            f"bench/learning.py: error: no rows of variant '{variant}' in "), table.stderr


def test_either_spelling_of_a_task_is_one_task_in_rows_groups_and_anchors(tmp_path):
    from gac_dmc import results
    from gac_dmc.curves import load_groups

    path = tmp_path / "anchors.csv"
    path.write_text("source,agent,task,env_steps,mean_return,std_return,n_seeds\n"
                    "x,sac,finger-turn-hard,100000,266.0,131.8,10\n"
                    "x,bro,finger-turn_hard,100000,500.0,10.0,10\n")
    anchors = learning.anchors_at(str(path), 100000)
    assert anchors == {"finger-turn-hard": {"sac": (266.0, 131.8, 10), "bro": (500.0, 10.0, 10)}}
    for seed, task in enumerate(("finger-turn_hard", "finger-turn-hard")):
        _fake_run(tmp_path / "runs" / f"seed{seed}", task, "gac", seed, [(0, 1.0 + seed)])
        rows = results.run_rows(str(tmp_path / "runs" / f"seed{seed}"), "learning", "base", "abc")
        assert [r["task"] for r in rows] == ["finger-turn-hard"]
    groups = load_groups([str(tmp_path / "runs")])
    assert list(groups) == ["finger-turn-hard"] and len(groups["finger-turn-hard"]["gac"]) == 2


def test_anchor_comparison_is_welchs_interval():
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
    rows = [_row("cheetah-run", "gac", seed, 100000, value) for seed, value in enumerate(ours)]
    text = learning.anchor_comparison(rows, ["cheetah-run", "walker-run"], ["gac"], "base",
                                      100000, {"cheetah-run": {"sac": anchor}})
    lines = text.splitlines()
    assert lines[0] == "| task | gac - sac (published) |"
    assert lines[2] == f"| cheetah-run | {diff:+.1f} [{low:+.1f}, {high:+.1f}] |"
    assert lines[3] == "| walker-run | - |"


def test_differences_are_welchs_test_between_two_cells():
    from scipy import stats

    returns = {"gac": [503.0, 420.0, 516.0], "sac": [326.0, 192.0, 259.0]}
    rows = [_row(task, agent, seed, 100000, value + (task == "walker-run") * 100)
            for task in ("cheetah-run", "walker-run")
            for agent, values in returns.items() for seed, value in enumerate(values)]
    lines = learning.differences(rows[:6] + rows[6:8], ["cheetah-run", "walker-run"],
                                 [(("gac", "base"), ("sac", "base"))], 100000).splitlines()
    assert lines[0] == "| task | gac (base) - sac (base) |"
    gac, sac = np.array(returns["gac"]), np.array(returns["sac"])
    low, high = stats.ttest_ind(gac, sac, equal_var=False).confidence_interval(0.95)
    paired_low, paired_high = stats.ttest_rel(gac, sac).confidence_interval(0.95)
    diff = gac.mean() - sac.mean()
    assert lines[2] == (f"| cheetah-run | {diff:+.1f} [{low:+.1f}, {high:+.1f}]; paired (3 seeds) "
                        f"{diff:+.1f} [{paired_low:+.1f}, {paired_high:+.1f}] |")
    assert low > 0  # these seeds resolve the difference
    assert lines[3] == "| walker-run | - |"  # one sac seed is not enough
    assert lines[4] == "| mean over the 2 tasks | - |"
    lines = learning.differences(rows, ["cheetah-run", "walker-run"],
                                 [(("gac", "base"), ("sac", "base"))], 100000).splitlines()
    both = (gac.mean() + 100, sac.mean() + 100)
    mean_a, mean_b = (gac.mean() + both[0]) / 2, (sac.mean() + both[1]) / 2
    assert lines[4] == (f"| mean over the 2 tasks | {mean_a:.1f} against {mean_b:.1f} "
                        f"({100 * (mean_a / mean_b - 1):+.1f}%) |")


def test_first_reward_table_has_a_cell_per_seed_and_the_median_counting_none_as_last():
    def record(agent, seed, env_steps, warmup, entropy=None):
        return {"benchmark": "learning", "task": "reacher-easy", "agent": agent,
                "variant": "base", "seed": seed, "env_steps": env_steps, "episode": 2,
                "reward": 1.0, "warmup": warmup, "beta_t": None if entropy is None else 3.0,
                "pi_e_entropy": entropy, "pi_e_rank": None if entropy is None else 4.0,
                "commit": "abc"}

    rows = [record("gac", 0, 678, False, 3.21), record("gac", 1, 200, True),
            record("gac", 2, 9000, False, 0.5), record("sac", 1, 4000, False),
            record("sac", 2, 100, False), {**record("sac", 0, 1, True), "variant": "other"}]
    lines = learning.first_reward_table(rows, ["reacher-easy", "pendulum-swingup"],
                                        ["gac", "sac"], "base").splitlines()
    assert lines[0] == "| task | agent | seed 0 | seed 1 | seed 2 | median env steps |"
    assert lines[2] == ("| reacher-easy | gac | 678 (episode 2, beta_t 3, pi_E entropy 3.21, rank "
                        "4) | 200 (episode 2, warm-up) | 9000 (episode 2, beta_t 3, pi_E entropy "
                        "0.50, rank 4) | 678 |")
    # seed 0 has no record yet: it counts as later than both others
    assert lines[3] == ("| reacher-easy | sac | - | 4000 (episode 2, after warm-up) | 100 (episode "
                        "2, after warm-up) | 4000 |")
    assert len(lines) == 4  # no pendulum row, and not variant other
    assert learning.first_reward_table(rows, ["walker-walk"], ["gac"], "base") == ""
    dense = [{**record("sac", seed, 2, True), "task": "walker-walk", "episode": 1}
             for seed in range(3)]
    assert learning.first_reward_table(dense, ["walker-walk"], ["sac"], "base") == ""
    late = learning.first_reward_table([*dense[:2], record("sac", 2, 9, True)], ["walker-walk"],
                                       ["sac"], "base")
    assert late.splitlines()[2].endswith("| - | 2 |")  # walker-walk's seed 2: none yet


def _fake_run(workdir, task: str, agent: str, seed: int, scores: list[tuple[int, float]]) -> None:
    """A run folder as the trainer and evaluator leave it, reduced to what results read."""
    os.makedirs(os.path.join(workdir, "eval"))
    with open(os.path.join(workdir, "config.json"), "w") as f:
        json.dump({"task": task, "seed": seed, "agent": {"name": agent}}, f)
    with open(os.path.join(workdir, "eval", "scores.jsonl"), "w") as f:
        f.write(json.dumps({"step": 0, "status": "failed", "error": "x"}) + "\n")
        for step, value in scores:
            f.write(json.dumps({"step": step, "status": "ok", "return_mean": value,
                                "return_std": 1.5, "num_episodes": 10}) + "\n")


def test_results_rows_round_trip_and_a_rerun_never_duplicates_them(tmp_path):
    from gac_dmc import results

    _fake_run(tmp_path / "run", "walker-run", "gac", 3, [(0, 1.25), (10000, 0.1 + 0.2)])
    rows = results.run_rows(str(tmp_path / "run"), "learning", "base", "abc123")
    assert [(r["env_steps"], r["eval_return"]) for r in rows] == [(0, 1.25), (10000, 0.1 + 0.2)]
    csv_path = str(tmp_path / "learning.csv")
    assert results.append(csv_path, rows) == 2
    before = open(csv_path).read()
    assert before.splitlines()[0] == ",".join(results.COLUMNS)
    assert results.read(csv_path) == rows  # floats round-trip exactly
    assert results.append(csv_path, rows) == 0 and open(csv_path).read() == before
    changed = [{**rows[1], "eval_return": 2.0}]
    with pytest.raises(results.ResultsError, match="walker-run gac seed 3 of variant 'base'"):
        results.append(csv_path, changed)
    assert open(csv_path).read() == before
    # The same run recomputed on another CPU, to float rounding: the recorded row stays.
    rounded = [{**rows[1], "eval_return": rows[1]["eval_return"] * (1 + 5e-9)}]
    assert results.append(csv_path, rounded) == 0 and open(csv_path).read() == before
    assert results.variant_name("configs/gac_plus.py", ["--config.b=1", "--config.a=2"]) == \
        "gac_plus a=2 b=1"


@pytest.mark.slow
def test_table_only_records_local_runs_once_and_prints_from_the_csv(tmp_path):
    script = os.path.join(REPO, "bench", "learning.py")
    root, csv_path = tmp_path / "runs", tmp_path / "learning.csv"
    for seed, value in enumerate((600.0, 700.0)):
        _fake_run(root / "walker-run" / "gac" / f"seed{seed}", "walker-run", "gac", seed,
                  [(50000, 10.0), (100000, value)])
    command = [sys.executable, script, "--table_only", "--tasks=walker-run", "--agents=gac",
               "--seeds=0-1", "--override=--config.agent.bf16=false", f"--root={root}",
               f"--results={csv_path}", "--commit=abc"]
    for _ in range(2):
        proc = subprocess.run(command, capture_output=True, text=True, cwd=REPO,
                              timeout=HANG_GUARD_S)
        assert proc.returncode == 0, proc.stderr
        assert "**650.0** ± 50.0 (2: 600, 700)" in proc.stdout
        assert len(open(csv_path).read().splitlines()) == 1 + 4
    for typo, message in (("--tasks=walker-rn", "no rows of task 'walker-rn' in "),
                          ("--agents=ppo", "unknown agent 'ppo'; valid agents: ")):
        proc = subprocess.run([*command, typo], capture_output=True, text=True, cwd=REPO,
                              timeout=HANG_GUARD_S)
        assert proc.returncode == 1 and proc.stderr.startswith(
            f"bench/learning.py: error: {message}"), proc.stderr
    (tmp_path / "bad.csv").write_text("task,agent\nwalker-run,gac\n")
    proc = subprocess.run([*command[:-2], f"--results={tmp_path / 'bad.csv'}"],
                          capture_output=True, text=True, cwd=REPO, timeout=HANG_GUARD_S)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "is not a results CSV" in proc.stderr.strip().splitlines()[-1]
    for mode in ("--table_only", "--dry_run"):  # before any grid runs
        proc = subprocess.run([*command[:2], *command[3:], mode, f"--anchors={csv_path}"],
                              capture_output=True, text=True, cwd=REPO, timeout=HANG_GUARD_S)
        assert proc.returncode != 0 and proc.stdout == "" and proc.stderr.strip().splitlines() == [
            f"bench/learning.py: error: {csv_path} is not a file of published returns: it lacks "
            "the columns mean_return, std_return, n_seeds (see ../shared/anchors/dmc_returns.csv)"]


def test_an_anchors_file_with_a_bad_value_names_its_line(tmp_path):
    from gac_dmc.curves import read_anchors
    from gac_dmc.results import ResultsError

    path = tmp_path / "anchors.csv"
    path.write_text("source,agent,task,env_steps,mean_return,std_return,n_seeds\n"
                    "simba,sac,walker-run,100000,457.5,80.2,10\n"
                    "simba,sac,walker-walk,100000,n/a,80.2,10\n")
    with pytest.raises(ResultsError, match=f"^{path} line 3: could not convert string to "
                                                   "float: 'n/a'; fix or remove the row$"):
        read_anchors(str(path))
    path.write_text(path.read_text().replace("n/a,80.2,10", "400.0,80.2,1"))
    with pytest.raises(ResultsError, match=r"line 3: .* the seeds >= 2, got 400.0, 80.2 and 1"):
        read_anchors(str(path))
    path.write_text(path.read_text().splitlines(keepends=True)[0] +
                    "simba,sac,walker-run,100000,457.5,80.2,10\n")
    assert read_anchors(str(path)) == {"walker-run": {"sac": [(100000, 457.5, 80.2, 10)]}}
    path.write_bytes(b"task,agent\n\xff\xfe\n")
    with pytest.raises(ResultsError, match="is not a CSV file of published returns"):
        read_anchors(str(path))


@pytest.mark.slow
def test_a_stopped_grid_stops_its_runs_and_keeps_what_they_scored(tmp_path):
    root, csv_path = tmp_path / "runs", tmp_path / "learning.csv"
    run = RunPaths(str(root / "walker-walk" / "gac" / "seed0"))
    tiny = [f"--override={o}" for o in TINY if "interval" not in o and "num_env_steps" not in o]
    proc = subprocess.Popen(
        [sys.executable, os.path.join(REPO, "bench", "learning.py"), "--tasks=walker-walk",
         "--agents=gac", "--seeds=0", "--env_steps=20000", "--eval_interval=400", *tiny,
         f"--root={root}", f"--results={csv_path}", f"--training_results={tmp_path / 't.csv'}",
         f"--first_reward_results={tmp_path / 'f.csv'}", "--commit=abc"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + HANG_GUARD_S
    while not finalized_steps(run.checkpoints):  # stopped long before its budget
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)  # to the grid's driver alone
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    assert proc.returncode == 128 + signal.SIGTERM and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == ("bench/learning.py: stopped by SIGTERM; rerun the "
                                            "same command to resume")
    assert not os.path.exists(run.done) and os.path.exists(os.path.join(run.root, "trainer.lock"))
    scored = [r["step"] for r in read_rows(run.eval_scores) if r["status"] == "ok"]
    recorded = open(csv_path).read().splitlines()[1:] if os.path.exists(csv_path) else []
    assert [int(line.split(",")[5]) for line in recorded] == scored
    acquire_lock(os.path.join(run.root, "trainer.lock")).close()  # no trainer holds it


def test_versus_agent_sets_a_baselines_own_variant_against_gac(tmp_path):
    from gac_dmc import results

    csv_path = tmp_path / "learning.csv"
    results.append(str(csv_path), [
        *(_row("cheetah-run", "rrs", s, 100000, v, "scaled") for s, v in enumerate((300., 340.))),
        *(_row("cheetah-run", "gac", s, 100000, v, "base") for s, v in enumerate((380., 400.)))])
    script = os.path.join(REPO, "bench", "learning.py")
    command = [sys.executable, script, "--table_only", "--tasks=cheetah-run", "--agents=rrs",
               "--seeds=0-1", "--variant=scaled", f"--root={tmp_path / 'none'}",
               f"--results={csv_path}", "--anchors="]
    proc = subprocess.run([*command, "--versus=base", "--versus_agent=gac"], capture_output=True,
                          text=True, cwd=REPO, timeout=HANG_GUARD_S)
    assert proc.returncode == 0, proc.stderr
    assert "Each agent minus gac of variant 'base'" in proc.stdout
    assert "| rrs (scaled) - gac (base) |" in proc.stdout and "| cheetah-run | -70.0 [" in proc.stdout
    both = [*command[:4], "--agents=gac,rrs", "--seeds=0-1", "--variant=base", *command[7:]]
    proc = subprocess.run([*both, "--versus=base", "--versus_agent=gac"], capture_output=True,
                          text=True, cwd=REPO, timeout=HANG_GUARD_S)
    assert proc.returncode == 0 and "| rrs (base) - gac (base) |" in proc.stdout, proc.stderr
    assert "gac (base) - gac (base)" not in proc.stdout  # no column of GAC minus itself
    proc = subprocess.run([*command, "--versus_agent=gac"], capture_output=True, text=True,
                          cwd=REPO, timeout=HANG_GUARD_S)
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        "bench/learning.py: error: --versus_agent needs --versus=<variant>"]


@pytest.mark.slow
def test_plot_and_compare_read_a_results_csv_and_mark_the_anchors(tmp_path):
    from gac_dmc import results

    rows = [_row("walker-run", agent, seed, step, value * step / 1000 + seed, variant)
            for agent, value in (("gac", 3.0), ("sac", 2.0)) for variant in ("base", "other")
            for seed in range(3) for step in (0, 50000, 100000)]
    csv_path = str(tmp_path / "learning.csv")
    results.append(csv_path, rows)
    anchors = tmp_path / "anchors.csv"
    anchors.write_text("source,agent,task,env_steps,mean_return,std_return,n_seeds\n"
                       "x,sac,walker-run,100000,261.1,90.9,10\nx,bro,walker-run,2000000,9,1,5\n")
    out = str(tmp_path / "curves.png")
    proc = run_module("gac_dmc.plot", csv_path, "--variant=base", "--tasks=walker-run",
                      f"--anchors={anchors}", f"--output={out}")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"wrote {out} (6 runs)"
    assert open(out, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    proc = run_module("gac_dmc.compare", csv_path)
    assert proc.returncode == 0, proc.stderr
    table = (tmp_path / "learning_compare" / "comparison.md").read_text().splitlines()
    assert table[2].startswith("| walker-run | gac (base) | 3 | 100000 | 301.0 [300.0, 302.0] |")
    assert len(table) == 2 + 4  # gac and sac, each in two variants
    proc = run_module("gac_dmc.plot", csv_path, "--curve=gac:base", "--curve=sac:other",
                      f"--output={out}")
    assert proc.returncode == 0 and proc.stdout.strip() == f"wrote {out} (6 runs)", proc.stderr
    proc = run_module("gac_dmc.plot", csv_path, f"--output={csv_path}/x.png")  # inside a file
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1, lines
    assert lines[0].startswith(f"gac_dmc.plot: error: {csv_path}"), lines
    proc = run_module("gac_dmc.plot", csv_path, "--curve=gac", f"--output={out}")
    assert proc.returncode != 0 and proc.stderr.strip().splitlines() == [
        "gac_dmc.plot: error: --curve takes agent:variant, e.g. 'sac:base'; got ['gac']"]
    proc = run_module("gac_dmc.plot", csv_path, "--variant=none", f"--output={out}")
    assert proc.returncode != 0 and proc.stderr.strip().splitlines() == [
        f"gac_dmc.plot: error: no rows of variant 'none' in {csv_path}; variants there: base, "
        "other"]
    proc = run_module("gac_dmc.plot", csv_path, "--tasks=cheetah-run", f"--output={out}")
    assert proc.returncode != 0 and proc.stderr.strip().splitlines() == [
        f"gac_dmc.plot: error: no curves of cheetah-run in {csv_path}; it has walker-run"]


def test_a_variant_or_curve_that_no_csv_holds_is_named_with_what_they_hold(tmp_path):
    from gac_dmc import results
    from gac_dmc.curves import load_groups

    csv_path = str(tmp_path / "learning.csv")
    results.append(csv_path, [_row("walker-run", "gac", 0, 0, 1.0, variant)
                              for variant in ("base", "other")])
    assert set(load_groups([csv_path], ["base"], [("gac", "base")])["walker-run"]) == {"gac"}
    for variants, curves, message in (
            (["none"], [], "no rows of variant 'none' in .*; variants there: base, other$"),
            ([], [("td3", "base")], "no rows of agent 'td3' in variant 'base' in .*; td3's "
                                    "variants there: none$"),
            (["base"], [("gac", "other")], "the curve gac:other is of a variant that --variant "
                                           r"leaves out \(base\)$")):
        with pytest.raises(results.ResultsError, match=message):
            load_groups([csv_path], variants, curves)


def test_joined_variants_are_one_group_each_seed_from_the_last_that_holds_it(tmp_path):
    from gac_dmc import results
    from gac_dmc.curves import load_groups

    rows = [_row("humanoid-walk", "sac", 0, 0, 1.0, "bf16"),
            *(_row("humanoid-walk", "sac", 1, s, 5.0, "bf16") for s in (0, 50)),  # lost at 50
            *(_row("humanoid-walk", "sac", 1, s, 7.0, "fp32") for s in (0, 50, 100)),
            _row("humanoid-walk", "sac", 2, 0, 9.0, "fp32"),
            _row("humanoid-walk", "gac", 0, 0, 3.0, "bf16")]
    joined = results.join_variants(rows, "bf16 + fp32")
    assert {r["variant"] for r in joined} == {"bf16 + fp32"}
    assert sorted((r["agent"], r["seed"], r["env_steps"], r["eval_return"]) for r in joined) == [
        ("gac", 0, 0, 3.0), ("sac", 0, 0, 1.0), ("sac", 1, 0, 7.0), ("sac", 1, 50, 7.0),
        ("sac", 1, 100, 7.0), ("sac", 2, 0, 9.0)]
    assert [r["eval_return"] for r in results.join_variants(rows, "fp32 + bf16")
            if r["seed"] == 1] == [5.0, 5.0]  # the order says which name a seed comes from
    assert results.join_variants(rows, "fp32") == results.select(rows, variant="fp32")
    bf16, fp32 = str(tmp_path / "bf16.csv"), str(tmp_path / "fp32.csv")  # one CSV per machine
    results.append(bf16, results.select(rows, variant="bf16"))
    results.append(fp32, results.select(rows, variant="fp32"))
    groups = load_groups([bf16, fp32], curves=[("sac", "bf16 + fp32"), ("gac", "bf16")])
    assert {label: len(curves) for label, curves in groups["humanoid-walk"].items()} == {
        "sac (bf16 + fp32)": 3, "gac (bf16)": 1}
    assert {label: len(curves) for label, curves in
            load_groups([bf16, fp32], ["bf16 + fp32"])["humanoid-walk"].items()} == {
        "gac": 1, "sac": 3}
    with pytest.raises(results.ResultsError, match="no rows of agent 'sac' in variant 'fp16'"):
        load_groups([bf16, fp32], curves=[("sac", "bf16 + fp16")])
    with pytest.raises(results.ResultsError, match="the curve sac:bf16 is of a variant that "):
        load_groups([bf16, fp32], ["bf16 + fp32"], [("sac", "bf16")])


@pytest.mark.slow
def test_a_table_of_joined_variants_compares_them_and_runs_nothing(tmp_path):
    from gac_dmc import results

    csv_path = tmp_path / "learning.csv"
    results.append(str(csv_path), [
        _row("walker-run", agent, seed, 1000, value, ("bf16", "fp32")[seed])
        for agent, values in (("gac", (300.0, 340.0)), ("sac", (200.0, 220.0)))
        for seed, value in enumerate(values)])
    command = [sys.executable, os.path.join(REPO, "bench", "learning.py"), "--tasks=walker-run",
               "--agents=gac,sac", "--seeds=0-1", "--env_steps=1000", "--variant=bf16 + fp32",
               f"--root={tmp_path / 'runs'}", f"--results={csv_path}", "--anchors="]
    proc = subprocess.run([*command, "--table_only"], capture_output=True, text=True, cwd=REPO,
                          timeout=HANG_GUARD_S)
    assert proc.returncode == 0, proc.stderr
    assert "| walker-run | **320.0** ± 20.0 (2: 300, 340) | **210.0** ± 10.0 (2: 200, 220) |" \
        in proc.stdout
    assert "| gac (bf16 + fp32) - sac (bf16 + fp32) |" in proc.stdout
    typo = [*command[:6], "--variant=bf16 + fp3", *command[7:], "--table_only"]
    proc = subprocess.run(typo, capture_output=True, text=True, cwd=REPO, timeout=HANG_GUARD_S)
    assert proc.returncode == 1 and proc.stderr.strip().splitlines() == [
        f"bench/learning.py: error: no rows of variant 'fp3' in {csv_path}; variants there: "
        "bf16, fp32"]
    proc = subprocess.run(command, capture_output=True, text=True, cwd=REPO, timeout=HANG_GUARD_S)
    assert proc.returncode == 1 and proc.stderr.strip().splitlines() == [
        "bench/learning.py: error: --variant='bf16 + fp32' joins variants with ' + ', which only "
        "--table_only reads (no grid, no --dry_run); name one variant to run"]
    assert not os.path.exists(tmp_path / "runs")


def test_training_diagnostics_are_means_since_the_previous_evaluation(tmp_path):
    from gac_dmc import results

    run = tmp_path / "run"
    _fake_run(run, "walker-run", "gac", 0, [(0, 1.0), (2000, 2.0), (4000, 3.0)])
    os.makedirs(run / "metrics")
    with open(run / "metrics" / "train.jsonl", "w") as f:
        for step, beta in ((1000, None), (2000, 1.0), (3000, 2.0), (4000, 4.0), (5000, 5.0)):
            row = {"step": step, "episode_return": step / 10, "alpha": 0.5}
            if beta is not None:
                row["beta_t"] = beta
            f.write(json.dumps(row) + "\n")
    rows = results.train_rows(str(run), "learning", "base", "abc")
    assert [(r["env_steps"], r["episodes"], r["episode_return"], r["beta_t"]) for r in rows] == [
        (2000, 2, 150.0, 1.0), (4000, 2, 350.0, 3.0)]
    assert rows[0]["pi_e_rank"] is None and rows[0]["alpha"] == 0.5
    path = str(tmp_path / "training.csv")
    assert results.append(path, rows, results.TRAIN_COLUMNS) == 2
    assert results.read(path, results.TRAIN_COLUMNS) == rows
    assert results.append(path, rows, results.TRAIN_COLUMNS) == 0


def test_a_results_csv_with_a_short_or_repeated_row_is_refused_in_one_line(tmp_path):
    from gac_dmc import results

    path = tmp_path / "learning.csv"
    results.append(str(path), [_row("walker-run", "gac", 0, 0, 1.0)])
    good = path.read_text()
    path.write_text(good + good.splitlines()[1] + "\n")
    with pytest.raises(results.ResultsError, match="learning.csv:3 repeats the run and step of "
                                                   "line 2"):
        results.read(str(path))
    path.write_text(good + good.splitlines()[1].rpartition(",")[0] + "\n")
    with pytest.raises(results.ResultsError, match="learning.csv:3 is not a valid row"):
        results.read(str(path))


@pytest.mark.slow
def test_same_runs_refuses_bad_input_in_one_line_before_training(tmp_path):
    script = os.path.join(REPO, "bench", "same_runs.py")
    for flags, message in ((["--b=configs/nope.py"], "--b=configs/nope.py: no such config file"),
                           (["--b=configs/base.py", "--seeds=a-b"], "is not a list of seeds"),
                           ([], "Flag --b must have a value")):
        proc = subprocess.run([sys.executable, script, f"--root={tmp_path}", *flags], cwd=REPO,
                              capture_output=True, text=True, timeout=HANG_GUARD_S)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode != 0 and len(lines) == 1 and message in lines[0], lines
    assert not os.listdir(tmp_path)
