import os
import subprocess
import sys

import pytest

from conftest import HANG_GUARD_S, REPO, config_file, train_command
from gac_dmc.cli import flag_argument
from gac_dmc.config import ConfigError, base_config, require_config_file, validate


def test_defaults_are_valid_and_match_the_paper():
    config = base_config()
    validate(config)
    a = config.agent
    assert (a.num_samples, a.sample_range, a.beta) == (32, 7.0, 1.0)
    assert config.action_repeat == 2 and config.warmup_steps == 10_000


@pytest.mark.slow
def test_validating_a_config_and_a_sweeps_dry_run_load_no_torch(tmp_path):
    """torch takes seconds to import: config checks and a sweep's dry run answer without it."""
    code = ("import runpy, sys\n"
            "from gac_dmc.config import base_config, validate\n"
            "validate(base_config())\n"
            f"sys.argv = ['sweep', '--config=configs/base.py', '--tasks=walker-walk', "
            f"'--root={tmp_path}', '--dry_run']\n"
            "try:\n    runpy.run_path('launch/sweep.py', run_name='__main__')\n"
            "except SystemExit as e:\n    assert e.code in (0, None), e.code\n"
            "assert 'torch' not in sys.modules\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                          timeout=HANG_GUARD_S)
    assert proc.returncode == 0 and "1 runs" in proc.stdout, proc.stderr


def test_a_task_is_valid_in_either_spelling():
    for task in ("finger-turn-hard", "finger-turn_hard"):
        validate(base_config(task))


@pytest.mark.parametrize("name", sorted(f[:-3] for f in os.listdir(os.path.join(REPO, "configs"))
                                         if f.endswith(".py")))
def test_every_config_file_is_valid_as_it_is(name):
    validate(config_file(name).get_config())


def test_rrs_dmc_shifts_is_the_paper_rrs_with_a_tenth_of_its_shifts():
    config = config_file("rrs_dmc_shifts").get_config("walker-run")
    paper = base_config("walker-run")
    assert config.agent.name == "rrs" and config.task == "walker-run"
    assert [10 * b for b in config.agent.reward_shifts] == list(paper.agent.reward_shifts)
    changed = {k for k, v in config.agent.items() if paper.agent[k] != v}
    assert changed == {"name", "reward_shifts"} and config.to_dict().keys() == paper.to_dict().keys()


def test_the_block_length_is_checked_against_the_repeat_only_where_blocks_are_used():
    config = base_config()
    config.action_repeat, config.warmup_steps, config.num_env_steps = 3, 9_000, 999_000
    config.eval_interval, config.checkpoint_interval = 9_000, 21_000
    validate(config)  # the default block of 1000 env steps is never read here
    config.update_schedule = "blocks"
    with pytest.raises(ConfigError, match="update_block_steps=1000 must be a multiple of"):
        validate(config)


@pytest.mark.parametrize("field, value, message", [
    ("task", "walker-fly", "unknown task 'walker-fly'; valid tasks: acrobot-swingup"),
    ("agent.name", "ppo", "unknown agent 'ppo'; valid agents: gac, oac, rrs, sac, td3"),
    ("batch_size", 0, "config.batch_size must be positive"),
    ("num_env_steps", -5, "config.num_env_steps must be positive"),
    ("agent.num_samples", 0, "config.agent.num_samples must be positive"),
    ("agent.sample_range", -1.0, "config.agent.sample_range must be >= 0"),
    ("agent.beta", -0.1, "config.agent.beta must be >= 0"),
    ("agent.q_choice", "median", "config.agent.q_choice must be one of max, random, min, mean"),
    ("agent.pi_e_from", "first_reward", "config.agent.pi_e_from must be one of warmup, reward"),
    ("agent.delta", -1.0, "config.agent.delta must be >= 0"),
    ("agent.policy_noise", -0.2, "config.agent.policy_noise must be >= 0"),
    ("agent.policy_delay", 0, "config.agent.policy_delay must be positive"),
    ("agent.reward_shifts", (), "config.agent.reward_shifts must hold at least one shift"),
    ("agent.redraw_env_steps", 0, "config.agent.redraw_env_steps must be positive"),
    ("warmup_steps", 2_000_000, "config.warmup_steps must be in [0, num_env_steps=1000000)"),
    ("eval_interval", 1001, "config.eval_interval=1001 must be a multiple of action_repeat=2"),
    ("agent.hidden_dims", (256, 0), "config.agent.hidden_dims must be non-empty positive"),
    ("agent.gamma", 1.5, "config.agent.gamma and config.agent.tau must be in (0, 1]"),
    ("device", "tpu", "config.device must be auto, cpu or cuda"),
    ("agent.hidden_dims", (32.5, 32), "config.agent.hidden_dims must be a tuple of whole numbers"),
    ("agent.hidden_dims", (True, 32), "config.agent.hidden_dims must be a tuple of whole numbers"),
    ("agent.reward_shifts", (0.5, "1"), "config.agent.reward_shifts must be a tuple of numbers"),
    ("batch_size", 10**8, "config.batch_size=100000000 must be at most replay_capacity=1000000"),
    ("agent.beta", float("nan"), "config.agent.beta must be a finite number, got nan"),
    ("agent.actor_lr", float("inf"), "config.agent.actor_lr must be a finite number, got inf"),
    ("agent.reward_shifts", (0.5, float("nan")), "config.agent.reward_shifts must be a finite"),
    ("seed", 2**32, "config.seed must be in [0, 2**32 - 1], got 4294967296"),
    ("eval_intervall", 5000, "unknown config field config.eval_intervall (did you mean "
     "config.eval_interval?); the fields are base_config's in gac_dmc/config.py"),
    ("agent.num_sample", 8, "unknown config field config.agent.num_sample (did you mean "
     "config.agent.num_samples?)"),
])
def test_invalid_values_are_rejected(field, value, message):
    config = base_config()
    section, _, name = field.rpartition(".")
    (config[section] if section else config)[name] = value
    with pytest.raises(ConfigError) as e:
        validate(config)
    assert message in str(e.value) and "\n" not in str(e.value)


@pytest.mark.slow
@pytest.mark.parametrize("override, message", [
    ("--config.agent.sample_range=-1", "config.agent.sample_range must be >= 0"),
    ("--config.warmup_steps=5000", "config.warmup_steps must be in [0, num_env_steps=1200)"),
    ("--config.update_schedule=epoch", "config.update_schedule must be one of interleaved, blocks"),
    ("--config.agent.target_init=zeros",
     "config.agent.target_init must be one of copy, independent"),
    ("--config.updates_per_env_step=inf", "config.updates_per_env_step must be a finite number"),
])
def test_cli_rejects_bad_values_with_one_line_and_writes_nothing(tmp_path, override, message):
    workdir = tmp_path / "run"
    proc = subprocess.run(train_command(str(workdir), override), capture_output=True, text=True,
                          cwd=REPO, timeout=HANG_GUARD_S)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"gac_dmc.train: error: {message}"), lines
    assert not workdir.exists()


