"""Consistency of a reconstruction with its own measurement, for captures without ground truth.

A real capture has no ground truth, but its maps predict the measurement. The depth,
albedo and mask of a :class:`~nlosnet.result.Reconstruction` are rendered back with the
three-bounce forward model (:class:`baselines.forward.ThreeBounceOperator`, one point
scatterer per masked pixel at its depth, weighted by its albedo; ``docs/concepts.md``, "The
forward model"), blurred by the timing jitter, and compared with the measured transient over
the gated window: the normalised (Pearson) correlation of the two, over all bins and scan
points. 1 is a perfect prediction up to a gain and an offset; a blob in the wrong place
scores near 0. The fall-off follows the capture's radiometry (``'retroreflective'``:
``1 / r^2`` for a confocal scan, the forward model's ``1 / r^4`` times ``r^2``).
"""

from __future__ import annotations

import numpy as np

DEFAULT_JITTER_FWHM_M = 0.018  # 60 ps of path, the SPAD model's default (docs/concepts.md)


def _window(capture):
    """The capture as ``nlosnet reconstruct`` prepares it (:func:`nlosnet.reconstruct.
    prepare`: direct light gated, a long window binned), without its background removed."""
    from nlosnet.reconstruct import prepare

    return prepare(capture, subtract_background=False)[0]


def predicted_transient(capture, rec, *, jitter_fwhm: float | None = None) -> np.ndarray:
    """The transient ``(T, H, W)`` that ``rec``'s maps predict for ``capture``'s (gated,
    binned) window: one scatterer per masked pixel, at its depth, of its albedo."""
    import torch

    from baselines.filters import temporal_jitter
    from baselines.forward import ThreeBounceOperator
    from baselines.geometry import VoxelGrid

    cap = _window(capture)
    if cap.kind != "confocal":
        raise ValueError(f"consistency: confocal captures only, got {cap.kind}")
    scan = cap.to_scan()
    h, w = cap.grid_shape
    mask = np.asarray(rec.mask, bool)
    if mask.shape != (h, w) or not mask.any():
        return np.zeros((cap.n_bins, h, w), np.float64)
    step = cap.delta_t / 4  # depth planes a quarter bin apart
    depth = np.asarray(rec.depth, np.float64)
    k = np.round(depth[mask] / step).astype(np.int64)
    planes, inv = np.unique(k, return_inverse=True)
    z = torch.as_tensor(planes * step, dtype=torch.float64)
    g = scan.sensor_grid
    xs, ys = g[0, :, 0], g[:, 0, 1]
    rho = torch.zeros(1, len(planes), h, w, dtype=torch.float64)
    iy, ix = np.nonzero(mask)
    albedo = np.clip(np.asarray(rec.albedo, np.float64)[mask], 0.0, None)
    if cap.metadata.get("radiometry") == "retroreflective":
        albedo = albedo * depth[mask] ** 2  # 1 / r^2 where the model falls off as 1 / r^4
    rho[0, torch.as_tensor(inv), torch.as_tensor(iy), torch.as_tensor(ix)] = torch.as_tensor(
        albedo)
    op = ThreeBounceOperator(scan, VoxelGrid(xs, ys, z))
    with torch.no_grad():
        y = op.A(rho)
    fwhm = cap.metadata.get("timing_fwhm_m", DEFAULT_JITTER_FWHM_M) if jitter_fwhm is None \
        else jitter_fwhm
    if fwhm:
        y = temporal_jitter(y, cap.delta_t, float(fwhm))
    return y[0].numpy()


def consistency(capture, rec, **kwargs) -> float:
    """Normalised correlation between ``capture``'s gated window and the transient ``rec``
    predicts (:func:`predicted_transient`); 0 for an empty prediction."""
    cap = _window(capture)
    meas = np.asarray(cap.transient, np.float64).ravel()
    pred = predicted_transient(capture, rec, **kwargs).ravel()
    meas, pred = meas - meas.mean(), pred - pred.mean()
    den = float(np.linalg.norm(meas) * np.linalg.norm(pred))
    return float(meas @ pred / den) if den > 0 else 0.0
