"""Depth refined at the peak of a finer light-cone transform near a model's own depth.

A model's depth is a soft argmax over its depth slabs (:class:`~nlosnet.models.unet.
MapsHead`), and its sub-slab position is whatever the softmax weights average to: on
fronto-parallel planes the shipped models come back a few millimetres deep, where the LCT
of the same transient peaks at the right depth (docs/concepts.md, "Depth refined at the
LCT's peak"). :func:`local_peak_depth` moves each pixel's depth to the peak of its
profile within a window of the model's own depth (a three-point parabola through the best
cell of the LCT's grid and its neighbours), so the model picks the surface and the physics
places it; :class:`PeakRefine` computes that profile with a finer LCT (O'Toole, Lindell and
Wetzstein, "Confocal non-line-of-sight imaging based on the light-cone transform", Nature
555, 2018) than the model's own.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from nlosnet.geometry import CaptureGeometry
from nlosnet.models.normalise import bin_sum, early_bins, subtract_background


def check_refine(refine) -> float:
    """``refine`` (the depth window in m of :class:`PeakRefine`; 0 = off) as a float, or a
    ValueError naming the option."""
    if isinstance(refine, bool) or not isinstance(refine, (int, float)) or not refine >= 0:
        raise ValueError(f"refine: expected a depth window >= 0 m (0 = off), got {refine!r}")
    return float(refine)


def check_lateral(lateral, n_points: int) -> int:
    """``refine_lateral`` (the scan points per side of :class:`PeakRefine`'s blocks) as an
    int dividing ``n_points``, or a ValueError naming the option."""
    if isinstance(lateral, bool) or not isinstance(lateral, int) or lateral < 1 \
            or n_points % lateral:
        raise ValueError(f"refine_lateral: expected an integer >= 1 that divides the scan's "
                         f"{n_points} points, got {lateral!r}")
    return lateral


def _share_of_strongest(option: str, value) -> float:
    """``value`` of ``option``, a share of a pixel's strongest return (0 = off), as a float in
    ``[0, 1)``, or a ValueError naming the option."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < 1:
        raise ValueError(f"{option}: expected a share of the strongest return in [0, 1) "
                         f"(0 = off), got {value!r}")
    return float(value)


def check_fallback(fallback) -> float:
    """``refine_fallback`` (the share of a pixel's strongest return below which
    :func:`local_peak_depth` leaves the model's window; 0 = never) as a float in ``[0, 1)``,
    or a ValueError naming the option."""
    return _share_of_strongest("refine_fallback", fallback)


def check_climb(climb) -> float:
    """``refine_climb`` (the share of a pixel's strongest return that the profile past the
    other end of :func:`local_peak_depth`'s window may hold where the window climbs to that
    return; 0 = never) as a float in ``[0, 1)``, or a ValueError naming the option."""
    return _share_of_strongest("refine_climb", climb)


def check_band(band) -> float:
    """``refine_band`` (the share of the v axis' frequencies :class:`PeakRefine`'s LCT keeps;
    1 = all, :class:`baselines.lct.LCT`'s ``band``) as a float in ``(0, 1]``, or a ValueError
    naming the option."""
    if isinstance(band, bool) or not isinstance(band, (int, float)) or not 0 < band <= 1:
        raise ValueError(f"refine_band: expected a share of the LCT's frequencies along v "
                         f"in (0, 1] (1 = all), got {band!r}")
    return float(band)


def local_peak_depth(depth: torch.Tensor, volume: torch.Tensor, v: torch.Tensor,
                     window: float, fallback: float = 0.0, climb: float = 0.0) -> torch.Tensor:
    """Each pixel's depth moved to the peak of ``volume`` within ``window`` of it.

    Parameters
    ----------
    depth : torch.Tensor
        ``(B, 1, H, W)`` depths (m), ``> 0``.
    volume : torch.Tensor
        ``(B, K, H, W)``, ``>= 0``: each pixel's profile on the cells ``v``.
    v : torch.Tensor
        ``(K,)`` equally spaced cell centres in squared depth ``d^2`` (m^2), ``K >= 3``:
        the light-cone transform's own grid (:attr:`baselines.lct.LCT.v_centres`).
    window : float
        Depth (m) either side of ``depth`` in which the peak is looked for.
    fallback : float
        In ``[0, 1)``. Where the largest value within the window is below ``fallback``
        times the pixel's largest value anywhere on ``v`` (no surface answers near the
        model's depth: a depth hedged between two surfaces, as in front of an occluded
        plane), the peak is looked for over the whole profile instead. 0: never.
    climb : float
        In ``[0, 1)``. Where the window's best cell is at one of its ends with the profile
        still rising past it, the pixel's strongest value lies beyond that end, and the
        profile beyond the window's other end holds less than ``climb`` times that value
        (one surface, out of the window's reach: an object's edge pixel whose model depth
        is pulled towards the empty background), the peak is that strongest value. 0: never.

    Returns
    -------
    torch.Tensor
        ``(B, 1, H, W)``: the depth of the largest value among the cells within the window,
        moved by the vertex of the parabola through it and its two neighbours (at most half a
        cell), the parabola fitted in ``d^2`` where the cells are equally spaced. Where the
        best cell is at either end of ``v`` or the parabola opens upwards, that cell's depth;
        where no cell of the window holds a positive value, ``depth`` itself.
    """
    k = int(volume.shape[1])  # a Python int: a constant in an export, no shape arithmetic
    if v.numel() != k or k < 3:
        raise ValueError(f"v: expected {k} >= 3 cells (the volume's), got {v.numel()}")
    if not window > 0:
        raise ValueError(f"window: expected > 0 m, got {window}")
    v = v.to(depth.dtype)
    v0, dv = v[0], v[1] - v[0]
    d_hi = float(v[-1].sqrt()) + window  # the widest the window gets, in cells
    half = max(1, int(math.ceil(2 * d_hi * window / float(dv))))
    # the cells last, (B, H, W, K): a view here; in onnxruntime the reductions and gathers
    # along the last axis are several times faster than along the second (1.6 against 0.3
    # ms for the whole profile's argmax at 64 x 64)
    vol, d = volume.permute(0, 2, 3, 1), depth.permute(0, 2, 3, 1)  # (B, H, W, K), (.., 1)
    near = torch.round((d * d - v0) / dv).clamp(0, k - 1).long()  # (B, H, W, 1)
    offs = torch.arange(-half, half + 1, device=depth.device)
    cand = (near + offs).clamp(0, k - 1)  # (B, H, W, 2 half + 1)
    v_cand = v0 + cand.to(depth.dtype) * dv  # v[cand] on the uniform grid, without a gather
    inside = (v_cand.clamp_min(0).sqrt() - d).abs() <= window
    vals = torch.where(inside, vol.gather(-1, cand), -1.0)
    best = cand.gather(-1, vals.argmax(-1, keepdim=True))  # (B, H, W, 1)
    if climb > 0 or fallback > 0:  # the profile's strongest cell: one pass, its value gathered
        arg = vol.argmax(-1, keepdim=True)
        top = vol.gather(-1, arg)
    if climb > 0:  # one surface beyond the window's end, nothing past its other end
        lo = torch.where(inside, cand, k).amin(-1, keepdim=True)  # the window's ends
        hi = torch.where(inside, cand, -1).amax(-1, keepdim=True)
        at = vol.gather(-1, best)
        nearer = (best == lo) & (arg < lo) & (vol.gather(-1, (best - 1).clamp_min(0)) > at)
        deeper = (best == hi) & (arg > hi) & (vol.gather(-1, (best + 1).clamp_max(k - 1)) > at)
        # the largest value past the end away from the climb: the cells past hi where it
        # climbs nearer (s = 1), before lo otherwise (s = -1), as a 0 / 1 weight on the
        # profile (vol >= 0): s c - t is a whole number, > 0 on that side (in onnxruntime a
        # clip and a product cost less than comparisons, casts and selects over the profile)
        s = torch.where(nearer, 1.0, -1.0).to(vol.dtype)  # (B, H, W, 1)
        t = torch.where(nearer, hi, -lo).to(vol.dtype)
        side = (s * torch.arange(k, device=depth.device, dtype=vol.dtype) - t).clamp(0, 1)
        rest = (vol * side).amax(-1, keepdim=True)
        best = torch.where((nearer | deeper) & (rest < climb * top), arg, best)
    if fallback > 0:  # no return near the model's depth: the profile's strongest cell
        weak = vals.amax(-1, keepdim=True) < fallback * top
        best = torch.where(weak, arg, best)
    below = vol.gather(-1, (best - 1).clamp_min(0))
    peak = vol.gather(-1, best)
    above = vol.gather(-1, (best + 1).clamp_max(k - 1))
    curv = below - 2 * peak + above
    inner = (best > 0) & (best < k - 1) & (curv < 0)
    shift = torch.where(inner, 0.5 * (below - above) / torch.where(inner, curv, -1.0), 0.0)
    v_peak = v0 + (best.to(depth.dtype) + shift.clamp(-0.5, 0.5)) * dv
    return torch.where(peak > 0, v_peak.clamp_min(0).sqrt(), d).permute(0, 3, 1, 2)


def bilinear_matrix(n: int, r: int) -> torch.Tensor:
    """``(r n, n)`` float32: linear interpolation from ``n`` block centres onto the ``r n``
    points they cover, as ``torch.nn.functional.interpolate(..., scale_factor=r,
    mode='bilinear', align_corners=False)`` does along one axis (a point beyond the first
    or last centre takes that block's value)."""
    src = ((torch.arange(r * n, dtype=torch.float64) + 0.5) / r - 0.5).clamp_min(0)
    i0 = src.floor().long().clamp_max(n - 1)
    i1 = (i0 + 1).clamp_max(n - 1)
    w1 = src - i0
    mat = torch.zeros(r * n, n, dtype=torch.float64)
    rows = torch.arange(r * n)
    mat.index_put_((rows, i0), 1 - w1, accumulate=True)
    mat.index_put_((rows, i1), w1, accumulate=True)
    return mat.float()


def depth_slope(depth: torch.Tensor, pitch: float) -> torch.Tensor:
    """How steep a depth map is at each pixel, next to its flatter side: ``(B, 1, H, W) ->
    (B, 1, H, W)``, along each wall axis the smaller of the two one-sided differences with
    the neighbours (the one there is at the scan's border), the larger of the two axes, over
    the scan pitch ``pitch`` (m). 0 for a surface parallel to the wall, its edges included
    (a pixel at the edge of a flat plane has a flat side), ``tan(a)`` on a plane tilted by
    ``a``."""
    def steep(dx: torch.Tensor, dim: int) -> torch.Tensor:  # (W - 1) diffs -> (W) pixels
        first, last = dx.narrow(dim, 0, 1), dx.narrow(dim, int(dx.shape[dim]) - 1, 1)
        before, after = torch.cat([first, dx], dim), torch.cat([dx, last], dim)
        return torch.minimum(before.abs(), after.abs())

    gx = steep(depth[..., 1:] - depth[..., :-1], -1)
    gy = steep(depth[..., 1:, :] - depth[..., :-1, :], -2)
    return torch.maximum(gx, gy) / pitch


class PeakRefine(nn.Module):
    """A model's depth refined at the peak of a finer LCT near it (:func:`local_peak_depth`).

    ``forward(depth (B, 1, H, W), tau (B, T, H, W)) -> (B, 1, H, W)``. The transient's
    background (its first bins, as the models measure it) is subtracted, ``time_binning``
    bins are summed and ``lateral`` x ``lateral`` scan points averaged, and the Wiener LCT
    (:class:`baselines.lct.LCT`, ``oversample`` cells per bin along its squared-distance
    axis) gives the magnitude of the volume on its own grid (:meth:`~baselines.lct.LCT.
    forward_v`), the blocks' profiles interpolated bilinearly onto their points (each
    block's profile taken as is for its points cost 1.1-1.4 % of the 64 x 64 model's pooled
    validation RMSE at ``lateral = 2``, bilinear 0.1-0.4 %). Each pixel's depth moves to
    that profile's peak within ``window`` (m) of the model's depth, and the move is kept
    where the refined depth map is flat (:func:`depth_slope` at most ``max_slope``) or where
    it is short (at most ``near`` m): the LCT places a surface parallel to the wall at the
    bin floor, while on a tilted or curved surface, seen through the wall's limited aperture,
    its peak may lie off the surface by up to a few centimetres, where a model trained on
    such surfaces does better; within ``near`` of the model's depth the peak is trusted on
    any surface. With ``fallback`` > 0, a pixel whose window holds less than that share of
    its profile's strongest return looks for the peak over the whole profile (the model's
    depth hedged between two surfaces lies where neither answers; the same gate then
    applies). With ``climb`` > 0, a pixel whose window lies on the rising flank of its
    strongest return, past the window's end, takes that return where the profile past the
    other end holds less than that share of it (one surface out of reach: an object's edge
    pixel pulled deep by the empty background; the same gate then applies). With ``band``
    below 1, the LCT keeps only that share of its frequencies along
    its squared-distance axis (:class:`baselines.lct.LCT`'s ``band``): its grid has 2 cells
    per bin, so the upper half of the band carries little of the signal, and each
    frequency dropped is a share of the LCT's products saved. Parameter-free: a model option
    at inference (``LCTNet(refine=window)``), never seen in training.

    The defaults and why (docs/concepts.md, "Depth refined at the LCT's peak"): 2-bin sums
    with 2 cells per bin (the grid is uniform in ``d^2``, so with one cell per bin of 2 cm
    a cell spans 1.6 cm of depth at 0.4 m and near planes come back up to 5 mm short; the
    model's own 4-bin LCT leaves up to 4 mm), every scan point (``lateral = 2`` costs a
    quarter and leaves a mean RMSE of 3.4-4.5 mm on planes where 1 leaves 1.8-3.2), a 4 cm
    window (at the edges of a plate the models' depth is off by 2 cm and more), a slope
    bound of 0.05 (a plane tilted by under 3 degrees) and short moves of at most 7.5 mm kept
    on any surface (longer ones off flat surfaces cost validation RMSE); ``fallback`` and
    ``climb`` off (the shipped models set them by ``refine_fallback`` and ``refine_climb``,
    chosen per model on validation);
    ``band`` 1 (the shipped models set it by ``refine_band``, chosen per model on validation
    for speed: docs/concepts.md, "Depth refined at the LCT's peak").
    """

    def __init__(self, geometry: CaptureGeometry, window: float = 0.04,
                 time_binning: int = 2, oversample: float = 2.0, lateral: int = 1,
                 snr: float = 10.0, max_slope: float = 0.05, near: float = 0.0075,
                 fallback: float = 0.0, band: float = 1.0, climb: float = 0.0):
        super().__init__()
        from baselines.geometry import Scan
        from baselines.lct import LCT

        g = geometry
        self.window, self.binning = float(window), int(time_binning)
        self.lateral = check_lateral(lateral, g.n_points)
        if not self.window > 0:
            raise ValueError(f"refine: expected a window > 0 m, got {window}")
        if self.binning < 1 or g.n_bins % self.binning:
            raise ValueError(f"refine time_binning: {time_binning} does not divide "
                             f"n_bins = {g.n_bins}")
        scan = Scan.confocal_wall(g.wall_size, g.n_points // self.lateral,
                                  g.n_bins // self.binning, g.delta_t * self.binning,
                                  g.t_start)
        self.lct = LCT(scan, (g.z_min, g.z_max), z=torch.tensor([g.z_min, g.z_max]),
                       snr=snr, oversample=oversample, band=check_band(band))
        # (its depth planes go unused)
        n = g.n_points // self.lateral  # the blocks' profiles up to the points, per axis
        self.register_buffer("upsample", bilinear_matrix(n, self.lateral)
                             if self.lateral > 1 else None, persistent=False)
        self.k_bg = early_bins(g)
        self.max_slope, self.pitch = float(max_slope), g.wall_size / g.n_points
        self.near = float(near)
        self.fallback = check_fallback(fallback)
        self.climb = check_climb(climb)
        if not 0 <= self.near <= self.window:
            raise ValueError(f"refine near: expected 0 <= near <= window = {window} m, "
                             f"got {near}")

    def profile(self, tau: torch.Tensor) -> torch.Tensor:
        """``(B, T, H, W) -> (B, M, H, W)``: the magnitude of the LCT volume of the
        background-subtracted ``time_binning``-bin sums on its grid
        :attr:`baselines.lct.LCT.v_centres` (with ``lateral`` > 1, the blocks' profiles
        interpolated bilinearly between the blocks' centres onto their points). Not scaled:
        the peak search depends on a profile only up to a positive factor (argmaxes, shares
        of the strongest return, the parabola's vertex), so the transient is not divided by
        its mean (three passes over the full transient saved)."""
        x = bin_sum(subtract_background(tau, self.k_bg), self.binning)
        if self.lateral == 1:
            return self.lct.forward_v(x).abs()
        vol = self.lct.forward_v(F.avg_pool2d(x, self.lateral)).abs()  # (B, M, h, w)
        # bilinear as two matrix products on the cells-last layout that local_peak_depth
        # reads (in onnxruntime faster than Resize, and no transpose of the full profile)
        up = self.upsample.to(vol.dtype)  # (H, h), the same along both axes
        (big, n), m = (int(d) for d in up.shape), int(vol.shape[1])  # constants in an export
        cl = up @ vol.permute(0, 2, 3, 1).reshape(-1, n, m)  # along W: (B h, W, M)
        cl = up @ cl.reshape(-1, n, big * m)  # along H: (B, H, W M)
        return cl.reshape(-1, big, big, m).permute(0, 3, 1, 2)  # a view, (B, M, H, W)

    def forward(self, depth: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        refined = local_peak_depth(depth, self.profile(tau), self.lct.v_centres, self.window,
                                   self.fallback, self.climb)
        keep = (depth_slope(refined, self.pitch) <= self.max_slope) | (
            (refined - depth).abs() <= self.near)
        return torch.where(keep, refined, depth)
