"""A small 2-D U-Net and the transient U-Net (time treated as channels).

Ronneberger, Fischer, Brox, MICCAI 2015 (U-Net); the output head follows docs/concepts.md:
``(B, 3, H, W)`` = depth (m, in the model's depth range), albedo in [0, 1], foreground logit.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from nlosnet.geometry import CaptureGeometry
from nlosnet.models.normalise import early_bins, normalise_counts, subtract_background

NORMS = ("group", "batch")


def _norm(kind: str, c: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm2d(c)
    return nn.GroupNorm(8 if c % 8 == 0 else 1, c)


def block(cin: int, cout: int, norm: str = "group") -> nn.Sequential:
    """Two 3x3 convolutions, each followed by a normalisation (``norm``: ``'group'``,
    GroupNorm of 8 groups; ``'batch'``, BatchNorm, folded into the convolution by ONNX
    Runtime at inference) and SiLU."""
    if norm not in NORMS:
        raise ValueError(f"norm: expected one of {NORMS}, got {norm!r}")
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), _norm(norm, cout), nn.SiLU(),
                         nn.Conv2d(cout, cout, 3, padding=1), _norm(norm, cout), nn.SiLU())


class ResBlock(nn.Module):
    """:func:`block` with a shortcut (He et al., "Deep residual learning for image
    recognition", CVPR 2016): ``SiLU(N(conv(SiLU(N(conv(x))))) + s(x))``, ``s`` the identity
    or, where the channels change, a 1x1 convolution."""

    def __init__(self, cin: int, cout: int, norm: str = "group"):
        super().__init__()
        self.body = block(cin, cout, norm)[:-1]  # its last SiLU comes after the shortcut
        self.skip = nn.Identity() if cin == cout else nn.Conv2d(cin, cout, 1)
        self.act = nn.SiLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.body(x) + self.skip(x))


class UNet2D(nn.Module):
    """``(B, C_in, H, W) -> (B, C_out, H, W)``; ``levels`` poolings (H, W divisible by
    ``2**levels``); ``norm`` as in :func:`block`; ``residual``: :class:`ResBlock` instead of
    :func:`block` at every level."""

    def __init__(self, cin: int, cout: int = 3, base: int = 32, levels: int = 3,
                 norm: str = "group", residual: bool = False):
        super().__init__()
        chs = [base * 2 ** i for i in range(levels + 1)]
        blk = ResBlock if residual else block
        self.down = nn.ModuleList([blk(cin, chs[0], norm)] +
                                  [blk(chs[i], chs[i + 1], norm) for i in range(levels)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(chs[i + 1], chs[i], 2, stride=2)
                                 for i in reversed(range(levels))])
        self.merge = nn.ModuleList([blk(2 * chs[i], chs[i], norm)
                                    for i in reversed(range(levels))])
        self.out = nn.Conv2d(chs[0], cout, 1)
        self.pool = nn.MaxPool2d(2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for i, blk in enumerate(self.down):
            x = blk(x if i == 0 else self.pool(x))
            skips.append(x)
        x = skips.pop()
        for up, merge in zip(self.up, self.merge, strict=True):
            x = merge(torch.cat([up(x), skips.pop()], 1))
        return self.out(x)


def sigmoid(x: torch.Tensor) -> torch.Tensor:
    """The logistic function written out so that it keeps its relative precision near 0.

    ``x``: any shape. ONNX Runtime's ``Sigmoid`` kernel has an absolute error of about 6e-8
    (it goes through a tanh-like rational approximation), so an output of 1e-6 comes back
    with a few percent of error and outputs under 6e-8 as 0; ``torch.sigmoid`` is exact to
    a few ulps. Written as ``e / (1 + e)`` with ``e = exp(x)`` on the negative side and
    ``1 / (1 + e)`` with ``e = exp(-x)`` on the other, both runtimes agree to a few ulps
    everywhere, and nothing overflows (``e <= 1``), so the gradient stays finite for any
    ``x``. (Not ``exp(-|x|)``: the gradient of ``|x|`` is 0 at 0, which would zero the
    gradient of a logit that is exactly 0.)
    """
    pos = x >= 0
    e = torch.exp(torch.where(pos, -x, x))
    return torch.where(pos, 1.0, e) / (1.0 + e)


class MapsHead(nn.Module):
    """Raw ``(B, 2 + D, H, W)`` -> depth in ``[z_min, z_max]``, albedo in [0, 1], mask logit.

    ``depth_bins = 0`` (``D = 1``): depth is a sigmoid of one channel, scaled to the range.
    ``depth_bins = K`` (``D = K``): ``K`` logits over equal depth slabs; depth is the
    softmax-weighted mean of the slab centres (a soft argmax, as in Kendall et al., ICCV 2017,
    for stereo), which can switch sharply between neighbouring pixels at a depth edge.
    ``window = w > 0`` makes the mean local: only the slabs within ``w`` of each pixel's most
    likely slab count (the sub-bin refinement of a winner-take-all estimate). The full mean
    is pulled towards the range's middle and towards far modes by whatever probability the
    softmax leaves on distant slabs: 2 % of the mass ten slabs behind a surface moves it by
    4 mm (docs/concepts.md, depth from a model). Channel order: depth channel(s), albedo,
    mask. With ``keep_logits`` set (training with ``loss.depth_ce``) the last slab logits
    ``(B, K, H, W)`` stay in ``logits``.
    """

    def __init__(self, z_min: float, z_max: float, depth_bins: int = 0, window: int = 0):
        super().__init__()
        self.z_min, self.z_max = float(z_min), float(z_max)
        self.depth_bins = int(depth_bins)
        self.window = check_window(window, self.depth_bins)
        self.keep_logits = False  # training with a loss on the depth distribution sets it
        self.logits: torch.Tensor | None = None
        if self.depth_bins:  # the slab centres are the LCT models' depth planes
            from baselines.geometry import plane_centres

            k = self.depth_bins
            zc = plane_centres((self.z_min, self.z_max), k)
            self.register_buffer("z", zc.view(1, k, 1, 1).float(), persistent=False)
            idx = torch.arange(k, dtype=torch.float32).view(1, k, 1, 1)
            self.register_buffer("slab", idx, persistent=False)

    @property
    def channels(self) -> int:
        return 2 + max(1, self.depth_bins)

    def forward(self, raw: torch.Tensor) -> torch.Tensor:
        d = max(1, self.depth_bins)
        if self.depth_bins:  # softmax written out: ONNX Runtime's Softmax over axis 1
            logit = raw[:, :d]  # transposes and takes ~6x longer
            if self.keep_logits:
                self.logits = logit
            e = torch.exp(logit - logit.amax(1, keepdim=True))
            if self.window:  # the most likely slab has e = 1: the sum stays >= 1
                best = logit.argmax(1, keepdim=True).to(e.dtype)
                e = e * ((self.slab - best).abs() <= self.window).to(e.dtype)
            depth = (e * self.z).sum(1, keepdim=True) / e.sum(1, keepdim=True)
        else:
            depth = self.z_min + (self.z_max - self.z_min) * sigmoid(raw[:, 0:1])
        albedo = sigmoid(raw[:, d:d + 1])
        return torch.cat([depth, albedo, raw[:, d + 1:d + 2]], 1)


def check_window(window, depth_bins: int) -> int:
    """``window`` (slabs either side of the most likely one) as an int, or a ValueError."""
    if isinstance(window, bool) or not isinstance(window, int) or window < 0:
        raise ValueError(f"depth_window: expected an integer >= 0 (slabs either side of "
                         f"the most likely one; 0 = the mean over all), got {window!r}")
    if window and not depth_bins:
        raise ValueError("depth_window: needs depth slabs (depth_bins or planes > 0)")
    return window


# The symmetries of a square scan as (axes to flip, swap the axes after), in an order whose
# first 1, 2, 4 and 8 entries are subgroups: {identity}, {identity, transpose}, {those and
# the half turn and anti-transpose}, all eight.
SYMMETRIES = (((), False), ((), True), ((-2, -1), False), ((-2, -1), True), ((-2,), False),
              ((-1,), False), ((-2,), True), ((-1,), True))
VIEWS = (1, 2, 4, 8)


def check_views(views) -> int:
    """``views`` as an int, or a ValueError naming the option and the allowed values."""
    if isinstance(views, bool) or views not in VIEWS:
        raise ValueError(f"views: expected one of {list(VIEWS)} (symmetries of the square "
                         f"scan averaged at inference), got {views!r}")
    return int(views)


def apply_symmetry(t: torch.Tensor, dims=(), swap: bool = False) -> torch.Tensor:
    """``t`` flipped along ``dims`` and then, with ``swap``, its last two axes swapped (a
    view when nothing is flipped). Training's augmentation and :func:`symmetric_mean` both
    turn a scan this way."""
    t = t.flip(list(dims)) if dims else t
    return t.transpose(-2, -1) if swap else t


def undo_symmetry(t: torch.Tensor, dims=(), swap: bool = False) -> torch.Tensor:
    """The inverse of :func:`apply_symmetry` (swap first, then flip)."""
    t = t.transpose(-2, -1) if swap else t
    return t.flip(list(dims)) if dims else t


def symmetric_mean(fn, inputs: list[torch.Tensor], views: int) -> torch.Tensor:
    """Test-time symmetrisation: the mean of ``fn``'s maps over ``views`` symmetries of the
    square scan (:data:`SYMMETRIES`), each input turned and each output turned back.

    ``inputs``: tensors ``(B, ..., H, W)`` with ``H == W``; ``fn(*inputs) -> (B, C, H, W)``.
    The views run as one batch of ``views * B``. A model trained with the flips and swaps of
    the scan as augmentation (``data.flips``, ``data.transpose``) answers each view a little
    differently, and the mean is an ensemble of those answers at the cost of running ``fn``
    on ``views`` times the batch (for the LCT models: the learned layers only, the LCT once).
    With ``views = 1`` it is ``fn(*inputs)``.
    """
    views = check_views(views)
    if views == 1:
        return fn(*inputs)
    h, w = inputs[0].shape[-2:]
    if h != w:
        raise ValueError(f"views = {views}: needs a square scan, got {h} x {w} points")
    syms = SYMMETRIES[:views]
    out = fn(*[_all_turned(t, syms) for t in inputs])
    # the views along a leading axis of a constant shape (the batch as -1): no shape
    # arithmetic in an export
    out = out.reshape(views, -1, *(int(d) for d in out.shape[1:]))
    return torch.stack([_turned(out[i], *s, undo=True) for i, s in enumerate(syms)]).mean(0)


def _all_turned(t: torch.Tensor, syms) -> torch.Tensor:
    """``torch.cat([apply_symmetry(t, *s) for s in syms])``, the swap transposed once: a flip
    then a swap is the swap then the flip of the other axis, so every swapped view is a flip
    of one transposed copy (in onnxruntime each transpose of the default's features costs
    as much as its two flips; the same values)."""
    swapped = t.transpose(-2, -1) if any(swap for _, swap in syms) else None
    other = {-2: -1, -1: -2}
    return torch.cat([_turned(swapped, tuple(other[d] for d in dims)) if swap else
                      _turned(t, dims) for dims, swap in syms])


def _turned(t: torch.Tensor, dims=(), swap: bool = False, undo: bool = False) -> torch.Tensor:
    """:func:`apply_symmetry` (or with ``undo`` :func:`undo_symmetry`) with each flip a
    product with the exchange matrix: the same values for finite input, and in onnxruntime
    a MatMul runs a flip of the views' features in about half the time of the Slice with
    negative steps that ``torch.flip`` exports to."""
    if undo and swap:
        t = t.transpose(-2, -1)
    if -2 in dims:  # Python ints: the exchange matrices are constants in an export
        t = torch.eye(int(t.shape[-2]), dtype=t.dtype, device=t.device).flip(0) @ t
    if -1 in dims:
        t = t @ torch.eye(int(t.shape[-1]), dtype=t.dtype, device=t.device).flip(0)
    return t.transpose(-2, -1) if swap and not undo else t


def point_profiles(vol: torch.Tensor, floor: float = 1e-6) -> tuple[torch.Tensor, torch.Tensor]:
    """Each scan point's depth profile scaled to a unit peak, and its log peak brightness.

    ``vol``: ``(B, K, H, W)``, one value per depth plane (or slab). Returns ``profile =
    |vol| / max_k |vol|`` ``(B, K, H, W)`` in [0, 1] (where the point's return lies, however
    faint: a far surface is 1/z^4 dimmer than a near one) and ``log(max_k |vol| / max |vol|
    + floor)`` ``(B, 1, H, W)`` (<= 0: how bright the point is next to the brightest).
    """
    a = vol.abs()
    peak = a.amax(1, keepdim=True)
    top = peak.amax((1, 2, 3), keepdim=True).clamp_min(1e-30)
    return a / peak.clamp_min(1e-30), torch.log(peak / top + floor)


def add_evidence(raw: torch.Tensor, profile: torch.Tensor, log_gain) -> torch.Tensor:
    """Add ``exp(log_gain[k]) * profile[:, k]`` to the first ``K`` (depth-slab) logits of
    ``raw``: with a unit-peak profile (:func:`point_profiles`) and a gain of a few, the soft
    argmax starts at the classical peak depth. The gain is learned on a log scale (a step of
    Adam moves a parameter by about the learning rate, far too slowly for a linear gain that
    must reach ~10). ``log_gain=None``: ``raw`` unchanged."""
    if log_gain is None:
        return raw
    k = log_gain.numel()
    return torch.cat([raw[:, :k] + log_gain.exp().view(1, k, 1, 1) * profile, raw[:, k:]], 1)


def no_object_without_counts(maps: torch.Tensor, x: torch.Tensor,
                             logit: float = -30.0) -> torch.Tensor:
    """``maps (B, 3, H, W)`` with the foreground logit set to ``logit`` for the items whose
    normalised counts ``x (B, ...)`` (>= 0) hold no positive value: a capture without any
    return above its background shows no object, whatever the network would make of an
    input it never saw in training. Other items are returned unchanged."""
    empty = (x.amax(tuple(range(1, x.dim()))) <= 0).view(-1, 1, 1)  # no copy of a view
    fg = torch.where(empty, maps.new_tensor(logit), maps[:, 2])  # a scalar, broadcast
    return torch.cat([maps[:, :2], fg.unsqueeze(1)], 1)


def evidence_gain(k: int, gain: float) -> nn.Parameter:
    """``(k,)`` log gains for :func:`add_evidence`, all starting at ``log(gain)``."""
    if not gain > 0:
        raise ValueError(f"gain: expected > 0, got {gain}")
    return nn.Parameter(torch.full((int(k),), math.log(gain)))


ENCODERS = ("linear", "mlp", "spatial", "conv")


class TemporalEncoder(nn.Module):
    """Per-scan-point features of the time profile ``(B, T, H, W) -> (B, C, H, W)``.

    ``"linear"``: one 1x1 convolution over the ``T`` bins (time as channels).
    ``"mlp"``: two 1x1 convolutions (``T -> 4 out -> out``), a per-point MLP of the profile.
    ``"spatial"``: a 3x3 convolution over the full-resolution profiles of each point and its
    eight neighbours (``T -> 2 out``), then a 1x1 convolution: the first layer can compare
    arrival times across neighbouring scan points (the hyperbolae of off-axis returns)
    before time is compressed.
    ``"conv"``: strided 1-D convolutions along time at each scan point (3-D kernels of extent
    1 across the wall, so no full-resolution 3-D convolution), time reduced by 16, the
    remaining (channels x time) flattened into channels and mixed by a 1x1 convolution.
    Except for ``"spatial"``, lateral mixing is left to the 2-D U-Net.
    """

    def __init__(self, n_bins: int, out: int, kind: str = "linear", width: int = 8):
        super().__init__()
        if kind not in ENCODERS:
            raise ValueError(f"encoder: expected one of {ENCODERS}, got {kind!r}")
        self.kind = kind
        if kind == "linear":
            self.net = nn.Sequential(nn.Conv2d(n_bins, out, 1), nn.SiLU())
            return
        if kind == "mlp":
            self.net = nn.Sequential(nn.Conv2d(n_bins, 4 * out, 1), nn.SiLU(),
                                     nn.Conv2d(4 * out, out, 1), nn.SiLU())
            return
        if kind == "spatial":
            self.net = nn.Sequential(nn.Conv2d(n_bins, 2 * out, 3, padding=1), nn.SiLU(),
                                     nn.Conv2d(2 * out, out, 1), nn.SiLU())
            return
        w = int(width)
        self.time = nn.Sequential(
            nn.Conv1d(1, w, 7, stride=2, padding=3), nn.SiLU(),
            nn.Conv1d(w, 2 * w, 5, stride=2, padding=2), nn.SiLU(),
            nn.Conv1d(2 * w, 2 * w, 5, stride=4, padding=2), nn.SiLU())
        t_out = n_bins
        for k, st, pad in ((7, 2, 3), (5, 2, 2), (5, 4, 2)):
            t_out = (t_out + 2 * pad - k) // st + 1
        self.mix = nn.Sequential(nn.Conv2d(2 * w * t_out, out, 1), nn.SiLU())

    @property
    def pointwise(self) -> bool:
        """True when each scan point's features depend on its own profile only (every kind
        but ``"spatial"``): the encoder then commutes with the scan's flips and swaps, and
        :func:`symmetric_mean`'s views may share one encoding."""
        return self.kind != "spatial"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.kind != "conv":
            return self.net(x)
        b, t, h, w = x.shape
        f = self.time(x.permute(0, 2, 3, 1).reshape(b * h * w, 1, t))  # (BHW, C, T')
        f = f.reshape(b, h, w, -1).permute(0, 3, 1, 2)
        return self.mix(f)


