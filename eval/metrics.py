"""Error metrics of depth, mask and albedo maps against ground truth.

Per capture, :func:`capture_metrics` returns the *ingredients* (sums over the ground-truth
mask, intersection and union counts, per-capture PSNR and SSIM) so that a set of captures is
pooled exactly by :func:`pool` whatever the order they were run in (and a resumed run pools
the same numbers as an uninterrupted one):

- depth RMSE and MAE over the pixels of the ground-truth mask, pooled over captures (so a
  capture with a large object weighs more, as in the model card's test table);
- mask IoU, pooled: ``sum |pred & gt| / sum |pred | gt|``;
- albedo: classical albedo is relative (normalised to a peak of 1), so each capture's
  predicted albedo is first scaled by the least-squares factor over the ground-truth mask;
  PSNR (``skimage.metrics.peak_signal_noise_ratio``, data range 1) over the mask pixels,
  and SSIM (``skimage.metrics.structural_similarity``, data range 1) of the albedo images
  with everything outside each map's own mask set to 0, so that a method is charged for the
  albedo it claims where there is no object. Both are averaged over captures.

An undefined number (no mask pixels, a perfect PSNR) is ``None``, never NaN or Inf.
"""

from __future__ import annotations

import math

import numpy as np

#: Keys of :func:`capture_metrics`' ingredients that :func:`pool` sums.
SUMS = ("sq_err", "abs_err", "n_mask", "inter", "union")


def _finite_or_none(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def albedo_scale(albedo: np.ndarray, gt_albedo: np.ndarray, gt_mask: np.ndarray) -> float:
    """Least-squares factor ``s`` minimising ``sum_mask (s a - g)^2`` (1 when undefined)."""
    a = albedo[gt_mask].astype(np.float64)
    g = gt_albedo[gt_mask].astype(np.float64)
    den = float((a * a).sum())
    return float((a * g).sum() / den) if den > 0 else 1.0


def capture_metrics(depth, albedo, mask, gt_depth, gt_albedo, gt_mask) -> dict:
    """Ingredients of the pooled metrics for one capture (all maps ``(H, W)``).

    Returns
    -------
    dict
        ``sq_err``, ``abs_err`` (m^2, m, summed over the ground-truth mask), ``n_mask``,
        ``inter``, ``union`` (pixel counts), ``psnr_db``, ``ssim`` (``None`` when undefined).
    """
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    depth = np.asarray(depth, np.float64)
    albedo = np.asarray(albedo, np.float64)
    mask = np.asarray(mask, bool)
    gt_m = np.asarray(gt_mask, bool)
    gt_d = np.asarray(gt_depth, np.float64)
    gt_a = np.asarray(gt_albedo, np.float64)
    if not (depth.shape == albedo.shape == mask.shape == gt_m.shape == gt_d.shape
            == gt_a.shape):
        raise ValueError(f"maps and ground truth differ in shape: {depth.shape}, "
                         f"{albedo.shape}, {mask.shape} vs {gt_m.shape}")
    e = depth[gt_m] - gt_d[gt_m]
    out = {"sq_err": float((e * e).sum()), "abs_err": float(np.abs(e).sum()),
           "n_mask": int(gt_m.sum()), "inter": int((mask & gt_m).sum()),
           "union": int((mask | gt_m).sum()), "psnr_db": None, "ssim": None}
    if gt_m.any():
        s = albedo_scale(albedo, gt_a, gt_m)
        with np.errstate(divide="ignore"):
            psnr = peak_signal_noise_ratio(np.clip(gt_a[gt_m], 0, 1),
                                           np.clip(s * albedo[gt_m], 0, 1), data_range=1.0)
        out["psnr_db"] = _finite_or_none(psnr)
        pred_img = np.where(mask, np.clip(s * albedo, 0, 1), 0.0)
        gt_img = np.where(gt_m, np.clip(gt_a, 0, 1), 0.0)
        win = min(7, *(d - (1 - d % 2) for d in gt_img.shape))  # odd, within the image
        if win >= 3:
            out["ssim"] = _finite_or_none(structural_similarity(
                gt_img, pred_img, data_range=1.0, win_size=win))
    return out


def pool(items: list[dict]) -> dict:
    """Pooled metrics of a list of :func:`capture_metrics` results.

    Returns
    -------
    dict
        ``depth_rmse_mm``, ``depth_mae_mm``, ``mask_iou``, ``albedo_psnr_db``,
        ``albedo_ssim`` (``None`` when undefined) and ``n_captures``.
    """
    tot = {k: sum(float(it[k]) for it in items) for k in SUMS}
    n = tot["n_mask"]

    def mean(key):
        vals = [it[key] for it in items if it.get(key) is not None]
        return float(np.mean(vals)) if vals else None

    return {
        "depth_rmse_mm": 1000 * math.sqrt(tot["sq_err"] / n) if n else None,
        "depth_mae_mm": 1000 * tot["abs_err"] / n if n else None,
        "mask_iou": tot["inter"] / tot["union"] if tot["union"] else None,
        "albedo_psnr_db": mean("psnr_db"),
        "albedo_ssim": mean("ssim"),
        "n_captures": len(items),
    }


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points ``(time, error)`` that no other point beats in both (lower is
    better in both; ``None`` errors are never on the front), sorted by time."""
    idx = [i for i, (t, e) in enumerate(points) if t is not None and e is not None]
    front = []
    for i in idx:
        ti, ei = points[i]
        dominated = any((points[j][0] <= ti and points[j][1] <= ei)
                        and (points[j][0] < ti or points[j][1] < ei) for j in idx if j != i)
        if not dominated:
            front.append(i)
    return sorted(front, key=lambda i: points[i][0])
