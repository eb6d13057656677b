"""The discretised three-bounce forward model and its exact adjoint.

Continuous model (``docs/concepts.md``; Velten et al. 2012, O'Toole et al. 2018)::

    tau(l, s, t) = int rho(x) g(l, s, x) delta(|x - l| + |x - s| - t) dx,
    g = 1 / (|x - l|^2 |x - s|^2)  [x Lambertian cosines, optional]

Discretisation (the reference every fast method is checked against):

- the albedo volume is a set of **point voxels at the voxel centres** ``x_v`` of a
  :class:`~baselines.geometry.VoxelGrid`; ``rho[v]`` is the scattering strength of voxel
  ``v`` (albedo x area for a surface patch);
- the transient is binned in path length: bin ``k`` covers
  ``[t_start + k dt, t_start + (k + 1) dt)``, and voxel ``v`` adds ``rho[v] g(l, s, x_v)`` to
  the bin ``k = floor((|x_v - l| + |x_v - s| - t_start) / dt)`` that contains its path
  length; contributions outside ``[0, T)`` are dropped;
- no occlusion, no inter-reflections (three bounces: laser spot -> hidden point -> sensor
  spot; the device legs are not part of the times).

Optional factors of ``g``: the wall's Lambertian cosines ``n_l . (x - l) / |x - l|`` and
``n_s . (x - s) / |x - s|``; and, given voxel normals ``n_x``, the hidden surface's cosines
``n_x . (l - x) / |l - x|`` and ``n_x . (s - x) / |s - x|`` (Mitsuba's Lambertian surfaces).
Cosines are clamped at 0.

The operator is a sparse matrix ``A`` with one entry per (laser-sensor pair, voxel); ``A``
and ``A^T`` are evaluated in chunks from the same geometry, so they are exact adjoints. It
skips what carries no signal without changing the result: voxels that are zero in every
batch item (forward) and scan pairs whose traces are all zero (adjoint), unless gradients
are required through that input.
"""

from __future__ import annotations

import torch
from torch import nn

from baselines.geometry import Scan, VoxelGrid
from baselines.linear import LinearOperator


def _as_points(t, name: str, dtype=torch.float64) -> torch.Tensor:
    t = torch.as_tensor(t, dtype=dtype)
    if t.ndim < 1 or t.shape[-1] != 3:
        raise ValueError(f"{name}: expected (..., 3) coordinates, got shape {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name}: contains NaN or Inf")
    return t


