"""Non-confocal -> confocal approximation by normal moveout (Lindell et al., ACM TOG 2019).

For each laser-sensor pair ``(l, s)`` a virtual confocal scan point sits at the midpoint
``m = (l + s) / 2`` and the path ``t`` becomes ``sqrt(t^2 - |l - s|^2)`` (exact for a
scatterer straight ahead of the midpoint; an approximation elsewhere). Counts are moved
area-weighted: each bin's interval is mapped through the moveout and its counts are spread
over the confocal bins it covers, so nothing is lost or duplicated.

Midpoints are gathered on a regular grid with half the sensor spacing (the lattice that
midpoints of a regular laser grid and sensor grid fall on); pairs that share a midpoint cell
are averaged. Confocal methods then run on that grid, and :func:`resample_lateral` brings
their volumes back to the capture's sensor grid.
"""

from __future__ import annotations

import torch

from baselines.geometry import RegularAxes, Scan


def _pairs(scan: Scan) -> tuple[torch.Tensor, torch.Tensor]:
    """``(P, 3)`` laser spots and sensor spots in the flattened pair order of the data."""
    s = scan.sensor_grid.reshape(-1, 3)
    ls = scan.lasers()
    return ls.repeat_interleave(s.shape[0], 0), s.repeat(ls.shape[0], 1)


