"""Back-projection (BP) for confocal, single-laser and exhaustive captures.

Velten et al., Nature Communications 3:745 (2012). Each voxel ``x`` sums, over the scan's
laser-sensor pairs ``(l, s)``, the transient value at its three-bounce path length::

    V(x) = sum_(l, s) w(l, s, x) tau(l, s, |x - l| + |x - s|)

with the same binning as the forward model (:mod:`baselines.forward`): the value of the
bin that contains the path. The weight ``w`` selects the variant:

- ``'none'``: plain BP (``w = 1``);
- ``'diffuse'`` / ``'retroreflective'``: attenuation compensation, ``w = |x-l|^2 |x-s|^2``
  (undoes the isotropic 1/r^4 fall-off) or ``|x-l| |x-s|`` (1/r^2). For a confocal scan
  without wall cosines ``w = (t/2)^4`` (or ``(t/2)^2``) depends on the path alone and is
  applied to the transient at each bin's centre path before back-projecting (the usual
  ``t^4`` pre-scaling; it differs from the per-voxel weight by under ``2 delta_t / t`` of
  relative weight within a bin, and makes filtered BP cost what plain BP costs);
- ``'adjoint'``: ``w = 1 / (|x-l|^2 |x-s|^2)``, which makes BP exactly the adjoint of the
  forward model (:meth:`baselines.forward.ThreeBounceOperator.A_adjoint`);

``wall_cosines=True`` further divides by the wall's Lambertian cosines (``z / |x - l|`` and
``z / |x - s|`` on the plane wall), compensating them.

Fast path: when the sensor grid is regular on the wall and the voxel grid's lateral spacing
divides it (spacing ``ds / m`` for integers ``m``), every voxel-sensor offset falls on one
lattice, so distances and (confocal) bin indices come from a small table per depth plane
instead of being recomputed for each of the ``pairs x voxels`` terms. With a laser apart
from the sensors (single-laser and exhaustive captures) each laser's leg to every voxel is
computed once and each term costs one addition, one integer copy and one gather, in
buffers reused from step to step; where the lasers lie on the sensors' own spots (the
exhaustive captures of a scanned grid) a pair and its reciprocal share their paths and
weights, so their traces are added and each unordered pair is back-projected once (half
the terms). Other geometries use a general chunked path. All keep memory bounded
(``chunk_elements``) and skip scan points whose traces carry no counts, and bins outside
the voxels' path window.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from baselines.geometry import Scan, VoxelGrid, time_crop, time_crop_enabled, voxels_for
from baselines.progress import report

WEIGHTINGS = ("none", "diffuse", "retroreflective", "adjoint")


def _weight_powers(weighting: str, wall_cosines: bool) -> tuple[float, float]:
    """``(a, c)``: w = (r_l r_s)^a * ((r_l / z)(r_s / z))^c ."""
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting: expected one of {WEIGHTINGS}, got {weighting!r}")
    a = {"none": 0.0, "diffuse": 2.0, "retroreflective": 1.0, "adjoint": -2.0}[weighting]
    return a, (1.0 if wall_cosines else 0.0)


def _lattice(axes_s, coords: torch.Tensor, n_s: int, spacing_s: float, origin_s: float):
    """Offsets table for one lateral axis, or ``None`` if the voxel axis is not commensurate.

    Returns ``(diff, m)``: ``diff[o]`` is ``x_v(ix) - x_s(jx)`` at ``o = ix + m (n_s-1-jx)``.
    """
    n_v = coords.numel()
    if n_v < 2:
        return None
    dv = float(coords[1] - coords[0])
    if dv <= 0:
        return None
    if (coords - (coords[0] + dv * torch.arange(n_v, dtype=coords.dtype))).abs().max() > 1e-6 * dv:
        return None
    m = spacing_s / dv
    if n_s > 1 and abs(m - round(m)) > 1e-6 * max(1.0, m):
        return None
    m = max(1, round(m)) if n_s > 1 else 1
    o = torch.arange(n_v + m * (n_s - 1), dtype=torch.float64)
    diff = float(coords[0]) - origin_s + (o - m * (n_s - 1)) * dv
    return diff, m


class _Plan:
    """Everything a back-projection needs that depends only on geometry (cached by modules)."""

    def __init__(self, scan: Scan, voxels: VoxelGrid, weighting: str, wall_cosines: bool,
                 device):
        self.scan, self.weighting = scan, weighting
        self.a, self.c = _weight_powers(weighting, wall_cosines)
        vox = voxels.to(dtype=torch.float64)
        self.shape = vox.shape
        if not (vox.z > 0).all():
            raise ValueError("voxels: every voxel must lie in front of the wall (z > 0)")
        xy_box = (float(vox.x.min()), float(vox.x.max()), float(vox.y.min()),
                  float(vox.y.max()))
        self.k0, self.k1 = scan.bin_window((float(vox.z.min()), float(vox.z.max())), xy_box)
        self.t0 = scan.t_start + self.k0 * scan.delta_t
        self.n_win = self.k1 - self.k0
        # every path of the box lies in the window (not clipped to the capture's bins): the
        # pairs' kernel then needs no clamp (its zero bins at each end take a path rounded
        # out by a last digit)
        lo, hi = scan.path_window((float(vox.z.min()), float(vox.z.max())), xy_box)
        self.inside = lo >= self.t0 and hi <= self.t0 + self.n_win * scan.delta_t
        # confocal attenuation compensation without cosines: a weight per bin (docstring)
        self.bin_weight = None
        if scan.kind == "confocal" and weighting in ("diffuse", "retroreflective") \
                and self.c == 0:
            centres = self.t0 + (torch.arange(self.n_win, dtype=torch.float64) + 0.5) \
                * scan.delta_t
            self.bin_weight = (centres.clamp_min(0) / 2) ** (2 * self.a)
            self.a = 0.0
        self.vox = vox
        self.z_v = vox.points().reshape(-1, 3)[:, 2].to(device)  # (V,) the weights' z
        self._legs: dict = {}  # dtype -> the sensors' legs to every voxel (_sensor_legs)
        axes = scan.axes
        lat = None
        if axes is not None:
            lx = _lattice(axes, vox.x, axes.shape[1], axes.dx, axes.x0)
            ly = _lattice(axes, vox.y, axes.shape[0], axes.dy, axes.y0)
            if lx is not None and ly is not None:
                lat = (lx, ly)
        self.lattice = lat is not None
        z = vox.z.to(device)
        if self.lattice:
            (dxo, self.mx), (dyo, self.my) = lat
            dxo, dyo = dxo.to(device), dyo.to(device)
            self.nyx = (dyo.numel(), dxo.numel())
            r2 = dyo[None, :, None] ** 2 + dxo[None, None, :] ** 2 + z[:, None, None] ** 2
            self.r_s = r2.sqrt()  # (Z, NY, NX) distance sensor spot -> voxel
            if scan.kind == "confocal":
                k = torch.floor((2 * self.r_s - self.t0) / scan.delta_t)
                k = torch.where((k >= 0) & (k < self.n_win), k, torch.full_like(k, self.n_win))
                self.k_table = k.long()
                w = self.r_s ** (2 * self.a) * (self.r_s / z[:, None, None]) ** (2 * self.c)
                self.w_table = None if (self.a == 0 and self.c == 0) else w
            else:
                self.k_table, self.w_table = None, None  # weights per term (laser part)
        self.device = device

    # views of a (Z, NY, NX) table as (H, W, Z, Y, X), indexed by flipped sensor indices
    def view(self, table: torch.Tensor) -> torch.Tensor:
        nz, ny, nx = table.shape
        zz, yy, xx = self.shape
        h, w = self.scan.grid_shape
        return table.as_strided((h, w, zz, yy, xx), (self.my * nx, self.mx, ny * nx, nx, 1))


def live_traces(tau: torch.Tensor, skip: bool) -> torch.Tensor:
    """``(P,)`` bool: the traces of ``(B, T, ...)`` (the dimensions after time flattened: the
    scan points, or the laser-sensor pairs) with any nonzero count in any batch item; all
    ``True`` without ``skip``."""
    b, t = tau.shape[:2]
    flat = tau.reshape(b, t, -1)
    if not skip:
        return torch.ones(flat.shape[-1], dtype=torch.bool, device=tau.device)
    return (flat != 0).any(1).any(0)


def _time_last(x: torch.Tensor, plan: _Plan, lead: int, trail: int, trace_filter,
               live: torch.Tensor) -> torch.Tensor:
    """``(..., T) -> (..., lead + T' + trail)``: traces (time last, any strides) in the plan's
    bin window, ``lead`` and ``trail`` zero bins around it, in one copy. ``trace_filter`` (a
    map of ``(n, T)`` traces along time, e.g. the phasor field's wavelet) is applied to the
    whole traces first, only to those ``live`` marks (a bool mask that broadcasts to the
    traces' dimensions, :func:`live_traces`'): the others stay zero."""
    shape, n_out = x.shape[:-1], lead + plan.n_win + trail
    if trace_filter is not None:
        rows = x.reshape(-1, x.shape[-1])
        live = torch.nonzero(live.expand(shape).reshape(-1)).flatten()
        if live.numel() == rows.shape[0]:
            live = None
        src = trace_filter(rows if live is None else rows[live])[:, plan.k0:plan.k1]
    else:
        live, src = None, x[..., plan.k0:plan.k1]
    if plan.bin_weight is not None:
        src = src * plan.bin_weight.to(device=x.device, dtype=src.real.dtype)
    if live is not None:  # the traces without counts: zero
        out = torch.zeros(math.prod(shape), n_out, dtype=src.dtype, device=x.device)
        out[live, lead:lead + plan.n_win] = src
        return out.reshape(*shape, n_out)
    src = src.reshape(*shape, plan.n_win)
    if torch.is_grad_enabled() and src.requires_grad:
        return torch.nn.functional.pad(src, (lead, trail))
    out = torch.empty(*shape, n_out, dtype=src.dtype, device=x.device)
    out[..., lead:lead + plan.n_win] = src
    out[..., :lead] = 0
    out[..., lead + plan.n_win:] = 0
    return out


def _window(tau: torch.Tensor, plan: _Plan, trace_filter, live: torch.Tensor) -> torch.Tensor:
    """``(B, P, T' + 1)`` traces in the plan's bin window with a trailing zero bin
    (:func:`_time_last`; ``live`` ``(P,)``, :func:`live_traces`)."""
    b, t = tau.shape[:2]
    return _time_last(tau.reshape(b, t, -1).transpose(1, 2), plan, 0, 1, trace_filter, live)


def _add_gathered(out: torch.Tensor, src: torch.Tensor, k: torch.Tensor,
                  wgt: torch.Tensor | None) -> None:
    """``out (B, V) += sum_p wgt[p, v] src[:, p, k[p, v]]``: ``src`` ``(B, P, T')`` traces,
    ``k`` ``(P, V)`` their bins at every voxel, ``wgt`` ``(P, V)`` or ``None``."""
    vals = src.gather(2, k.unsqueeze(0).expand(src.shape[0], -1, -1))
    if wgt is not None:
        vals = vals * wgt.to(src.real.dtype)
    out.add_(vals.sum(1))


def _bp_box(out: torch.Tensor, box: torch.Tensor, kbox: torch.Tensor,
            wbox: torch.Tensor | None, shape) -> None:
    """Add the back-projection of a box of live sensors to ``out`` ``(B, V)``: ``box``
    ``(B, rows, cols, T' + 1)`` their traces, ``kbox`` / ``wbox`` ``(rows, cols, Z, Y, X)``
    strided views of the plan's bin and weight tables."""
    b, (yy, xx) = box.shape[0], shape[1:]
    if box.is_complex():
        # the phasor field gathers through the view itself, its traces broadcast over the
        # voxels' lateral axes (on 32 x 32 x 256 at 32 planes 0.09 s against 0.19 for a
        # complex gather on the copied index; a real gather runs faster on the copy below)
        k = kbox.unsqueeze(0).expand(b, -1, -1, -1, -1, -1)
        src = box[..., None, None].expand(-1, -1, -1, -1, yy, xx)
        vals = src.gather(3, k)  # (B, rows, cols, Z, Y, X)
        if wbox is not None:
            vals = vals * wbox.to(box.real.dtype)
        out.add_(vals.sum((1, 2)).reshape(b, -1))
        return
    m = box.shape[1] * box.shape[2]  # the index in one strided copy
    _add_gathered(out, box.reshape(b, m, -1), kbox.reshape(m, -1),
                  None if wbox is None else wbox.reshape(m, -1))


def _bp_lattice(tau: torch.Tensor, plan: _Plan, laser: torch.Tensor | None,
                chunk_elements: int, skip: bool, trace_filter=None) -> torch.Tensor:
    """Lattice back-projection of one ``(B, T, H, W)`` block (one laser, or confocal)."""
    if laser is not None:  # a laser's block: the pairs' kernel, every sensor
        return _bp_exhaustive(tau[:, :, None, None], plan, laser[None], chunk_elements, skip,
                              trace_filter=trace_filter)
    b = tau.shape[0]
    h, w = plan.scan.grid_shape
    n_vox = math.prod(plan.shape)
    tau_f = tau.flip(-1, -2)  # flipped sensor order matches the positive-stride table views
    is_live = live_traces(tau_f, skip)
    data = _window(tau_f, plan, trace_filter, is_live)
    live = torch.nonzero(is_live).flatten()
    out = torch.zeros(b, n_vox, dtype=data.dtype, device=tau.device)
    if live.numel() == 0:
        return out.reshape(b, *plan.shape)
    kview = plan.view(plan.k_table)
    wview = plan.view(plan.w_table) if plan.w_table is not None else None
    step = max(1, chunk_elements // max(1, n_vox * b))  # sensors per step
    rows = max(1, step // w)  # whole rows per step (one row at least)
    is_live = is_live.reshape(h, w)
    grid_data = data.reshape(b, h, w, -1)
    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        cols = torch.nonzero(is_live[r0:r1].any(0)).flatten()
        if cols.numel() == 0:
            continue
        c0, c1 = int(cols[0]), int(cols[-1]) + 1
        if bool(is_live[r0:r1, c0:c1].all()):
            # a box of live sensors (whole rows, or every row's same run of columns): its
            # indices are a strided view of the table, not looked up sensor by sensor; a row
            # longer than a step is cut into runs of ``step`` columns
            for b0 in range(c0, c1, step):
                b1 = min(c1, b0 + step)
                _bp_box(out, grid_data[:, r0:r1, b0:b1], kview[r0:r1, b0:b1],
                        wview[r0:r1, b0:b1] if wview is not None else None, plan.shape)
            continue
        # scattered live sensors: their indices looked up, ``step`` at a time
        block = live[(live >= r0 * w) & (live < r1 * w)]
        for i in range(0, block.numel(), step):
            sel = block[i:i + step]
            cy, cx = sel // w, sel % w
            _add_gathered(out, data[:, sel], kview[cy, cx].reshape(cy.numel(), n_vox),
                          None if wview is None else
                          wview[cy, cx].reshape(cy.numel(), n_vox))
    return out.reshape(b, *plan.shape)


PAIR_CHUNK = 1 << 18  # terms per step of the pairs' kernel: its buffers stay in cache


def _pair_traces(tau: torch.Tensor, plan: _Plan, trace_filter, live: torch.Tensor
                 ) -> torch.Tensor:
    """``(B, T, Lh, Lw, H, W) -> (L, B, S, T' + 2)``: each laser's traces in the plan's bin
    window, a zero bin at each end (where paths outside the window land); one copy
    (:func:`_time_last`; ``live`` ``(L, S)``)."""
    b, t, lh, lw, h, w = tau.shape
    rows = tau.reshape(b, t, lh * lw, h * w).permute(2, 0, 3, 1)  # (L, B, S, T)
    return _time_last(rows, plan, 1, 1, trace_filter, live[:, None])


LEGS_CACHED = 1 << 25  # sensor x voxel terms up to which a plan keeps the sensors' legs


def _sensor_legs(plan: _Plan, rows: torch.Tensor, dtype, keep: bool = True):
    """``(sensor leg / delta_t, weight factor or None)`` of the sensors ``rows`` (flattened
    indices, ascending) to every voxel, ``(len(rows), V)`` each: float64 paths (bins to the bin),
    weights in ``dtype``. With ``keep`` (several lasers: every laser reads them again) and up
    to :data:`LEGS_CACHED` terms the plan keeps every sensor's (12 bytes a term in float32)
    and a run of consecutive sensors is a view of them."""
    h, w = plan.scan.grid_shape
    n_s, n_vox = h * w, math.prod(plan.shape)
    key = str(dtype)
    if keep and key not in plan._legs and n_s * n_vox <= LEGS_CACHED:
        plan._legs[key] = _sensor_legs_of(plan, torch.arange(n_s, device=rows.device), dtype)
    if key not in plan._legs:
        return _sensor_legs_of(plan, rows, dtype)
    a_s, g_s = plan._legs[key]
    i0, m = int(rows[0]), rows.numel()
    if int(rows[-1]) - i0 + 1 == m:  # consecutive: views
        return a_s[i0:i0 + m], None if g_s is None else g_s[i0:i0 + m]
    return a_s[rows], None if g_s is None else g_s[rows]


def _leg_weight(r: torch.Tensor, plan: _Plan) -> torch.Tensor:
    """One leg's factor ``r^a (r / z)^c`` of the weight (:func:`_weight_powers`: ``a`` in
    {-2, 0, 1, 2}, ``c`` in {0, 1}), as products rather than powers."""
    a = plan.a
    g = r * r if a == 2 else r if a == 1 else 1.0 / (r * r) if a == -2 else torch.ones_like(r)
    return g * (r / plan.z_v) if plan.c else g


def _sensor_legs_of(plan: _Plan, rows: torch.Tensor, dtype):
    h, w = plan.scan.grid_shape
    j = h * w - 1 - rows  # the lattice tables' flipped sensor order
    r = plan.view(plan.r_s)[j // w, j % w].reshape(rows.numel(), -1)
    g = _leg_weight(r, plan).to(dtype) if plan.a != 0 or plan.c != 0 else None
    return r / plan.scan.delta_t, g


def _bp_pairs(traces: torch.Tensor, plan: _Plan, lasers: torch.Tensor,
              upper: bool | None, chunk_elements: int, live: torch.Tensor) -> torch.Tensor:
    """Back-projection over laser-sensor pairs on the lattice: ``traces`` ``(L, B, S, T' +
    2)`` (:func:`_pair_traces`) of the lasers at ``lasers`` ``(L, 3)`` -> ``(B, V)``; only
    the pairs ``live`` ``(L, S)`` marks (:func:`live_traces`) are back-projected.

    Each laser's leg to every voxel is computed once, each sensor's comes from the plan's
    lattice table, and a term's bin is ``floor((r_l + r_s - t0) / dt)`` (the bin that
    contains its path, as the forward model's). The weight ``(r_l r_s)^a ((r_l / z)(r_s /
    z))^c`` factors into a laser part, applied once per voxel after the sum over sensors,
    and a sensor part. ``upper``: on a reciprocal grid, the pairs folded
    (:func:`fold_reciprocal`), laser ``i`` takes the sensors ``s <= i`` only. The bins,
    their integer copies and the gathered values live in buffers of about
    :data:`PAIR_CHUNK` terms, reused from step to step (fresh tensors of tens of MB cost
    more in page faults than the arithmetic); under autograd the gathered values are fresh
    tensors, the gather's backward a scatter.
    """
    n_l, b, n_s = traces.shape[:3]
    n_vox = math.prod(plan.shape)
    dev, dt = traces.device, plan.scan.delta_t
    out = torch.zeros(b, n_vox, dtype=traces.dtype, device=dev)
    if n_s == 0 or n_vox == 0:
        return out
    grad = torch.is_grad_enabled() and traces.requires_grad
    pts = plan.vox.points().reshape(-1, 3).to(dev)
    rows = max(1, min(chunk_elements, PAIR_CHUNK) // max(1, n_vox * b))
    kf = torch.empty(rows, n_vox, dtype=torch.float64, device=dev)
    ki = torch.empty(rows, n_vox, dtype=torch.int64, device=dev)
    buf = torch.empty(b, rows, n_vox, dtype=traces.dtype, device=dev)
    buf_acc = torch.empty(b, n_vox, dtype=traces.dtype, device=dev)
    top = float(plan.n_win + 1)
    for li in range(n_l):
        sel = live[li]
        if upper:
            sel = sel.clone()
            sel[li + 1:] = False  # the sensors s <= laser i
        idx = torch.nonzero(sel).flatten()
        if idx.numel() == 0:
            continue
        r_l = (pts - lasers[li].to(pts)).norm(dim=-1)  # (V,)
        lead = (r_l - plan.t0) / dt + 1.0  # the window's first bin is bin 1 of the traces
        acc = torch.zeros(b, n_vox, dtype=traces.dtype, device=dev) if grad else \
            buf_acc.zero_()
        for i in range(0, idx.numel(), rows):
            part = idx[i:i + rows]
            m = part.numel()
            a_s, g_s = _sensor_legs(plan, part, traces.real.dtype, n_l > 1)
            k = kf[:m]
            torch.add(a_s, lead, out=k)
            if not plan.inside:
                k.clamp_(0.0, top)
            # > -1: the integer copy truncates towards 0, as floor does (under autograd a
            # fresh copy: the gather's backward keeps its index)
            index = (k.long() if grad else ki[:m].copy_(k)).expand(b, m, n_vox)
            j0 = int(part[0])
            src = traces[li].narrow(1, j0, m) if int(part[-1]) - j0 + 1 == m else \
                traces[li][:, part]
            if grad:
                vals = src.gather(2, index)
            else:
                vals = torch.gather(src, 2, index, out=buf[:, :m])
            if g_s is not None:
                vals = vals * g_s if grad else vals.mul_(g_s)
            acc = acc + vals.sum(1) if grad else acc.add_(vals.sum(1))
        if plan.a != 0 or plan.c != 0:
            f_l = _leg_weight(r_l, plan).to(traces.real.dtype)
            acc = acc * f_l if grad else acc.mul_(f_l)
        out = out + acc if grad else out.add_(acc)
        if n_l > 1:
            report(li + 1, n_l, "lasers back-projected")
    return out


def _bp_generic(tau: torch.Tensor, plan: _Plan, laser: torch.Tensor | None,
                chunk_elements: int, skip: bool, trace_filter=None) -> torch.Tensor:
    """General back-projection of one ``(B, T, H, W)`` block: any grids."""
    b = tau.shape[0]
    scan = plan.scan
    n_vox = math.prod(plan.shape)
    is_live = live_traces(tau, skip)
    data = _window(tau, plan, trace_filter, is_live)
    live = torch.nonzero(is_live).flatten()
    out = torch.zeros(b, n_vox, dtype=data.dtype, device=tau.device)
    pts = plan.vox.to(device=tau.device).points().reshape(-1, 3)
    s_all = scan.sensor_grid.reshape(-1, 3).to(tau.device)
    r_l = None if laser is None else (pts - laser.to(pts)).norm(dim=-1)[None]
    z_v = pts[:, 2][None]
    step = max(1, chunk_elements // max(1, n_vox * b))
    for i in range(0, live.numel(), step):
        p = live[i:i + step]
        r_s = torch.cdist(s_all[p], pts)
        rl = r_s if r_l is None else r_l
        kf = torch.floor((rl + r_s - plan.t0) / scan.delta_t)
        k = torch.where((kf >= 0) & (kf < plan.n_win), kf, torch.full_like(kf, plan.n_win))
        wgt = None
        if plan.a != 0 or plan.c != 0:
            wgt = (rl * r_s) ** plan.a * (rl * r_s / z_v ** 2) ** plan.c
        _add_gathered(out, data[:, p], k.long(), wgt)
    return out.reshape(b, *plan.shape)


def _run(tau: torch.Tensor, plan: _Plan, chunk_elements: int, skip: bool,
         folded: bool = False, trace_filter=None) -> torch.Tensor:
    scan = plan.scan
    if tau.is_complex():  # the phasor field (baselines.phasor): check its real view
        scan.check(tau.real)
    else:
        tau = scan.check(tau)
    fn = _bp_lattice if plan.lattice else _bp_generic
    if scan.kind == "confocal":
        return fn(tau, plan, None, chunk_elements, skip, trace_filter)
    lasers = scan.lasers()
    if scan.kind == "single_laser":
        return fn(tau, plan, lasers[0], chunk_elements, skip, trace_filter)
    if plan.lattice:
        return _bp_exhaustive(tau, plan, lasers, chunk_elements, skip, folded, trace_filter)
    lh, lw = scan.laser_shape
    out = None
    for li in range(lh * lw):
        block = tau[:, :, li // lw, li % lw]
        if not skip or bool((block != 0).any()):  # a laser without counts is skipped
            part = fn(block, plan, lasers[li], chunk_elements, skip, trace_filter)
            out = part if out is None else out + part
        report(li + 1, lh * lw, "lasers back-projected")
    if out is None:
        dtype = tau.dtype if trace_filter is None else \
            trace_filter(tau.new_zeros(1, tau.shape[1])).dtype
        out = torch.zeros(tau.shape[0], *plan.shape, dtype=dtype, device=tau.device)
    return out


def reciprocal_grid(scan: Scan) -> bool:
    """Whether an exhaustive scan's lasers lie on its sensors' own spots, in the same order
    (the laser grid is the sensor grid): a pair and its reciprocal then share their paths."""
    return scan.kind == "exhaustive" and tuple(scan.laser_shape) == tuple(scan.grid_shape) \
        and torch.equal(scan.laser_grid, scan.sensor_grid)


def fold_reciprocal(tau: torch.Tensor) -> torch.Tensor:
    """``(B, T, L, L', H, W)`` exhaustive traces on a reciprocal grid (:func:`reciprocal_grid`)
    -> the same shape, each pair ``(l, s)`` with ``s < l`` (flattened indices) holding its own
    and its reciprocal's traces added, the diagonal as it was, ``s > l`` zero: a linear map
    after which back-projecting the pairs ``s <= l`` is back-projecting every pair."""
    b, t = tau.shape[:2]
    n = math.prod(tau.shape[2:4])
    m = tau.reshape(b, t, n, n)
    folded = m + m.transpose(-1, -2)  # one pass; then in place: the diagonal, the zeros
    folded.diagonal(dim1=-2, dim2=-1).copy_(m.diagonal(dim1=-2, dim2=-1))
    return folded.tril_().reshape(tau.shape)


def _bp_exhaustive(tau: torch.Tensor, plan: _Plan, lasers: torch.Tensor, chunk_elements: int,
                   skip: bool, folded: bool = False, trace_filter=None) -> torch.Tensor:
    """Exhaustive back-projection on the lattice (:func:`_bp_pairs`; a single laser's block is
    the capture of one laser), the pairs without counts skipped. Where the lasers lie on
    the sensors' own spots, a pair and its reciprocal (laser and sensor swapped) have the same
    path to every voxel and the same weight, so their traces are added
    (:func:`fold_reciprocal`, unless ``folded`` says they are) and each unordered pair is
    back-projected once: half the terms."""
    same = reciprocal_grid(plan.scan)
    if same and not folded:
        tau = fold_reciprocal(tau)
    live = live_traces(tau, skip).reshape(math.prod(tau.shape[2:4]), -1)  # (L, S)
    out = _bp_pairs(_pair_traces(tau, plan, trace_filter, live), plan, lasers, same or None,
                    chunk_elements, live)
    return out.reshape(tau.shape[0], *plan.shape)


def backproject(tau: torch.Tensor, scan: Scan, voxels: VoxelGrid, *, weighting: str = "none",
                wall_cosines: bool = False, chunk_elements: int = 1 << 20,
                skip_empty: bool = True, trace_filter=None) -> torch.Tensor:
    """Back-project a transient onto a voxel grid (Velten et al. 2012).

    Parameters
    ----------
    tau : torch.Tensor
        ``(B, T, H, W)`` (confocal, single laser) or ``(B, T, Lh, Lw, H, W)`` (exhaustive),
        any floating dtype and device.
    scan : Scan
        The capture's geometry.
    voxels : VoxelGrid
        Voxel centres ``(Z, Y, X)``, all at z > 0.
    weighting : {'none', 'diffuse', 'retroreflective', 'adjoint'}
        Per-term weight (module docstring).
    wall_cosines : bool
        Compensate the wall's Lambertian cosines.
    chunk_elements : int
        Bound on the ``pairs x voxels`` terms held at once.
    skip_empty : bool
        Skip scan points whose traces are zero in every batch item (no effect on the result).
    trace_filter : callable, optional
        A linear map of ``(n, T)`` traces along time (``(n, T)`` out, real or complex)
        applied to every trace before back-projecting, where the traces are laid out
        time-last (:class:`BackProjection`); e.g. the phasor field's wavelet.

    Returns
    -------
    torch.Tensor
        ``(B, Z, Y, X)`` volume in ``tau``'s dtype.
    """
    plan = _Plan(scan, voxels, weighting, wall_cosines, tau.device)
    return _run(tau, plan, chunk_elements, skip_empty and not tau.requires_grad,
                trace_filter=trace_filter)


class BackProjection(nn.Module):
    """:func:`backproject` as a module; the geometry tables are computed once.

    Parameters are those of :func:`backproject`. ``forward(tau)`` returns ``(B, Z, Y, X)``;
    ``forward(tau, folded=True)`` takes traces already folded (:func:`fold_reciprocal`: a
    caller that filters the traces, as :class:`baselines.phasor.PhasorBackProjection`, folds
    the real ones and filters half as many); ``forward(tau, trace_filter=f)`` back-projects
    every trace filtered along time by ``f``, a linear map of ``(n, T)`` traces (the phasor
    field's wavelet), applied where the traces are laid out time-last for the gathers
    (one copy fewer than filtering ``tau`` first; traces without counts are left out).
    """

    def __init__(self, scan: Scan, voxels: VoxelGrid, *, weighting: str = "none",
                 wall_cosines: bool = False, chunk_elements: int = 1 << 20,
                 skip_empty: bool = True):
        super().__init__()
        self.scan, self.voxels = scan, voxels
        self.weighting, self.wall_cosines = weighting, wall_cosines
        self.chunk_elements, self.skip_empty = chunk_elements, skip_empty
        _weight_powers(weighting, wall_cosines)
        self._plans: dict = {}
        self._crop = time_crop_enabled()  # plans are made later, as the module was built

    def _plan(self, device) -> _Plan:
        key = str(device)
        if key not in self._plans:
            with time_crop(self._crop):
                self._plans[key] = _Plan(self.scan, self.voxels, self.weighting,
                                         self.wall_cosines, device)
        return self._plans[key]

    def forward(self, tau: torch.Tensor, folded: bool = False,
                trace_filter=None) -> torch.Tensor:
        """``folded``: ``tau`` is already :func:`fold_reciprocal`'s (an exhaustive scan on a
        reciprocal grid, :func:`reciprocal_grid`), so it is not folded again;
        ``trace_filter``: a map of ``(n, T)`` traces along time applied to every trace first
        (class docstring)."""
        if folded and not reciprocal_grid(self.scan):
            raise ValueError("folded: only an exhaustive scan whose laser grid is its sensor "
                             "grid has reciprocal pairs to fold")
        return _run(tau, self._plan(tau.device), self.chunk_elements,
                    self.skip_empty and not tau.requires_grad, folded, trace_filter)


class FilteredBackProjection(nn.Module):
    """Back-projection followed by a volume filter (:func:`baselines.filters.filter_volume`):
    ``forward(tau (B, T, ...)) -> (B, Z, Y, X)``.

    Parameters
    ----------
    scan, voxels : as :class:`BackProjection`
    filter : {'laplacian_z', 'laplacian', 'log'}
    sigma : float
        Width of the LoG's Gaussian (voxels).
    **bp_kwargs
        :class:`BackProjection` options (``weighting``: the attenuation compensation).
    """

    def __init__(self, scan: Scan, voxels: VoxelGrid, *, filter: str = "laplacian",
                 sigma: float = 1.0, **bp_kwargs):
        super().__init__()
        from baselines.filters import VOLUME_FILTERS

        if filter not in VOLUME_FILTERS:
            raise ValueError(f"filter: expected one of {VOLUME_FILTERS}, got {filter!r}")
        self.voxels, self.filter, self.sigma = voxels, filter, float(sigma)
        self.bp = BackProjection(scan, voxels, **bp_kwargs)

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        from baselines.filters import filter_volume

        return filter_volume(self.bp(tau), self.filter, self.sigma)


def build_bp(scan: Scan, z_range, *, depth_planes, radiometry, xy_upsample,
             weighting, wall_cosines, skip_empty) -> BackProjection:
    """The ``bp`` entry of :mod:`baselines.registry`: plain back-projection on voxels under
    the scan."""
    return BackProjection(scan, voxels_for(scan, z_range, depth_planes, xy_upsample),
                          weighting=weighting, wall_cosines=wall_cosines,
                          skip_empty=skip_empty)


def build_fbp(scan: Scan, z_range, *, depth_planes, radiometry, xy_upsample, filter, sigma,
              wall_cosines, skip_empty) -> FilteredBackProjection:
    """The ``fbp`` entry of :mod:`baselines.registry`: back-projection compensating the
    ``radiometry``'s fall-off, then a Laplacian / LoG volume filter."""
    return FilteredBackProjection(scan, voxels_for(scan, z_range, depth_planes, xy_upsample),
                                  filter=filter, sigma=sigma, weighting=radiometry,
                                  wall_cosines=wall_cosines, skip_empty=skip_empty)
