"""Iterative reconstructions (``cgls``, ``sart``, ``admm``) as layers.

The linear model ``A x = b`` comes in two forms:

- **confocal** captures use the light-cone form (:class:`LightConeOperator`; O'Toole et al.
  2018): the transient window resampled onto the uniform grid ``v = (path / 2)^2`` with the
  radiometric power of ``v`` (``b = R tau``, as the LCT does) equals the light-cone kernel
  convolved with ``x(u) = rho(sqrt u) / (2 sqrt u)`` on the same grid. ``A`` is that 3-D
  convolution (zero-padded, cropped: a linear, not circular, convolution) and ``A^T`` the
  matching correlation, each two FFTs; the depth volume is ``rho(z) = 2 z x(z^2)``. This is
  the formulation of the LCT paper's iterative variant.
- **single-laser** captures use the general three-bounce operator (:class:`VoxelOperator`,
  :class:`baselines.forward.ThreeBounceOperator`) on voxels under the scan points, on the
  bins those voxels can produce. (:class:`~baselines.methods.Reconstructor` brings
  exhaustive captures to a virtual confocal scan by normal moveout first, as it does for
  the LCT and f-k, and solves them in the light-cone form.)

Both are solved with :mod:`baselines.iterative` on a normalised problem: ``A`` divided by
its norm ``sigma`` (the light-cone kernel's largest spectral magnitude, an upper bound of
``||A||``; power iteration for the general operator) and ``b`` scaled so that a quick
estimate of ``x`` (the Wiener LCT, or the back-projection for the general operator) has a
peak of 1; ADMM's ``l1``, ``tv`` and ``rho`` are fractions of ``lambda_max = max |A^T b|``
of that problem (the smallest L1 weight whose solution is 0). One set of defaults
(:data:`DEFAULTS`, fixed once on the default configuration, not per capture) then serves
every capture.

Warm starts (``warm_start``): ``'lct'`` (the Wiener LCT of the same data, confocal) or
``'fk'`` (f-k migration resampled onto the ``u`` grid, confocal), each scaled by the
least-squares factor that best fits ``b``; ``'none'`` starts from zero.
"""

from __future__ import annotations

import torch
from torch import nn

from baselines import iterative, registry
from baselines.geometry import Scan, VoxelGrid, plane_centres, voxels_for
from baselines.lct import LCT, interp_matrix
from baselines.linear import LinearOperator

SOLVERS = registry.names(iterative=True)
WARM_STARTS = registry.METHODS["cgls"].option("warm_start").choices

#: Default options per solver (iterations, stopping and prior weights), from the method
#: registry (:mod:`baselines.registry`): chosen once on 12 captures of the validation split
#: of the default configuration (depth RMSE: cgls 82 mm, sart 74 mm, admm 73 mm; LCT
#: 129 mm, f-k 74 mm on the same captures), never per capture. ADMM's ``l1``, ``tv`` and
#: ``rho`` are fractions of ``lambda_max`` (module docstring).
DEFAULTS = {m: registry.METHODS[m].defaults for m in SOLVERS}


class LightConeOperator(LinearOperator, nn.Module):
    """The confocal light-cone model ``b = A x`` on the LCT's ``(v, y, x)`` grid.

    Parameters
    ----------
    scan : Scan
        A confocal scan on a regular grid.
    z_range : (float, float), optional
        Depths (m); default :meth:`Scan.default_z_range`.
    z : torch.Tensor, optional
        Output depth planes (default: as :class:`LCT`).
    radiometry : {'diffuse', 'retroreflective'}
    snr : float
        Wiener SNR of the LCT used for the warm start and the scaling.

    Notes
    -----
    Shapes: ``x`` and ``b`` are ``(B, M, H, W)``; :meth:`volume` gives ``(B, Z, H, W)``.
    """

    def __init__(self, scan: Scan, z_range=None, *, z=None, radiometry: str = "diffuse",
                 snr: float = 10.0):
        super().__init__()
        if scan.kind != "confocal":
            raise ValueError(f"LightConeOperator: expected a confocal scan, got {scan.kind}")
        self.lct = LCT(scan, z_range, z=z, snr=snr, radiometry=radiometry)
        self.scan = scan
        self.register_buffer("z", self.lct.z.clone(), persistent=False)
        self._sigma: dict = {}

    def data(self, tau: torch.Tensor) -> torch.Tensor:
        """``b = R tau``: the transient ``(B, T, H, W)`` on the ``v`` grid."""
        return self.lct.resampled(tau)

    @property
    def in_shape(self) -> tuple[int, ...]:
        return (self.lct.m, *self.lct.hw)

    @property
    def out_shape(self) -> tuple[int, ...]:
        return (self.lct.m, *self.lct.hw)

    def A(self, x: torch.Tensor) -> torch.Tensor:
        return self.lct._fft_apply(x, "kernel")

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:
        return self.lct._fft_apply(y, "adjoint")

    def volume(self, x: torch.Tensor) -> torch.Tensor:
        """``rho(z) = 2 z x(z^2)`` on the depth planes: ``(B, M, H, W) -> (B, Z, H, W)``."""
        return self.lct._mat("unresample", x)

    def wiener(self, b: torch.Tensor) -> torch.Tensor:
        """The Wiener LCT solution in ``x`` (before the depth resampling)."""
        return self.lct._fft_apply(b, "filter")

    def from_volume(self, vol: torch.Tensor) -> torch.Tensor:
        """A depth-plane volume ``(B, Z, H, W)`` as ``x(u) = rho(sqrt u) / (2 sqrt u)``."""
        u = self.lct.v_centres.clamp_min(1e-12)
        mat = interp_matrix(self.z, u.sqrt()) / (2 * u.sqrt())[:, None]  # (M, Z)
        mat = mat.to(vol.dtype)
        return torch.einsum("mz,bzhw->bmhw", mat, vol)

    def norm(self, dtype=torch.float64, iters: int = 15) -> float:
        """``max |K(f)|``: an upper bound of ``||A||`` (tight for a large grid; ``iters`` is
        not used)."""
        key = str(dtype)
        if key not in self._sigma:
            spec = self.lct._spectrum("kernel", dtype, "cpu")
            self._sigma[key] = float(spec.abs().max())
        return self._sigma[key]


