"""Physics-informed models built on the differentiable layers of :mod:`baselines`.

- :class:`LCTNet`: learned temporal features of the transient -> the light-cone transform
  (:class:`baselines.lct.LCT`, per feature channel) -> depth planes as channels -> a 2-D
  U-Net (the learned feature embedding of Chen et al., "Learned feature embeddings for
  non-line-of-sight imaging and recognition", ACM TOG 39(6), 2020).
- :class:`UnrolledLCT`: ``K`` iterations that alternate a data-consistency gradient step
  with the light-cone forward model and its exact adjoint (``LCT.A``, ``LCT.A_adjoint``) and a
  small learned regulariser on the volume (depth planes as channels), then a 2-D U-Net
  (proximal-gradient unrolling, Gregor & LeCun, ICML 2010; the LCT model of O'Toole et al.,
  Nature 555, 2018).

Both subtract each point's background (measured on the bins before the hidden volume can
answer), run the LCT on the transient scaled by its mean count (linear, so the LCT keeps its
meaning; the log-compressed counts feed only the learned layers), bin time by
``time_binning`` before the LCT (its FFTs are the cost of a step on a CPU), give the U-Net
each point's depth profile scaled to a unit peak plus its log brightness
(:func:`~nlosnet.models.unet.point_profiles`: a far surface is 1/z^4 dimmer than a near one
but its profile peaks as clearly) and the transient's own per-point features
(:class:`TemporalEncoder`), and start the depth soft argmax at the LCT's peak (the profile
added to the plane logits with a learned gain, :func:`~nlosnet.models.unet.add_evidence`).
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F
from torch import nn

from nlosnet.geometry import CaptureGeometry
from nlosnet.models.normalise import (
    bin_mean,
    bin_sum,
    early_bins,
    lct_inputs,
    subtract_background,
)
from nlosnet.models.subscans import check_subscans, interleave_subscans, split_subscans
from nlosnet.models.unet import (
    MapsHead,
    TemporalEncoder,
    UNet2D,
    add_evidence,
    check_views,
    evidence_gain,
    no_object_without_counts,
    point_profiles,
    sigmoid,
    symmetric_mean,
)


def _binned_lct(g: CaptureGeometry, binning: int, planes: int, **kwargs):
    """An LCT layer on the geometry's scan with ``binning`` bins merged, ``planes`` depths."""
    from baselines.geometry import Scan, plane_centres
    from baselines.lct import LCT

    if g.n_bins % binning:
        raise ValueError(f"time_binning: {binning} does not divide n_bins = {g.n_bins}")
    scan = Scan.confocal_wall(g.wall_size, g.n_points, g.n_bins // binning,
                              g.delta_t * binning, g.t_start)
    return LCT(scan, (g.z_min, g.z_max), z=plane_centres((g.z_min, g.z_max), planes), **kwargs)


def _views_of_features(model, front: list[torch.Tensor], x: torch.Tensor,
                       views: int) -> torch.Tensor:
    """The maps of an LCT model's learned layers, ``(B, 3, H, W)``, averaged over ``views``
    symmetries of the scan (:func:`~nlosnet.models.unet.symmetric_mean`).

    ``front``: the per-point inputs before the encoding (the LCT profiles first, whose
    ``K`` planes feed the evidence, then the brightness and any others); ``x``: the
    normalised counts, encoded by ``model.encode``. The encoder is a convolution of extent
    1 across the wall, so it commutes with the flips and swaps: the counts are encoded once
    and the views turn the concatenated features (turning and encoding every input per
    view cost about 4 % of the default's time in onnxruntime); the no-object rule reads
    the whole capture, which no symmetry changes, so it applies once, to the mean. The same
    maps as turning each input, to rounding (docs/model_history.md, "Views on shared
    features").
    """
    if not model.encode.pointwise:
        raise ValueError(f"encoder {model.encode.kind!r}: the LCT models' views need an "
                         f"encoder of extent 1 across the wall")
    k = model.head.depth_bins

    def maps(feats: torch.Tensor) -> torch.Tensor:
        raw = model.net(feats)
        return model.head(add_evidence(raw, feats[:, :k], model.ev_log))

    out = symmetric_mean(maps, [torch.cat([*front, model.encode(x)], 1)], views)
    return no_object_without_counts(out, x)