@pytest.mark.slow
def test_a_fractional_width_is_refused_before_anything_is_written(tmp_path):
    """Caught by validation, not by a traceback in the networks after config.json and the lock
    exist (which would then refuse the corrected command as a config change)."""
    workdir = tmp_path / "run"
    command = [a for a in train_command(str(workdir)) if "hidden_dims" not in a]
    proc = subprocess.run([*command, "--config.agent.hidden_dims=(32.5,32)"],
                          capture_output=True, text=True, cwd=REPO, timeout=HANG_GUARD_S)
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        "gac_dmc.train: error: config.agent.hidden_dims must be a tuple of whole numbers, got "
        "(32.5, 32)"]
    assert not workdir.exists()


def test_a_missing_config_file_is_named_with_the_files_beside_it(monkeypatch):
    monkeypatch.chdir(REPO)
    argv = ["train", "--config=configs/base.py", "--config.seed=1", "--config", "configs/x.py:run"]
    assert flag_argument(argv, "config") == "configs/x.py:run"
    assert flag_argument(["train", "--configs=a", "--", "--config=b"], "config") is None
    require_config_file("config", "configs/walker.py:run")
    with pytest.raises(ConfigError, match=r"^--config=configs/x.py:run: no such config file; "
                                          r"configs/ holds base.py, gac_plus.py, humanoid.py"):
        require_config_file("config", flag_argument(argv, "config"))