class VoxelOperator(LinearOperator, nn.Module):
    """The general three-bounce operator on voxels under the scan points.

    ``x`` is ``(B, Z, H, W)`` on ``z`` (the sensor grid's lateral positions); ``b`` is the
    transient's window of the bins the voxels can produce (``Scan.bin_window``): the bins
    outside it are never read.
    """

    def __init__(self, scan: Scan, voxels: VoxelGrid, z_range):
        super().__init__()
        from baselines.forward import ThreeBounceOperator

        self.scan = scan
        self.k0, self.k1 = scan.bin_window(tuple(z_range))
        win = scan.crop(self.k0, self.k1)
        self.op = ThreeBounceOperator(win, voxels)
        self.register_buffer("z", voxels.z.clone(), persistent=False)

    def data(self, tau: torch.Tensor) -> torch.Tensor:
        return self.scan.check(tau)[:, self.k0:self.k1]

    @property
    def in_shape(self) -> tuple[int, ...]:
        return self.op.in_shape

    @property
    def out_shape(self) -> tuple[int, ...]:
        return self.op.out_shape

    def A(self, x: torch.Tensor) -> torch.Tensor:
        return self.op.A(x)

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:
        return self.op.A_adjoint(y)

    def volume(self, x: torch.Tensor) -> torch.Tensor:
        return x


