"""f-k (Stolt) migration of a confocal scan (Lindell, Wetzstein, O'Toole, ACM TOG 38(4), 2019).

The confocal transient is treated as an exploding-reflector wavefield recorded on the wall;
in path units the wave speed is 1/2 (a depth ``z`` returns at path ``2 z``). Steps:

1. pre-scale the data to an amplitude, ``psi = d sqrt(tau)`` with ``d = l / 2`` (as the
   reference code does; ``amplitude='linear'`` uses ``d^2 tau``, linear in ``tau``);
2. 3-D FFT of the zero-padded ``(2T, 2H, 2W)`` volume (no wrap-around);
3. Stolt map: the spectrum at ``(kx, ky, kz)``, ``kz > 0``, is the data spectrum at
   ``f = sqrt(kx^2 + ky^2 + kz^2) / 2`` (linear interpolation along ``f``) times the Jacobian
   ``kz / sqrt(kx^2 + ky^2 + kz^2)``;
4. inverse FFT; the image is ``|phi|^2`` (so a mask threshold on it acts on the square of an
   amplitude).

Time is cropped to the volume's path window first. A crop that starts at path ``l0`` is
undone exactly in the spectrum (a phase ``exp(-2 pi i f l0)`` on the data and a depth origin
``z0 = l0 / 2`` on the output), so skipping early bins changes nothing but the FFT size.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from baselines.filters import fast_len
from baselines.geometry import Scan, plane_centres
from baselines.lct import confocal_axes, interp_matrix


def safe_sqrt(x: torch.Tensor) -> torch.Tensor:
    """``sqrt(max(x, 0))`` whose gradient is 0 (not inf) where ``x <= 0``."""
    pos = x > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, x, torch.ones_like(x))),
                       torch.zeros_like(x))


class FK(nn.Module):
    """f-k migration reconstruction (Lindell et al. 2019) of a confocal scan.

    Parameters
    ----------
    scan : Scan
        Confocal scan on a regular wall grid.
    z_range : (float, float), optional
        Depths to reconstruct (m); default :meth:`Scan.default_z_range`.
    z : torch.Tensor, optional
        ``(Z,)`` output planes; default the native planes every ``delta_t / 2`` in
        ``z_range``.
    amplitude : {'sqrt', 'linear'}
        Pre-scaling ``d sqrt(tau)`` (reference) or ``d^2 tau`` (linear in ``tau``).

    Notes
    -----
    ``forward(tau)``: ``(B, T, H, W)`` -> ``(B, Z, H, W)``, ``|phi|^2``, on the scan grid.
    """

    def __init__(self, scan: Scan, z_range=None, *, z=None, amplitude: str = "sqrt"):
        super().__init__()
        axes = confocal_axes(scan, "fk")
        if amplitude not in ("sqrt", "linear"):
            raise ValueError(f"amplitude: expected 'sqrt' or 'linear', got {amplitude!r}")
        self.scan, self.amplitude = scan, amplitude
        z_lo, z_hi = scan.default_z_range() if z_range is None else map(float, z_range)
        if not (0 < z_lo < z_hi):
            raise ValueError(f"z_range: expected 0 < zmin < zmax, got ({z_lo}, {z_hi})")
        dt = scan.delta_t
        self.k0, self.k1 = scan.bin_window((z_lo, z_hi))
        n = self.k1 - self.k0
        h, w = scan.grid_shape
        self.n, self.hw = n, (h, w)
        self.pad = (fast_len(2 * h), fast_len(2 * w), fast_len(2 * n))
        ly, lx, lt = self.pad
        l_c = scan.t_start + (self.k0 + 0.5 + torch.arange(n, dtype=torch.float64)) * dt
        self.register_buffer("d", (l_c / 2).clamp_min(0), persistent=False)
        l0 = float(l_c[0])
        dz = dt / 2
        z0 = l0 / 2
        self._geom = dict(dy=axes.dy, dx=axes.dx, dz=dz, dt=dt, l0=l0, z0=z0)
        kz_all = torch.fft.fftfreq(lt, d=dz, dtype=torch.float64)
        self.n_kz = int((kz_all > 0).sum())
        self._tables: dict = {}  # (dtype, device) -> (q0, c0, c1), built on first use
        z_nat = z0 + torch.arange(n, dtype=torch.float64) * dz
        self.register_buffer("z_native", z_nat, persistent=False)
        if z is None:
            keep = (z_nat >= z_lo - 1e-12) & (z_nat <= z_hi + 1e-12)
            if not keep.any():
                keep = torch.ones_like(keep)
            self.register_buffer("z", z_nat[keep], persistent=False)
            self.register_buffer("keep", torch.nonzero(keep).flatten(), persistent=False)
            self.interp = None
        else:
            z = torch.as_tensor(z, dtype=torch.float64).flatten()
            self.register_buffer("z", z, persistent=False)
            self.register_buffer("interp", interp_matrix(z_nat, z), persistent=False)

    def _stolt(self, rdt: torch.dtype, device):
        """Stolt-interpolation tables in the input's precision: the lower source index
        ``q0 (ly, lx, Kz)`` and the two complex weights (Jacobian, phase, linear
        interpolation), for the positive ``kz`` only."""
        key = (rdt, str(device))
        if key not in self._tables:
            g = self._geom
            ly, lx, lt = self.pad
            ky = torch.fft.fftfreq(ly, d=g["dy"], dtype=rdt, device=device)
            kx = torch.fft.fftfreq(lx, d=g["dx"], dtype=rdt, device=device)
            kz = torch.fft.fftfreq(lt, d=g["dz"], dtype=rdt, device=device)[1:1 + self.n_kz]
            kk = torch.sqrt(ky[:, None, None] ** 2 + kx[None, :, None] ** 2
                            + kz[None, None] ** 2)
            f = kk / 2
            q = f * (lt * g["dt"])  # fractional index into rfftfreq(lt, dt)
            n_f = lt // 2 + 1
            valid = q <= n_f - 1
            q0 = torch.floor(q).clamp(max=n_f - 2)
            wq = (q - q0).clamp(0, 1)
            amp = torch.where(valid, kz[None, None] / kk, torch.zeros((), dtype=rdt,
                                                                     device=device))
            angle = (2 * math.pi) * (kz[None, None] * g["z0"] - f * g["l0"])
            ph = torch.polar(amp, angle)
            self._tables[key] = (q0.long(), ph * (1 - wq), ph * wq)
        return self._tables[key]

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        tau = self.scan.check(tau)
        rdt = torch.float64 if tau.dtype == torch.float64 else torch.float32
        cdt = torch.complex128 if rdt == torch.float64 else torch.complex64
        dev = tau.device
        win = tau[:, self.k0:self.k1].to(rdt)
        d = self.d.to(device=dev, dtype=rdt)[None, :, None, None]
        psi = d * safe_sqrt(win) if self.amplitude == "sqrt" else d ** 2 * win
        psi = psi.permute(0, 2, 3, 1)  # (B, H, W, n): time last for rfft
        spec = torch.fft.rfftn(psi, s=self.pad, dim=(1, 2, 3))  # (B, ly, lx, n_f)
        b = spec.shape[0]
        idx, c0, c1 = self._stolt(rdt, dev)
        shape = (b, *idx.shape)
        g0 = spec.gather(3, idx[None].expand(shape))
        g1 = spec.gather(3, (idx + 1)[None].expand(shape))
        mig = g0 * c0 + g1 * c1
        full = torch.zeros(b, *self.pad, dtype=cdt, device=dev)
        full[..., 1:1 + self.n_kz] = mig
        phi = torch.fft.ifftn(full, dim=(1, 2, 3))
        h, w = self.hw
        vol = phi[:, :h, :w, :self.n].abs() ** 2
        vol = vol.permute(0, 3, 1, 2).to(tau.dtype)  # (B, n, H, W)
        if self.interp is None:
            return vol.index_select(1, self.keep.to(dev))
        return torch.einsum("zn,bnhw->bzhw", self.interp.to(device=dev, dtype=vol.dtype), vol)


def fk(tau: torch.Tensor, scan: Scan, z_range=None, **kwargs) -> torch.Tensor:
    """Functional form of :class:`FK`: ``(B, T, H, W)`` -> ``(B, Z, H, W)``."""
    return FK(scan, z_range, **kwargs)(tau)


def build(scan: Scan, z_range, *, depth_planes, radiometry, xy_upsample, amplitude) -> FK:
    """The ``fk`` entry of :mod:`baselines.registry` (a confocal scan); native
    ``delta_t / 2`` planes unless ``depth_planes``."""
    z = None if depth_planes is None else plane_centres(z_range, depth_planes)
    return FK(scan, z_range, z=z, amplitude=amplitude)
