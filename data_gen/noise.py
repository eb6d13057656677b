"""The SPAD measurement model of docs/concepts.md, applied after rendering with its own seed.

``counts ~ Poisson(s * (tau (*) jitter) + b)``: ``tau`` is the clean transient, ``jitter`` a
Gaussian in path length (``jitter_fwhm``, 60 ps = 1.8 cm by default) integrated over each bin,
``s`` scales the **mean over scan points** of the expected signal count per point to the
photon budget ``photons`` (never per point: that would destroy the radiometry between
points), and ``b`` is a constant per bin: ``background * photons / T`` (ambient light, as a
fraction of the signal budget spread over the window) plus ``dark_counts``. The timing
response may have a slow tail as well (``tail_m``, ``tail_fraction``:
:func:`baselines.filters.timing_response`); by default it has none.
"""

from __future__ import annotations

import numpy as np


def draw(value, rng: np.random.Generator, log: bool = False) -> float:
    """A number, or a uniform (``log``: log-uniform) draw from ``[lo, hi]``."""
    if isinstance(value, (int, float)):
        return float(value)
    lo, hi = float(value[0]), float(value[1])
    if lo == hi:
        return lo
    if log and lo > 0:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    return float(rng.uniform(lo, hi))


def spad_counts(clean: np.ndarray, delta_t: float, *, photons: float, background: float = 0.0,
                dark_counts: float = 0.0, jitter_fwhm: float = 0.018,
                tail_m: float = 0.0, tail_fraction: float = 0.0,
                rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Photon counts of a clean transient ``(T, ...)``; returns ``(counts float32, params)``."""
    import torch

    from baselines.filters import timing_response

    if not photons > 0:
        raise ValueError(f"photons: expected > 0, got {photons}")
    if background < 0 or dark_counts < 0:
        raise ValueError("background and dark_counts must be >= 0")
    clean = np.asarray(clean, dtype=np.float64)
    t = clean.shape[0]
    jit = timing_response(torch.as_tensor(clean)[None], delta_t, jitter_fwhm, tail_m,
                          tail_fraction)[0].numpy()
    per_point = jit.reshape(t, -1).sum(0).mean()
    scale = photons / per_point if per_point > 0 else 0.0
    b = background * photons / t + dark_counts
    lam = np.clip(jit * scale, 0, None) + b
    counts = rng.poisson(lam).astype(np.float32)
    return counts, {"photons": float(photons), "background": float(background),
                    "background_per_bin": float(b), "dark_counts": float(dark_counts),
                    "jitter_fwhm": float(jitter_fwhm), "scale": float(scale),
                    **({"tail_m": float(tail_m), "tail_fraction": float(tail_fraction)}
                       if tail_fraction and tail_m else {})}


def noisy(clean: np.ndarray, delta_t: float, noise_cfg: dict, rng: np.random.Generator
          ) -> tuple[np.ndarray, dict]:
    """Draw the noise parameters of a config (ranges) and apply :func:`spad_counts`."""
    return spad_counts(clean, delta_t, photons=draw(noise_cfg["photons"], rng, log=True),
                       background=draw(noise_cfg["background"], rng),
                       dark_counts=float(noise_cfg["dark_counts"]),
                       jitter_fwhm=float(noise_cfg["jitter_fwhm"]),
                       tail_m=float(noise_cfg.get("tail_m", 0.0)),
                       tail_fraction=float(noise_cfg.get("tail_fraction", 0.0)), rng=rng)
