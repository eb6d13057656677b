"""An independent, plain-numpy light-cone transform (O'Toole et al., Nature 2018).

Used by the tests only, as a reference that does not share code with :mod:`baselines`
(retroreflective radiometry, area-weighted t -> v = t^2 resampling, Wiener deconvolution on a
zero-padded grid).
"""

from __future__ import annotations

import numpy as np


def resampling_matrix(m: int) -> np.ndarray:
    """``(m, m)``: v-bin ``k`` gets the fraction of t-bin ``i`` whose t^2 lies in it."""
    mtx = np.zeros((m, m))
    for k in range(m):
        lo, hi = np.sqrt(k / m), np.sqrt((k + 1) / m)
        for i in range(int(np.floor(lo * m)), min(int(np.ceil(hi * m)), m)):
            a, b = max(lo, i / m), min(hi, (i + 1) / m)
            if b > a:
                mtx[k, i] = (b - a) * m
    return mtx


def lct_numpy(data: np.ndarray, wall_half_width: float, delta_t: float, snr: float = 10.0
              ) -> np.ndarray:
    """Confocal LCT of ``data (T, N, N)`` (path starting at 0); returns ``vol (T, N, N)``."""
    m, n, _ = data.shape
    z = (np.arange(m) + 0.5) / m
    d = data * (z**2)[:, None, None]
    mtx = resampling_matrix(m)
    padded = np.zeros((2 * m, 2 * n, 2 * n))
    padded[:m, :n, :n] = (mtx @ d.reshape(m, -1)).reshape(m, n, n)
    slope = wall_half_width / (m * delta_t)
    xs = np.linspace(-1, 1, 2 * n)
    zs = np.linspace(0, 2, 2 * m)
    gx, gy, gz = np.meshgrid(xs, xs, zs, indexing="ij")
    psf = np.abs((4 * slope) ** 2 * (gx**2 + gy**2) - gz)
    psf = (psf == psf.min(axis=2, keepdims=True)).astype(float)
    psf /= psf[n, n, :].sum()
    psf /= np.linalg.norm(psf)
    psf = np.roll(np.transpose(psf, (2, 0, 1)), (n, n), axis=(1, 2))
    k = np.fft.fftn(psf)
    wiener = np.conj(k) / (np.abs(k) ** 2 + 1 / snr)
    vol = np.real(np.fft.ifftn(np.fft.fftn(padded) * wiener))[:m, :n, :n]
    return np.maximum((mtx.T @ vol.reshape(m, -1)).reshape(m, n, n), 0)