def _ls_scale(A, x0: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-item factor ``s`` ``(B,)`` minimising ``||A (s x0) - b||``."""
    ax = A(x0)
    return iterative._dot(ax, b) / iterative._dot(ax, ax).clamp_min(torch.finfo(b.dtype).tiny)


class IterativeReconstruction(nn.Module):
    """``cgls``, ``sart`` or ``admm`` on a capture: ``forward(tau) -> (B, Z, H, W)``.

    Parameters
    ----------
    method : {'cgls', 'sart', 'admm'}
    scan : Scan
    z_range : (float, float), optional
    z : torch.Tensor, optional
        Depth planes (confocal: default as :class:`LCT`; otherwise one per bin width).
    voxels : VoxelGrid, optional
        Voxels of the general operator (non-confocal; required there).
    radiometry : {'diffuse', 'retroreflective'}
    **options
        Solver options over :data:`DEFAULTS`: ``iterations``, ``tol``, ``warm_start``;
        cgls ``damp`` (relative to ``||A||^2``); sart ``relax``; admm ``l1``, ``tv``,
        ``rho``, ``inner``.

    Notes
    -----
    After a call, :attr:`info` holds the :class:`~baselines.iterative.SolveInfo`.
    """

    def __init__(self, method: str, scan: Scan, z_range=None, *, z=None,
                 voxels: VoxelGrid | None = None, radiometry: str = "diffuse", **options):
        super().__init__()
        if method not in SOLVERS:
            raise ValueError(f"method: expected one of {SOLVERS}, got {method!r}")
        unknown = set(options) - set(DEFAULTS[method])
        if unknown:
            raise ValueError(f"{method}: unknown option(s) {sorted(unknown)}; expected some "
                             f"of {sorted(DEFAULTS[method])}")
        self.method = method
        self.opts = {**DEFAULTS[method], **options}
        if self.opts["warm_start"] not in WARM_STARTS:
            raise ValueError(f"warm_start: expected one of {WARM_STARTS}, got "
                             f"{self.opts['warm_start']!r}")
        self.scan, self.radiometry = scan, radiometry
        self.z_range = scan.default_z_range() if z_range is None else tuple(z_range)
        if scan.kind == "confocal":
            self.op = LightConeOperator(scan, z_range, z=z, radiometry=radiometry)
        else:
            if voxels is None:
                raise ValueError(f"{method}: a {scan.kind} capture needs voxels (the "
                                 f"general operator)")
            if self.opts["warm_start"] != "none":
                self.opts["warm_start"] = "none"  # LCT / f-k warm starts are confocal
            self.op = VoxelOperator(scan, voxels, self.z_range)
        self.register_buffer("z", self.op.z.clone(), persistent=False)
        self.fk = None
        if self.opts["warm_start"] == "fk":  # built once, not per call
            from baselines.fk import FK

            self.fk = FK(scan, self.z_range, z=self.op.z)
        self.info: iterative.SolveInfo | None = None

    def _warm(self, b: torch.Tensor, tau: torch.Tensor) -> torch.Tensor | None:
        kind = self.opts["warm_start"]
        if kind == "none":
            return None
        if kind == "lct":
            x0 = self.op.wiener(b)
        else:
            x0 = self.op.from_volume(self.fk(tau).to(b.dtype))
        return x0 * iterative._bc(_ls_scale(self.op.A, x0, b), x0)

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        op, o = self.op, self.opts
        b = op.data(tau)
        sigma = op.norm(b.dtype)
        x0 = self._warm(b, tau)
        # scale: a quick estimate of x with a unit peak
        est = x0 if x0 is not None else (op.wiener(b) if isinstance(op, LightConeOperator)
                                          else op.A_adjoint(b) / sigma ** 2)
        peak = est.abs().flatten(1).amax(1).clamp_min(torch.finfo(b.dtype).tiny)  # (B,)
        # normalised problem: x = peak y, (A / sigma) y = b / (peak sigma), y of peak ~1
        if x0 is not None:
            x0 = x0 / iterative._bc(peak, x0)

        def An(y):
            return op.A(y) / sigma

        def Atn(r):
            return op.A_adjoint(r) / sigma

        bn = b / iterative._bc(peak * sigma, b)
        if self.method == "cgls":
            y, info = iterative.cgls(An, Atn, bn, x0, damp=o["damp"],
                                     iterations=o["iterations"], tol=o["tol"])
        elif self.method == "sart":
            y, info = iterative.sart(An, Atn, bn, x0, relax=o["relax"],
                                     iterations=o["iterations"], tol=o["tol"])
        else:
            # weights relative to lambda_max = max |A^T b| (an L1 weight above it gives 0)
            atb = Atn(bn)
            lmax = float(atb.detach().abs().max())
            if lmax == 0:  # A^T b = 0 (e.g. a zero capture): x = 0 is the minimiser
                self.info = iterative.SolveInfo([0.0], [0.0], [0.0], 0, True)
                return op.volume(torch.zeros_like(atb))
            y, info = iterative.admm(An, Atn, bn, x0, l1=o["l1"] * lmax, tv=o["tv"] * lmax,
                                     rho=o["rho"] * lmax, iterations=o["iterations"],
                                     inner=o["inner"], tol=o["tol"])
        self.info = info
        return op.volume(y * iterative._bc(peak, y))


def build(scan: Scan, z_range, *, depth_planes, radiometry, xy_upsample, method: str,
          **options) -> IterativeReconstruction:
    """The ``cgls``, ``sart`` and ``admm`` entries of :mod:`baselines.registry`: the
    light-cone form on a confocal scan (native planes unless ``depth_planes``), the general
    three-bounce operator on voxels under the scan otherwise."""
    if scan.kind == "confocal":
        z = None if depth_planes is None else plane_centres(z_range, depth_planes)
        return IterativeReconstruction(method, scan, z_range, z=z, radiometry=radiometry,
                                       **options)
    return IterativeReconstruction(method, scan, z_range,
                                   voxels=voxels_for(scan, z_range, depth_planes),
                                   radiometry=radiometry, **options)


def build_cgls(scan: Scan, z_range, **kwargs) -> IterativeReconstruction:
    """The ``cgls`` entry (:func:`build`)."""
    return build(scan, z_range, method="cgls", **kwargs)


def build_sart(scan: Scan, z_range, **kwargs) -> IterativeReconstruction:
    """The ``sart`` entry (:func:`build`)."""
    return build(scan, z_range, method="sart", **kwargs)


def build_admm(scan: Scan, z_range, **kwargs) -> IterativeReconstruction:
    """The ``admm`` entry (:func:`build`)."""
    return build(scan, z_range, method="admm", **kwargs)
