"""Depth, albedo and mask maps from a reconstructed volume (``docs/concepts.md``).

From ``V (B, Z, H, W)`` on depths ``z (Z,)``: ``depth = z[argmax_z |V|]`` at **every**
pixel, ``albedo = max_z |V|`` normalised to a peak of 1, and ``mask = albedo >=
mask_fraction`` (0.25 by default, the threshold the comparisons against y-tal use). The maps
of f-k are computed on its ``|phi|^2`` output as returned: its albedo is a power, so the
same fraction selects a smaller region than on an amplitude; the registry's ``map_power``
(:mod:`baselines.registry`) records which power each method's volume is.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class Maps:
    """``depth``, ``albedo`` ``(B, H, W)`` float and ``mask`` ``(B, H, W)`` bool."""

    depth: torch.Tensor
    albedo: torch.Tensor
    mask: torch.Tensor


def volume_maps(volume: torch.Tensor, z: torch.Tensor, mask_fraction: float = 0.25,
                normalise: bool = True) -> Maps:
    """Maps of a ``(B, Z, H, W)`` volume on depths ``z (Z,)``.

    Parameters
    ----------
    volume : torch.Tensor
        ``(B, Z, H, W)`` (a ``(Z, H, W)`` volume is treated as ``B = 1``).
    z : torch.Tensor
        ``(Z,)`` plane depths (m).
    mask_fraction : float
        Mask threshold as a fraction of each item's albedo peak.
    normalise : bool
        Scale each item's albedo to a peak of 1 (classical albedo is relative).
    """
    v = volume if volume.ndim == 4 else volume[None]
    if v.ndim != 4:
        raise ValueError(f"volume: expected (B, Z, H, W), got {tuple(volume.shape)}")
    z = torch.as_tensor(z, dtype=torch.float64).flatten()
    if z.numel() != v.shape[1]:
        raise ValueError(f"z: expected {v.shape[1]} depths for the volume, got {z.numel()}")
    if not 0 <= mask_fraction <= 1:
        raise ValueError(f"mask_fraction: expected a value in [0, 1], got {mask_fraction}")
    mag = v.abs()
    albedo, idx = mag.max(dim=1)
    depth = z.to(device=v.device)[idx].to(v.dtype if v.is_floating_point() else torch.float32)
    peak = albedo.flatten(1).max(1).values.clamp_min(torch.finfo(albedo.dtype).tiny)
    if normalise:
        albedo = albedo / peak[:, None, None]
        mask = albedo >= mask_fraction
    else:
        mask = albedo >= mask_fraction * peak[:, None, None]
    mask = mask & (peak[:, None, None] > torch.finfo(albedo.dtype).tiny)
    return Maps(depth, albedo, mask)