def test_a_config_file_that_is_not_python_or_has_no_get_config_is_one_line(tmp_path):
    for name, text, problem in (
            ("run.json", '{"seed": false}', "does not load as a Python config file (NameError: "
                                            "name 'false' is not defined)"),
            ("broken.py", "def get_config(:\n", "does not load as a Python config file "
                                                "(SyntaxError: invalid syntax"),
            ("empty.py", "seed = 1\n", "defines no get_config()")):
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(ConfigError) as e:
            require_config_file("config", f"{path}:run")
        assert str(e.value).startswith(f"--config={path}:run: {path} {problem}"), str(e.value)
        assert "\n" not in str(e.value)


@pytest.mark.filterwarnings("ignore:the load_module:DeprecationWarning")  # ml_collections' loader
def test_a_config_file_that_raises_is_one_line_naming_its_line(tmp_path):
    from absl import flags as absl_flags
    from ml_collections import config_flags

    from gac_dmc.cli import error_text

    path = tmp_path / "typed.py"
    path.write_text("from gac_dmc.config import base_config\n\ndef get_config():\n"
                    "    c = base_config()\n    c.batch_size = 16.0\n    return c\n")
    values = absl_flags.FlagValues()
    config_flags.DEFINE_config_file("config", None, "a config file", flag_values=values)
    with pytest.raises(absl_flags.Error) as e:
        values(["prog", f"--config={path}"])
    assert error_text(e.value) == (
        f"flag --config={path}: the config file raised TypeError: Could not override field "
        "'batch_size' (reference). 16.0 is of original type <class 'float'> and cannot be casted "
        f"to type <class 'int'> (File \"{path}\", line 5)")


def test_a_config_without_a_section_names_it():
    config = base_config()
    del config["agent"]
    with pytest.raises(ConfigError) as e:
        validate(config)
    assert str(e.value) == ("the config lacks config.agent: build config files on "
                            "gac_dmc.config.base_config")


def test_config_files_take_the_task_as_argument():
    humanoid, walker = config_file("humanoid"), config_file("walker")
    assert humanoid.get_config().task == "humanoid-walk"
    assert humanoid.get_config("run").task == "humanoid-run"
    assert walker.get_config().task == "walker-walk"
    validate(humanoid.get_config("run"))
    assert os.path.exists(os.path.join(REPO, "configs", "base.py"))


def test_resume_check_tolerates_fields_added_later_at_their_default():
    from gac_dmc.config import config_differences, config_to_dict

    current = config_to_dict(base_config())
    saved = config_to_dict(base_config())
    del saved["agent"]["q_choice"]  # a run started before this field existed
    assert config_differences(saved, current) == {}
    current["agent"]["q_choice"] = "random"
    assert config_differences(saved, current) == {"agent.q_choice": ["max", "random"]}
    saved["num_threads"] = 7  # runtime-only fields never count
    assert config_differences(saved, current) == {"agent.q_choice": ["max", "random"]}


def test_each_agent_reads_exactly_its_listed_fields_and_every_field_has_a_reader():
    import inspect

    from gac_dmc.agents import AGENTS, FIELDS, TRAINER_FIELDS, agent_class

    for name in AGENTS:
        accepted = set()
        for klass in agent_class(name).__mro__:
            if "__init__" in vars(klass):
                accepted |= {p.name for p in inspect.signature(klass.__init__).parameters.values()
                             if p.kind is p.KEYWORD_ONLY or p.default is not p.empty}
        assert set(FIELDS[name]) == accepted - {"device", "seed", "obs_dim", "act_dim"}, name
    fields = set(base_config().agent)
    assert fields == set(TRAINER_FIELDS).union(*FIELDS.values())  # no dead fields


def test_a_field_the_agent_does_not_read_is_refused_naming_its_readers():
    for agent, field, value, readers in (("sac", "num_samples", 64, "gac"),
                                         ("td3", "alpha_lr", 1e-4, "sac, gac, oac"),
                                         ("gac", "reward_shifts", (0.0,), "rrs")):
        config = base_config()
        config.agent.name = agent
        config.agent[field] = value
        with pytest.raises(ConfigError, match=f"config.agent.{field}=.* is not read by {agent}; "
                                              f"the agents that read it: {readers}"):
            validate(config)
        config.agent.name = readers.split(", ")[0]
        validate(config)


