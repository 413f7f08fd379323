"""Arithmetic precision of the learner's update (config ``learner_precision``).

``float32`` runs every operation in float32. ``bfloat16`` runs the
hidden-to-hidden GEMMs of the update's forward passes (and so their backward) in bfloat16
under ``torch.autocast``, several times faster than float32 on CPUs with AMX
(``docs/benchmarks_critics.md``); ``auto`` (the default) picks bfloat16 on CPUs that multiply
it natively and float32 elsewhere. Learning is the same with either
(``docs/benchmarks_train.md``). Everything that decides the result's precision stays float32:

- the parameters, their gradients and Adam's moments (autocast casts a copy per forward);
- the first layer of every network (its 13-17 inputs make a GEMM with K < 32, which bfloat16
  does slower than float32) and the output layer, so Q itself is a float32 sum: rounded to
  bfloat16, Q ~ -20 would only be resolved to 1/8, far coarser than a TD error;
- the TD targets' clipping, the losses and the Polyak average;
- the N passes of eq. 11's ``E[Q] + rho * sigma`` when ``ucb_rho > 0`` (sigma, see below);
- all inference: actions, candidate scoring, uncertainty grids and ``sigma_mean``. The
  predictive spread is a small difference of large values (sigma ~ 0.03 at Q ~ -20), which
  bfloat16 activations would drown in rounding noise.

Networks run their first and last layer through :func:`full_precision`; outside an autocast
region it calls the op unchanged, so float32 training and inference never pay for it.

On a CUDA learner (config ``device``) the same rules hold with CUDA's autocast; 'auto' is
bfloat16 where the GPU supports it (``torch.cuda.is_bf16_supported``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any, Literal

import torch

Precision = Literal["float32", "bfloat16"]
_LOW = torch.bfloat16


def native_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 in hardware (AMX tiles or AVX512-BF16).

    Elsewhere torch emulates bfloat16 GEMMs through float32 conversions, slower than float32.
    """
    cpu = torch.cpu
    return bool(cpu._is_amx_tile_supported() or cpu._is_avx512_bf16_supported())


def resolve(setting: str, device: torch.device | None = None) -> Precision:
    """``cfg.learner_precision`` for a learner on ``device`` (default the CPU): 'auto' picks
    bfloat16 where that device multiplies it natively."""
    if setting == "auto":
        if device is not None and device.type == "cuda":
            return "bfloat16" if torch.cuda.is_bf16_supported() else "float32"
        return "bfloat16" if native_bfloat16() else "float32"
    if setting == "float32":
        return "float32"
    if setting == "bfloat16":
        return "bfloat16"
    raise ValueError(f"unknown learner precision {setting!r}")


def learner_autocast(
    precision: Precision, device_type: str = "cpu"
) -> contextlib.AbstractContextManager[None]:
    """The region of the update's forward passes: bfloat16 GEMMs if asked for."""
    if precision == "bfloat16":
        return torch.autocast(device_type, dtype=_LOW)
    return contextlib.nullcontext()


def compute_dtype(reference: torch.Tensor) -> torch.dtype:
    """The dtype hidden activations have here: autocast's if it is on, else ``reference``'s."""
    device_type = reference.device.type
    if torch.is_autocast_enabled(device_type):
        return torch.get_autocast_dtype(device_type)
    return reference.dtype


def full_precision(op: Callable[..., torch.Tensor], *args: Any, **kwargs: Any) -> torch.Tensor:
    """``op(*args, **kwargs)`` outside autocast: a network's first or output layer.

    Inside an autocast region, bfloat16 tensor arguments are cast up to float32 and the op
    runs in float32; outside one this is exactly ``op(*args, **kwargs)`` (float64 stays
    float64, and float32 training and inference pay nothing). The device is that of the
    first tensor argument.
    """
    device_type = next((a.device.type for a in args if isinstance(a, torch.Tensor)), "cpu")
    if not torch.is_autocast_enabled(device_type):
        return op(*args, **kwargs)
    with torch.autocast(device_type, enabled=False):
        up = [a.float() if isinstance(a, torch.Tensor) and a.dtype == _LOW else a for a in args]
        return op(*up, **kwargs)


@contextlib.contextmanager
def flush_denormals() -> Iterator[None]:
    """Flush denormal floats to zero (FTZ/DAZ) on this thread for the learner's burst.

    Adam's second moments of tiny gradients decay into the denormal range, where every
    operation takes a microcode assist (several times slower Adam steps).
    Values below 1.2e-38 carry no information for training. Only the learner's thread is
    switched, and only inside the burst, so MuJoCo and the rollouts keep IEEE semantics.
    """
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)
