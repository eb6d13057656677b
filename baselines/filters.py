"""Filters for back-projected volumes and transients.

- Volume filters on ``(B, Z, Y, X)``: the second derivative along depth, the 3-D Laplacian
  (Velten et al., Nature Communications 3:745, 2012) and the Laplacian of Gaussian. They
  return the *negative* Laplacian, so that surfaces come out as positive peaks, with
  replicate padding at the borders (a volume that is constant near a border has no edge
  response there); all are linear and differentiable.
- The complex Morlet wavelet in time (Liu et al., Nature 572:620, 2019), which turns a
  transient into the phasor field at one central wavelength.
- The detector's timing jitter: a Gaussian in path length (``docs/concepts.md``: 60 ps FWHM,
  1.8 cm), integrated over each bin.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

VOLUME_FILTERS = ("laplacian_z", "laplacian", "log")


def _check_volume(v: torch.Tensor) -> torch.Tensor:
    if not torch.is_tensor(v) or v.ndim != 4:
        shape = tuple(v.shape) if torch.is_tensor(v) else type(v).__name__
        raise ValueError(f"volume: expected (B, Z, Y, X), got {shape}")
    return v


def _pad_replicate(v: torch.Tensor, pad: tuple[int, ...]) -> torch.Tensor:
    return F.pad(v[:, None], pad, mode="replicate")[:, 0]


def laplacian_z(volume: torch.Tensor) -> torch.Tensor:
    """``-d^2 V / dz^2`` with the stencil ``[1, -2, 1]``: ``(B, Z, Y, X)`` -> same."""
    v = _check_volume(volume)
    p = _pad_replicate(v, (0, 0, 0, 0, 1, 1))
    return 2 * v - p[:, :-2] - p[:, 2:]


def laplacian_3d(volume: torch.Tensor) -> torch.Tensor:
    """Negative 7-point 3-D Laplacian (unit voxel spacing): ``(B, Z, Y, X)`` -> same."""
    v = _check_volume(volume)
    p = _pad_replicate(v, (1, 1, 1, 1, 1, 1))
    nb = (p[:, :-2, 1:-1, 1:-1] + p[:, 2:, 1:-1, 1:-1] + p[:, 1:-1, :-2, 1:-1]
          + p[:, 1:-1, 2:, 1:-1] + p[:, 1:-1, 1:-1, :-2] + p[:, 1:-1, 1:-1, 2:])
    return 6 * v - nb


def gaussian_blur_3d(volume: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur, ``sigma`` in voxels (kernel radius ``ceil(3 sigma)``)."""
    v = _check_volume(volume)
    if sigma <= 0:
        return v
    r = max(1, math.ceil(3 * sigma))
    x = torch.arange(-r, r + 1, dtype=v.dtype, device=v.device)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    k = k / k.sum()
    b, z, y, xx = v.shape
    out = v
    for dim in (1, 2, 3):
        moved = out.movedim(dim, -1)
        shp = moved.shape
        flat = moved.reshape(-1, 1, shp[-1])
        flat = F.conv1d(F.pad(flat, (r, r), mode="replicate"), k.view(1, 1, -1))
        out = flat.reshape(shp).movedim(-1, dim)
    return out


def laplacian_of_gaussian(volume: torch.Tensor, sigma: float = 1.0) -> torch.Tensor:
    """Negative Laplacian of the Gaussian-blurred volume (``sigma`` in voxels)."""
    return laplacian_3d(gaussian_blur_3d(volume, sigma))


def filter_volume(volume: torch.Tensor, kind: str = "laplacian", sigma: float = 1.0):
    """Apply one of :data:`VOLUME_FILTERS` to a ``(B, Z, Y, X)`` volume."""
    if kind == "laplacian_z":
        return laplacian_z(volume)
    if kind == "laplacian":
        return laplacian_3d(volume)
    if kind == "log":
        return laplacian_of_gaussian(volume, sigma)
    raise ValueError(f"filter: expected one of {VOLUME_FILTERS}, got {kind!r}")


# ---------------------------------------------------------------------------- phasor
def morlet_sigma(wavelength: float, cycles: float) -> float:
    """Standard deviation (m of path) of the Morlet envelope: ``cycles * wavelength / 6``."""
    if not (wavelength > 0 and cycles > 0):
        raise ValueError(f"wavelet: wavelength and cycles must be > 0, got {wavelength}, "
                         f"{cycles}")
    return cycles * wavelength / 6