class ThreeBounceOperator(LinearOperator, nn.Module):
    """Three-bounce transient operator ``A`` (albedo volume -> transient) with ``A^T``.

    Parameters
    ----------
    scan : Scan
        The capture's geometry: kind, sensor (and laser) wall spots, ``T`` bins of width
        ``delta_t`` from ``t_start`` (m of path).
    voxels : VoxelGrid
        Voxel centres; volumes are ``(B, Z, Y, X)``. All voxels must lie at z > 0.
    sensor_normals, laser_normals : torch.Tensor, optional
        Wall normals with the grids' shapes (default +z), used when ``wall_cosines``.
    wall_cosines : bool
        Multiply by the wall's Lambertian cosines at the laser and sensor spots.
    voxel_normals : torch.Tensor, optional
        ``(Z, Y, X, 3)`` unit normals of hidden surface patches: multiply by the hidden
        surface's cosines (a patch facing away from a spot gets 0).
    chunk_elements : int
        Pair x voxel entries evaluated at once (bounds memory).
    skip_zeros : bool
        Skip zero voxels (forward) and all-zero traces (adjoint) when no gradient is needed.

    Notes
    -----
    Output shapes: ``(B, T, H, W)`` for confocal and single-laser captures,
    ``(B, T, Lh, Lw, H, W)`` for exhaustive ones. Computation follows the input's dtype and
    device (geometry is evaluated in float64 and cast, so float32 and float64 use the same
    bins).

    Examples
    --------
    >>> import torch
    >>> from baselines.geometry import Scan, VoxelGrid
    >>> scan = Scan.confocal_wall(1.0, 8, n_bins=64, delta_t=0.02)
    >>> vox = VoxelGrid.regular((-.5, .5), (-.5, .5), (.3, .7), (4, 8, 8))
    >>> A = ThreeBounceOperator(scan, vox)
    >>> A(torch.rand(2, 4, 8, 8, dtype=torch.float64)).shape
    torch.Size([2, 64, 8, 8])
    """

    def __init__(self, scan: Scan, voxels: VoxelGrid, *, sensor_normals=None,
                 laser_normals=None, wall_cosines: bool = False, voxel_normals=None,
                 chunk_elements: int = 1 << 22, skip_zeros: bool = True):
        super().__init__()
        if not isinstance(scan, Scan):
            raise TypeError(f"scan: expected a baselines.geometry.Scan, got "
                            f"{type(scan).__name__}")
        kind = scan.kind
        self.scan, self.kind, self.n_bins = scan, kind, scan.n_bins
        self.delta_t, self.t_start = scan.delta_t, scan.t_start
        self.wall_cosines = bool(wall_cosines)
        self.chunk_elements, self.skip_zeros = int(chunk_elements), bool(skip_zeros)

        sg = scan.sensor_grid
        self.grid_shape = tuple(sg.shape[:2])
        sn = torch.zeros_like(sg)
        sn[..., 2] = 1
        if sensor_normals is not None:
            sn = _as_points(sensor_normals, "sensor_normals")
            if sn.shape != sg.shape:
                raise ValueError(f"sensor_normals: expected {tuple(sg.shape)}, got "
                                 f"{tuple(sn.shape)}")
        s_pts, s_nrm = sg.reshape(-1, 3), sn.reshape(-1, 3)
        if kind == "confocal":
            l_pts, l_nrm, self.laser_shape = s_pts, s_nrm, ()
        else:
            lg = scan.laser_grid
            ln = torch.zeros_like(lg)
            ln[..., 2] = 1
            if laser_normals is not None:
                ln = _as_points(laser_normals, "laser_normals").reshape(lg.shape)
            lp, lnn = lg.reshape(-1, 3), ln.reshape(-1, 3)
            self.laser_shape = tuple(lg.shape[:2]) if kind == "exhaustive" else ()
            n_s = s_pts.shape[0]
            l_pts = lp.repeat_interleave(n_s, 0) if kind == "exhaustive" else lp.expand(n_s, 3)
            l_nrm = lnn.repeat_interleave(n_s, 0) if kind == "exhaustive" else lnn.expand(n_s, 3)
            s_pts = s_pts.repeat(lp.shape[0], 1) if kind == "exhaustive" else s_pts
            s_nrm = s_nrm.repeat(lp.shape[0], 1) if kind == "exhaustive" else s_nrm
        self.n_pairs = int(s_pts.shape[0])

        vox = voxels.to(dtype=torch.float64)
        self.volume_shape = vox.shape
        v_pts = vox.points().reshape(-1, 3)
        if not (v_pts[:, 2] > 0).all():
            raise ValueError("voxels: every voxel must lie in front of the wall (z > 0)")
        self.register_buffer("l_pts", l_pts.contiguous(), persistent=False)
        self.register_buffer("s_pts", s_pts.contiguous(), persistent=False)
        self.register_buffer("l_nrm", l_nrm.contiguous(), persistent=False)
        self.register_buffer("s_nrm", s_nrm.contiguous(), persistent=False)
        self.register_buffer("v_pts", v_pts.contiguous(), persistent=False)
        if voxel_normals is not None:
            vn = _as_points(voxel_normals, "voxel_normals")
            if tuple(vn.shape[:-1]) != self.volume_shape:
                raise ValueError(f"voxel_normals: expected {(*self.volume_shape, 3)}, got "
                                 f"{tuple(vn.shape)}")
            self.register_buffer("v_nrm", vn.reshape(-1, 3).contiguous(), persistent=False)
        else:
            self.v_nrm = None

    # ------------------------------------------------------------------ shapes
    @property
    def in_shape(self) -> tuple[int, ...]:
        """The volume ``(Z, Y, X)``."""
        return tuple(self.volume_shape)

    @property
    def out_shape(self) -> tuple[int, ...]:
        """The transient (:attr:`output_shape`)."""
        return self.output_shape

    @property
    def output_shape(self) -> tuple[int, ...]:
        """Per-item transient shape: ``(T, H, W)`` or ``(T, Lh, Lw, H, W)``."""
        return (self.n_bins, *self.laser_shape, *self.grid_shape)

    def _check(self, x: torch.Tensor, want: tuple[int, ...], name: str) -> torch.Tensor:
        if not torch.is_tensor(x):
            raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
        if not x.is_floating_point():
            raise TypeError(f"{name}: expected a floating tensor, got {x.dtype}")
        if tuple(x.shape[1:]) != want or x.ndim != len(want) + 1:
            raise ValueError(f"{name}: expected (B, {', '.join(map(str, want))}), got "
                             f"{tuple(x.shape)}")
        return x

    # ------------------------------------------------------------------ geometry
    def _geometry(self, pidx: torch.Tensor, vidx: torch.Tensor | None, device):
        """Flat output index ``k * P + p`` and weight ``g`` for pairs x voxels (float64)."""
        lp, sp = self.l_pts[pidx].to(device), self.s_pts[pidx].to(device)
        vp = self.v_pts if vidx is None else self.v_pts[vidx]
        vp = vp.to(device)
        vv = (vp * vp).sum(-1)
        dot_l = lp @ vp.T  # (cp, V)
        r2_l = ((lp * lp).sum(-1, keepdim=True) - 2 * dot_l + vv).clamp_min(1e-300)
        if self.kind == "confocal":
            r2_s = r2_l
        else:
            r2_s = ((sp * sp).sum(-1, keepdim=True) - 2 * (sp @ vp.T) + vv).clamp_min(1e-300)
        r_l = r2_l.sqrt()
        r_s = r_l if self.kind == "confocal" else r2_s.sqrt()
        k = torch.floor((r_l + r_s - self.t_start) / self.delta_t)
        valid = (k >= 0) & (k < self.n_bins)
        w = 1.0 / (r2_l * r2_s)
        if self.wall_cosines:
            ln, sn = self.l_nrm[pidx].to(device), self.s_nrm[pidx].to(device)
            cos_l = (vp @ ln.T).T - (lp * ln).sum(-1, keepdim=True)  # n_l . (x - l)
            cos_s = (vp @ sn.T).T - (sp * sn).sum(-1, keepdim=True)
            w = w * (cos_l / r_l).clamp_min(0) * (cos_s / r_s).clamp_min(0)
        if self.v_nrm is not None:
            vn = self.v_nrm if vidx is None else self.v_nrm[vidx]
            vn = vn.to(device)
            xn = (vp * vn).sum(-1)
            cos_xl = lp @ vn.T - xn  # n_x . (l - x)
            cos_xs = sp @ vn.T - xn
            w = w * (cos_xl / r_l).clamp_min(0) * (cos_xs / r_s).clamp_min(0)
        w = torch.where(valid, w, torch.zeros((), dtype=w.dtype, device=device))
        k = torch.where(valid, k, torch.zeros((), dtype=k.dtype, device=device)).long()
        flat = k * self.n_pairs + pidx.to(device)[:, None]
        return flat, w

    def _chunks(self, pairs: torch.Tensor, n_vox: int, batch: int):
        step = max(1, self.chunk_elements // max(1, n_vox * batch))
        for i in range(0, pairs.numel(), step):
            yield pairs[i:i + step]

    # ------------------------------------------------------------------ operators
    def A(self, rho: torch.Tensor) -> torch.Tensor:
        """Forward model: ``(B, Z, Y, X)`` volume -> ``(B, *output_shape)`` transient."""
        rho = self._check(rho, self.volume_shape, "rho")
        B, device, dtype = rho.shape[0], rho.device, rho.dtype
        flat_rho = rho.reshape(B, -1)
        vidx = None
        if self.skip_zeros and not (torch.is_grad_enabled() and rho.requires_grad):
            vidx = torch.nonzero((flat_rho != 0).any(0)).flatten().to(self.v_pts.device)
            flat_rho = flat_rho[:, vidx.to(device)]
        out = torch.zeros(B, self.n_bins * self.n_pairs, dtype=dtype, device=device)
        n_vox = flat_rho.shape[1]
        if n_vox:
            pairs = torch.arange(self.n_pairs, device=self.l_pts.device)
            for pidx in self._chunks(pairs, n_vox, B):
                flat, w = self._geometry(pidx, vidx, device)
                contrib = flat_rho[:, None, :] * w.to(dtype)[None]
                out.scatter_add_(1, flat.reshape(1, -1).expand(B, -1), contrib.reshape(B, -1))
        return out.reshape(B, *self.output_shape)

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:
        """Adjoint (back-projection): ``(B, *output_shape)`` transient -> ``(B, Z, Y, X)``."""
        y = self._check(y, self.output_shape, "y")
        B, device, dtype = y.shape[0], y.device, y.dtype
        flat_y = y.reshape(B, -1)
        pairs = torch.arange(self.n_pairs, device=self.l_pts.device)
        if self.skip_zeros and not (torch.is_grad_enabled() and y.requires_grad):
            live = (y.reshape(B, self.n_bins, self.n_pairs) != 0).any(1).any(0)
            pairs = pairs[live.to(pairs.device)]
        n_vox = self.v_pts.shape[0]
        out = torch.zeros(B, n_vox, dtype=dtype, device=device)
        for pidx in self._chunks(pairs, n_vox, B):
            flat, w = self._geometry(pidx, None, device)
            vals = flat_y.gather(1, flat.reshape(1, -1).expand(B, -1)).reshape(B, *flat.shape)
            out = out + (vals * w.to(dtype)[None]).sum(1)
        return out.reshape(B, *self.volume_shape)

    def forward(self, rho: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`A`."""
        return self.A(rho)


def three_bounce(rho: torch.Tensor, scan: Scan, voxels: VoxelGrid, **kwargs) -> torch.Tensor:
    """Functional form of :class:`ThreeBounceOperator` (``A rho``); same parameters."""
    op = ThreeBounceOperator(scan, voxels, **kwargs)
    return op.A(rho)


def three_bounce_adjoint(y: torch.Tensor, scan: Scan, voxels: VoxelGrid,
                         **kwargs) -> torch.Tensor:
    """Functional form of :meth:`ThreeBounceOperator.A_adjoint` (``A^T y``)."""
    op = ThreeBounceOperator(scan, voxels, **kwargs)
    return op.A_adjoint(y)
