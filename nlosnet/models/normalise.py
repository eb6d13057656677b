"""Input normalisation for counts with a dynamic range of 1e6 (photon budgets 1e2 .. 1e8)."""

from __future__ import annotations

import torch


def _item_mean(t: torch.Tensor, eps: float) -> torch.Tensor:
    """``(B, ...) -> (B, 1, ...)``: each item's mean, at least ``eps``."""
    return t.mean(tuple(range(1, t.ndim)), keepdim=True).clamp_min(eps)


def normalise_counts(tau: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """``log1p(tau / m)`` with ``m`` the item's mean count per bin: invariant to the photon
    budget (a global scale), compressive for the bright near returns, differentiable.

    ``tau``: ``(B, T, H, W)``, counts or expected counts (>= 0).
    """
    return torch.log1p(tau.clamp_min(0) / _item_mean(tau, eps))


def scale_counts(tau: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """``tau / m`` with ``m`` the item's mean count per bin: invariant to the photon budget and
    still linear in the transient, so a linear reconstruction (LCT) of it keeps its meaning.
    ``tau``: ``(B, T, H, W)``."""
    return tau / _item_mean(tau.clamp_min(0), eps)


def bin_mean(x: torch.Tensor, binning: int) -> torch.Tensor:
    """``(B, T, H, W) -> (B, T / binning, H, W)``: the mean of each ``binning`` bins."""
    if binning == 1:
        return x
    return bin_sum(x, binning) / binning


def bin_sum(x: torch.Tensor, binning: int) -> torch.Tensor:
    """``(B, T, H, W) -> (B, T / binning, H, W)``: the sum of each ``binning`` bins (counts
    stay counts)."""
    if binning == 1:
        return x
    t, h, w = (int(d) for d in x.shape[1:])  # Python ints: constants in an export
    return x.reshape(-1, t // binning, binning, h, w).sum(2)


def lct_inputs(tau: torch.Tensor, binning: int, eps: float = 1e-12):
    """The two inputs of an LCT model, in one pass over the full-resolution transient:
    ``normalise_counts(tau)`` ``(B, T, H, W)`` and ``bin_mean(scale_counts(tau), binning)``
    ``(B, T / binning, H, W)`` (binned before it is scaled: the same numbers, one full-size
    division fewer; the clamped counts are shared)."""
    c = tau.clamp_min(0)
    log_counts = torch.log1p(c / _item_mean(tau, eps))
    return log_counts, bin_mean(tau, binning) / _item_mean(c, eps)


def early_bins(geometry, margin: float = 0.06) -> int:
    """Bins that end before any return from the hidden volume can arrive: confocal path
    ``2 z_min``, less ``margin`` (m of path: over 3x the 1.8 cm FWHM of the default 60 ps
    timing jitter, so a blurred first return stays out of the background estimate)."""
    k = int((2 * geometry.z_min - margin - geometry.t_start) // geometry.delta_t)
    return max(0, min(k, geometry.n_bins))


def subtract_background(tau: torch.Tensor, k_bg: int, min_bins: int = 8) -> torch.Tensor:
    """Subtract each scan point's background per bin, measured as the mean of its first
    ``k_bg`` bins (those the hidden volume cannot produce, :func:`early_bins`); unchanged when
    fewer than ``min_bins`` such bins exist. Not clipped (a linear reconstruction of it stays
    unbiased; :func:`normalise_counts` clips). ``tau``: ``(B, T, H, W)``."""
    if k_bg < min_bins:
        return tau
    return tau - tau[:, :k_bg].mean(1, keepdim=True)
