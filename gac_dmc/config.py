"""The shared base configuration and its validation; `configs/*.py` build on `base_config`."""

from __future__ import annotations

import json
import math
import os
import types
from typing import Any

import ml_collections

from gac_dmc.agents import (AGENTS, CHOICES, FIELDS, SHAPE_FIELDS, TRAINER_FIELDS, readers,
                            unknown_agent)

# Fields that change how fast a run goes, and at most the float rounding of what it computes (the
# thread count changes how matmuls and QR sum) and, between CPU and CUDA, the agent's random draws
# (torch_state.generator_from_numpy); a resumed run may change them without --allow_config_change.
RUNTIME_FIELDS = ("num_threads", "device", "log_to_console")
# config.update_schedule: when the trainer makes its updates (base_config says how).
UPDATE_SCHEDULES = ("interleaved", "blocks")


class ConfigError(ValueError):
    """A configuration value that cannot work; its message is one line saying what to change."""


def require_config_file(flag: str, value: str) -> types.ModuleType:
    """The module of a --config=<file>[:<arg>]; one that is missing, does not run as Python or
    defines no get_config ends in one line, before ml_collections loads it with a traceback or a
    deferred error at first use."""
    import importlib.machinery
    import importlib.util

    path = value.partition(":")[0]
    if not os.path.isfile(path):
        folder = os.path.dirname(path) or "."
        files = sorted(f for f in os.listdir(folder) if f.endswith(".py")) \
            if os.path.isdir(folder) else []
        there = f"; {folder}/ holds {', '.join(files)}" if files else ""
        raise ConfigError(f"--{flag}={value}: no such config file{there}")
    spec = importlib.util.spec_from_loader(
        "gac_dmc_config_check", importlib.machinery.SourceFileLoader("gac_dmc_config_check", path))
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as e:  # the file is the user's code: any error is a bad config file
        raise ConfigError(f"--{flag}={value}: {path} does not load as a Python config file "
                          f"({type(e).__name__}: {' '.join(str(e).split())}); a config file is "
                          "Python defining get_config(), like configs/walker.py") from None
    if not callable(getattr(module, "get_config", None)):
        raise ConfigError(f"--{flag}={value}: {path} defines no get_config(); a config file is "
                          "Python defining get_config(), like configs/walker.py")
    return module