def morlet_spectrum(freqs: torch.Tensor, wavelength: float, cycles: float) -> torch.Tensor:
    """Fourier transform of the Morlet wavelet at ``freqs`` (cycles per metre of path).

    The wavelet is ``exp(2 pi i l / wavelength) exp(-l^2 / (2 sigma^2))`` with
    ``sigma = cycles * wavelength / 6`` (``cycles`` periods within +-3 sigma), normalised to
    a unit peak in frequency: a Gaussian of standard deviation ``1 / (2 pi sigma)`` around
    ``1 / wavelength``.
    """
    sigma = morlet_sigma(wavelength, cycles)
    f0 = 1.0 / wavelength
    return torch.exp(-2 * (math.pi * sigma * (freqs - f0)) ** 2)


def morlet_band(n_fft: int, delta_t: float, wavelength: float, cycles: float,
                rel_threshold: float = 1e-3) -> torch.Tensor:
    """Indices of the ``rfft`` bins (length ``n_fft``) where the wavelet spectrum is above
    ``rel_threshold`` of its peak."""
    f = torch.fft.rfftfreq(n_fft, d=delta_t, dtype=torch.float64)
    w = morlet_spectrum(f, wavelength, cycles)
    idx = torch.nonzero(w > rel_threshold).flatten()
    if idx.numel() == 0:
        raise ValueError(f"wavelength: {wavelength:.4g} m is not resolved by bins of "
                         f"{delta_t:.4g} m (Nyquist wavelength {2 * delta_t:.4g} m)")
    return idx


def fast_len(n: int) -> int:
    """Smallest ``m >= n`` whose prime factors are 2, 3 and 5."""
    m = max(1, int(n))
    while True:
        k = m
        for p in (2, 3, 5):
            while k % p == 0:
                k //= p
        if k == 1:
            return m
        m += 1


def morlet_filter(tau: torch.Tensor, delta_t: float, wavelength: float, cycles: float = 4.0,
                  dim: int = 1) -> torch.Tensor:
    """Complex Morlet-filtered transient (the phasor field), same shape, complex dtype.

    Convolution along ``dim`` (time) through a zero-padded FFT, so there is no wrap-around
    (the wavelet's +-4 sigma on either side; the FFT's length the next of :func:`fast_len`).
    """
    n = tau.shape[dim]
    sigma = morlet_sigma(wavelength, cycles)
    n_fft = fast_len(n + 2 * math.ceil(4 * sigma / delta_t) + 1)
    spec = torch.fft.fft(tau.to(torch.promote_types(tau.dtype, torch.float32)), n=n_fft,
                         dim=dim)
    f = torch.fft.fftfreq(n_fft, d=delta_t, dtype=torch.float64, device=tau.device)
    w = morlet_spectrum(f, wavelength, cycles).to(spec.real.dtype)
    shape = [1] * tau.ndim
    shape[dim] = n_fft
    spec = spec.mul_(w.view(shape)) if not spec.requires_grad else spec * w.view(shape)
    out = torch.fft.ifft(spec, dim=dim)
    return out.narrow(dim, 0, n)


JITTER_FWHM_M = 0.018  # 60 ps FWHM of path (docs/concepts.md, SPAD measurement model)
SHIFTED_TAPS = 33  # temporal_jitter: kernels up to this many bins as shifted sums


def spad_tail(tau: torch.Tensor, delta_t: float, length: float, fraction: float,
              dim: int = 1) -> torch.Tensor:
    """The slow tail of a SPAD's timing response: a share ``fraction`` of every bin's counts
    arrives later, spread as an exponential of 1/e length ``length`` (m of path) integrated
    over the bins, from the bin itself on (causal, zero padding; counts are conserved away
    from the window's end). ``fraction = 0`` or ``length = 0`` returns the input."""
    if not (0 <= fraction <= 1) or not length >= 0:
        raise ValueError(f"tail: expected length >= 0 and 0 <= fraction <= 1, got {length}, "
                         f"{fraction}")
    if fraction == 0 or length == 0:
        return tau
    n = max(1, math.ceil(8 * length / delta_t))
    edges = torch.arange(n + 1, dtype=torch.float64) * delta_t
    k = torch.exp(-edges[:-1] / length) - torch.exp(-edges[1:] / length)
    k = (k / k.sum()).to(device=tau.device, dtype=tau.dtype)
    x = tau.movedim(dim, -1)
    shape = x.shape
    flat = F.pad(x.reshape(-1, 1, shape[-1]), (n - 1, 0))
    y = F.conv1d(flat, k.flip(0).view(1, 1, -1)).reshape(shape).movedim(-1, dim)
    return (1 - fraction) * tau + fraction * y


