"""Phasor-field reconstructions (Liu et al., Nature 572:620, 2019; Nature Comms 11:1645, 2020).

The phasor field is the transient filtered in time with a complex Morlet wavelet of central
wavelength ``lambda`` (default: twice the scan spacing). Two ways to image it:

- :func:`phasor_backprojection` (``pf``): back-project the complex filtered transient
  (:mod:`baselines.backprojection`) and take the magnitude.
- :func:`rsd` (fast Rayleigh-Sommerfeld diffraction): Fourier-transform the transient in
  time, keep the wavelet's band, and propagate each frequency ``f`` from the wall to every
  depth plane as a 2-D convolution with the RSD kernel ``exp(2 pi i f' r) / r``, evaluated
  in the 2-D Fourier domain by its angular spectrum
  ``exp(2 pi i z sqrt(f'^2 - kx^2 - ky^2))`` on a zero-padded grid. In path units a confocal
  scan travels the hidden leg twice, so ``f' = 2 f``; a single-laser scan propagates from the
  sensor grid with ``f' = f`` and adds the laser leg's phase ``exp(2 pi i f |x - l|)`` per
  voxel. An exhaustive capture is a virtual illumination over the laser grid: each laser's
  sensor image is propagated as a single laser's, its leg's phase added, and the lasers'
  fields summed coherently per frequency (the phasor field's virtual point sources, Liu et
  al. 2020). The magnitude of the sum over frequencies is the image.

The time window is cropped to the paths the volume can produce before any FFT; the crop's
offset enters the phases exactly.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from baselines.backprojection import (
    BackProjection,
    fold_reciprocal,
    live_traces,
    reciprocal_grid,
)
from baselines.filters import morlet_band, morlet_filter, morlet_sigma, morlet_spectrum
from baselines.geometry import (
    Scan,
    VoxelGrid,
    default_depth_planes,
    plane_centres,
    voxels_for,
)
from baselines.progress import report


def default_wavelength(scan: Scan) -> float:
    """Twice the scan spacing (the larger of the two axes; mean spacing if irregular)."""
    axes = scan.axes
    if axes is not None:
        h, w = axes.shape
        sp = [s for s, n in ((axes.dx, w), (axes.dy, h)) if n > 1]
        return 2 * max(sp) if sp else 2 * axes.dx
    g = scan.sensor_grid.reshape(-1, 3)
    d = torch.cdist(g, g)
    d.fill_diagonal_(float("inf"))
    return 2 * float(d.min(1).values.mean())


def phasor_backprojection(tau: torch.Tensor, scan: Scan, voxels: VoxelGrid, *,
                          wavelength: float | None = None, cycles: float = 4.0,
                          **bp_kwargs) -> torch.Tensor:
    """Morlet-filtered back-projection: ``|BP(tau * morlet)|``, ``(B, Z, Y, X)`` real.

    Parameters
    ----------
    tau : torch.Tensor
        ``(B, *scan.transient_shape)`` transient.
    scan, voxels
        Geometry (:class:`~baselines.geometry.Scan`, :class:`~baselines.geometry.VoxelGrid`).
    wavelength : float, optional
        Central wavelength (m of path); default :func:`default_wavelength`.
    cycles : float
        Periods of the wavelet within +-3 sigma of its envelope.
    **bp_kwargs
        Passed to :class:`~baselines.backprojection.BackProjection` (``weighting`` ...).
    """
    return PhasorBackProjection(scan, voxels, wavelength=wavelength, cycles=cycles,
                                **bp_kwargs)(tau)


class PhasorBackProjection(nn.Module):
    """:func:`phasor_backprojection` as a module (geometry tables computed once)."""

    def __init__(self, scan: Scan, voxels: VoxelGrid, *, wavelength: float | None = None,
                 cycles: float = 4.0, **bp_kwargs):
        super().__init__()
        self.scan, self.voxels = scan, voxels
        self.wavelength = default_wavelength(scan) if wavelength is None else float(wavelength)
        self.cycles = float(cycles)
        # crop time before the wavelet's FFT: the voxels' path window plus the wavelet's
        # +-3 sigma support on either side
        v = voxels.to(dtype=torch.float64)
        k0, k1 = scan.bin_window((float(v.z.min()), float(v.z.max())),
                                 (float(v.x.min()), float(v.x.max()), float(v.y.min()),
                                  float(v.y.max())))
        margin = math.ceil(3 * morlet_sigma(self.wavelength, self.cycles) / scan.delta_t)
        self.k0, self.k1 = max(0, k0 - margin), min(scan.n_bins, k1 + margin)
        self.bp = BackProjection(scan.crop(self.k0, self.k1), voxels, **bp_kwargs)

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        tau = self.scan.check(tau)
        tau = tau[:, self.k0:self.k1]
        # on a reciprocal grid the pairs are folded before the filter (both are linear, the
        # filter acts on each trace): half the traces to filter, the real ones to fold
        folded = reciprocal_grid(self.scan)
        if folded:
            tau = fold_reciprocal(tau)
        cdt = torch.complex128 if tau.dtype == torch.float64 else torch.complex64

        def wavelet(rows: torch.Tensor) -> torch.Tensor:  # (n, T) -> (n, T) complex
            return morlet_filter(rows, self.scan.delta_t, self.wavelength, self.cycles,
                                 dim=-1).to(cdt)

        # the wavelet applied where BP lays the traces out time-last (one complex gather per
        # term instead of two real ones; traces without counts are left out of the filter)
        v = self.bp(tau, folded=folded, trace_filter=wavelet)
        # tiny floor: the magnitude's gradient is 0, not NaN, where a voxel gets no signal;
        # subtracting its root keeps a voxel without signal at exactly 0 (a zero capture
        # gives a zero volume, not a uniform 1e-19 that normalises to a full mask)
        mag2 = v.real ** 2 + v.imag ** 2
        tiny = torch.finfo(mag2.dtype).tiny
        return (torch.sqrt(mag2 + tiny) - tiny ** 0.5).to(tau.dtype)


# ---------------------------------------------------------------------------- RSD
def _check_rsd_scan(scan: Scan):
    axes = scan.axes
    if axes is None:
        raise ValueError("sensor_grid: rsd needs a regular planar scan grid on z = 0")
    return axes


class RSD(nn.Module):
    """Fast phasor-field RSD reconstruction (Liu et al. 2020) onto the scan grid.

    Parameters
    ----------
    scan : Scan
        A scan whose sensors lie on a regular wall grid (any kind; an exhaustive capture's
        lasers may lie anywhere on the wall).
    z : torch.Tensor
        ``(Z,)`` depth planes (m), all > 0.
    wavelength : float, optional
        Central wavelength (m of path); default twice the scan spacing.
    cycles : float
        Periods of the wavelet within +-3 sigma.
    pad : int
        Lateral zero-padding factor of the 2-D FFT grid (2 avoids wrap-around of the scan).
    z_chunk : int
        Depth planes propagated at once (bounds memory).

    Notes
    -----
    ``forward(tau)`` maps ``(B, *scan.transient_shape)`` to a real ``(B, Z, H, W)``
    magnitude volume on the sensors' own lateral grid. Differentiable; complex arithmetic
    runs in complex64 for float32 input and complex128 for float64. Non-confocal captures
    cost one inverse 2-D FFT per (laser, frequency, plane); lasers without counts are
    skipped (exact).
    """

    def __init__(self, scan: Scan, z, *, wavelength: float | None = None, cycles: float = 4.0,
                 pad: int = 2, z_chunk: int = 8):
        super().__init__()
        self.axes = _check_rsd_scan(scan)
        self.scan = scan
        z = torch.as_tensor(z, dtype=torch.float64).flatten()
        if z.numel() == 0 or not (z > 0).all():
            raise ValueError("z: expected a non-empty set of depths > 0")
        self.register_buffer("z", z, persistent=False)
        self.wavelength = default_wavelength(scan) if wavelength is None else float(wavelength)
        self.cycles, self.pad, self.z_chunk = float(cycles), int(pad), int(z_chunk)
        h, w = scan.grid_shape
        xy_box = (self.axes.x0, self.axes.x0 + (w - 1) * self.axes.dx,
                  self.axes.y0, self.axes.y0 + (h - 1) * self.axes.dy)
        self.k0, self.k1 = scan.bin_window((float(z.min()), float(z.max())), xy_box)
        n_win = self.k1 - self.k0
        self.band = morlet_band(n_win, scan.delta_t, self.wavelength, self.cycles)
        f = torch.fft.rfftfreq(n_win, d=scan.delta_t, dtype=torch.float64)[self.band]
        self.register_buffer("f", f, persistent=False)
        # phase of the crop's first bin centre, and the wavelet's weights
        l0 = scan.t_start + (self.k0 + 0.5) * scan.delta_t
        shift = torch.exp(-2j * math.pi * f * l0) * morlet_spectrum(f, self.wavelength,
                                                                    self.cycles)
        self.register_buffer("weights", shift, persistent=False)
        ny, nx = self.pad * h, self.pad * w
        ky = torch.fft.fftfreq(ny, d=self.axes.dy, dtype=torch.float64)
        kx = torch.fft.fftfreq(nx, d=self.axes.dx, dtype=torch.float64)
        self.register_buffer("k2", ky[:, None] ** 2 + kx[None, :] ** 2, persistent=False)
        # the voxels' lateral positions: the sensor lattice
        self.register_buffer("ys", self.axes.y0 + torch.arange(h, dtype=torch.float64)
                             * self.axes.dy, persistent=False)
        self.register_buffer("xs", self.axes.x0 + torch.arange(w, dtype=torch.float64)
                             * self.axes.dx, persistent=False)
        self.register_buffer("lasers", scan.lasers(), persistent=False)  # (L, 3); (0, 3)

    def _transfer(self, z: torch.Tensor, cdt) -> torch.Tensor:
        """``(Zc,) -> (Zc, F, ny, nx)`` angular-spectrum propagators (evanescent
        components dropped)."""
        dev = z.device
        fprop = (2 * self.f if self.scan.kind == "confocal" else self.f).to(dev)
        kz2 = fprop[:, None, None] ** 2 - self.k2.to(dev)[None]
        kz = torch.sqrt(kz2.clamp_min(0))  # (F, ny, nx), float64
        ph = 2 * math.pi * z[:, None, None, None] * kz[None]
        t = torch.polar(torch.ones_like(ph), ph)
        return torch.where((kz2 > 0)[None], t, torch.zeros((), dtype=t.dtype,
                                                           device=dev)).to(cdt)

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        tau = self.scan.check(tau)
        cdt = torch.complex128 if tau.dtype == torch.float64 else torch.complex64
        rdt = torch.float64 if tau.dtype == torch.float64 else torch.float32
        win = tau[:, self.k0:self.k1].to(rdt)
        if self.scan.kind == "confocal":
            out = self._confocal(win, cdt)
        else:
            out = self._lasers(win, cdt)
        return out.to(tau.dtype)

    def _spectrum(self, win: torch.Tensor, cdt) -> torch.Tensor:
        """``(B, T', ..., H, W)`` window -> ``(B, F, ..., ny, nx)`` weighted spectrum, laterally
        Fourier-transformed on the padded grid."""
        h, w = self.scan.grid_shape
        dev = win.device
        spec = torch.fft.rfft(win, dim=1)[:, self.band.to(dev)]
        wts = self.weights.to(device=dev, dtype=cdt)
        spec = spec * wts.reshape(-1, *([1] * (spec.ndim - 2)))
        return torch.fft.fft2(spec, s=(self.pad * h, self.pad * w))

    def _confocal(self, win: torch.Tensor, cdt) -> torch.Tensor:
        """Confocal captures: both legs at once, ``f' = 2 f``."""
        h, w = self.scan.grid_shape
        pspec = self._spectrum(win, cdt)  # (B, F, ny, nx)
        z = self.z.to(win.device)
        outs = []
        # sum over frequencies in the Fourier domain, one inverse FFT per plane; on evenly
        # spaced planes the propagator advances by one complex product per plane
        dz = z[1:] - z[:-1] if z.numel() > 1 else z[:0]
        even = dz.numel() == 0 or bool((dz - dz[0]).abs().max() <= 1e-9 * z.abs().max())
        if even and z.numel() > 1:
            cur = pspec * self._transfer(z[:1], cdt)  # (B, F, ny, nx)
            step = self._transfer(dz[:1], cdt)[0]
            acc = []
            for j in range(z.numel()):
                acc.append(cur.sum(1))
                if j + 1 < z.numel():
                    # in place: a fresh (B, F, ny, nx) buffer per plane costs more in page
                    # faults than the product itself
                    cur = cur.mul_(step) if not cur.requires_grad else cur * step
            field = torch.fft.ifft2(torch.stack(acc, 1))[..., :h, :w]
            outs.append(field.abs())
        else:
            for i in range(0, z.numel(), self.z_chunk):
                tr = self._transfer(z[i:i + self.z_chunk], cdt)
                acc = (pspec[:, None] * tr[None]).sum(2)
                outs.append(torch.fft.ifft2(acc)[..., :h, :w].abs())
        return torch.cat(outs, 1)

    def _lasers(self, win: torch.Tensor, cdt) -> torch.Tensor:
        """Single-laser and exhaustive captures: each laser's sensor image propagated with
        ``f' = f``, its leg's phase ``exp(2 pi i f |x - l|)`` added per voxel, the lasers
        summed coherently, then the frequencies."""
        b = win.shape[0]
        h, w = self.scan.grid_shape
        dev = win.device
        rdt = win.dtype
        lasers = self.lasers.to(dev)
        n_l = lasers.shape[0]
        win = win.reshape(b, win.shape[1], n_l, h, w)
        # lasers with counts (every laser under autograd: its gradient is not zero there);
        # the traces' own test, a laser live when any of its traces is
        skip = not (torch.is_grad_enabled() and win.requires_grad)
        live = torch.nonzero(live_traces(win, skip).reshape(n_l, -1).any(1)).flatten()
        z = self.z.to(dev)
        f0 = float(self.f[0])
        # the band is contiguous (a Gaussian's): f = f0 + k df
        df = 1.0 / ((self.k1 - self.k0) * self.scan.delta_t)
        n_f, ny, nx = self.f.numel(), self.pad * h, self.pad * w
        zc = max(1, min(z.numel(), self.z_chunk))
        lc = max(1, _STEP_ELEMENTS // (b * zc * n_f * ny * nx))
        starts = range(0, z.numel(), zc)

        def transfer(j0):  # (F, 1, Zc, ny, nx) propagators of a chunk of planes
            return self._transfer(z[j0:j0 + zc], cdt).transpose(0, 1)[:, None]

        # kept for every block of lasers after the first; one block makes them as it goes
        kept = [transfer(j0) for j0 in starts] if live.numel() > lc else None
        xs, ys = self.xs.to(dev), self.ys.to(dev)
        planes = [None] * len(starts)
        for i0 in range(0, live.numel(), lc):
            ids = live[i0:i0 + lc]
            pspec = self._spectrum(win[:, :, ids], cdt)[:, :, :, None]  # (B, F, Lc, 1, ny, nx)
            lz = lasers[ids][:, :, None, None, None]  # (Lc, 3, 1, 1, 1)
            for c, j0 in enumerate(starts):
                zz = z[j0:j0 + zc]
                tr = kept[c] if kept is not None else transfer(j0)
                prod = pspec * tr  # (B, F, Lc, Zc, ny, nx)
                # the inverse FFT one axis at a time, each cropped to the scan before the next
                field = torch.fft.ifft(prod, dim=-1)[..., :w]
                field = torch.fft.ifft(field, dim=-2)[..., :h, :]  # (B, F, Lc, Zc, H, W)
                r_l = torch.sqrt((xs[None, None, None, :] - lz[:, 0]) ** 2
                                 + (ys[None, None, :, None] - lz[:, 1]) ** 2
                                 + (zz[None, :, None, None] - lz[:, 2]) ** 2)  # (Lc, Zc, H, W)
                # sum over f of field_f exp(2 pi i f r) by Horner's scheme in exp(2 pi i df r):
                # two phases per voxel instead of one per frequency
                step = _unit(2 * math.pi * df * r_l, rdt)
                acc = field[:, -1]
                for k in range(n_f - 2, -1, -1):
                    acc = acc * step + field[:, k]
                part = (acc * _unit(2 * math.pi * f0 * r_l, rdt)).sum(1)  # (B, Zc, H, W)
                planes[c] = part if planes[c] is None else planes[c] + part
            if n_l > 1:
                report(i0 + ids.numel(), live.numel(), "lasers propagated")
        if planes[0] is None:  # no laser with counts
            return torch.zeros(b, z.numel(), h, w, dtype=rdt, device=dev)
        return torch.cat(planes, 1).abs()


#: elements of one step's (B, F, lasers, planes, ny, nx) product in :meth:`RSD._lasers`
_STEP_ELEMENTS = 1 << 20


def _unit(phase: torch.Tensor, rdt) -> torch.Tensor:
    """``exp(i phase)``, the phase reduced modulo 2 pi in float64 before its cosine and sine
    run in ``rdt``."""
    return torch.polar(torch.ones((), dtype=rdt, device=phase.device).expand(phase.shape),
                       torch.remainder(phase, 2 * math.pi).to(rdt))


def rsd(tau: torch.Tensor, scan: Scan, z, **kwargs) -> torch.Tensor:
    """Functional form of :class:`RSD`: ``(B, T, H, W)`` -> ``(B, Z, H, W)``."""
    return RSD(scan, z, **kwargs)(tau)


def build_pf(scan: Scan, z_range, *, depth_planes, radiometry, xy_upsample, wavelength,
             cycles, weighting, skip_empty) -> PhasorBackProjection:
    """The ``pf`` entry of :mod:`baselines.registry`: Morlet-filtered back-projection on
    voxels under the scan."""
    return PhasorBackProjection(scan, voxels_for(scan, z_range, depth_planes, xy_upsample),
                                wavelength=wavelength, cycles=cycles, weighting=weighting,
                                skip_empty=skip_empty)


def build_rsd(scan: Scan, z_range, *, depth_planes, radiometry, xy_upsample, wavelength,
              cycles, pad) -> RSD:
    """The ``rsd`` entry of :mod:`baselines.registry`: RSD propagation to planes one bin
    width apart (or ``depth_planes``) over ``z_range``."""
    n = depth_planes or default_depth_planes(z_range, scan.delta_t)
    return RSD(scan, plane_centres(z_range, n), wavelength=wavelength, cycles=cycles, pad=pad)
