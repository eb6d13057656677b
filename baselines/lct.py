"""The confocal light-cone transform (O'Toole, Lindell, Wetzstein, Nature 555:338, 2018).

With ``d = l / 2`` the one-way distance of path ``l``, ``v = d^2`` and ``u = z^2``, the
confocal transient of an albedo volume with fall-off ``1 / r^(2p)`` (``p = 2`` *diffuse*,
``p = 1`` *retroreflective*) satisfies::

    v^((2p - 1) / 2) tau(2 sqrt(v)) = int (1 / (2 sqrt(u))) rho(x, y, sqrt(u))
                                          delta((x' - x)^2 + (y' - y)^2 + u - v) dx dy du

a 3-D convolution in ``(v, y, x)``. :class:`LCT` resamples the time window onto a uniform
``v`` grid (area-weighted: each bin's counts are spread over the ``v`` cells its path
interval covers, so early bins do not alias), applies the power of ``v``, deconvolves with a
Wiener filter ``conj(K) / (|K|^2 + 1 / snr)`` on a zero-padded grid (``method='wiener'``) or
correlates with ``K`` (``method='bp'``, the back-projection variant: the exact adjoint of the
light-cone forward model), interpolates ``u`` back to the depth planes and undoes
``1 / (2 sqrt(u))``.

The kernel ``K`` is the discretised light cone ``delta(r^2 + u - v)`` on the scan lattice,
normalised to unit L2 norm (so ``snr`` is relative to a unit mean spectral power). Any ``T``
works; FFT lengths are rounded up to sizes with small prime factors.

Two implementations of the same operator (:meth:`LCT.set_impl`): ``'fft'`` (``torch.fft``
and sparse resampling matrices, the default) and ``'matmul'`` (dense resampling and real DFT
matrices on the padded grid, exact to rounding): only matrix products, so the layer exports
to ONNX as ``MatMul`` nodes, which ONNX Runtime runs far faster on a CPU than its ``DFT``.
Across the wall the kernel is even (the cone depends on ``r^2``), so its spectrum is even in
both wall frequencies and each wall axis needs only a real transform of cosines and sines
(:func:`even_matrices`) where a DFT of complex data would take twice the products.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from baselines.filters import fast_len
from baselines.geometry import Scan, plane_centres
from baselines.linear import LinearOperator

RADIOMETRY = ("diffuse", "retroreflective")
IMPLS = ("fft", "matmul")


def confocal_axes(scan: Scan, method: str):
    """The scan's regular axes, or a clear error when the method cannot use the scan."""
    if scan.kind != "confocal":
        raise ValueError(f"{method}: needs a confocal scan, got {scan.kind!r}; convert with "
                         f"baselines.nmo.to_confocal first")
    axes = scan.axes
    if axes is None:
        raise ValueError(f"sensor_grid: {method} needs a regular planar scan grid on z = 0")
    return axes


def overlap_matrix(src_edges: torch.Tensor, dst_edges: torch.Tensor) -> torch.Tensor:
    """``(n_dst, n_src)`` fraction of each source interval that lies in each target cell."""
    a0, a1 = src_edges[:-1], src_edges[1:]
    b0, b1 = dst_edges[:-1], dst_edges[1:]
    lo = torch.maximum(a0[None, :], b0[:, None])
    hi = torch.minimum(a1[None, :], b1[:, None])
    return (hi - lo).clamp_min(0) / (a1 - a0).clamp_min(1e-300)[None, :]


def interp_matrix(x_src: torch.Tensor, x_dst: torch.Tensor) -> torch.Tensor:
    """``(n_dst, n_src)`` linear interpolation from sorted samples (zero outside)."""
    n = x_src.numel()
    m = torch.zeros(x_dst.numel(), n, dtype=torch.float64)
    if n == 1:
        m[:, 0] = 1.0
        return m
    j = torch.searchsorted(x_src, x_dst).clamp(1, n - 1)
    x0, x1 = x_src[j - 1], x_src[j]
    w = ((x_dst - x0) / (x1 - x0)).clamp(0, 1)
    inside = (x_dst >= x_src[0] - 1e-12) & (x_dst <= x_src[-1] + 1e-12)
    rows = torch.arange(x_dst.numel())
    m[rows, j - 1] = torch.where(inside, 1 - w, torch.zeros_like(w))
    m[rows, j] += torch.where(inside, w, torch.zeros_like(w))
    return m


