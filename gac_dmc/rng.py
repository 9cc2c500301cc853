"""Seeding and saving the process-wide RNGs (python, numpy's legacy global, torch).

torch loads only in the functions that touch its generators: environments use the numpy helpers,
and config validation loads environments, without torch."""

from __future__ import annotations

import random
from typing import Any

import numpy as np


def seed_global_rngs(seed: int) -> None:
    """Seeds every process-wide generator, for any library code that draws from them."""
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def mt19937_to_tree(state: tuple) -> dict[str, Any]:
    """numpy's RandomState.get_state() tuple as arrays and JSON values."""
    name, keys, pos, has_gauss, cached = state
    return {"name": name, "keys": np.asarray(keys, dtype=np.uint32), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached_gaussian": float(cached)}


def mt19937_from_tree(tree: dict[str, Any]) -> tuple:
    return (tree["name"], np.asarray(tree["keys"], dtype=np.uint32), int(tree["pos"]),
            int(tree["has_gauss"]), float(tree["cached_gaussian"]))


def global_rng_state() -> dict[str, Any]:
    import torch

    version, internal, gauss = random.getstate()
    state = {"python": {"version": version, "internal": np.asarray(internal, dtype=np.int64),
                        "gauss": gauss},
             "numpy": mt19937_to_tree(np.random.get_state()),
             "torch": torch.get_rng_state().numpy().copy()}
    if torch.cuda.is_available():
        state["torch_cuda"] = [s.numpy().copy() for s in torch.cuda.get_rng_state_all()]
    return state


def set_global_rng_state(state: dict[str, Any]) -> None:
    import torch

    py = state["python"]
    random.setstate((int(py["version"]), tuple(int(x) for x in py["internal"]), py["gauss"]))
    np.random.set_state(mt19937_from_tree(state["numpy"]))
    torch.set_rng_state(torch.from_numpy(np.array(state["torch"], dtype=np.uint8)))
    if "torch_cuda" in state and torch.cuda.is_available():  # the GPUs visible now, of those saved
        torch.cuda.set_rng_state_all([torch.from_numpy(np.array(s, dtype=np.uint8))
                                      for s in state["torch_cuda"][:torch.cuda.device_count()]])
