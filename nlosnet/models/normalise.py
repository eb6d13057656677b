"""Input normalisation for counts with a dynamic range of 1e6 (photon budgets 1e2 .. 1e8)."""

from __future__ import annotations

import torch


def normalise_counts(tau: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """``log1p(tau / m)`` with ``m`` the item's mean count per bin: invariant to the photon
    budget (a global scale), compressive for the bright near returns, differentiable.

    ``tau``: ``(B, T, H, W)``, counts or expected counts (>= 0).
    """
    m = tau.flatten(1).mean(1).clamp_min(eps).view(-1, *([1] * (tau.ndim - 1)))
    return torch.log1p(tau.clamp_min(0) / m)