def _refiner(g: CaptureGeometry, refine, lateral=1, fallback=0.0, band=1.0, climb=0.0):
    """The depth refinement within ``refine`` m of the model's depth (:class:`PeakRefine`,
    its LCT on means of ``lateral`` x ``lateral`` scan points keeping the share ``band`` of
    its frequencies along v, the whole profile searched below ``fallback`` of its strongest
    return, the strongest return taken past the window's end where the other side holds
    less than ``climb`` of it), or None for 0; a ValueError naming the option otherwise
    (checked when the refinement is off as well)."""
    from nlosnet.models.refine import (
        PeakRefine,
        check_band,
        check_climb,
        check_fallback,
        check_lateral,
        check_refine,
    )

    window = check_refine(refine)
    lateral = check_lateral(lateral, g.n_points)
    fallback, band, climb = check_fallback(fallback), check_band(band), check_climb(climb)
    return PeakRefine(g, window=window, lateral=lateral, fallback=fallback,
                      band=band, climb=climb) if window else None


def _unit_max(v: torch.Tensor) -> torch.Tensor:
    return v / v.flatten(1).abs().amax(1).clamp_min(1e-12).view(-1, *([1] * (v.ndim - 1)))


class TemporalFeatures(nn.Module):
    """Learned features of each point's time profile: ``(B, T, H, W) -> (B, F, T, H, W)``.

    A 3-D convolution with kernels of extent 1 across the wall (``taps`` along time,
    ``hidden`` channels, SiLU) and a pointwise mix to ``features`` channels, written as
    shifted sums: on a CPU this is an order of magnitude faster to train than ``Conv3d`` with
    one input channel, and it exports to ONNX as plain arithmetic.
    """

    def __init__(self, features: int = 1, hidden: int = 4, taps: int = 5):
        super().__init__()
        self.taps = int(taps)
        self.k = nn.Parameter(torch.randn(hidden, taps) / taps ** 0.5)
        self.b = nn.Parameter(torch.zeros(hidden))
        self.mix = nn.Parameter(torch.randn(features, hidden) / hidden ** 0.5)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t = int(x.shape[1])
        r = self.taps // 2
        xp = F.pad(x, (0, 0, 0, 0, r, self.taps - 1 - r))
        shifted = torch.stack([xp[:, j:j + t] for j in range(self.taps)], 1)  # (B, K, T, H, W)
        h = F.silu(torch.einsum("ck,bkthw->bcthw", self.k, shifted)
                   + self.b.view(1, -1, 1, 1, 1))
        return torch.einsum("fc,bcthw->bfthw", self.mix, h)