def simba_sac_settings(c: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """Switch c to the SimBa repository's SAC settings where they differ from rlkit's (in place).

    Read from SonyResearch/simba (run.py, configs/agent/sac.yaml, scale_rl/networks/*.py,
    scale_rl/agents/sac/*.py): the source of the SAC anchor in ../shared/anchors/dmc_returns.csv.
    """
    a = c.agent
    a.warmup_actions = "uniform"  # run.py: action_space.sample() until the buffer can sample
    a.init = "orthogonal"  # networks/layers.py MLPBlock: orthogonal(sqrt 2); heads orthogonal(1)
    a.log_std_squash, a.log_std_min, a.log_std_max = "tanh", -10.0, 2.0  # networks/policies.py
    a.update_order = "actor_first"  # agents/sac/sac_agent.py _update_sac_networks
    a.temperature_loss = "alpha"  # agents/sac/sac_update.py update_temperature
    return c


def base_config(task: str = "walker-walk") -> ml_collections.ConfigDict:
    """Defaults of every run: the paper's GAC with SAC's trainer, budgets in env (control) steps."""
    c = ml_collections.ConfigDict()
    c.task = task  # dm_control suite task as "domain-task" (finger-turn_hard or finger-turn-hard)
    c.seed = 0  # seeds networks, replay sampling, acting and the environment
    c.num_env_steps = 1_000_000  # budget in environment (control) steps, as in published DMC tables
    c.action_repeat = 2  # control steps per agent step; rewards are summed over them
    c.warmup_steps = 10_000  # env steps without updates, acted as agent.warmup_actions says
    c.updates_per_env_step = 1.0  # gradient updates per env step (x action_repeat per agent step)
    # interleaved: each agent step's updates right after it. blocks: past warm-up, act for
    # update_block_steps env steps with frozen networks, then make all of their updates (as many
    # as interleaved, in its order and with its resets), as the authors' rlkit loop does; a
    # checkpoint inside a block holds the networks the block started with.
    c.update_schedule = "interleaved"
    c.update_block_steps = 1000  # env steps per block of update_schedule="blocks"
    c.reset_interval = 0  # reset networks and Adam moments at its multiples past warm-up; 0: never
    c.batch_size = 256
    c.replay_capacity = 1_000_000  # transitions (agent steps)
    c.eval_interval = 10_000  # env steps between policy checkpoints (what the evaluator scores)
    c.checkpoint_interval = 20_000  # env steps between full training-state checkpoints
    c.keep_checkpoints = 2  # full checkpoints kept; policy checkpoints are never deleted
    c.device = "auto"  # auto | cpu | cuda
    c.num_threads = 0  # torch intra-op threads; 0 = auto: available cores - 1, between 1 and 4
    c.log_to_console = True

    c.agent = ml_collections.ConfigDict()
    a = c.agent
    a.name = "gac"  # one of gac_dmc.agents.AGENTS: gac, sac, td3, oac, rrs
    a.hidden_dims = (256, 256)  # actor and critic MLP widths
    # Layer-normalised residual networks (BRO-style blocks) instead of the MLPs: 0 blocks = the MLP.
    a.critic_blocks = 0
    a.critic_width = 512
    a.actor_blocks = 0
    a.actor_width = 256
    a.n_step = 1  # n-step returns, truncated at episode ends
    a.normalize_obs = False  # inputs scaled by running mean and std of training observations
    a.num_critics = 2  # Q ensemble, targets take the min over all (3: tripleQ); RRS: per head
    a.actor_lr = 3e-4
    a.critic_lr = 3e-4
    a.weight_decay = 0.0  # decoupled (AdamW) decay of actor and critic weights; SimBa: 1e-2
    a.alpha_lr = 3e-4  # SAC, GAC, OAC
    a.gamma = 0.99  # per agent step
    a.tau = 5e-3  # target critic soft-update rate, every update
    a.init_alpha = 1.0  # initial temperature (log_alpha = 0)
    a.target_entropy = ml_collections.FieldReference(None, field_type=float)  # None = -|A|
    # SAC, GAC, OAC: bootstrap from mean - target_pessimism * (mean - min) of the target critics:
    # 1 = their min (clipped double Q, the paper's), 0 = their mean (the paper's "no min" ablation).
    a.target_pessimism = 1.0
    # Settings where the SimBa repository's SAC (the SAC anchor) differs from the authors' rlkit
    # code; configs/simba_settings.py switches them all. Warm-up acts with the initial policy
    # (policy) or uniformly at random (uniform); None: as the agent's own paper does, uniform for
    # td3 and rrs (TD3's start steps), policy for gac, sac and oac (the authors' rlkit code).
    # Weights: PyTorch's default init, the Gaussian actor's output layer U(+-1e-3) as rlkit's
    # (default); orthogonal, gain sqrt(2) in hidden and 1 in output layers, zero biases
    # (orthogonal; also in residual blocks, where SimBa's own residual networks use He-normal
    # instead); or the authors' rlkit init (rlkit): hidden weights U(+-1/sqrt(n)) with n the
    # layer's output width (rlkit's fanin_init reads torch's [out, in] weight), biases 0.1, output
    # layers U(+-3e-3) (critics, TD3's actor) and U(+-1e-3) (the Gaussian actor).
    a.warmup_actions = ml_collections.FieldReference(None, field_type=str)
    a.init = "default"
    # Target critics start as copies of the online ones (copy) or, as the authors' rlkit builds
    # them, as networks drawn separately from the agent's seed that the soft updates pull in
    # (independent); TD3's target actor is a copy either way.
    a.target_init = "copy"
    # SAC, GAC, OAC: the actor's log-std is clipped to [log_std_min, log_std_max] (clip) or squashed
    # into it by a tanh (tanh). Update order: temperature, then critic and actor from the same
    # parameters (rlkit), or actor, temperature, then critic with the new ones (actor_first).
    # Temperature loss on log alpha (log_alpha) or on alpha (alpha: gradient scaled by alpha).
    a.log_std_min = -20.0
    a.log_std_max = 2.0
    a.log_std_squash = "clip"
    a.update_order = "rlkit"
    a.temperature_loss = "log_alpha"
    # Update forward passes under bf16 autocast; Q heads, policy samples and losses stay fp32.
    # None: on where the device runs bf16 natively (gac_dmc.device.native_bf16: a CPU with AMX
    # or AVX512-BF16, a CUDA GPU with bf16), fp32 elsewhere; config.json records what was used.
    a.bf16 = ml_collections.FieldReference(None, field_type=bool)
    # GAC's greedy exploration policy pi_E (the paper's s_n, s_r and beta; beta_t = beta * (epoch + 1)).
    a.num_samples = 32
    a.sample_range = 7.0
    a.beta = 1.0
    a.epoch_env_steps = 1000  # env steps per epoch of the beta_t schedule, counted after warm-up
    # GAC's ablations: the critic scoring pi_E's candidates (max | random: Q1 or Q2 drawn per acting
    # step | min | mean); greedy=False draws a candidate uniformly (no re-weighting by Q).
    a.q_choice = "max"
    a.greedy = True
    # warmup: pi_E explores from the end of warm-up (the paper's). reward: GAC explores as SAC
    # does until an update has trained the critics on a non-zero reward, then pi_E starts, with
    # beta_t's epochs counted from there.
    a.pi_e_from = "warmup"
    # OAC's optimistic exploration: Q_UB = mean Q + beta_ub * |Q1 - Q2| / 2, mean shifted by
    # Mahalanobis length sqrt(2 * delta).
    a.beta_ub = 4.66
    a.delta = 23.53
    # TD3 and RRS: target policy noise (std, clipped at noise_clip), actor and target updates every
    # policy_delay critic updates, Gaussian exploration noise std (in warm-up too with
    # warmup_actions=policy).
    a.policy_noise = 0.2
    a.noise_clip = 0.5
    a.policy_delay = 2
    a.exploration_noise = 0.1
    # RRS: one head of num_critics per reward shift b_k, trained on r + b_k; the actor follows one
    # head, redrawn at the first episode end at least redraw_env_steps after the last draw.
    a.reward_shifts = (-0.5, 0.0, 0.5)
    a.redraw_env_steps = 1000
    return c


def _positive(config: ml_collections.ConfigDict, names: tuple[str, ...]) -> None:
    for name in names:
        value = config
        for part in name.split("."):
            value = value[part]
        if not value > 0:
            raise ConfigError(f"config.{name} must be positive, got {value!r}")


def _check_finite(config: ml_collections.ConfigDict, prefix: str = "config.") -> None:
    """NaN and inf pass every comparison check (or overflow one): refused here, by name."""
    for key, value in config.items():
        if isinstance(value, ml_collections.ConfigDict):
            _check_finite(value, f"{prefix}{key}.")
        elif any(isinstance(v, float) and not math.isfinite(v)
                 for v in (value if isinstance(value, tuple) else (value,))):
            raise ConfigError(f"{prefix}{key} must be a finite number, got {value!r}")


def _check_tuple_types(config: ml_collections.ConfigDict, defaults: ml_collections.ConfigDict,
                       prefix: str = "config.") -> None:
    """Elements of a tuple field must have its default's type: ml_collections checks scalars
    only, so (32.5, 32) would reach the networks."""
    for key, default in defaults.items():
        if isinstance(default, ml_collections.ConfigDict):
            _check_tuple_types(config[key], default, f"{prefix}{key}.")
        elif isinstance(default, tuple) and default:
            whole = isinstance(default[0], int)
            value = config[key]
            if not isinstance(value, tuple) or any(
                    isinstance(v, bool) or not isinstance(v, int if whole else (int, float))
                    for v in value):
                raise ConfigError(f"{prefix}{key} must be a tuple of "
                                  f"{'whole numbers' if whole else 'numbers'}, got {value!r}")


def _read_by_the_agent(config: ml_collections.ConfigDict,
                       defaults: ml_collections.ConfigDict) -> None:
    """A field set away from its default must be one the chosen agent reads: otherwise it would
    be silently dropped (num_samples with sac, alpha_lr with td3)."""
    name = config.agent.name
    for field in config.agent:
        if (field not in TRAINER_FIELDS and field not in FIELDS[name]
                and config.agent[field] != defaults.agent[field]):
            raise ConfigError(
                f"config.agent.{field}={config.agent[field]!r} is not read by {name}; the agents "
                f"that read it: {', '.join(readers(field))}; drop the setting or pick one of them")


def _check_fields(config: ml_collections.ConfigDict, defaults: ml_collections.ConfigDict,
                  prefix: str = "config.") -> None:
    """A config file's misspelt field would otherwise be stored and never read, and a missing one
    fail deep in the run: both are named, as base_config spells them."""
    import difflib

    for key in config:
        if key not in defaults:
            close = difflib.get_close_matches(key, list(defaults), n=1)
            hint = f" (did you mean {prefix}{close[0]}?)" if close else ""
            raise ConfigError(f"unknown config field {prefix}{key}{hint}; the fields are "
                              "base_config's in gac_dmc/config.py")
        if isinstance(defaults[key], ml_collections.ConfigDict):
            if not isinstance(config[key], ml_collections.ConfigDict):
                raise ConfigError(f"{prefix}{key} must be a section of fields, as in base_config")
            _check_fields(config[key], defaults[key], f"{prefix}{key}.")
    missing = [key for key in defaults if key not in config]
    if missing:
        raise ConfigError(f"the config lacks {', '.join(prefix + k for k in missing)}: build "
                          "config files on gac_dmc.config.base_config")


def validate(config: ml_collections.ConfigDict) -> None:
    """Reject values that cannot work before any file is written or any environment is built."""
    defaults = base_config(config.task if "task" in config else "walker-walk")
    _check_fields(config, defaults)
    if problem := unknown_agent([config.agent.name]):
        raise ConfigError(problem)
    _check_tuple_types(config, defaults)
    _check_finite(config)
    _positive(config, ("num_env_steps", "action_repeat", "batch_size", "replay_capacity",
                       "eval_interval", "checkpoint_interval", "keep_checkpoints",
                       "updates_per_env_step", "agent.num_critics", "agent.actor_lr",
                       "agent.critic_lr", "agent.alpha_lr", "agent.tau", "agent.gamma",
                       "agent.init_alpha", "agent.num_samples", "agent.epoch_env_steps",
                       "agent.policy_delay", "agent.redraw_env_steps", "agent.critic_width",
                       "agent.actor_width", "agent.n_step", "update_block_steps"))
    if config.batch_size > config.replay_capacity:
        raise ConfigError(f"config.batch_size={config.batch_size} must be at most "
                          f"replay_capacity={config.replay_capacity}: a batch is drawn from the "
                          "replay buffer")
    if not 0 <= config.seed < 2**32:  # numpy's seeds; torch's generator takes seed + 1 too
        raise ConfigError(f"config.seed must be in [0, 2**32 - 1], got {config.seed}")
    if not 0 <= config.warmup_steps < config.num_env_steps:
        raise ConfigError(
            f"config.warmup_steps must be in [0, num_env_steps={config.num_env_steps}), "
            f"got {config.warmup_steps}")
    for name in ("critic_blocks", "actor_blocks"):
        if config.agent[name] < 0:
            raise ConfigError(f"config.agent.{name} must be >= 0 (0 = the MLP of hidden_dims), "
                              f"got {config.agent[name]}")
    if config.agent.n_step > 1 and config.agent.name == "rrs":
        raise ConfigError("config.agent.n_step > 1 does not work with rrs (its reward shifts are "
                          "per step); use n_step=1")
    if not 0 <= config.agent.target_pessimism <= 1:
        raise ConfigError(f"config.agent.target_pessimism must be in [0, 1] (1 = min, 0 = mean "
                          f"of the target critics), got {config.agent.target_pessimism}")
    if config.reset_interval < 0:
        raise ConfigError(f"config.reset_interval must be >= 0 (0 = never), got "
                          f"{config.reset_interval}")
    if config.update_schedule not in UPDATE_SCHEDULES:
        raise ConfigError(f"config.update_schedule must be one of {', '.join(UPDATE_SCHEDULES)}, "
                          f"got {config.update_schedule!r}")
    if (config.update_schedule == "interleaved"
            and config.update_block_steps != defaults.update_block_steps):
        raise ConfigError(f"config.update_block_steps={config.update_block_steps} is only read "
                          "with update_schedule=blocks; drop the setting or set the schedule")
    blocks = ("update_block_steps",) if config.update_schedule == "blocks" else ()
    for name in ("num_env_steps", "warmup_steps", "eval_interval", "checkpoint_interval",
                 "reset_interval", *blocks):
        if config[name] % config.action_repeat:
            raise ConfigError(
                f"config.{name}={config[name]} must be a multiple of "
                f"action_repeat={config.action_repeat}")
    per_agent_step = config.updates_per_env_step * config.action_repeat
    if per_agent_step != int(per_agent_step):
        raise ConfigError(
            f"config.updates_per_env_step * action_repeat must be a whole number of updates per "
            f"agent step, got {config.updates_per_env_step} * {config.action_repeat}")
    if not config.agent.hidden_dims or min(config.agent.hidden_dims) <= 0:
        raise ConfigError(
            f"config.agent.hidden_dims must be non-empty positive widths, got "
            f"{config.agent.hidden_dims!r}")
    if config.agent.gamma > 1 or config.agent.tau > 1:
        raise ConfigError("config.agent.gamma and config.agent.tau must be in (0, 1]")
    for name in ("sample_range", "beta", "beta_ub", "delta", "policy_noise", "noise_clip",
                 "exploration_noise", "weight_decay"):
        if config.agent[name] < 0:
            raise ConfigError(f"config.agent.{name} must be >= 0, got {config.agent[name]}")
    for name, choices in CHOICES.items():
        if config.agent[name] not in choices and not (name == "warmup_actions"
                                                      and config.agent[name] is None):
            shown = ", ".join(choices)
            raise ConfigError(f"config.agent.{name} must be one of {shown}, got "
                              f"{config.agent[name]!r}")
    if not config.agent.log_std_min < config.agent.log_std_max:
        raise ConfigError(f"config.agent.log_std_min must be below log_std_max, got "
                          f"{config.agent.log_std_min} and {config.agent.log_std_max}")
    if not config.agent.reward_shifts:
        raise ConfigError("config.agent.reward_shifts must hold at least one shift")
    if config.device not in ("auto", "cpu", "cuda"):
        raise ConfigError(f"config.device must be auto, cpu or cuda, got {config.device!r}")
    if config.num_threads < 0:
        raise ConfigError(f"config.num_threads must be >= 0 (0 = auto), got {config.num_threads}")
    _read_by_the_agent(config, defaults)
    from gac_dmc.envs import suite_task  # last: importing dm_control takes a second

    try:
        suite_task(config.task)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def read_saved(path: str) -> dict:
    """A run's config.json, or a ConfigError that names the file and how to go on."""
    try:
        with open(path) as f:
            saved = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        problem = f"not JSON ({e})"
    else:
        problem = (None if isinstance(saved, dict) and isinstance(saved.get("task"), str)
                   and isinstance(saved.get("agent", {}), dict)
                   else "not a JSON object holding the run's task and agent")
    if problem:
        raise ConfigError(f"{path} is {problem}: restore it, or delete it to resume with this "
                          "command's config (every checkpoint's metadata keeps the run's own)")
    return saved


def upgrade_saved(saved: dict) -> dict:
    """A config.json written by an earlier gac_dmc, in today's field names and meanings."""
    agent = dict(saved.get("agent", {}))
    if "target_min" in agent:  # became target_pessimism: True = 1 (the min), False = 0 (the mean)
        target_min = agent.pop("target_min")
        agent.setdefault("target_pessimism", 1.0 if target_min else 0.0)
    agent.setdefault("bf16", False)  # runs from before the field trained in fp32
    agent.setdefault("warmup_actions", "policy")  # and warmed up with the policy
    return {**saved, "agent": agent}


def complete_saved(saved: dict) -> dict:
    """A saved config.json as today's gac_dmc reads it: upgraded, and fields added since it was
    written at their defaults (which is what the run used)."""

    def merge(defaults: dict, values: dict) -> dict:
        return {**defaults, **{k: merge(defaults[k], v) if isinstance(v, dict)
                               and isinstance(defaults.get(k), dict) else v
                               for k, v in values.items()}}

    return merge(json.loads(base_config(saved["task"]).to_json()), upgrade_saved(saved))


def saved_config(saved: dict) -> ml_collections.ConfigDict:
    """A saved config.json as a ConfigDict of today's gac_dmc, typed as base_config's fields (its
    lists tuples again), so that it validates and takes overrides as the run's config did."""
    completed = complete_saved(saved)
    config = base_config(completed["task"])

    def fill(target: ml_collections.ConfigDict, values: dict, prefix: str) -> None:
        for key, value in values.items():
            if isinstance(value, dict) and isinstance(target.get(key), ml_collections.ConfigDict):
                fill(target[key], value, f"{prefix}{key}.")
                continue
            if isinstance(value, list) and isinstance(target.get(key), tuple):
                value = tuple(value)
            try:
                target[key] = value
            except TypeError:
                raise ConfigError(f"the saved config's {prefix}{key}={value!r} is not "
                                  f"{_a(target.get_type(key))}, as this gac_dmc reads it"
                                  ) from None

    fill(config, completed, "config.")
    return config


def _a(kind: type) -> str:
    return f"{'an' if kind.__name__[0] in 'aeiou' else 'a'} {kind.__name__}"


def parse_agent_overrides(text: str) -> dict[str, Any]:
    """field=value[,field=value] of scalar config.agent fields, typed: true, false and none (in
    any case), numbers, else strings."""
    overrides = {}
    for item in text.split(","):
        field, eq, value = (part.strip() for part in item.partition("="))
        if not (field and eq and value):
            raise ValueError("field=value[,field=value] of config.agent")
        overrides[field] = _typed(value)
    return overrides


def _typed(value: str) -> Any:
    lowered = value.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if lowered == "none":
        return None
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            pass
    return value


# What a saved policy fixes: the networks' shapes and their input normalisation.
POLICY_FIELDS = SHAPE_FIELDS + ("normalize_obs",)


def with_agent_overrides(config: ml_collections.ConfigDict, overrides: dict[str, Any]
                         ) -> ml_collections.ConfigDict:
    """A copy of a run's config whose agent acts with `overrides` (config.agent fields), checked
    as a config file's values are; another `name` drops the run's settings of the fields that
    agent does not read, which were its own agent's."""
    config = ml_collections.ConfigDict(config)  # a deep copy, typed fields kept
    defaults = base_config(config.task).agent
    for field, value in overrides.items():
        if field not in defaults:
            raise ConfigError(f"config.agent has no field {field!r}; see gac_dmc/config.py")
        if field in POLICY_FIELDS:
            raise ConfigError(f"config.agent.{field} is fixed by the run's saved networks")
        kind = config.agent.get_type(field)
        if (defaults[field] is not None if value is None else
                isinstance(value, bool) != (kind is bool)
                or isinstance(value, float) and not math.isfinite(value)):
            none = " or none" if defaults[field] is None else ""
            raise ConfigError(f"config.agent.{field} takes "
                              f"{'a finite float' if kind is float else _a(kind)}{none}, "
                              f"got {value!r}")
        try:
            config.agent[field] = value
        except TypeError:
            raise ConfigError(f"config.agent.{field} takes {_a(kind)}, got {value!r}") from None
    if config.agent.name in AGENTS:
        keep = (*TRAINER_FIELDS, *FIELDS[config.agent.name], *overrides)
        for field in config.agent:
            if field not in keep and field in defaults:
                config.agent[field] = defaults[field]
    validate(config)
    return config


def config_to_dict(config: ml_collections.ConfigDict) -> dict[str, Any]:
    """The config as plain JSON values (tuples become lists), as stored in config.json."""
    return json.loads(config.to_json())


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def config_differences(saved: dict[str, Any], current: dict[str, Any]) -> dict[str, list]:
    """Fields whose value differs, as {field: [saved, current]}, ignoring runtime-only fields; a
    field added to gac_dmc after the run started counts at its default (what the run used)."""
    a, b = _flatten(complete_saved(saved)), _flatten(current)
    return {k: [a.get(k), b.get(k)] for k in sorted(set(a) | set(b))
            if k not in RUNTIME_FIELDS and a.get(k) != b.get(k)}
