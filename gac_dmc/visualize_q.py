"""Q and pi_E over a 2-D slice of the action space: `python -m gac_dmc.visualize_q --workdir=<run>
--step=<step>`.

At a state reached by the deterministic policy on the first evaluation episode, draws each critic's
Q, their max and min and pi_E's weights softmax(beta_t * q) over action dims (--dims), the other
dims held at the policy's action, with pi_E's sampled candidates marked. Writes
`<workdir>/plots/q_<step>.png`.
"""

from __future__ import annotations

import os

from absl import flags

from gac_dmc.cli import run_app, run_reader_main
from gac_dmc.policy import EVAL_SEED_BASE, load_policy
from gac_dmc.workdir import RunPaths, save_figure_atomic

_PROG = "gac_dmc.visualize_q"


def q_slice(agent, obs, dims: tuple[int, int], resolution: int):
    """The grid [R], the critics' values [num_critics, R, R] (rows: dims[1]) and the base action."""
    import torch

    base = torch.as_tensor(agent.act(obs, "eval")[0])
    grid = torch.linspace(-1.0, 1.0, resolution)
    actions = base.repeat(resolution * resolution, 1)
    y, x = torch.meshgrid(grid, grid, indexing="ij")
    actions[:, dims[0]], actions[:, dims[1]] = x.flatten(), y.flatten()
    obs_t = agent.observe(obs, "eval").expand(len(actions), -1)
    with torch.no_grad():
        q = agent.critic(obs_t, actions).view(-1, resolution, resolution)
    return grid.numpy(), q.numpy(), base.numpy()


def draw(path: str, title: str, grid, q, base, weights, candidates, dims) -> None:
    """A panel per critic, their max and min (with two or more) and pi_E's weights, into one PNG
    written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = {f"Q{k + 1}": values for k, values in enumerate(q)}
    if len(q) > 1:
        panels.update({"max Q": q.max(0), "min Q": q.min(0)})
    panels["pi_E weights"] = weights
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.6), squeeze=False)
    extent = (grid[0], grid[-1], grid[0], grid[-1])
    for ax, (name, values) in zip(axes[0], panels.items()):
        image = ax.imshow(values, origin="lower", extent=extent, aspect="equal")
        fig.colorbar(image, ax=ax, fraction=0.046)
        if candidates is not None:
            ax.scatter(candidates[:, dims[0]], candidates[:, dims[1]], s=8, c="white",
                       edgecolors="black", linewidths=0.5, label="pi_E candidates")
        ax.plot(base[dims[0]], base[dims[1]], "rx", label="policy action")
        ax.set(title=name, xlabel=f"action {dims[0]}", ylabel=f"action {dims[1]}")
    axes[0][0].legend(loc="lower left", fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)


def visualize(workdir: str, step: int, rollout_steps: int, dims: tuple[int, int],
              resolution: int, seed: int) -> str:
    """Plots one checkpoint's Q slice; returns the PNG's path."""
    import torch

    from gac_dmc.agents.gac import GAC, beta_t, choose_q, pi_e_candidates, pi_e_log_weights
    from gac_dmc.envs import make_env

    paths = RunPaths(os.path.abspath(workdir))
    agent, meta = load_policy(os.path.join(paths.policy, str(step)))
    config = meta["config"]
    if not (0 <= min(dims) and max(dims) < meta["act_dim"] and dims[0] != dims[1]):
        raise ValueError(f"--dims must be two different action dims in [0, {meta['act_dim']})")
    env = make_env(config["task"], EVAL_SEED_BASE, config["action_repeat"])
    time_step = env.reset()
    for _ in range(rollout_steps):
        if time_step.last():
            break
        time_step = env.step(agent.act(time_step.observation, "eval")[0])
    obs = time_step.observation
    grid, q, base = q_slice(agent, obs, dims, resolution)

    a = config["agent"]
    since = max(step - config["warmup_steps"], 0)
    # Another agent's critics: pi_E's weights as GAC would have them, at the paper's schedule.
    beta = (agent.beta_at(since) if isinstance(agent, GAC)
            else beta_t(a["beta"], since, a["epoch_env_steps"]))
    generator = torch.Generator().manual_seed(seed)
    q_max = choose_q(torch.as_tensor(q).flatten(1), a.get("q_choice", "max"), generator)
    try:
        weights = pi_e_log_weights(q_max, beta).exp().view(resolution, resolution).numpy()
    except FloatingPointError as e:
        raise ValueError(f"step {step}'s critics, over the slice: {e}") from None
    candidates = None
    policy = agent.actor(agent.observe(obs, "eval"))
    if isinstance(policy, tuple):  # a Gaussian actor: pi_E's candidates exist
        mu, log_std = policy
        with torch.no_grad():
            candidates = pi_e_candidates(mu, log_std.exp(), a["num_samples"], a["sample_range"],
                                         generator).numpy()
    path = paths.plot(f"q_{step}.png")
    title = (f"{config['task']} {a['name']} step {step}, state after {rollout_steps} eval steps, "
             f"beta_t {beta:g}")
    draw(path, title, grid, q, base, weights, candidates, dims)
    return path


def _report() -> list[str]:
    f = flags.FLAGS
    if not f.workdir or f.step is None:
        raise ValueError("pass --workdir=<run folder> and --step=<policy checkpoint step>")
    whole = all(d.strip().lstrip("-").isdigit() for d in f.dims)
    if len(f.dims) != 2 or not whole or f.resolution < 2 or f.rollout_steps < 0:
        raise ValueError("--dims takes two action dims (0,1), --resolution >= 2, "
                         "--rollout_steps >= 0")
    dims = (int(f.dims[0]), int(f.dims[1]))
    return [visualize(f.workdir, f.step, f.rollout_steps, dims, f.resolution, f.seed)]


if __name__ == "__main__":  # the flags only here: the tests import draw
    flags.DEFINE_string("workdir", None, "Run folder written by gac_dmc.train.")
    flags.DEFINE_integer("step", None, "Policy checkpoint (env step) to inspect.")
    flags.DEFINE_integer(
        "rollout_steps", 100, "Agent steps of the evaluation rollout before the inspected state.")
    flags.DEFINE_list("dims", ["0", "1"], "The two action dimensions of the slice.")
    flags.DEFINE_integer("resolution", 101, "Grid points per action dimension.")
    flags.DEFINE_integer("seed", 0, "Seeds the drawing of pi_E's candidates.")
    run_app(run_reader_main(_PROG, _report), _PROG)