class TransientUNet(nn.Module):
    """U-Net on the normalised transient: a temporal encoder (:class:`TemporalEncoder`)
    compresses the ``T`` bins of each scan point to ``base * 2`` channels, then a 2-D U-Net.

    ``forward(tau (B, T, H, W)) -> (B, 3, H, W)``: depth (m), albedo, foreground logit.

    Options: ``encoder`` (see :class:`TemporalEncoder`); ``falloff`` adds the transient
    weighted by ``(t / t_max)^4`` as a second input (far returns as bright as near ones);
    ``depth_bins = K`` makes depth a soft argmax over ``K`` slabs (:class:`MapsHead`; with
    ``depth_window = w`` over the ``w`` slabs either side of the most likely one), and
    ``evidence`` adds to each slab's logit, with a learned gain per slab (starting at
    ``gain``), the point's normalised counts at the slab's own round-trip time ``2 z / c``
    scaled to a unit peak over the slabs (the direct return of a surface parallel to the
    wall; :func:`add_evidence`). Each point's background per bin, measured on the bins before
    the hidden volume can answer, is subtracted first. ``views`` (1, 2, 4 or 8): in eval
    mode, the maps are the mean over that many symmetries of the scan
    (:func:`symmetric_mean`); training always runs one view.
    """

    family = "unet"

    def __init__(self, geometry: CaptureGeometry, base: int = 16, levels: int = 3,
                 encoder: str = "linear", width: int = 8, falloff: bool = False,
                 depth_bins: int = 0, evidence: bool = False, gain: float = 5.0,
                 views: int = 1, depth_window: int = 0):
        super().__init__()
        if evidence and not depth_bins:
            raise ValueError("evidence: needs depth_bins > 0")
        self.geometry = geometry
        self.views = check_views(views)
        self.falloff = bool(falloff)
        t = geometry.n_bins * (2 if falloff else 1)
        if falloff:  # (t / t_max)^4 at bin centres: undoes the confocal 1/r^4 of far returns
            tc = geometry.t_start + (torch.arange(geometry.n_bins) + 0.5) * geometry.delta_t
            w = (tc / tc[-1]).clamp_min(0) ** 4
            self.register_buffer("t4", w.view(1, -1, 1, 1).float(), persistent=False)
        self.squeeze = TemporalEncoder(t, base * 2, encoder, width)
        if encoder == "linear":  # the bare Sequential: parameter names of older checkpoints
            self.squeeze = self.squeeze.net
        self.head = MapsHead(geometry.z_min, geometry.z_max, depth_bins, depth_window)
        self.net = UNet2D(base * 2, self.head.channels, base, levels)
        self.evidence = bool(evidence)
        self.k_bg = early_bins(geometry)
        if evidence:
            self.register_buffer("ev", self._slab_bins(geometry, depth_bins), persistent=False)
            self.ev_log = evidence_gain(depth_bins, gain)

    @staticmethod
    def _slab_bins(g: CaptureGeometry, k: int) -> torch.Tensor:
        """``(K, T)``: the mean over the bins whose round trip ``2 z`` falls in each slab."""
        from baselines.lct import overlap_matrix

        z_edges = g.z_min + torch.arange(k + 1, dtype=torch.float64) * (g.z_max - g.z_min) / k
        t_edges = g.t_start + torch.arange(g.n_bins + 1, dtype=torch.float64) * g.delta_t
        m = overlap_matrix(t_edges, 2 * z_edges)  # (K, T): fraction of each bin in a slab
        return (m / m.sum(1, keepdim=True).clamp_min(1e-12)).float()

    has_fixed_front = True  # everything before the encoder is parameter-free

    def prepare(self, tau: torch.Tensor) -> torch.Tensor:
        """The parameter-free front end, ``(B, T, H, W) -> (B, T or 2 T, H, W)``: the
        background-subtracted, normalised counts (and, with ``falloff``, those of the
        fall-off weighted transient); training may cache it (``data.cache``)."""
        tau = subtract_background(tau, self.k_bg)
        x = normalise_counts(tau)
        return torch.cat([x, normalise_counts(tau * self.t4)], 1) if self.falloff else x

    def forward_prepared(self, xin: torch.Tensor) -> torch.Tensor:
        """The learned part on :meth:`prepare`'s output; ``forward(tau) ==
        forward_prepared(prepare(tau))``. In eval mode, the mean over ``views`` symmetries
        of the scan (:func:`symmetric_mean`)."""
        return symmetric_mean(self._maps, [xin], 1 if self.training else self.views)

    def _maps(self, xin: torch.Tensor) -> torch.Tensor:
        raw = self.net(self.squeeze(xin))
        if self.evidence:
            x = xin[:, :self.geometry.n_bins]
            profile = point_profiles(torch.einsum("kt,bthw->bkhw", self.ev, x))[0]
            raw = add_evidence(raw, profile, self.ev_log)
        return no_object_without_counts(self.head(raw), xin)

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        return self.forward_prepared(self.prepare(tau))