def retroreflective_gain(n_bins: int, delta_t: float, t_start: float = 0.0,
                         r_ref: float = 1.0, dtype=torch.float32) -> torch.Tensor:
    """``(T,)``: the factor that turns a confocal transient of diffuse surfaces into one of
    retroreflective surfaces, ``(r / r_ref)^2`` with ``r`` half the path at each bin's
    centre (``docs/concepts.md``, materials).

    A confocal bin at path ``2 r`` holds only surface points at distance ``r`` from its scan
    point: a diffuse point returns ``~ 1 / r^4`` (out and back, each spread over a
    hemisphere), a retroreflector sends its light back towards the source, ``~ 1 / r^2``
    (O'Toole, Lindell and Wetzstein, "Confocal non-line-of-sight imaging based on the
    light-cone transform", Nature 2018: the radiometric factor of the LCT is ``r^4`` or
    ``r^2``). The cosine factors are left as they are. Bins before ``r = 0`` get 0.
    """
    t = t_start + (torch.arange(int(n_bins), dtype=torch.float64) + 0.5) * delta_t
    r = (t / 2).clamp_min(0)
    return ((r / float(r_ref)) ** 2).to(dtype)


def timing_response(tau: torch.Tensor, delta_t: float, fwhm: float = JITTER_FWHM_M,
                    tail_m: float = 0.0, tail_fraction: float = 0.0,
                    dim: int = 1) -> torch.Tensor:
    """The SPAD's timing response (``docs/concepts.md``, the SPAD model): the Gaussian
    jitter (:func:`temporal_jitter`) then the slow tail (:func:`spad_tail`). With no tail it
    is :func:`temporal_jitter` exactly."""
    return spad_tail(temporal_jitter(tau, delta_t, fwhm, dim), delta_t, tail_m, tail_fraction,
                     dim)


def temporal_jitter(tau: torch.Tensor, delta_t: float, fwhm: float = JITTER_FWHM_M,
                    dim: int = 1) -> torch.Tensor:
    """Blur a transient along time ``dim`` by a Gaussian of ``fwhm`` (m of path).

    The kernel is the Gaussian integrated over each bin (so it sums to 1 and counts are
    conserved away from the window's ends); zero padding, no wrap-around. ``fwhm = 0``
    returns the input. A kernel of up to ``SHIFTED_TAPS`` bins is applied as a sum of
    shifted copies along ``dim`` (no transposed copy of the transient and no one-channel
    convolution: 2.9 against 3.9 ms for a 32 x 32 x 256 transient on one CPU thread, the
    same numbers); a longer one as a 1-D convolution.
    """
    if not fwhm >= 0:
        raise ValueError(f"fwhm: expected a length >= 0 (m), got {fwhm}")
    if fwhm == 0:
        return tau
    sigma = fwhm / (2 * math.sqrt(2 * math.log(2))) / delta_t  # in bins
    r = max(1, math.ceil(4 * sigma))
    edges = (torch.arange(-r, r + 2, dtype=torch.float64) - 0.5) / (sigma * math.sqrt(2))
    k = 0.5 * torch.diff(torch.erf(edges))
    k = (k / k.sum()).to(device=tau.device, dtype=tau.dtype)
    if k.numel() <= SHIFTED_TAPS:
        dim = dim % tau.ndim
        n = tau.shape[dim]
        xp = F.pad(tau, (0, 0) * (tau.ndim - 1 - dim) + (r, r))
        taps = k.tolist()
        y = xp.narrow(dim, 0, n) * taps[0]
        for j in range(1, len(taps)):
            y = torch.add(y, xp.narrow(dim, j, n), alpha=taps[j])
        return y
    x = tau.movedim(dim, -1)
    shape = x.shape
    y = F.conv1d(x.reshape(-1, 1, shape[-1]), k.view(1, 1, -1), padding=r)
    return y.reshape(shape).movedim(-1, dim)
