"""What an agent's exploration does with a checkpoint's networks, and what another would do with
the same networks: `python -m gac_dmc.exploration_rollout --workdir=<run> --step=<env step>
--explore_with=as_run --explore_with=name=sac --explore_with=sample_range=2`.

Plays --episodes fresh training-mode episodes per --explore_with with one policy checkpoint's
actor and critics: acting as the run does in training at the checkpoint's step (GAC: pi_E with
that step's beta_t), or with fields of config.agent changed as a config file takes them
(`name=sac`: samples of the actor's own Gaussian; `sample_range=2`: pi_E's box narrowed; fields
only training reads, such as learning rates, change nothing here). Nothing learns, the
observation statistics included, so the rows tell what the exploration does apart from what the
networks know.
Every row plays the same episodes (the evaluation episodes' task seeds) from the same --seed.
Per row, the columns of gac_dmc.exploration_report: the actions' |a|, share at the bounds and
step-to-step change, the return and its part from --from_position on, --observation's mean and
99th percentile from there, and the means of what the exploration reports (GAC: pi_E's weight
entropy, the chosen candidate's rank, beta_t); below the table, each row minus the first,
episode by episode, with 95% bootstrap intervals.
Writes `<workdir>/plots/exploration_rollout_<step>.json` and prints the table.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from absl import flags

from gac_dmc.cli import run_app, run_reader_main
from gac_dmc.workdir import RunPaths, write_json_atomic

_PROG = "gac_dmc.exploration_rollout"
AS_RUN = "as_run"

_WORKDIR = flags.DEFINE_string("workdir", None, "Run folder written by gac_dmc.train.")
_STEP = flags.DEFINE_integer("step", None, "Policy checkpoint (env step); default: newest.")
_EXPLORE_WITH = flags.DEFINE_multi_string(
    "explore_with", [AS_RUN], f"A way to act: {AS_RUN} (as the run does), or config.agent fields "
                              "changed, field=value[,field=value]; give it once per row.")
_EPISODES = flags.DEFINE_integer("episodes", 5, "Episodes per --explore_with.")
_SEED = flags.DEFINE_integer("seed", 0, "Seed of the agent's draws, the same for every row.")
_FROM = flags.DEFINE_integer(
    "from_position", 50, "Agent step of an episode from which its late return and --observation "
                         "count (humanoid: 50, after the fall from the upright start).")
_OBSERVATION = flags.DEFINE_string(
    "observation", None, "A one-number observation of the task to follow, e.g. head_height.")


def parse_explore_with(text: str) -> dict[str, Any]:
    """`as_run` (no overrides) or config.agent overrides, field=value[,field=value]."""
    from gac_dmc.config import parse_agent_overrides

    if text == AS_RUN:
        return {}
    try:
        return parse_agent_overrides(text)
    except ValueError as e:
        raise ValueError(f"--explore_with takes {AS_RUN} or {e}, got {text!r}") from None


def rollout(env: Any, agent: Any, explore_step: int, column: int | None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, list[dict[str, float]]]:
    """One training-mode episode: its actions [T, A], rewards [T], the followed observation at
    each action ([T]) and what each action's exploration reported."""
    time_step = env.reset()
    actions, rewards, observed, infos = [], [], [], []
    while not time_step.last():
        if column is not None:
            observed.append(float(time_step.observation[column]))
        action, info = agent.act(time_step.observation, "explore", explore_step)
        time_step = env.step(action)
        actions.append(action)
        rewards.append(float(time_step.reward))
        infos.append(info)
    return (np.asarray(actions), np.asarray(rewards),
            np.asarray(observed) if column is not None else None, infos)


def per_episode(played: list[tuple], from_position: int) -> dict[str, list]:
    """Each episode's return, its part from `from_position` on and, where an observation is
    followed, that part's mean (None in an episode without such steps): what pairs the rows."""
    out: dict[str, list] = {"returns": [float(p[1].sum()) for p in played],
                            "late_returns": [float(p[1][from_position:].sum()) for p in played]}
    if played[0][2] is not None:
        out["observed_means"] = [float(p[2][from_position:].mean())
                                 if len(p[2]) > from_position else None for p in played]
    return out


