"""Converts torch modules, optimizers and generators to nested dicts of numpy arrays and back."""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import torch

from gac_dmc.adam import Adam


def module_to_numpy(module: torch.nn.Module) -> dict[str, np.ndarray]:
    """Parameters and buffers by name, as numpy copies."""
    return {name: t.detach().cpu().numpy().copy() for name, t in module.state_dict().items()}


def module_from_numpy(module: torch.nn.Module, arrays: dict[str, np.ndarray]) -> None:
    """Loads arrays saved by module_to_numpy; names and shapes must match exactly."""
    current = module.state_dict()
    if set(arrays) != set(current):
        raise ValueError(f"parameter names differ: saved {sorted(arrays)}, expected {sorted(current)}")
    for name, tensor in current.items():
        if tuple(arrays[name].shape) != tuple(tensor.shape):
            raise ValueError(f"parameter {name} has shape {arrays[name].shape}, expected "
                             f"{tuple(tensor.shape)}: the checkpoint comes from another config")
    module.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in arrays.items()})


def optimizer_to_numpy(optimizer: Adam) -> dict[str, dict[str, np.ndarray]]:
    """Per-parameter optimizer state (Adam's step and moments); hyperparameters come from config."""
    return {str(index): {k: v.detach().cpu().numpy().copy() for k, v in slots.items()}
            for index, slots in optimizer.state.items()}


def optimizer_from_numpy(optimizer: Adam, tree: dict[str, Any]) -> None:
    """Restores the per-parameter state saved by optimizer_to_numpy."""
    optimizer.load_state({int(index): {k: torch.from_numpy(np.array(v)) for k, v in slots.items()}
                          for index, slots in tree.items()})


def generator_to_numpy(generator: torch.Generator) -> np.ndarray:
    return generator.get_state().numpy().copy()


# Bytes of a generator's state by device type: CPU generators are mt19937, CUDA ones Philox.
_STATE_BYTES = {"cpu": 5056, "cuda": 16}


def generator_from_numpy(generator: torch.Generator, array: np.ndarray) -> None:
    """Restores a state saved by generator_to_numpy. One saved on the other device type, another
    algorithm, seeds this generator from its bytes instead, so a run moved between CPU and GPU
    goes on deterministically; any other state is set as it is (and refused if it does not fit)."""
    state = np.array(array, dtype=np.uint8)
    other = {"cpu": "cuda", "cuda": "cpu"}.get(generator.device.type)
    if other is not None and state.size == _STATE_BYTES[other]:
        generator.manual_seed(int.from_bytes(hashlib.sha256(state.tobytes()).digest()[:8],
                                             "little"))
    else:
        generator.set_state(torch.from_numpy(state))