def confocal_start(t_start: float, delta_t: float, max_separation: float) -> tuple[int, float]:
    """Bins ``k`` to prepend and the confocal window's start ``t_start - k delta_t``, so that
    the moveout of the window's first bin, ``sqrt(t_start^2 - D^2)``, still falls inside."""
    low = (max(t_start, 0.0) ** 2 - max_separation ** 2) ** 0.5 if t_start > max_separation \
        else 0.0
    k = max(0, int(-(-(t_start - low) // delta_t)))
    k = min(k, int(max(t_start, 0.0) // delta_t))  # never before path 0
    return k, t_start - k * delta_t


def moveout_weights(separation: torch.Tensor, n_bins: int, delta_t: float,
                    t_start: float = 0.0, *, out_start: float | None = None,
                    n_out: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The geometry of :func:`moveout`, which depends on the pairs' separations and the bins
    only: ``(j, w)``, ``(P, n_out + 1)`` each, the cumulative counts at each target edge being
    ``c[j - 1] + w (c[j] - c[j - 1])`` (``c``: a trace's cumulative counts at its mapped
    source edges). Computed once per scan by :class:`NormalMoveout`."""
    t = int(n_bins)
    out_start = t_start if out_start is None else float(out_start)
    n_out = t if n_out is None else int(n_out)
    dev = separation.device
    # pairs of one separation share their weights (a scanned grid has few distinct ones)
    sep, inv = torch.unique(separation.to(dtype=torch.float64), return_inverse=True)
    edges = t_start + torch.arange(t + 1, dtype=torch.float64, device=dev) * delta_t
    d2 = sep ** 2
    src = torch.sqrt((edges[None, :] ** 2 - d2[:, None]).clamp_min(0))  # (U, T + 1) mapped
    src = torch.maximum(src, torch.full_like(src, min(out_start, t_start)))
    out_edges = out_start + torch.arange(n_out + 1, dtype=torch.float64, device=dev) * delta_t
    tgt = out_edges[None, :].expand(src.shape[0], -1).contiguous()
    j = torch.searchsorted(src.contiguous(), tgt, right=True).clamp(1, t)  # (U, n_out + 1)
    x0 = src.gather(1, j - 1)
    x1 = src.gather(1, j)
    w = ((tgt - x0) / (x1 - x0).clamp_min(1e-300)).clamp(0, 1)
    w = torch.where(tgt >= src[:, -1:], torch.ones_like(w), w)
    w = torch.where(tgt <= src[:, :1], torch.zeros_like(w), w)
    return j[inv], w[inv]


def apply_moveout(traces: torch.Tensor, j: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """:func:`moveout` of ``(B, P, T)`` pair-major traces with the weights of
    :func:`moveout_weights`: ``(B, P, n_out)``, each pair's trace read along its own row
    (contiguous gathers)."""
    b, p = traces.shape[:2]
    dt = torch.float64 if traces.dtype == torch.float64 else torch.float32
    # the cumulative counts at the source edges (c[0] = 0), read at j - 1 and at j of each
    # target edge (the second as the view from c[1] read at j - 1: one index for both)
    c = torch.nn.functional.pad(torch.cumsum(traces.to(dt), dim=2), (1, 0))  # (B, P, T + 1)
    jj = (j - 1).to(traces.device)[None].expand(b, -1, -1)
    c0 = c.gather(2, jj)
    c1 = c[..., 1:].gather(2, jj)
    cum = torch.lerp(c0, c1, w.to(device=traces.device, dtype=dt)[None])
    return (cum[..., 1:] - cum[..., :-1]).to(traces.dtype)


def moveout(traces: torch.Tensor, separation: torch.Tensor, delta_t: float,
            t_start: float = 0.0, *, out_start: float | None = None,
            n_out: int | None = None) -> torch.Tensor:
    """Move ``(B, T, P)`` traces of pairs ``|l - s| = separation (P,)`` to confocal time.

    Bin edges ``e`` map to ``sqrt(max(e^2 - D^2, 0))``; each source bin's counts are spread
    uniformly over its mapped interval (linear in ``traces``; differentiable). The output
    has ``n_out`` bins (default ``T``) of the same width from ``out_start`` (default
    ``t_start``); counts mapped before ``out_start`` are dropped.
    """
    j, w = moveout_weights(separation.to(traces.device), traces.shape[1], delta_t, t_start,
                           out_start=out_start, n_out=n_out)
    return apply_moveout(traces.transpose(1, 2), j, w).transpose(1, 2)


class NormalMoveout(torch.nn.Module):
    """Normal moveout of one scan's captures to a virtual confocal scan (:func:`to_confocal`),
    its geometry (the moveout's weights, the midpoints' cells) computed once.

    ``forward(tau (B, T, H, W) or (B, T, Lh, Lw, H, W)) -> (B, T', H', W')``; :attr:`scan`
    is the virtual confocal scan on the midpoint grid (its time axis starts up to a few bins
    earlier than the capture's, ``T' >= T``: :func:`confocal_start`).
    """

    def __init__(self, scan: Scan):
        super().__init__()
        if scan.kind == "confocal":
            raise ValueError("NormalMoveout: the scan is confocal already")
        axes = scan.axes
        if axes is None:
            raise ValueError("sensor_grid: normal moveout needs a regular planar sensor grid")
        self.capture_scan = scan
        lp, sp = _pairs(scan)
        mid = (lp + sp) / 2
        sep = (lp - sp).norm(dim=-1)
        k_pre, t0 = confocal_start(scan.t_start, scan.delta_t, float(sep.max()))
        t = scan.n_bins + k_pre
        self.j, self.w = moveout_weights(sep, scan.n_bins, scan.delta_t, scan.t_start,
                                         out_start=t0, n_out=t)
        hx, hy = axes.dx / 2, axes.dy / 2
        x0, y0 = float(mid[:, 0].min()), float(mid[:, 1].min())
        ix = torch.round((mid[:, 0] - x0) / hx).long()
        iy = torch.round((mid[:, 1] - y0) / hy).long()
        nw, nh = int(ix.max()) + 1, int(iy.max()) + 1
        self.cell = iy * nw + ix
        self.count = torch.zeros(nh * nw, dtype=torch.float64).index_add(
            0, self.cell, torch.ones_like(self.cell, dtype=torch.float64)).clamp_min(1)
        ys = y0 + torch.arange(nh, dtype=torch.float64) * hy
        xs = x0 + torch.arange(nw, dtype=torch.float64) * hx
        gy, gx = torch.meshgrid(ys, xs, indexing="ij")
        grid = torch.stack([gx, gy, torch.zeros_like(gx)], -1)
        self.scan = Scan("confocal", grid, scan.delta_t, t0, t)

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        tau = self.capture_scan.check(tau)
        b, t = tau.shape[:2]
        traces = tau.reshape(b, t, -1).transpose(1, 2)  # (B, P, T): each pair's trace a row
        moved = apply_moveout(traces, self.j, self.w)  # (B, P, T')
        dev = tau.device
        out = torch.zeros(b, self.count.numel(), moved.shape[2], dtype=tau.dtype, device=dev)
        out = out.index_add(1, self.cell.to(dev), moved)  # (B, cells, T')
        out = out / self.count.to(device=dev, dtype=tau.dtype)[:, None]
        h, w = self.scan.grid_shape
        return out.transpose(1, 2).reshape(b, moved.shape[2], h, w)


def to_confocal(tau: torch.Tensor, scan: Scan) -> tuple[torch.Tensor, Scan]:
    """Approximate a single-laser or exhaustive capture by a confocal one (normal moveout).

    Parameters
    ----------
    tau : torch.Tensor
        ``(B, T, H, W)`` or ``(B, T, Lh, Lw, H, W)``.
    scan : Scan
        Its geometry; the sensor grid must be regular on the wall.

    Returns
    -------
    (torch.Tensor, Scan)
        ``(B, T', H', W')`` confocal transient on the midpoint grid, and its scan. Its time
        axis starts up to a few bins earlier than the capture's (``T' >= T``), so that
        the moveout of the first bins stays inside (:func:`confocal_start`). A layer that
        moves many captures of one scan keeps a :class:`NormalMoveout` (its geometry once).
    """
    tau = scan.check(tau)
    if scan.kind == "confocal":
        return tau, scan
    nmo = NormalMoveout(scan)
    return nmo(tau), nmo.scan


def _axis_weights(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """``(n_dst, n_src)`` linear interpolation on a regular axis; zero outside (+-half step)."""
    n = src.numel()
    m = torch.zeros(dst.numel(), n, dtype=torch.float64)
    if n == 1:
        m[:, 0] = 1.0
        return m
    step = float(src[1] - src[0])
    pos = (dst - src[0]) / step
    i0 = torch.floor(pos).long()
    w = pos - i0
    for idx, wt in ((i0, 1 - w), (i0 + 1, w)):
        ok = (idx >= 0) & (idx < n)
        rows = torch.nonzero(ok).flatten()
        m[rows, idx[ok]] += wt[ok]
    inside = (pos >= -0.5) & (pos <= n - 0.5)
    m[~inside] = 0
    # clamp to the edge sample within half a step outside the grid
    m[inside & (pos < 0), 0] = 1.0
    m[inside & (pos > n - 1), n - 1] = 1.0
    return m


def resample_lateral(volume: torch.Tensor, src: RegularAxes, dst_grid: torch.Tensor):
    """Bilinear resampling of ``(B, Z, H, W)`` from ``src`` axes to a regular ``(H', W', 3)``
    grid (zero beyond half a step outside ``src``); linear, differentiable."""
    dst = torch.as_tensor(dst_grid, dtype=torch.float64)
    h, w = src.shape
    xs = src.x0 + torch.arange(w, dtype=torch.float64) * src.dx
    ys = src.y0 + torch.arange(h, dtype=torch.float64) * src.dy
    wx = _axis_weights(xs, dst[0, :, 0]).to(volume)
    wy = _axis_weights(ys, dst[:, 0, 1]).to(volume)
    return torch.einsum("yh,bzhw,xw->bzyx", wy, volume, wx)