def paired_differences(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each row after the first minus the first, episode by episode (the same task seeds): mean
    differences with 95% bootstrap intervals of the late return and the followed observation."""
    from gac_dmc.stats import bootstrap_ci

    first, out = rows[0], []
    for row in rows[1:]:
        diff: dict[str, Any] = {"explore_with": row["explore_with"]}
        for key in ("late_returns", "observed_means"):
            pairs = [(a, b) for a, b in zip(row.get(key, []), first.get(key, []))
                     if a is not None and b is not None]
            if pairs:
                d = np.array([a - b for a, b in pairs])
                diff[key] = [float(d.mean()), *bootstrap_ci(d)]
        out.append(diff)
    return out


def exploration_rollout(workdir: str, step: int | None, explore_with: list[str], episodes: int,
                        seed: int, from_position: int, observation: str | None
                        ) -> tuple[dict[str, Any], str]:
    """Plays the episodes of every behaviour; returns the report and the JSON's path."""
    from gac_dmc.checkpointing import requested_steps
    from gac_dmc.envs import check_observation_size, make_env, observation_column
    from gac_dmc.policy import EVAL_SEED_BASE, load_policy
    from gac_dmc.stats import window_rows

    if not os.path.isdir(workdir):
        raise ValueError(f"no run folder at {workdir}")
    paths = RunPaths(os.path.abspath(workdir))
    step = requested_steps(paths.policy, step, "policy")[-1]
    behaviours = [parse_explore_with(text) for text in explore_with]
    path = os.path.join(paths.policy, str(step))
    agents = [load_policy(path, overrides, seed) for overrides in behaviours]  # all refused first
    for agent, _ in agents:
        agent.statistics_frozen = True  # observation normalisation as saved: nothing learns
    meta = agents[0][1]
    config = meta["config"]
    explore_step = step - config["warmup_steps"]  # the step argument of the agent's next action
    if explore_step < 0:
        later = [s for s in requested_steps(paths.policy, None, "policy")
                 if s >= config["warmup_steps"]]
        raise ValueError(f"step {step} is in the run's warm-up (its first "
                         f"{config['warmup_steps']} env steps), where no exploration acts yet; "
                         + (f"pass a later --step (policy checkpoints since: "
                            f"{', '.join(map(str, later))})" if later
                            else "the run has no policy checkpoint after it yet"))
    for text, (agent, _) in zip(explore_with, agents):
        if getattr(agent, "pi_e_from", None) == "reward":
            raise ValueError(f"--explore_with={text}: with agent.pi_e_from=reward, pi_E starts "
                             "at the first update on a reward, which a policy checkpoint does "
                             "not record; add pi_e_from=warmup to count beta_t's epochs from "
                             "the end of warm-up")
    column = (None if observation is None
              else observation_column(config["task"], meta["obs_dim"], observation))
    rows = []
    for text, (agent, _) in zip(explore_with, agents):
        played = []
        for episode in range(episodes):
            env = make_env(config["task"], EVAL_SEED_BASE + episode, config["action_repeat"])
            try:
                check_observation_size(env, config["task"], meta["obs_dim"], path)
                played.append(rollout(env, agent, explore_step, column))
            finally:
                env.physics.free()
        action = np.concatenate([p[0] for p in played])
        reward = np.concatenate([p[1] for p in played]).astype(np.float64)
        position = np.concatenate([np.arange(len(p[1])) for p in played])
        observed = None if column is None else np.concatenate([p[2] for p in played])
        (row,) = window_rows(action, reward, position, position == 0,
                             np.zeros(len(reward), int), from_position, observed)
        infos = [info for p in played for info in p[3]]
        if infos and infos[0]:
            row["explore"] = {name: float(np.mean([i[name] for i in infos])) for name in infos[0]}
        row.pop("window")
        rows.append({"explore_with": text, "agent": agent.__class__.__name__.lower(), **row,
                     **per_episode(played, from_position)})
    report = {"task": config["task"], "agent": config["agent"]["name"], "step": step,
              "explore_step": explore_step, "episodes": episodes, "seed": seed,
              "from_position": from_position, "observation": observation, "rows": rows,
              "paired_differences": paired_differences(rows)}
    out = paths.plot(f"exploration_rollout_{step}.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    write_json_atomic(out, report)
    return report, out


def format_report(report: dict[str, Any]) -> str:
    """The report as a text table, one row per behaviour."""
    from gac_dmc.stats import window_table

    title = (f"{report['task']} {report['agent']}'s networks at {report['step']} env steps "
             f"(step {report['explore_step']} after warm-up), {report['episodes']} training-mode "
             "episodes per row, nothing learning")
    labels = [r["explore_with"] for r in report["rows"]]
    lines = [title, window_table("explore_with", labels, report["rows"],
                                 report["from_position"], report["observation"])]
    names = {"late_returns": f"return from step {report['from_position']}",
             "observed_means": f"{report['observation']} from step {report['from_position']}"}
    for diff in report["paired_differences"]:
        cells = [f"{name} {diff[key][0]:+.4g} [{diff[key][1]:+.4g}, {diff[key][2]:+.4g}]"
                 for key, name in names.items() if key in diff]
        lines.append(f"{diff['explore_with']} minus {labels[0]}, paired over episodes (95% "
                     f"bootstrap): {'; '.join(cells)}")
    return "\n".join(lines)


def _report() -> list[str]:
    if not _WORKDIR.value:
        raise ValueError("pass --workdir=<run folder>")
    if _EPISODES.value < 1:
        raise ValueError(f"--episodes must be at least 1, got {_EPISODES.value}")
    if _FROM.value < 0:
        raise ValueError(f"--from_position must be at least 0, got {_FROM.value}")
    report, path = exploration_rollout(_WORKDIR.value, _STEP.value, _EXPLORE_WITH.value,
                                       _EPISODES.value, _SEED.value, _FROM.value,
                                       _OBSERVATION.value)
    return [format_report(report), path]


if __name__ == "__main__":
    run_app(run_reader_main(_PROG, _report), _PROG)
