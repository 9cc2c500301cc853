"""Which torch device a run uses, and whether it computes bf16 natively."""

from __future__ import annotations


def resolve_device(name: str) -> str:
    """config.device as a torch device: auto is cuda when a GPU is visible, else cpu; cuda where
    torch has no GPU is a ConfigError that says why."""
    import torch

    from gac_dmc.config import ConfigError

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        why = ("this torch is a CPU build" if torch.version.cuda is None else
               "torch sees no CUDA GPU")
        raise ConfigError(f"config.device=cuda, but {why}; use --config.device=auto (a GPU when "
                          "one is visible) or --config.device=cpu")
    return name


def native_bf16(device: str) -> bool:
    """Whether `device` has bf16 matmuls in hardware: a CUDA GPU that torch says supports bf16
    without emulation (Ampere and later), or a CPU with AMX or AVX512-BF16 as torch detects
    them; emulated bf16 is slower than fp32."""
    import torch

    if device == "cuda":
        return (torch.cuda.is_available()
                and torch.cuda.is_bf16_supported(including_emulation=False))
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")  # torch.cpu, torch >= 2.3
    return any(getattr(torch.cpu, probe, lambda: False)() for probe in probes)


def slow_bf16_warning(bf16: bool, device: str) -> str | None:
    """What to tell a run with agent.bf16 on where `device` would emulate it, else None."""
    if not bf16 or native_bf16(device):
        return None
    return (f"agent.bf16 is on, but this {device} has no bf16 in hardware, and emulated bf16 "
            "updates run many times slower than fp32; train with --config.agent.bf16=false (a run "
            "that used bf16 also needs --allow_config_change)")
