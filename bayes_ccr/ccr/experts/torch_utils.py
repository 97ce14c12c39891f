"""Torch helpers shared by the GP and BNN experts: seeds and state arrays."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

__all__ = ["arrays_to_state_dict", "state_dict_to_arrays", "torch_seed"]


def torch_seed(random_state: int | np.random.Generator | None) -> int:
    """One integer seed for torch / pyro, drawn once from ``random_state``.

    An int gives the same seed every time; ``None`` gives fresh entropy.
    """
    return int(np.random.default_rng(random_state).integers(0, 2**62))


def state_dict_to_arrays(
    state: dict[str, torch.Tensor], prefix: str
) -> dict[str, np.ndarray]:
    """A module's state dict as float64 numpy arrays under ``prefix + name``."""
    return {
        prefix + k: v.detach().cpu().numpy().astype(np.float64, copy=True)
        for k, v in state.items()
    }


def arrays_to_state_dict(
    arrays: dict[str, np.ndarray], prefix: str
) -> dict[str, torch.Tensor]:
    """Inverse of :func:`state_dict_to_arrays` (float64 tensors)."""
    import torch

    return {
        k[len(prefix) :]: torch.as_tensor(np.array(v, dtype=np.float64))
        for k, v in arrays.items()
        if k.startswith(prefix)
    }