def test_warmup_actions_follow_each_agents_paper_and_a_resumed_run_keeps_its_own(tmp_path):
    import json

    from gac_dmc.agents import make_agent
    from gac_dmc.workdir import prepare_workdir

    def started(name, workdir, **agent):
        config = base_config()
        config.device, config.agent.name = "cpu", name
        config.agent.update(agent)
        paths, lock, _ = prepare_workdir(config, str(tmp_path / workdir),
                                         allow_config_change=False)
        lock.close()
        return config.agent.warmup_actions, json.loads(open(paths.config).read())

    assert base_config().agent.warmup_actions is None
    for name, paper in (("gac", "policy"), ("sac", "policy"), ("oac", "policy"),
                        ("td3", "uniform"), ("rrs", "uniform")):
        config = base_config()
        config.agent.name = name
        validate(config)
        assert make_agent(config.agent, 4, 2, device="cpu", seed=0).warmup_actions == paper
        used, saved = started(name, name)
        assert used == saved["agent"]["warmup_actions"] == paper
    assert started("td3", "td3_policy", warmup_actions="policy")[0] == "policy"
    assert started("td3", "td3_policy")[0] == "policy"  # resumed: as it began
    # A run saved before the field existed warmed up with the policy, TD3 too.
    saved = json.loads(open(tmp_path / "td3" / "config.json").read())
    del saved["agent"]["warmup_actions"]
    (tmp_path / "td3" / "config.json").write_text(json.dumps(saved))
    assert started("td3", "td3")[0] == "policy"


def test_bf16_follows_the_hardware_and_config_json_records_what_the_run_used(tmp_path):
    import json

    from gac_dmc.agents import make_agent
    from gac_dmc.device import native_bf16
    from gac_dmc.workdir import config_changes, prepare_workdir

    native = native_bf16("cpu")
    config = base_config()
    config.device = "cpu"
    assert config.agent.bf16 is None
    assert make_agent(config.agent, 4, 2, device="cpu", seed=0).bf16 == native
    paths, lock, _ = prepare_workdir(config, str(tmp_path / "new"), allow_config_change=False)
    lock.close()
    assert json.loads(open(paths.config).read())["agent"]["bf16"] == native
    # A resumed run keeps the precision it started with, whatever this machine runs natively.
    saved = json.loads(open(paths.config).read())
    saved["agent"]["bf16"] = not native
    (tmp_path / "new" / "config.json").write_text(json.dumps(saved))
    again = base_config()
    again.device = "cpu"
    paths, lock, _ = prepare_workdir(again, str(tmp_path / "new"), allow_config_change=False)
    lock.close()
    assert again.agent.bf16 == (not native)
    explicit = base_config()
    explicit.device, explicit.agent.bf16 = "cpu", native
    with pytest.raises(ConfigError, match="agent.bf16"):
        prepare_workdir(explicit, str(tmp_path / "new"), allow_config_change=False)
    # A run saved before the field existed trained in fp32.
    del saved["agent"]["bf16"]
    (tmp_path / "new" / "config.json").write_text(json.dumps(saved))
    old = base_config()
    old.device = "cpu"
    paths, lock, _ = prepare_workdir(old, str(tmp_path / "new"), allow_config_change=False)
    lock.close()
    assert old.agent.bf16 is False
    # A sweep checks an existing run without resolving the device: its host may have no GPU.
    on_gpu = base_config()
    on_gpu.device = "cuda"
    assert config_changes(on_gpu, saved) == {} and on_gpu.agent.bf16 is False


def test_bf16_where_it_would_be_emulated_is_warned_about(monkeypatch):
    from gac_dmc import device

    for native in (True, False):
        monkeypatch.setattr(device, "native_bf16", lambda name, native=native: native)
        assert device.slow_bf16_warning(False, "cuda") is None
        assert (device.slow_bf16_warning(True, "cuda") is None) == native
    assert device.slow_bf16_warning(True, "cuda") == (
        "agent.bf16 is on, but this cuda has no bf16 in hardware, and emulated bf16 updates run "
        "many times slower than fp32; train with --config.agent.bf16=false (a run that used bf16 "
        "also needs --allow_config_change)")
