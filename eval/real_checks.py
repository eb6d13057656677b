"""Shape checks for real captures that have no ground truth (``docs/concepts.md``, real
captures): what a reconstruction of each Stanford capture must show, on its albedo image.

Every check takes an ``(H, W)`` image whose rows run along +y (up) and columns along +x
(right), as :class:`nlosnet.result.Reconstruction` maps do, and is not blind: a mirrored
or upside-down image fails it (``tests/test_real_checks.py``). The image is smoothed by a
Gaussian of one pixel per 64 points of scan, scaled from its 10th percentile (the
background) to its maximum, and thresholded at 0.4.

- :func:`exit_sign_reads` (``data_exit_sign``): "EXIT" above an arrow pointing right.
- :func:`two_letters` (``data_s_u``): S and U, two separate shapes side by side.
- :func:`is_an_s` (``data_outdoor_s``): one S.
"""

from __future__ import annotations

import numpy as np

CHECKS = {"data_exit_sign": "exit_sign_reads", "data_s_u": "two_letters",
          "data_outdoor_s": "is_an_s"}


def _smooth(img: np.ndarray) -> np.ndarray:
    """Smoothed by one pixel per 64 scan points, and scaled from its 10th percentile (0: the
    background, a floor a learned albedo may keep) to its maximum (1)."""
    from scipy import ndimage

    a = np.nan_to_num(np.asarray(img, dtype=np.float64))
    a = ndimage.gaussian_filter(a, a.shape[0] / 64)
    lo, hi = np.percentile(a, 10), a.max()
    return (a - lo) / (hi - lo) if hi > lo else np.zeros_like(a)


def _bright(img: np.ndarray, frac: float = 0.4) -> np.ndarray:
    return _smooth(img) > frac


def exit_sign_reads(img: np.ndarray) -> tuple[bool, bool]:
    """``(the arrow lies below the sign's centre, the arrow points right)``.

    The sign is the filled bright region; the arrow the largest dark region inside it.
    "Points right": its thickest part (the head) lies in its right half and its right end
    is narrower than its left (the tip against the blunt tail).
    """
    from scipy import ndimage

    a = _smooth(img) if img.shape[0] <= 32 else ndimage.gaussian_filter(
        np.nan_to_num(np.asarray(img, float)), 1.0)
    sign = ndimage.binary_fill_holes(a > 0.4 * a.max())
    inner = ndimage.binary_erosion(sign, iterations=max(1, round(6 * img.shape[0] / 64)))
    if not inner.any():
        return False, False
    dark = inner & (a < 0.7 * np.median(a[inner]))
    lab, n = ndimage.label(dark)
    if n == 0:
        return False, False
    sizes = ndimage.sum(dark, lab, range(1, n + 1))
    arrow = lab == 1 + int(np.argmax(sizes))
    ys, xs = np.nonzero(arrow)
    sy = np.nonzero(sign)[0]
    below = ys.mean() < (sy.min() + sy.max()) / 2
    th = arrow.sum(0)[xs.min():xs.max() + 1].astype(float)
    if len(th) < 4:
        return bool(below), False
    half = len(th) // 2
    head_right = th[half:].max() > th[:half].max()
    tip_right = th[-3:].mean() < th[:3].mean()
    return bool(below), bool(head_right and tip_right)


def two_letters(img: np.ndarray) -> bool:
    """Two separate bright shapes side by side, each at least a fifth of the bright area,
    farther apart across than up and down (S and U)."""
    from scipy import ndimage

    b = _bright(img)
    lab, n = ndimage.label(b)
    if n < 2:
        return False
    sizes = ndimage.sum(b, lab, range(1, n + 1))
    big = [i + 1 for i in np.argsort(sizes)[::-1][:2] if sizes[i] >= 0.2 * b.sum()]
    if len(big) != 2:
        return False
    (y0, x0), (y1, x1) = (np.argwhere(lab == i).mean(0) for i in big)
    return bool(abs(x1 - x0) > abs(y1 - y0))


def is_an_s(img: np.ndarray) -> bool:
    """One S: the largest bright shape (at least 60 % of the bright area) leaves two bays in
    its bounding box, the upper one (the largest background region above the box's centre)
    right of the centre and the lower one left of it, each by 5 % of the box's width
    and at least 4 % of its area (a mirrored S, an 8, an O, a bar or a blob fail)."""
    from scipy import ndimage

    b = _bright(img)
    lab, n = ndimage.label(b)
    if n == 0:
        return False
    sizes = ndimage.sum(b, lab, range(1, n + 1))
    k = int(np.argmax(sizes))
    if sizes[k] < 0.6 * b.sum():
        return False
    rows, cols = np.nonzero(lab == k + 1)
    box = (lab == k + 1)[rows.min():rows.max() + 1, cols.min():cols.max() + 1]
    h, w = box.shape
    if min(h, w) < 5:
        return False
    holes, m = ndimage.label(~box)
    if m == 0:
        return False
    area = ndimage.sum(~box, holes, range(1, m + 1))
    cy, cx = (np.array(c) for c in zip(*ndimage.center_of_mass(~box, holes, range(1, m + 1)),
                                        strict=True))
    mid_y, mid_x = (h - 1) / 2, (w - 1) / 2

    def bay_x(upper: bool):
        sel = (cy > mid_y) if upper else (cy < mid_y)  # rows run along +y: upper is larger
        if not sel.any():
            return None
        i = int(np.argmax(np.where(sel, area, -1)))
        return cx[i] - mid_x if area[i] >= 0.04 * h * w else None

    up, low = bay_x(True), bay_x(False)
    return up is not None and low is not None and up > 0.05 * w and low < -0.05 * w


def check(name: str, img: np.ndarray):
    """The shape check of capture ``name`` (a key of :data:`CHECKS`, e.g. the file's stem)
    on ``img``: True when it passes (the exit sign: both of its features)."""
    fn = globals()[CHECKS[name]]
    r = fn(img)
    return all(r) if isinstance(r, tuple) else r