class LCTNet(nn.Module):
    """Learned temporal features -> LCT -> depth planes as channels -> 2-D U-Net.

    ``forward(tau (B, T, H, W)) -> (B, 3, H, W)``. The U-Net sees the LCT volume of the
    (background-subtracted, mean-scaled) transient as per-point unit-peak profiles and log
    brightness, the LCT volumes of ``features`` learned feature channels of the log counts
    (each scaled to a unit maximum), and the transient's per-point features. Depth is a soft
    argmax over the LCT's depth planes (:class:`~nlosnet.models.unet.MapsHead` with
    ``depth_bins = planes``; ``depth_window = w`` keeps the ``w`` planes either side of the
    most likely one), and with ``evidence`` each plane's logit also gets the LCT
    profile at that plane times a learned gain (starting at ``gain``): the model starts from
    the classical answer (a soft LCT peak) and learns where to depart from it.

    ``counts_binning = c`` (a divisor of ``time_binning``): the model sums each ``c`` bins
    first and sees nothing else (the log counts have ``T / c`` channels, the background
    window is whole sums), so it is a function of the binned transient and training can
    draw the counts of the sums (:meth:`prepare_binned`). ``residual``: the U-Net's blocks
    have shortcuts (:class:`~nlosnet.models.unet.ResBlock`). ``views`` (1, 2, 4 or 8): in
    eval mode, the maps are the mean over that many symmetries of the scan
    (:func:`~nlosnet.models.unet.symmetric_mean`; the LCT runs once, the learned layers on
    every view); training always runs one view. ``albedo_in_mask``: in eval mode the albedo
    is multiplied by the mask's probability (the sigmoid of its logit), so that the albedo
    image is dark where the model sees no surface; the albedo is trained on the true mask
    only, so outside the mask it is otherwise unconstrained (docs/concepts.md, "Albedo from
    a model"). ``refine = w > 0``: in eval mode each pixel's depth moves to the peak of a
    finer LCT of the full-resolution transient within ``w`` m of the model's depth, where
    the refined depth map is flat (:class:`~nlosnet.models.refine.PeakRefine`; docs/concepts.md,
    "Depth refined at the LCT's peak"); ``refine_lateral = r``: that LCT runs on the means of
    ``r`` x ``r`` scan points, the blocks' profiles interpolated bilinearly onto the points (a
    quarter of the cost at ``r = 2``); ``refine_fallback = a``: a pixel whose window holds
    less than ``a`` of its profile's strongest return takes the peak of the whole profile
    (:func:`~nlosnet.models.refine.local_peak_depth`); ``refine_climb = c``: where the
    window's best cell is at its end on the rising flank of the profile's strongest return
    and the profile past the other end holds less than ``c`` of it, the pixel takes that
    return; ``refine_band = b``: that LCT keeps the
    share ``b`` of its frequencies along v (about ``b`` times its cost); ``subscans = s``: the
    model serves a scan of ``s`` times its points per side, as ``s^2`` interleaved sub-scans
    of its own (one batch of the learned layers, their maps interleaved back:
    :mod:`~nlosnet.models.subscans`), and the refinement runs once, on the dense scan and the
    interleaved depth (``refine_lateral`` counts the dense scan's points); :attr:`geometry`
    is then the dense scan's, :attr:`net_geometry` the trained one (docs/concepts.md, "Dense
    scans"). Inference settings, like ``views``:
    training never sees them (:meth:`forward_prepared` does not refine: it has no full-resolution
    transient).
    """

    family = "physics"

    def __init__(self, geometry: CaptureGeometry, features: int = 1, planes: int = 32,
                 base: int = 16, levels: int = 3, snr: float = 10.0, time_binning: int = 4,
                 evidence: bool = True, gain: float = 5.0, norm: str = "group",
                 counts_binning: int = 1, residual: bool = False, views: int = 1,
                 depth_window: int = 0, albedo_in_mask: bool = False, refine: float = 0.0,
                 refine_lateral: int = 1, refine_fallback: float = 0.0,
                 refine_band: float = 1.0, subscans: int = 1, refine_climb: float = 0.0):
        super().__init__()
        self.subscans = check_subscans(subscans)
        self.net_geometry, self.features = geometry, int(features)
        self.geometry = dataclasses.replace(geometry, n_points=geometry.n_points *
                                            self.subscans) if self.subscans > 1 else geometry
        self.refiner = _refiner(self.geometry, refine, refine_lateral, refine_fallback,
                                refine_band, refine_climb)
        self.albedo_in_mask = bool(albedo_in_mask)
        self.views = check_views(views)
        self.binning = int(time_binning)
        self.front_binning = int(counts_binning)
        fb = self.front_binning
        if fb < 1 or self.binning % fb or geometry.n_bins % fb:
            raise ValueError(f"counts_binning: expected a divisor of time_binning = "
                             f"{self.binning} and of n_bins = {geometry.n_bins}, got {fb}")
        # with fb > 1 everything runs on fb-bin sums, the background window included (whole
        # sums only; k_bg counts input bins): the model is a function of the binned transient
        self.k_bg = early_bins(geometry) // fb * fb
        self.sums_per_lct_bin = self.binning // fb
        self.embed = TemporalFeatures(features) if self.features else None
        self.lct = _binned_lct(geometry, self.binning, planes, snr=snr)
        self.encode = TemporalEncoder(geometry.n_bins // fb, base * 2)
        self.head = MapsHead(geometry.z_min, geometry.z_max, depth_bins=planes,
                             window=depth_window)
        self.net = UNet2D((features + 1) * planes + 1 + base * 2, self.head.channels, base,
                          levels, norm, residual)
        self.ev_log = evidence_gain(planes, gain) if evidence else None

    @property
    def has_fixed_front(self) -> bool:
        """True when everything before the learned layers is parameter-free (``features =
        0``): :meth:`prepare` then holds the LCT, and training may compute it once per
        photon-budget realisation (``data.cache``, :mod:`train.data`)."""
        return self.embed is None

    def prepare(self, tau: torch.Tensor) -> torch.Tensor:
        """The parameter-free front end, ``(B, T, H, W) -> (B, P + 1 + T / c, H, W)``: the
        LCT profiles (``P`` planes), the log brightness and the log-compressed counts (of
        sums of ``c = counts_binning`` bins), in that order along channels (``features = 0``
        only)."""
        return self.prepare_binned(bin_sum(tau, self.front_binning))

    def prepare_binned(self, tau_b: torch.Tensor) -> torch.Tensor:
        """:meth:`prepare` of a transient already summed over ``counts_binning`` bins
        ``(B, T / c, H, W)``: the model depends on nothing else, so training may draw the
        photon counts of the sums directly (a sum of Poisson counts is a Poisson count)."""
        if not self.has_fixed_front:
            raise ValueError("prepare: needs features = 0 (learned features feed the LCT)")
        return torch.cat(self._front_binned(tau_b), 1)

    def _front_binned(self, tau_b: torch.Tensor):
        """``(profile, bright, x)`` of a transient summed over ``counts_binning`` bins: the
        LCT profiles and log brightness of the background-subtracted, mean-scaled
        transient, and its log-compressed counts."""
        fb = self.front_binning  # the background needs 8 bins' worth of early sums
        tau_b = subtract_background(tau_b, self.k_bg // fb, min_bins=-(-8 // fb))
        x, lin = lct_inputs(tau_b, self.sums_per_lct_bin)
        return (*point_profiles(self.lct(lin)), x)

    def forward_prepared(self, z: torch.Tensor) -> torch.Tensor:
        """The learned part on :meth:`prepare`'s output: ``(B, P + 1 + T, H, W) -> (B, 3, H,
        W)``; ``forward(tau) == forward_prepared(prepare(tau))``."""
        planes = self.head.depth_bins
        profile, bright, x = z[:, :planes], z[:, planes:planes + 1], z[:, planes + 1:]
        return self._learned(profile, bright, x, [])

    def _learned(self, profile, bright, x, extra: list) -> torch.Tensor:
        maps = _views_of_features(self, [profile, bright, *extra], x,
                                  1 if self.training else self.views)
        if self.albedo_in_mask and not self.training:
            maps = torch.cat([maps[:, :1], maps[:, 1:2] * sigmoid(maps[:, 2:3]),
                              maps[:, 2:]], 1)
        return maps

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        dense, s = tau, (1 if self.training else self.subscans)
        tau_b = bin_sum(tau, self.front_binning)  # what the learned layers see
        if s > 1:  # split after the sums: a quarter of the data moved at counts_binning 4
            tau_b = split_subscans(tau_b, s)
        maps = self._maps(tau_b)
        if s > 1:
            maps = interleave_subscans(maps, s)
        if self.refiner is None or self.training:
            return maps
        return torch.cat([self.refiner(maps[:, :1], dense), maps[:, 1:]], 1)

    def _maps(self, tau_b: torch.Tensor) -> torch.Tensor:
        """The unrefined maps ``(B, 3, H, W)`` of a scan of the trained geometry, summed over
        ``counts_binning`` bins."""
        h, w = (int(d) for d in tau_b.shape[2:])  # Python ints: constants in an export
        profile, bright, x = self._front_binned(tau_b)
        extra = []
        if self.embed is not None:
            f = self.embed(bin_mean(x, self.sums_per_lct_bin))  # (B, F, T', H, W)
            vol = self.lct(f.reshape(-1, int(f.shape[2]), h, w))
            vol = vol.reshape(-1, self.features, int(vol.shape[1]), h, w)
            extra.append(_unit_max(vol).reshape(-1, self.features * int(vol.shape[2]), h, w))
        return self._learned(profile, bright, x, extra)


class UnrolledLCT(nn.Module):
    """Unrolled proximal-gradient reconstruction with the light-cone model.

    ``x_0`` is the Wiener LCT of ``y`` (the binned transient window of the background-
    subtracted, mean-scaled data) scaled to fit ``A x_0 ~ y``, and both are divided by
    ``max |x_0|``; then ``x_{k+1} = x_k - (eta_k / L) A^T (A x_k - y) +
    R_k(x_k)`` with ``L`` the largest eigenvalue of ``A^T A`` (power iteration, at build
    time), ``eta_k`` learned (initially 1) and ``R_k`` a two-layer convolution over depth
    planes as channels; then a 2-D U-Net on the final volume's per-point profiles and log
    brightness and the transient's per-point features, with depth a soft argmax over the
    planes (local with ``depth_window``, and, with ``evidence``, the profiles added to the
    plane logits with learned gains, as in :class:`LCTNet`).
    ``forward(tau (B, T, H, W)) -> (B, 3, H, W)``. ``views``: in eval mode, the U-Net's maps
    averaged over that many symmetries of the scan (as in :class:`LCTNet`).
    """

    family = "unrolled"

    def __init__(self, geometry: CaptureGeometry, iterations: int = 3, planes: int = 32,
                 base: int = 16, levels: int = 3, snr: float = 10.0, time_binning: int = 4,
                 evidence: bool = True, gain: float = 5.0, views: int = 1,
                 depth_window: int = 0):
        super().__init__()
        self.geometry = geometry
        self.views = check_views(views)
        self.binning = int(time_binning)
        self.k_bg = early_bins(geometry)
        self.lct = _binned_lct(geometry, self.binning, planes, snr=snr)
        lip = torch.tensor(self._lipschitz(planes), dtype=torch.float32)
        self.register_buffer("lipschitz", lip, persistent=False)
        self.eta = nn.Parameter(torch.ones(iterations))
        self.reg = nn.ModuleList([nn.Sequential(nn.Conv2d(planes, planes, 3, padding=1),
                                                nn.SiLU(),
                                                nn.Conv2d(planes, planes, 3, padding=1))
                                  for _ in range(iterations)])
        for r in self.reg:  # start as the plain gradient iteration
            nn.init.zeros_(r[2].weight)
            nn.init.zeros_(r[2].bias)
        self.encode = TemporalEncoder(geometry.n_bins, base * 2)
        self.head = MapsHead(geometry.z_min, geometry.z_max, depth_bins=planes,
                             window=depth_window)
        self.net = UNet2D(planes + 1 + base * 2, self.head.channels, base, levels)
        self.ev_log = evidence_gain(planes, gain) if evidence else None

    def _lipschitz(self, planes: int, iters: int = 30) -> float:
        from baselines.iterative import largest_eigenvalue

        h, w = self.lct.hw
        v = torch.randn(1, planes, h, w, generator=torch.Generator().manual_seed(0),
                        dtype=torch.float64)
        return largest_eigenvalue(lambda y: self.lct.A_adjoint(self.lct.A(y)), v, iters)

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        b = tau.shape[0]
        tau = subtract_background(tau, self.k_bg)
        x_log, xb = lct_inputs(tau, self.binning)
        y = xb[:, self.lct.k0:self.lct.k1]
        x = self.lct(xb)
        ax = self.lct.A(x)
        s = (ax * y).flatten(1).sum(1) / (ax * ax).flatten(1).sum(1).clamp_min(1e-12)
        x = x * s.view(b, 1, 1, 1)
        c = x.flatten(1).abs().amax(1).clamp_min(1e-12).view(b, 1, 1, 1)
        x, y = x / c, y / c
        for eta, reg in zip(self.eta, self.reg, strict=True):
            x = x - (eta / self.lipschitz) * self.lct.A_adjoint(self.lct.A(x) - y)
            x = x + reg(x)
        profile, bright = point_profiles(x)
        return _views_of_features(self, [profile, bright], x_log,
                                  1 if self.training else self.views)
