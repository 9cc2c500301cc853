"""Do a run's critics agree on which actions are better? `python -m gac_dmc.critic_agreement
--workdir=<run>`.

An actor climbs its critic's action gradient, so a critic whose values change with the action in
ways the others do not (noise, or an offset learned badly) sends it elsewhere. For each policy
checkpoint (or --step) this rolls the deterministic policy for --states agent steps on the first
evaluation episode and, at those states, measures per critic its mean Q at the policy's actions
and how much Q changes over --actions uniform random actions (the spread), and per pair of
critics the correlation of those values (do they rank actions alike?) and the cosine of their
action gradients at the policy's action (do they pull the actor the same way?). Critics come in
the agent's groups (RRS: one per reward shift), and the table sets the pairs within a group beside
the pairs across groups.
Writes `<workdir>/plots/critic_agreement.json` (with --step, `critic_agreement_<step>.json`) and
prints the table.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from absl import flags

from gac_dmc.cli import run_app, run_reader_main
from gac_dmc.stats import agreement, pair_means
from gac_dmc.workdir import RunPaths, write_json_atomic

_PROG = "gac_dmc.critic_agreement"

_WORKDIR = flags.DEFINE_string("workdir", None, "Run folder written by gac_dmc.train.")
_STEP = flags.DEFINE_integer("step", None, "Policy checkpoint (env step); default: every one.")
_STATES = flags.DEFINE_integer("states", 200, "Agent steps of the evaluation episode to measure.")
_ACTIONS = flags.DEFINE_integer("actions", 32, "Uniform random actions per state.")
_SEED = flags.DEFINE_integer("seed", 0, "Seed of the random actions.")


def measure(agent, observations: np.ndarray, actions: int, rng: np.random.Generator
            ) -> dict[str, Any]:
    """agreement() of the agent's online critics at the given observations, and each critic's
    mean Q at the policy's actions."""
    import torch

    obs = torch.cat([agent.observe(o, "eval") for o in observations])
    policy_action = torch.as_tensor(np.stack([agent.act(o, "eval")[0] for o in observations]))
    policy_action.requires_grad_(True)
    q = agent.critic(obs, policy_action)
    grads = torch.stack([torch.autograd.grad(q[i].sum(), policy_action, retain_graph=True)[0]
                         for i in range(q.shape[0])])
    states, act_dim = policy_action.shape
    random = rng.uniform(-1.0, 1.0, (states * actions, act_dim)).astype(np.float32)
    with torch.no_grad():
        q_random = agent.critic(obs.repeat_interleave(actions, 0), torch.as_tensor(random))
    return {"q_mean": q.detach().double().mean(1).tolist(),
            **agreement(q_random.double().view(-1, states, actions).numpy(),
                        grads.double().numpy())}


def critic_agreement(workdir: str, step: int | None, states: int, actions: int, seed: int
                     ) -> tuple[list[dict[str, Any]], str]:
    """Measures each chosen policy checkpoint; returns one row per step and the JSON's path."""
    from gac_dmc.checkpointing import requested_steps
    from gac_dmc.envs import make_env
    from gac_dmc.policy import EVAL_SEED_BASE, load_policy

    if not os.path.isdir(workdir):
        raise ValueError(f"no run folder at {workdir}")
    paths = RunPaths(os.path.abspath(workdir))
    rows = []
    for s in requested_steps(paths.policy, step, "policy"):
        agent, meta = load_policy(os.path.join(paths.policy, str(s)))
        config = meta["config"]
        env = make_env(config["task"], EVAL_SEED_BASE, config["action_repeat"])
        time_step, observations = env.reset(), []
        while len(observations) < states and not time_step.last():
            observations.append(time_step.observation)
            time_step = env.step(agent.act(time_step.observation, "eval")[0])
        groups = agent.critic_groups()
        row = {"step": s, "states": len(observations), "groups": groups,  # an episode may end first
               **measure(agent, np.stack(observations), actions, np.random.default_rng(seed))}
        for key in ("correlation", "grad_cosine"):
            for name, mean in zip(("within", "across"), pair_means(row[key], groups)):
                row[f"{key}_{name}"] = None if np.isnan(mean) else mean  # None: no such pair
            row[key] = row[key].tolist()
        rows.append(row)
    name = "critic_agreement.json" if step is None else f"critic_agreement_{step}.json"
    path = paths.plot(name)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_json_atomic(path, {"states": states, "actions": actions, "seed": seed, "rows": rows})
    return rows, path


def format_rows(rows: list[dict[str, Any]]) -> str:
    """One line per checkpoint: each group's mean spread, then the pair means within and across."""
    labels = list(dict.fromkeys(rows[0]["groups"]))
    head = ["step", *(f"spread {g}" for g in labels), "corr within", "corr across",
            "grad cos within", "grad cos across"]
    lines = [" | ".join(head)]
    for r in rows:
        spread = [np.mean([v for v, g in zip(r["spread"], r["groups"]) if g == label])
                  for label in labels]
        cells = [str(r["step"]), *(f"{v:.3f}" for v in spread),
                 *("-" if r[k] is None else f"{r[k]:+.2f}"
                   for k in ("correlation_within", "correlation_across", "grad_cosine_within",
                             "grad_cosine_across"))]
        lines.append(" | ".join(cells))
    return "\n".join(lines)


def _report() -> list[str]:
    if not _WORKDIR.value:
        raise ValueError("pass --workdir=<run folder>")
    if _STATES.value < 1 or _ACTIONS.value < 2:
        raise ValueError(f"--states must be at least 1 and --actions at least 2, got "
                         f"{_STATES.value} and {_ACTIONS.value}")
    rows, path = critic_agreement(_WORKDIR.value, _STEP.value, _STATES.value, _ACTIONS.value,
                                  _SEED.value)
    return [format_rows(rows), path]


if __name__ == "__main__":
    run_app(run_reader_main(_PROG, _report), _PROG)
