"""Training data from nlosnet dataset files, with augmentation that respects the physics.

- Photon-budget resampling: the clean transient is blurred by the detector jitter, scaled to
  a budget drawn log-uniformly per sample, given a constant background and Poisson-sampled
  (the SPAD model of conventions.md).
- Flips of the wall axes: a confocal scan of a wall centred at the origin is symmetric under
  x -> -x and y -> -y; transient and ground-truth maps flip together.

All randomness comes from ``(seed, epoch, batch)``, so a resumed run draws exactly what an
uninterrupted one would.
"""

from __future__ import annotations

import math

import numpy as np
import torch


class DatasetArrays:
    """A dataset file loaded into memory: clean and noisy transients and ground truth."""

    def __init__(self, path):
        import h5py

        from nlosnet.io.nlosnet_h5 import DatasetFile

        with DatasetFile(path) as ds:
            self.geometry_capture = ds.capture(0)
            self.metadata = ds.metadata
        with h5py.File(path, "r") as h5:
            self.noisy = torch.from_numpy(h5["transient"][()].astype(np.float32))
            clean = h5["transient_clean"][()] if "transient_clean" in h5 else None
            self.clean = None if clean is None else torch.from_numpy(clean.astype(np.float32))
            self.depth = torch.from_numpy(h5["depth"][()].astype(np.float32))
            self.albedo = torch.from_numpy(h5["albedo"][()].astype(np.float32))
            self.mask = torch.from_numpy(h5["mask"][()].astype(bool))
        self.path = str(path)

    def __len__(self) -> int:
        return self.noisy.shape[0]


def _generator(*key: int) -> torch.Generator:
    seed = int(np.random.SeedSequence([int(k) for k in key]).generate_state(1)[0])
    return torch.Generator().manual_seed(seed)


def spad_resample(clean: torch.Tensor, delta_t: float, photons, background,
                  gen: torch.Generator, jitter_fwhm: float = 0.018) -> torch.Tensor:
    """Counts for a batch of clean transients ``(B, T, H, W)``; one budget per item."""
    from baselines.filters import temporal_jitter

    b, t = clean.shape[:2]
    jit = temporal_jitter(clean, delta_t, jitter_fwhm).clamp_min(0)
    lo, hi = math.log(photons[0]), math.log(photons[1])
    u = torch.rand(b, generator=gen, dtype=torch.float64)
    ph = torch.exp(lo + (hi - lo) * u).to(clean.dtype)
    bg = background[0] + (background[1] - background[0]) * torch.rand(
        b, generator=gen, dtype=torch.float64).to(clean.dtype)
    per_point = jit.flatten(2).sum(1).mean(1).clamp_min(1e-30)
    lam = jit * (ph / per_point).view(b, 1, 1, 1) + (bg * ph / t).view(b, 1, 1, 1)
    return torch.poisson(lam, generator=gen)


def batches(data: DatasetArrays, cfg: dict, epoch: int, *, train: bool, rank: int = 0,
            world: int = 1):
    """Yield ``(tau, depth, albedo, mask)`` batches for one epoch (this rank's share)."""
    n = len(data)
    bs = int(cfg["optim"]["batch_size"])
    seed = int(cfg["seed"])
    if train:
        order = np.random.default_rng([seed, epoch]).permutation(n)
    else:
        order = np.arange(n)
    n_b = math.ceil(n / bs) if not train else n // bs // world * world  # equal per rank
    dt = float(data.geometry_capture.delta_t)
    photons = cfg["data"]["photons"]
    for j in range(n_b):
        if j % world != rank:
            continue
        idx = torch.as_tensor(order[j * bs:(j + 1) * bs])
        gen = _generator(seed, epoch, j, 1 if train else 2)
        if train and photons is not None and data.clean is not None:
            tau = spad_resample(data.clean[idx], dt, photons, cfg["data"]["background"], gen)
        else:
            tau = data.noisy[idx]
        d, a, m = data.depth[idx], data.albedo[idx], data.mask[idx]
        if train and cfg["data"]["flips"]:
            fy, fx = torch.rand(2, generator=gen) < 0.5
            dims = [i for i, f in ((-2, fy), (-1, fx)) if f]
            if dims:
                tau, d, a, m = (x.flip(dims) for x in (tau, d, a, m))
        yield tau, d, a, m