def apply_along_time(mat: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``(B, n, H, W)`` -> ``(B, m, H, W)`` by a (sparse) ``(m, n)`` matrix along dim 1.

    The resampling matrices are banded, so a sparse product costs ``O(nnz H W)`` instead of
    ``O(m n H W)``; differentiable in ``x``.
    """
    b, n, h, w = x.shape
    m = mat.to(device=x.device, dtype=x.dtype)
    if not m.is_sparse:  # a batched product; reshapes free of the batch size (ONNX export)
        return (m @ x.reshape(-1, n, h * w)).reshape(-1, m.shape[0], h, w)
    flat = x.permute(1, 0, 2, 3).reshape(n, b * h * w)
    return torch.sparse.mm(m, flat).reshape(-1, b, h, w).permute(1, 0, 2, 3)


def _sparse(mat: torch.Tensor) -> torch.Tensor:
    return mat.to_sparse_coo().coalesce()


def dft_matrices(n: int, length: int, *, real: bool = False) -> dict[str, torch.Tensor]:
    """Real matrices of a length-``length`` DFT of ``n`` leading samples (zero-padded) and of
    its inverse cropped to the first ``n`` outputs (float64).

    Forward ``X = F x``: ``"c" (L, n) = cos(2 pi k j / L)``, ``"s" = -sin(...)`` (so ``Re X =
    c x``, ``Im X = s x`` for real ``x``). Inverse ``x = G X``: ``"gc" (n, L) = cos / L``,
    ``"gs" = sin / L`` (``Re x = gc Re X - gs Im X``). ``real=True``: the half spectrum of a
    real signal (``L // 2 + 1`` rows, as ``torch.fft.rfft``); the inverse then weights each
    frequency by its multiplicity and drops imaginary parts as ``torch.fft.irfft`` does
    (``Re x = gc Re X + gs Im X`` with ``gs`` the negated weighted sine).
    """
    k = torch.arange(length // 2 + 1 if real else length, dtype=torch.float64)
    j = torch.arange(n, dtype=torch.float64)
    ang = 2 * math.pi * torch.outer(k, j).remainder(length) / length  # (K, n)
    out = {"c": torch.cos(ang), "s": -torch.sin(ang)}
    if not real:
        out["gc"], out["gs"] = torch.cos(ang).T / length, torch.sin(ang).T / length
        return out
    wk = torch.full((k.numel(),), 2.0, dtype=torch.float64)
    wk[0] = 1.0
    if length % 2 == 0:
        wk[-1] = 1.0
    out["gc"] = (torch.cos(ang) * wk[:, None]).T / length  # (n, K)
    out["gs"] = (-torch.sin(ang) * wk[:, None]).T / length
    return out


def even_matrices(n: int, length: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The real transform that stands for a length-``length`` DFT of ``n`` leading samples
    (zero-padded) where the spectrum it is multiplied by is even (``K[k] = K[length - k]``),
    and each row's frequency (float64, int64).

    Returns ``T (length, n)`` and ``k (length,)``: rows ``cos(2 pi k j / length)`` for ``k = 0
    .. length // 2``, then ``sin(2 pi k j / length)`` for ``k = 1 .. (length - 1) // 2``. With
    ``K`` even, the cropped circular convolution ``crop(ifft(K fft(pad(x))))`` is ``T^T
    diag(K[k] w / length) T x``, ``w`` 1 on the rows of ``k = 0`` and ``k = length / 2`` and 2
    on the others: the sine parts of ``k`` and ``length - k`` cancel and their cosine parts
    add. Real matrices on a real signal, where the DFT gives complex values: along two wall
    axes of complex data (after a DFT along another axis) half the products of complex DFTs.
    """
    kc = torch.arange(length // 2 + 1, dtype=torch.float64)
    ks = torch.arange(1, (length - 1) // 2 + 1, dtype=torch.float64)
    j = torch.arange(n, dtype=torch.float64)
    ang = lambda k: 2 * math.pi * torch.outer(k, j).remainder(length) / length  # noqa: E731
    t = torch.cat([torch.cos(ang(kc)), torch.sin(ang(ks))])
    return t, torch.cat([kc, ks]).long()


def even_weights(length: int, k: torch.Tensor) -> torch.Tensor:
    """The weight ``w / length`` of each row of :func:`even_matrices` of frequency ``k``."""
    w = torch.full((k.numel(),), 2.0, dtype=torch.float64, device=k.device)
    w[k == 0] = 1.0
    if length % 2 == 0:
        w[(k == length // 2)] = 1.0
    return w / length


class LCT(LinearOperator, nn.Module):
    """Light-cone transform reconstruction of a confocal scan (O'Toole et al. 2018).

    Parameters
    ----------
    scan : Scan
        Confocal scan on a regular wall grid.
    z_range : (float, float), optional
        Depths to reconstruct (m); default :meth:`Scan.default_z_range`. Time is cropped to
        the paths this range can produce before any FFT.
    z : torch.Tensor, optional
        ``(Z,)`` output depth planes; default planes every ``delta_t / 2`` over ``z_range``.
    snr : float
        Wiener signal-to-noise ratio (ignored by ``method='bp'``).
    radiometry : {'diffuse', 'retroreflective'}
        Fall-off ``1/r^4`` or ``1/r^2``.
    method : {'wiener', 'bp'}
        Deconvolution, or the back-projection variant (correlation with the kernel).
    oversample : float, optional
        ``v`` cells per time bin of the window. Default: enough cells that at the middle
        of ``z_range`` a ``v`` cell spans at most the native depth step ``delta_t / 2``
        (``v = d^2`` is uniform, so a fixed count resolves near depths more coarsely), and
        never fewer than the window's bins.
    band : float
        In ``(0, 1]``: the share of the ``v`` axis' frequencies kept, up to its Nyquist
        frequency (1: all, the exact transform). Below 1, every spectrum (kernel, adjoint,
        filter) is zero above ``band`` times the Nyquist frequency along ``v``: the
        operator is the LCT followed by an ideal low-pass along ``v`` (still linear, with
        :meth:`A_adjoint` the exact adjoint of :meth:`A`), and impl ``'matmul'`` computes
        only the frequencies kept (about ``band`` times the products). Where the ``v`` grid
        oversamples the bins (``oversample`` above 1), the upper part of the band carries
        little of the signal (docs/concepts.md, "Depth refined at the LCT's peak").
    impl : {'fft', 'matmul'}
        ``torch.fft`` with sparse resampling (default), or dense matrix products only (real
        DFT matrices on the padded grid; the same operator to rounding, exportable to ONNX);
        switch later with :meth:`set_impl`.

    Notes
    -----
    ``forward(tau)``: ``(B, T, H, W)`` -> ``(B, Z, H, W)`` on the scan grid. Linear in
    ``tau``, differentiable; float64 stays float64. :meth:`A` and :meth:`A_adjoint` expose
    the light-cone model in the transient window (``A_adjoint`` is ``method='bp'``).
    """

    def __init__(self, scan: Scan, z_range=None, *, z=None, snr: float = 10.0,
                 radiometry: str = "diffuse", method: str = "wiener",
                 oversample: float | None = None, band: float = 1.0, impl: str = "fft"):
        super().__init__()
        axes = confocal_axes(scan, "lct")
        if radiometry not in RADIOMETRY:
            raise ValueError(f"radiometry: expected one of {RADIOMETRY}, got {radiometry!r}")
        if method not in ("wiener", "bp"):
            raise ValueError(f"method: expected 'wiener' or 'bp', got {method!r}")
        if not snr > 0:
            raise ValueError(f"snr: expected > 0, got {snr}")
        if isinstance(band, bool) or not isinstance(band, (int, float)) or not 0 < band <= 1:
            raise ValueError(f"band: expected a share of the v axis' frequencies in (0, 1], "
                             f"got {band!r}")
        self.scan, self.method, self.snr, self.radiometry = scan, method, float(snr), radiometry
        z_lo, z_hi = scan.default_z_range() if z_range is None else map(float, z_range)
        if not (0 < z_lo < z_hi):
            raise ValueError(f"z_range: expected 0 < zmin < zmax, got ({z_lo}, {z_hi})")
        dt = scan.delta_t
        self.k0, self.k1 = scan.bin_window((z_lo, z_hi))
        n = self.k1 - self.k0
        edges = scan.t_start + (self.k0 + torch.arange(n + 1, dtype=torch.float64)) * dt
        edges = edges.clamp_min(0)
        d_edges = edges / 2
        v_lo, v_hi = float(d_edges[0]) ** 2, float(d_edges[-1]) ** 2
        if oversample is None:
            z_mid = (z_lo + z_hi) / 2
            m = max(n, int(math.ceil((v_hi - v_lo) / (z_mid * dt))))
        else:
            if not oversample > 0:
                raise ValueError(f"oversample: expected > 0, got {oversample}")
            m = int(math.ceil(n * float(oversample)))
        m = max(2, m)
        dv = (v_hi - v_lo) / m
        v_edges = v_lo + torch.arange(m + 1, dtype=torch.float64) * dv
        v_c = v_lo + (torch.arange(m, dtype=torch.float64) + 0.5) * dv
        p = 2 if radiometry == "diffuse" else 1
        frac = overlap_matrix(d_edges ** 2, v_edges)  # (M, n) over v intervals
        d_c = (d_edges[:-1] + d_edges[1:]) / 2
        resample = frac * (d_c[None, :] / dv) * v_c[:, None] ** ((2 * p - 1) / 2)
        self.register_buffer("v_centres", v_c, persistent=False)  # (M,) the v (= u) grid
        self.register_buffer("resample", _sparse(resample), persistent=False)  # (M, n)
        self.register_buffer("resample_t", _sparse(resample.T), persistent=False)
        # output depth planes
        if z is None:
            nz = max(2, int(round((z_hi - z_lo) / (dt / 2))))
            z = z_lo + (torch.arange(nz, dtype=torch.float64) + 0.5) * (z_hi - z_lo) / nz
        z = torch.as_tensor(z, dtype=torch.float64).flatten()
        if not (z > 0).all():
            raise ValueError("z: depth planes must be > 0")
        self.register_buffer("z", z, persistent=False)
        unresample = interp_matrix(v_c, z ** 2) * (2 * z)[:, None]  # (Z, M)
        self.register_buffer("unresample", _sparse(unresample), persistent=False)
        self.register_buffer("unresample_t", _sparse(unresample.T), persistent=False)
        # the resamplings' shapes as Python ints, read in an export's trace without shape ops
        # on the sparse buffers (:meth:`_v_lengths`)
        self._v_shapes = {name: tuple(getattr(self, name).shape) for name in
                          ("resample", "resample_t", "unresample", "unresample_t")}
        # light-cone kernel on the padded grid
        h, w = scan.grid_shape
        self.m, self.hw = m, (h, w)
        self.pad = (fast_len(2 * m - 1), fast_len(2 * h - 1), fast_len(2 * w - 1))
        lv, ly, lx = self.pad
        # v frequencies 0 .. kv_keep - 1 kept (of lv // 2 + 1 in a real half spectrum)
        self.band = float(band)
        self.kv_keep = min(lv // 2, int(math.floor(self.band * (lv // 2) + 1e-9))) + 1
        oy = torch.arange(-(h - 1), h, dtype=torch.float64)
        ox = torch.arange(-(w - 1), w, dtype=torch.float64)
        r2 = (oy[:, None] * axes.dy) ** 2 + (ox[None, :] * axes.dx) ** 2
        mv = torch.floor(r2 / dv + 0.5).long()
        keep = mv < m
        iy = (oy.long()[:, None].expand_as(mv)) % ly
        ix = (ox.long()[None, :].expand_as(mv)) % lx
        self._cone = (mv[keep], iy[keep], ix[keep])  # kernel support on the padded grid
        self._spectra: dict = {}  # (kind, dtype, device) -> spectrum, built on first use
        self._dense: dict = {}  # (name, dtype, device) -> dense matrices of impl 'matmul'
        self.set_impl(impl)

    def set_impl(self, impl: str) -> LCT:
        """Choose ``'fft'`` (``torch.fft``, sparse resampling) or ``'matmul'`` (dense matrix
        products only: exportable to ONNX, exact to rounding); returns ``self``."""
        if impl not in IMPLS:
            raise ValueError(f"impl: expected one of {IMPLS}, got {impl!r}")
        self.impl = impl
        return self

    def _spectrum(self, kind: str, rdt: torch.dtype, device, half: int = 2) -> torch.Tensor:
        """The kernel's (``'kernel'``, ``'adjoint'``) or the filter's (``'filter'``) spectrum
        in the input's precision: complex64 for float32 input, complex128 for float64.
        ``half``: the axis of the padded grid ``(v, y, x)`` kept as a half spectrum (2, as
        ``torch.fft.rfftn``; 0 for :meth:`_matmul_apply` along v)."""
        key = (kind, rdt, str(device), half)
        if key not in self._spectra:
            mv, iy, ix = (t.to(device) for t in self._cone)
            psf = torch.zeros(self.pad, dtype=rdt, device=device)
            psf.index_put_((mv, iy, ix), torch.ones(mv.numel(), dtype=rdt, device=device),
                           accumulate=True)
            psf = psf / psf.norm()
            kf = torch.fft.rfftn(psf, dim=(1, 2, 0) if half == 0 else (0, 1, 2))
            del psf
            if kind == "kernel":
                spec = kf
            elif kind == "adjoint" or self.method == "bp":
                spec = kf.conj()
            else:  # Wiener: conj(K) / (|K|^2 + 1 / snr)
                spec = kf.conj() / (kf.real ** 2 + kf.imag ** 2 + 1.0 / self.snr)
            lv = self.pad[0]
            if self.kv_keep < lv // 2 + 1:  # the v frequencies above the band: zero
                k = torch.arange(spec.shape[0], device=device)
                spec = torch.where((torch.minimum(k, lv - k) >= self.kv_keep).view(-1, 1, 1),
                                   torch.zeros((), dtype=spec.dtype, device=device), spec)
            self._spectra[key] = spec
        return self._spectra[key]

    @property
    def kernel_f(self) -> torch.Tensor:
        """Spectrum of the light-cone kernel (float64 precision, CPU)."""
        return self._spectrum("kernel", torch.float64, "cpu")

    # ------------------------------------------------------------------ helpers
    def _dense_get(self, name: str, dt: torch.dtype, device):
        """The dense constants of impl ``'matmul'`` in ``dt`` on ``device``, built on first
        use: ``spec_KIND`` the spectrum on the rows of :func:`even_matrices` (real and
        imaginary parts, ``(Kv, Ly, Lx)``, the rows' weights folded in), ``dftv`` the real
        DFT along v (:func:`dft_matrices`), ``even_y`` / ``even_x`` the wall axes'
        transforms, or a resampling matrix by its buffer's name."""
        key = (name, dt, str(device))
        if key not in self._dense:
            (lv, ly, lx), (m, (h, w)) = self.pad, (self.m, self.hw)
            if name.startswith("spec_"):
                spec = self._spectrum(name[5:], dt, device, half=0)  # (lv // 2 + 1, Ly, Lx)
                spec = spec[:self.kv_keep]  # the band's frequencies: (Kv, Ly, Lx)
                ky = even_matrices(h, ly)[1].to(device)
                kx = even_matrices(w, lx)[1].to(device)
                wts = even_weights(ly, ky)[:, None] * even_weights(lx, kx)[None, :]
                spec = spec[:, ky][:, :, kx] * wts.to(dtype=dt, device=device)
                self._dense[key] = (spec.real.contiguous(), spec.imag.contiguous())
            elif name.startswith("dftv"):  # dftv[:PRE][:POST]: resamplings fused in
                _, pre, post = (name.split(":") + ["", ""])[:3]
                mats = dft_matrices(m, lv, real=True)  # the band's frequencies only
                mats = {"c": mats["c"][:self.kv_keep], "s": mats["s"][:self.kv_keep],
                        "gc": mats["gc"][:, :self.kv_keep], "gs": mats["gs"][:, :self.kv_keep]}
                if pre:  # (Kv, M) @ (M, n): the DFT of the resampled input
                    a = getattr(self, pre).to_dense()
                    mats["c"], mats["s"] = mats["c"] @ a, mats["s"] @ a
                if post:  # (Z, M) @ (M, Kv): the inverse resampled
                    a = getattr(self, post).to_dense()
                    mats["gc"], mats["gs"] = a @ mats["gc"], a @ mats["gs"]
                self._dense[key] = {k: v.to(dtype=dt, device=device) for k, v in mats.items()}
            elif name.startswith("even_"):
                n, length = (h, ly) if name == "even_y" else (w, lx)
                t = even_matrices(n, length)[0]
                self._dense[key] = (t.to(dtype=dt, device=device),
                                    t.T.contiguous().to(dtype=dt, device=device))
            else:
                self._dense[key] = getattr(self, name).to_dense().to(dtype=dt, device=device)
        return self._dense[key]

    def _v_lengths(self, pre: str | None, post: str | None) -> tuple[int, int]:
        """The v-axis lengths in and out of :meth:`_matmul_apply` with these resamplings."""
        n_in = self.m if pre is None else self._v_shapes[pre][1]
        n_out = self.m if post is None else self._v_shapes[post][0]
        return n_in, n_out

    def v_first(self, pre: str | None = None, post: str | None = None) -> bool:
        """The order :meth:`_matmul_apply` takes by default, whichever makes fewer
        multiplications: True, the real DFT along v first and the wall's transforms on its
        complex output (a long squared-distance grid next to the wall's, as in a fine LCT);
        False, the wall's transforms first on the real input and the real DFT along v on the
        padded wall (a short grid)."""
        (_, ly, lx), (h, w) = self.pad, self.hw
        n_in, n_out = self._v_lengths(pre, post)
        kv = self.kv_keep
        wall = ly * h * w + ly * w * lx  # one real pass of both wall transforms, per slice
        v_first = 2 * kv * (n_in + n_out) * h * w + 4 * kv * wall
        wall_first = (n_in + n_out) * wall + 2 * kv * (n_in + n_out) * ly * lx
        return v_first <= wall_first

    def _matmul_apply(self, x: torch.Tensor, kind: str, v_first: bool | None = None,
                      pre: str | None = None, post: str | None = None) -> torch.Tensor:
        """:meth:`_fft_apply` as real matrix products: the real DFT along v
        (:func:`dft_matrices`), the even transforms across the wall (:func:`even_matrices`:
        the kernel is even in both wall offsets), the spectrum on their rows, and the
        inverses cropped to the unpadded grid; ``v_first`` (default :meth:`v_first`) picks
        the order. ``pre`` / ``post``: the names of resampling matrices along v applied
        before / after (:meth:`_convolve`), fused into the DFT matrices along v (a matrix
        product less for each). Batch reshapes use -1: no shape ops in an export."""
        dt, dev = x.dtype, x.device
        fv = self._dense_get(f"dftv:{pre or ''}:{post or ''}", dt, dev)
        ty, ty_t = self._dense_get("even_y", dt, dev)  # (Ly, H), (H, Ly)
        tx, tx_t = self._dense_get("even_x", dt, dev)  # (Lx, W), (W, Lx)
        sr, si = self._dense_get(f"spec_{kind}", dt, dev)  # (Kv, Ly, Lx)
        (h, w), kv = self.hw, fv["c"].shape[0]
        n_in, n_out = self._v_lengths(pre, post)
        ly, lx = ty.shape[0], tx.shape[0]
        if self.v_first(pre, post) if v_first is None else v_first:
            flat = x.reshape(-1, n_in, h * w)
            ar = (fv["c"] @ flat).reshape(-1, kv, h, w)  # (B, Kv, H, W)
            ai = (fv["s"] @ flat).reshape(-1, kv, h, w)
            br, bi = ty @ ar @ tx_t, ty @ ai @ tx_t  # (B, Kv, Ly, Lx)
            pr, pi = br * sr - bi * si, br * si + bi * sr
            qr = (ty_t @ pr @ tx).reshape(-1, kv, h * w)  # (B, Kv, H W)
            qi = (ty_t @ pi @ tx).reshape(-1, kv, h * w)
            return (fv["gc"] @ qr + fv["gs"] @ qi).reshape(-1, n_out, h, w)
        flat = (ty @ x @ tx_t).reshape(-1, n_in, ly * lx)  # (B, n_in, Ly Lx), real
        vr, vi = fv["c"] @ flat, fv["s"] @ flat  # (B, Kv, Ly Lx)
        sr, si = sr.reshape(kv, ly * lx), si.reshape(kv, ly * lx)
        pr, pi = vr * sr - vi * si, vr * si + vi * sr
        q = (fv["gc"] @ pr + fv["gs"] @ pi).reshape(-1, n_out, ly, lx)  # (B, n_out, Ly, Lx)
        return ty_t @ q @ tx  # (B, n_out, H, W)

    def _convolve(self, x: torch.Tensor, kind: str, pre: str | None = None,
                  post: str | None = None) -> torch.Tensor:
        """The resampling ``pre`` along v (a buffer's name, or None), the spectrum ``kind``
        on the padded grid, then the resampling ``post``: with impl ``'matmul'`` the
        resamplings are fused into the DFTs along v (:meth:`_matmul_apply`)."""
        if self.impl == "matmul":
            return self._matmul_apply(x, kind, pre=pre, post=post)
        if pre is not None:
            x = self._mat(pre, x)
        x = self._fft_apply(x, kind)
        return x if post is None else self._mat(post, x)

    def _fft_apply(self, x: torch.Tensor, kind: str) -> torch.Tensor:
        """``(B, M, H, W)`` -> same, multiplied by a spectrum on the padded grid."""
        if self.impl == "matmul":
            return self._matmul_apply(x, kind)
        spec = self._spectrum(kind, x.dtype, x.device)
        f = torch.fft.rfftn(x, s=self.pad, dim=(1, 2, 3))
        out = torch.fft.irfftn(f * spec[None], s=self.pad, dim=(1, 2, 3))
        h, w = self.hw
        return out[:, :self.m, :h, :w]

    def _window(self, tau: torch.Tensor) -> torch.Tensor:
        return tau[:, self.k0:self.k1]

    def _mat(self, name: str, x: torch.Tensor) -> torch.Tensor:
        """A resampling matrix along time: sparse for ``'fft'``, dense for ``'matmul'``."""
        mat = (getattr(self, name) if self.impl == "fft"
               else self._dense_get(name, x.dtype, x.device))
        return apply_along_time(mat, x)

    # ------------------------------------------------------------------ operators
    @property
    def in_shape(self) -> tuple[int, ...]:
        """Depth planes on the scan grid, ``(Z, H, W)``."""
        return (int(self.z.numel()), *self.hw)

    @property
    def out_shape(self) -> tuple[int, ...]:
        """The time window ``(k1 - k0, H, W)``."""
        return (self.k1 - self.k0, *self.hw)

    def A(self, volume: torch.Tensor) -> torch.Tensor:
        """Light-cone model: ``(B, Z, H, W)`` on :attr:`z` -> ``(B, n, H, W)`` window."""
        return self._convolve(volume, "kernel", "unresample_t", "resample_t")

    def A_adjoint(self, tau_window: torch.Tensor) -> torch.Tensor:
        """Exact adjoint of :meth:`A`: ``(B, n, H, W)`` window -> ``(B, Z, H, W)``."""
        return self._convolve(tau_window, "adjoint", "resample", "unresample")

    def resampled(self, tau: torch.Tensor) -> torch.Tensor:
        """The transient ``(B, T, H, W)`` checked, cropped to the window and resampled onto
        the ``v`` grid with the power of ``v``: ``(B, M, H, W)``, the light-cone side of the
        convolution (the data of :class:`~baselines.iterative_methods.LightConeOperator`)."""
        return self._mat("resample", self._window(self.scan.check(tau)))

    def forward_v(self, tau: torch.Tensor) -> torch.Tensor:
        """The reconstruction on the squared-distance grid :attr:`v_centres`, ``(B, T, H,
        W) -> (B, M, H, W)``, before it is resampled onto the depth planes :attr:`z`
        (``forward`` is that resampling of it): its own samples, equally spaced in ``d^2``."""
        return self._convolve(self._window(self.scan.check(tau)), "filter", "resample")

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        return self._convolve(self._window(self.scan.check(tau)), "filter", "resample",
                              "unresample")


def lct(tau: torch.Tensor, scan: Scan, z_range=None, **kwargs) -> torch.Tensor:
    """Functional form of :class:`LCT`: ``(B, T, H, W)`` -> ``(B, Z, H, W)``."""
    return LCT(scan, z_range, **kwargs)(tau)


def build(scan: Scan, z_range, *, depth_planes, radiometry, xy_upsample, snr, lct_method,
          oversample) -> LCT:
    """The ``lct`` entry of :mod:`baselines.registry` (a confocal scan: normal moveout
    made it one for the other kinds); native ``delta_t / 2`` planes unless
    ``depth_planes``."""
    z = None if depth_planes is None else plane_centres(z_range, depth_planes)
    return LCT(scan, z_range, z=z, snr=snr, radiometry=radiometry, method=lct_method,
               oversample=oversample)
