"""Statistics with numpy only: means across runs with bootstrap confidence intervals, how far
critics agree across actions, and what a run's executed actions did window by window."""

from __future__ import annotations

from typing import Any

import numpy as np


def bootstrap_ci(values: np.ndarray, statistic=np.mean, confidence: float = 0.95,
                 num_resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of `statistic` over the first axis (runs)."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) < 2:
        point = float(statistic(values))
        return point, point
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(values), size=(num_resamples, len(values)))
    resampled = np.array([statistic(values[i]) for i in idx])
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(resampled, [tail, 100 - tail])
    return float(low), float(high)


def interquartile_mean(values: np.ndarray) -> float:
    """Mean of the middle 50% of the values (scipy.stats.trim_mean at 0.25, as rliable uses)."""
    values = np.sort(np.asarray(values, dtype=np.float64))
    cut = int(0.25 * len(values))
    return float(values[cut:len(values) - cut].mean())


def agreement(q_random: np.ndarray, grads: np.ndarray) -> dict[str, Any]:
    """From Q at random actions [C, S, N] and action gradients [C, S, A]: each critic's spread
    (std over the actions, mean over states), gradient norm, and the [C, C] matrices of mean
    correlation over the actions and mean gradient cosine."""
    centred = q_random - q_random.mean(-1, keepdims=True)
    spread = np.sqrt((centred ** 2).mean(-1))
    unit_q = centred / np.maximum(np.linalg.norm(centred, axis=-1, keepdims=True), 1e-12)
    norm = np.linalg.norm(grads, axis=-1)
    unit_g = grads / np.maximum(norm[..., None], 1e-12)
    return {"spread": spread.mean(1).tolist(), "grad_norm": norm.mean(1).tolist(),
            "correlation": np.einsum("isn,jsn->ij", unit_q, unit_q) / q_random.shape[1],
            "grad_cosine": np.einsum("isa,jsa->ij", unit_g, unit_g) / grads.shape[1]}


def pair_means(matrix: np.ndarray, groups: list[str]) -> tuple[float, float]:
    """Mean of a pairwise matrix over distinct critics of one group, and over critics of
    different groups (nan where no such pair exists)."""
    g = np.asarray(groups)
    same, distinct = g[:, None] == g[None, :], ~np.eye(len(g), dtype=bool)
    within, across = matrix[same & distinct], matrix[~same]
    return (float(within.mean()) if within.size else float("nan"),
            float(across.mean()) if across.size else float("nan"))


AT_BOUND = 0.95  # |a| above this counts as at the action bounds


def _mean(values: np.ndarray) -> float | None:
    return float(values.mean()) if values.size else None  # None: JSON's null, printed as "-"


def window_rows(action: np.ndarray, reward: np.ndarray, position: np.ndarray,
                episode_start: np.ndarray, window: np.ndarray, from_position: int,
                observed: np.ndarray | None = None) -> list[dict[str, Any]]:
    """One row per window of training, from its transitions ([T, A] actions; [T] rewards,
    positions in the episode, episode starts, windows and the followed observation), each
    episode counted in the window where it starts: the actions' mean |a|, share at the bounds
    and mean change between an episode's consecutive agent steps, the return per episode and
    its part from `from_position` on, the observation's mean and 99th percentile from there
    (None where no step is that late)."""
    episode = np.cumsum(episode_start) - 1
    late = position >= from_position
    change = np.abs(np.diff(action, axis=0))  # row t - 1: from transition t - 1 to t
    rows = []
    for w in np.unique(window[episode_start]):
        at = np.isin(episode, episode[episode_start & (window == w)])
        within = at[1:] & ~episode_start[1:]  # changes inside one episode
        episodes = int((at & episode_start).sum())
        row = {
            "window": int(w), "episodes": episodes,
            "action_magnitude": float(np.abs(action[at]).mean()),
            "at_bounds": float((np.abs(action[at]) > AT_BOUND).mean()),
            "action_change": _mean(change[within]),
            "episode_return": float(reward[at].sum() / episodes),
            "late_return": float(reward[at & late].sum() / episodes),
        }
        if observed is not None:
            values = observed[at & late]
            row["observed_mean"] = _mean(values)
            row["observed_p99"] = float(np.percentile(values, 99)) if values.size else None
        rows.append(row)
    return rows


def window_table(label: str, labels: list[str], rows: list[dict[str, Any]], from_position: int,
                 observation: str | None) -> str:
    """window_rows' rows as a text table, each under its label; where rows hold the means of
    what the exploration reported ("explore"), those too ("-" where a row has none)."""
    late = f"from step {from_position}"
    explored = list(dict.fromkeys(name for r in rows for name in r.get("explore", {})))
    width = max([len(label), *map(len, labels)])
    lines = [f"{label:>{width}} {'episodes':>8} {'|a|':>6} {'at bounds':>9} {'change':>7} "
             f"{'return':>9} {late:>13}"
             + (f" {observation + ' ' + late:>26} {'p99':>6}" if observation else "")
             + "".join(f" {name:>12}" for name in explored)]
    for name, r in zip(labels, rows):
        line = (f"{name:>{width}} {r['episodes']:>8} {r['action_magnitude']:>6.3f} "
                f"{100 * r['at_bounds']:>8.1f}% {_cell(r['action_change'], 7, '.3f')} "
                f"{r['episode_return']:>9.4g} {r['late_return']:>13.4g}")
        if observation:
            line += (f" {_cell(r['observed_mean'], 26, '.3g')}"
                     f" {_cell(r['observed_p99'], 6, '.3g')}")
        lines.append(line + "".join(f" {_cell(r.get('explore', {}).get(n), 12, '.4g')}"
                                    for n in explored))
    return "\n".join(lines)


def _cell(value: float | None, width: int, spec: str) -> str:
    return f"{'-' if value is None else format(value, spec):>{width}}"
