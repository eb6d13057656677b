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


def moveout(traces: torch.Tensor, separation: torch.Tensor, delta_t: float,
            t_start: float = 0.0, *, out_start: float | None = None,
            n_out: int | None = None) -> torch.Tensor:
    """Move ``(B, T, P)`` traces of pairs ``|l - s| = separation (P,)`` to confocal time.

    Bin edges ``e`` map to ``sqrt(max(e^2 - D^2, 0))``; each source bin's counts are spread
    uniformly over its mapped interval (linear in ``traces``; differentiable). The output
    has ``n_out`` bins (default ``T``) of the same width from ``out_start`` (default
    ``t_start``); counts mapped before ``out_start`` are dropped.
    """
    b, t, p = traces.shape
    out_start = t_start if out_start is None else float(out_start)
    n_out = t if n_out is None else int(n_out)
    edges = t_start + torch.arange(t + 1, dtype=torch.float64, device=traces.device) * delta_t
    d2 = separation.to(device=traces.device, dtype=torch.float64) ** 2
    src = torch.sqrt((edges[None, :] ** 2 - d2[:, None]).clamp_min(0))  # (P, T + 1) mapped
    src = torch.maximum(src, torch.full_like(src, min(out_start, t_start)))
    # cumulative counts at the mapped edges, then read at the target edges
    c = torch.cumsum(traces.to(torch.float64 if traces.dtype == torch.float64
                               else torch.float32), dim=1)
    c = torch.cat([torch.zeros_like(c[:, :1]), c], 1)  # (B, T + 1, P)
    out_edges = out_start + torch.arange(n_out + 1, dtype=torch.float64,
                                         device=traces.device) * delta_t
    tgt = out_edges[None, :].expand(p, -1).contiguous()
    j = torch.searchsorted(src.contiguous(), tgt, right=True).clamp(1, t)  # (P, T + 1)
    x0 = src.gather(1, j - 1)
    x1 = src.gather(1, j)
    w = ((tgt - x0) / (x1 - x0).clamp_min(1e-300)).clamp(0, 1)
    w = torch.where(tgt >= src[:, -1:], torch.ones_like(w), w)
    w = torch.where(tgt <= src[:, :1], torch.zeros_like(w), w)
    jt, wt = j.T, w.T.to(c.dtype)  # (n_out + 1, P)
    c0 = c.gather(1, (jt - 1)[None].expand(b, -1, -1))
    c1 = c.gather(1, jt[None].expand(b, -1, -1))
    cum = c0 + wt[None] * (c1 - c0)
    return (cum[:, 1:] - cum[:, :-1]).to(traces.dtype)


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
        the moveout of the first bins stays inside (:func:`confocal_start`).
    """
    tau = scan.check(tau)
    if scan.kind == "confocal":
        return tau, scan
    axes = scan.axes
    if axes is None:
        raise ValueError("sensor_grid: normal moveout needs a regular planar sensor grid")
    lp, sp = _pairs(scan)
    mid = (lp + sp) / 2
    sep = (lp - sp).norm(dim=-1)
    b, t = tau.shape[:2]
    traces = tau.reshape(b, t, -1)
    k_pre, t0 = confocal_start(scan.t_start, scan.delta_t, float(sep.max()))
    t = t + k_pre
    moved = moveout(traces, sep, scan.delta_t, scan.t_start, out_start=t0, n_out=t)
    hx, hy = axes.dx / 2, axes.dy / 2
    x0, y0 = float(mid[:, 0].min()), float(mid[:, 1].min())
    ix = torch.round((mid[:, 0] - x0) / hx).long()
    iy = torch.round((mid[:, 1] - y0) / hy).long()
    nw, nh = int(ix.max()) + 1, int(iy.max()) + 1
    cell = (iy * nw + ix).to(tau.device)
    out = torch.zeros(b, t, nh * nw, dtype=tau.dtype, device=tau.device)
    out = out.index_add(2, cell, moved)
    count = torch.zeros(nh * nw, dtype=tau.dtype, device=tau.device).index_add(
        0, cell, torch.ones_like(cell, dtype=tau.dtype))
    out = out / count.clamp_min(1)
    ys = y0 + torch.arange(nh, dtype=torch.float64) * hy
    xs = x0 + torch.arange(nw, dtype=torch.float64) * hx
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    grid = torch.stack([gx, gy, torch.zeros_like(gx)], -1)
    conf = Scan("confocal", grid, scan.delta_t, t0, t)
    return out.reshape(b, t, nh, nw), conf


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
