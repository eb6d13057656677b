"""Training data from nlosnet dataset files, with augmentation that respects the physics.

- Photon-budget resampling: the clean transient is blurred by the detector jitter (once, at
  load), scaled to a budget drawn log-uniformly per sample, given a constant background and
  Poisson-sampled (the SPAD model of docs/concepts.md). The Poisson draws, the costliest part of
  a training step on a CPU, run on a small thread pool, one generator per item.
- Flips of the wall axes: a confocal scan of a wall centred at the origin is symmetric under
  x -> -x and y -> -y; transient and ground-truth maps flip together. With ``transpose``, a
  square scan is also swapped x <-> y (the eight symmetries of the square grid).

- Realisation cache (``data.cache: K``): for a model whose front end is parameter-free
  (:meth:`nlosnet.models.LCTNet.prepare`: the LCT, profiles and log counts;
  ``TransientUNet.prepare``: the normalised counts), ``K``
  photon-budget realisations of every training scene are drawn once and passed through the
  front end once (:class:`PreparedCache`, float16); each epoch then draws one realisation
  per scene and flips/transposes the prepared inputs, which the symmetric scan makes the
  same as flipping the transient. A step is then only the learned layers: on a CPU the
  Poisson draws and the LCT were two thirds of it.
- Sensor and material variations (``data.tail_m`` / ``data.tail_fraction``,
  ``data.retroreflective``; :class:`SensorAugment`): before the photon draws, a sample may
  get a slow timing tail and may be turned into a retroreflective capture, so that a model
  trained on simulated diffuse scenes meets what real SPAD captures hold.
- Empty scan borders (``data.empty_border``, ``data.empty_border_max``;
  :class:`EmptyBorder`): after the photon draws, a share of the samples lose a border of
  scan points, 1 to ``empty_border_max`` points wide, set to zero counts, and the ground
  truth under it is empty: what ``nlosnet infer`` gives a model when it shrinks a capture
  into the model's depths and pads its scan (``docs/concepts.md``, "Signal past a model's
  window").

All randomness comes from ``(seed, epoch, batch)``, so a resumed run draws exactly what an
uninterrupted one would.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import torch

from baselines.filters import (
    JITTER_FWHM_M,
    retroreflective_gain,
    spad_tail,
    timing_response,
)
from nlosnet.models.normalise import bin_sum
from nlosnet.models.unet import apply_symmetry


class DatasetArrays:
    """One dataset file, or several of one capture geometry: noisy transients, the clean ones
    blurred by the detector jitter (``clean``: ready for :func:`spad_resample`) and ground
    truth.

    ``path``: a file or a list of files (their samples concatenated in order, for example a
    split rendered in parts with different ``--seed``). Files whose scan grid, bins, bin width,
    time origin or capture kind differ from the first file's are refused, naming the file and
    the field. ``noisy=False`` leaves the stored counts unread where the clean transients
    are there (``noisy = None``: training that redraws the photon budget never reads them).

    The ground truth (and the noisy counts, when read) are loaded at once. The clean
    transients are read on first use of ``clean`` / ``per_point`` (all of them, into one
    preallocated array), or a slice at a time from the files by :meth:`clean_range`, which
    is how :class:`PreparedCache` reads them: a cached training run then never holds them
    all (12000 scenes of 32 x 32 x 256 bins are 12.6 GB in float32). Both paths give the
    same values (the jitter blur acts on each transient alone).
    """

    def __init__(self, path, jitter_fwhm: float = JITTER_FWHM_M, noisy: bool = True):
        paths = [path] if isinstance(path, (str, Path)) else list(path)
        if not paths:
            raise ValueError("dataset: expected at least one file")
        parts = [_load_file(p, noisy) for p in paths]
        first = parts[0]
        for q in parts[1:]:
            _check_same_geometry(first, q)
        self.geometry_capture = first["capture"]
        self.metadata = first["metadata"]
        self.noisy = (None if any(q["noisy"] is None for q in parts)
                      else _cat([q["noisy"] for q in parts]))
        have = [q["clean_shape"] is not None for q in parts]
        if any(have) and not all(have):
            missing = next(q["path"] for q in parts if q["clean_shape"] is None)
            raise ValueError(f"{missing}: field 'transient_clean' missing; the other files "
                             "have it (photon-budget resampling needs it in every file)")
        self.has_clean = all(have)
        self.depth = _cat([q["depth"] for q in parts])
        self.albedo = _cat([q["albedo"] for q in parts])
        self.mask = _cat([q["mask"] for q in parts])
        self.delta_t = float(self.geometry_capture.delta_t)
        self.jitter_fwhm = float(jitter_fwhm)
        noise = (self.metadata.get("config") or {}).get("noise") or {}
        # the slow tail of the timing response the dataset was made with (none by default)
        self.tail = (float(noise.get("tail_m", 0.0)), float(noise.get("tail_fraction", 0.0)))
        self._sources, start = [], 0  # (path, first sample, samples) per file
        for q in parts:
            self._sources.append((q["path"], start, len(q["depth"])))
            start += len(q["depth"])
        self._clean_shape = first["clean_shape"]
        self._clean = self._per_point = None
        self._released = False
        self.path = ",".join(str(p) for p in paths)

    def __len__(self) -> int:
        return self.depth.shape[0]

    def _read_clean(self, i0: int, i1: int) -> torch.Tensor:
        """Samples ``i0:i1`` of the clean transients, jitter-blurred, float32."""
        import h5py

        out = torch.empty((i1 - i0, *self._clean_shape), dtype=torch.float32)
        for path, s0, n in self._sources:
            a, b = max(i0, s0), min(i1, s0 + n)
            if a >= b:
                continue
            with h5py.File(path, "r") as h5:
                part = h5["transient_clean"][a - s0:b - s0]
            out[a - i0:b - i0] = torch.from_numpy(np.asarray(part, dtype=np.float32))
        for i in range(len(out)):  # one transient per call: the same rounding however read
            out[i] = timing_response(out[i:i + 1], self.delta_t, self.jitter_fwhm,
                                     *self.tail)[0]
        return out.clamp_min_(0)

    @staticmethod
    def _per_point_of(clean: torch.Tensor) -> torch.Tensor:
        return per_point_counts(clean)

    def clean_range(self, i0: int, i1: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(clean[i0:i1], per_point[i0:i1])``: from memory when ``clean`` was loaded, else
        read from the files (only these samples)."""
        if not self.has_clean:
            raise ValueError(f"{self.path}: field 'transient_clean' missing")
        i0, i1 = max(0, int(i0)), min(len(self), int(i1))
        if self._clean is not None:
            return self._clean[i0:i1], self._per_point[i0:i1]
        c = self._read_clean(i0, i1)
        return c, self._per_point_of(c)

    def _load_clean(self) -> None:
        if self._clean is not None or self._released or not self.has_clean:
            return
        n = len(self)
        clean = torch.empty((n, *self._clean_shape), dtype=torch.float32)
        for i in range(0, n, 64):  # in chunks: bounded extra memory
            clean[i:i + 64] = self._read_clean(i, min(n, i + 64))
        self._clean, self._per_point = clean, self._per_point_of(clean)

    @property
    def clean(self) -> torch.Tensor | None:
        """``(N, T, H, W)`` jitter-blurred clean transients (read on first use), or None
        without them or after they were released (``data.clean = None``)."""
        self._load_clean()
        return self._clean

    @clean.setter
    def clean(self, value) -> None:
        if value is not None:
            raise ValueError("DatasetArrays.clean: only None (release the memory) may be set")
        self._clean = self._per_point = None
        self._released = True

    @property
    def per_point(self) -> torch.Tensor | None:
        """``(N,)`` mean counts per scan point of ``clean``."""
        self._load_clean()
        return self._per_point


def _load_file(path, noisy: bool = True) -> dict:
    import h5py

    from nlosnet.io.nlosnet_h5 import DatasetFile

    with DatasetFile(path) as ds:
        cap, meta = ds.capture(0), ds.metadata
    with h5py.File(path, "r") as h5:
        has_clean = "transient_clean" in h5
        depth = torch.from_numpy(h5["depth"][()].astype(np.float32))
        clean_shape = None
        if has_clean:
            shape = tuple(h5["transient_clean"].shape)
            want = (len(depth), int(cap.n_bins), *depth.shape[1:])
            if shape != want:
                raise ValueError(f"{path}: field 'transient_clean' has shape {shape}, "
                                 f"expected {want} (samples, bins, scan rows, scan columns)")
            clean_shape = shape[1:]
        return {"path": str(path), "capture": cap, "metadata": meta,
                "noisy": (torch.from_numpy(h5["transient"][()].astype(np.float32))
                          if noisy or not has_clean else None),
                "clean_shape": clean_shape, "depth": depth,
                "albedo": torch.from_numpy(h5["albedo"][()].astype(np.float32)),
                "mask": torch.from_numpy(h5["mask"][()].astype(bool))}


def _check_same_geometry(a: dict, b: dict) -> None:
    ca, cb = a["capture"], b["capture"]
    fields = (("capture kind", ca.kind, cb.kind), ("n_bins", ca.n_bins, cb.n_bins),
              ("delta_t", ca.delta_t, cb.delta_t), ("t_start", ca.t_start, cb.t_start))
    for name, va, vb in fields:
        if va != vb:
            raise ValueError(f"{b['path']}: field '{name}' is {vb!r}, but {a['path']} has "
                             f"{va!r}; the files of one dataset must share the capture "
                             "geometry")
    ga, gb = np.asarray(ca.sensor_grid_xyz), np.asarray(cb.sensor_grid_xyz)
    if ga.shape != gb.shape or not np.allclose(ga, gb, atol=1e-9):
        raise ValueError(f"{b['path']}: field 'sensor_grid_xyz' differs from {a['path']} "
                         f"(shape {gb.shape} vs {ga.shape}); the files of one dataset must "
                         "share the scan grid")


def _cat(xs: list) -> torch.Tensor:
    return xs[0] if len(xs) == 1 else torch.cat(xs)


def _generator(*key: int) -> torch.Generator:
    seed = int(np.random.SeedSequence([int(k) for k in key]).generate_state(1)[0])
    return torch.Generator().manual_seed(seed)


def _poisson(lam: torch.Tensor, gens: list, threads: int) -> torch.Tensor:
    """One Poisson draw per element, item ``i`` from ``gens[i]`` (so the result does not
    depend on ``threads``)."""
    if threads <= 1 or lam.shape[0] == 1:
        return torch.stack([torch.poisson(x, generator=g) for x, g in zip(lam, gens,
                                                                           strict=True)])
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(threads) as pool:  # torch.poisson releases the GIL
        return torch.stack(list(pool.map(lambda a: torch.poisson(a[0], generator=a[1]),
                                         zip(lam, gens, strict=True))))


def spad_resample(jittered: torch.Tensor, per_point: torch.Tensor, photons, background,
                  gen: torch.Generator, item_gens: list, threads: int = 1) -> torch.Tensor:
    """Counts for a batch of jitter-blurred clean transients ``(B, T, H, W)`` with their mean
    counts per scan point ``per_point (B,)``; one photon budget and background per item."""
    b, t = jittered.shape[:2]
    lo, hi = math.log(photons[0]), math.log(photons[1])
    u = torch.rand(b, generator=gen, dtype=torch.float64)
    ph = torch.exp(lo + (hi - lo) * u).to(jittered.dtype)
    bg = background[0] + (background[1] - background[0]) * torch.rand(
        b, generator=gen, dtype=torch.float64).to(jittered.dtype)
    lam = jittered * (ph / per_point).view(b, 1, 1, 1) + (bg * ph / t).view(b, 1, 1, 1)
    return _poisson(lam, item_gens, threads)


class SensorAugment:
    """Per-sample variations of the sensor and the surfaces, applied to jitter-blurred clean
    transients ``(B, T, H, W)`` before the photon draws.

    With probability ``data.retroreflective`` a sample's transient is multiplied by
    :func:`baselines.filters.retroreflective_gain` (its surfaces made retroreflective,
    confocal captures); with ``data.tail_m`` and ``data.tail_fraction`` (``[min, max]``
    each) every sample gets a slow tail of the timing response
    (:func:`baselines.filters.spad_tail`) of a length and share drawn uniformly. Three
    uniform draws per sample from ``gen``, whatever is enabled. Inactive (``active`` False,
    the input returned as is) when neither is asked for.
    """

    def __init__(self, data_cfg: dict, delta_t: float, t_start: float, n_bins: int,
                 kind: str = "confocal"):
        self.tail_m = data_cfg.get("tail_m")
        self.tail_fraction = data_cfg.get("tail_fraction")
        self.retro = float(data_cfg.get("retroreflective") or 0.0)
        if self.retro and kind != "confocal":
            raise ValueError(f"data.retroreflective: modelled for confocal captures only, "
                             f"the training data are {kind}")
        self.delta_t = float(delta_t)
        self.gain = retroreflective_gain(n_bins, delta_t, t_start) if self.retro else None

    @property
    def active(self) -> bool:
        return self.tail_m is not None or self.retro > 0

    def __call__(self, clean: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        if not self.active:
            return clean
        out = clean.clone()
        u = torch.rand(len(out), 3, generator=gen, dtype=torch.float64)
        for i in range(len(out)):
            if self.retro and u[i, 0] < self.retro:
                out[i] *= self.gain.to(out.dtype).view(-1, *([1] * (out.ndim - 2)))
            if self.tail_m is not None:
                (a, b), (c, d) = self.tail_m, self.tail_fraction
                out[i] = spad_tail(out[i:i + 1], self.delta_t, a + (b - a) * float(u[i, 1]),
                                   c + (d - c) * float(u[i, 2]))[0]
        return out


class EmptyBorder:
    """A border of empty scan points on a share of the samples (``data.empty_border``, up
    to ``data.empty_border_max`` points wide): the padding of a capture shrunk into a model's
    depths (:func:`nlosnet.infer.fit_rescaled`), where nothing was measured and nothing is to
    be reconstructed.

    :meth:`draw` gives each sample's width (0: none; one uniform draw and one width draw per
    sample from ``gen``, whatever the share); :meth:`counts` zeroes the border of counts
    ``(B, T, H, W)`` and :meth:`targets` empties the ground truth ``(B, H, W)`` under it
    (mask off, depth and albedo 0). A border is the same under the wall-axis flips and
    swaps, so widths drawn before a symmetry hold after it.
    """

    def __init__(self, data_cfg: dict):
        self.share = float(data_cfg.get("empty_border") or 0.0)
        self.max = int(data_cfg.get("empty_border_max") or 0)

    @property
    def active(self) -> bool:
        return self.share > 0 and self.max > 0

    def draw(self, n: int, gen: torch.Generator) -> torch.Tensor:
        """``(n,)`` int: each sample's border width, in scan points."""
        if not self.active:
            return torch.zeros(n, dtype=torch.int64)
        u = torch.rand(n, generator=gen, dtype=torch.float64)
        w = torch.randint(1, self.max + 1, (n,), generator=gen)
        return torch.where(u < self.share, w, torch.zeros_like(w))

    @staticmethod
    def ring(width: int, h: int, w: int) -> torch.Tensor:
        """``(h, w)`` bool: the points within ``width`` of the scan's edge."""
        inner = torch.zeros(h, w, dtype=torch.bool)
        if 2 * width < min(h, w):
            inner[width:h - width, width:w - width] = True
        return ~inner

    def counts(self, tau: torch.Tensor, widths: torch.Tensor) -> torch.Tensor:
        """``tau`` ``(B, T, H, W)`` with each sample's border set to 0 (a copy where any)."""
        if not bool((widths > 0).any()):
            return tau
        tau = tau.clone()
        for i, wd in enumerate(widths.tolist()):
            if wd > 0:
                tau[i][:, self.ring(wd, *tau.shape[-2:])] = 0
        return tau

    def targets(self, depth, albedo, mask, widths: torch.Tensor):
        """The ground truth ``(B, H, W)`` each with nothing under each sample's border."""
        if not bool((widths > 0).any()):
            return depth, albedo, mask
        depth, albedo, mask = depth.clone(), albedo.clone(), mask.clone()
        for i, wd in enumerate(widths.tolist()):
            if wd > 0:
                r = self.ring(wd, *mask.shape[-2:])
                depth[i][r], albedo[i][r], mask[i][r] = 0, 0, False
        return depth, albedo, mask


def per_point_counts(clean: torch.Tensor) -> torch.Tensor:
    """``(B,)``: the mean over scan points of each sample's summed transient (what
    :func:`spad_resample` scales to the photon budget)."""
    return clean.flatten(2).sum(1).mean(1).clamp_min(1e-30)


class PreparedCache:
    """``K`` photon-budget realisations of every scene of ``data``, through ``prepare``.

    ``inputs``: ``(K, N, C, H, W)`` float16, ``prepare(spad_resample(...))`` for each
    realisation ``r`` and scene (budgets and backgrounds drawn as in training, from
    ``(seed, r, chunk)``, so the cache depends on the seed only). Needs the clean transients.
    ``seconds``: the time it took to build (a training run counts it in its budget).
    ``binning > 1``: ``prepare`` takes transients summed over that many bins (a model that
    depends on nothing else, :meth:`nlosnet.models.LCTNet.prepare_binned`), and the photon
    counts of the sums are drawn directly: the same distribution as summing the counts of
    each bin (a sum of independent Poisson counts is a Poisson count), ``binning`` times
    fewer draws.

    Under DDP (``world > 1``, a ``torch.distributed`` process group initialised) each process
    builds every ``world``-th chunk, ``rank`` first, and the chunks are then summed across the
    processes (all-reduce over zeros elsewhere, exact), so every process ends with the whole
    cache, bit for bit a single process's (at the same number of threads), in about
    ``1 / world`` of the time (memory is still the whole cache per process).
    """

    CHUNK = 32
    REDUCE_ELEMENTS = 1 << 26  # all-reduce slice (128 MB of float16): bounded extra memory

    def __init__(self, data: DatasetArrays, prepare, k: int, photons, background,
                 seed: int = 0, threads: int = 1, progress: bool = False, rank: int = 0,
                 world: int = 1, binning: int = 1, augment: SensorAugment | None = None,
                 border: EmptyBorder | None = None):
        import time

        from tqdm import tqdm

        if not data.has_clean:
            raise ValueError(f"{data.path}: field 'transient_clean' missing; data.cache "
                             "needs the clean transients")
        if int(k) < 1:
            raise ValueError(f"data.cache: expected a number of realisations >= 1, got {k}")
        t0 = time.perf_counter()
        if not 0 <= int(rank) < int(world):
            raise ValueError(f"PreparedCache: expected 0 <= rank < world, got rank {rank}, "
                             f"world {world}")
        n, c = len(data), self.CHUNK
        n_chunks = math.ceil(n / c)
        b = int(binning)
        with torch.no_grad():  # the front end's output shape, from one scene
            z1 = prepare(bin_sum(data.clean_range(0, 1)[0], b))
        self.inputs = torch.zeros((int(k), n, *z1.shape[1:]), dtype=torch.float16)
        self.border = torch.zeros((int(k), n), dtype=torch.int64)  # EmptyBorder widths
        owned: dict[int, list[int]] = {}  # chunk -> the realisations this process builds
        for r in range(int(k)):
            for j in range(n_chunks):
                if (r * n_chunks + j) % int(world) == int(rank):
                    owned.setdefault(j, []).append(r)
        bar = tqdm(total=sum(map(len, owned.values())), desc="realisation cache",
                   file=sys.stderr, disable=not progress, dynamic_ncols=True)
        with torch.no_grad():
            for j in sorted(owned):  # each chunk's clean transients read once
                i0, i1 = j * c, min(n, (j + 1) * c)
                full, per_point = data.clean_range(i0, i1)
                clean = bin_sum(full, b)  # the mean counts per point are the same
                for r in owned[j]:
                    gen = _generator(seed, 7, r, j)
                    item_gens = [_generator(seed, 7, r, j, q) for q in range(i1 - i0)]
                    if augment is not None and augment.active:  # at full resolution
                        varied = augment(full, _generator(seed, 8, r, j))
                        clean, per_point = bin_sum(varied, b), per_point_counts(varied)
                    tau = spad_resample(clean, per_point, photons, background, gen,
                                        item_gens, threads)
                    if border is not None and border.active:
                        wd = border.draw(i1 - i0, _generator(seed, 9, r, j))
                        tau, self.border[r, i0:i1] = border.counts(tau, wd), wd
                    self.inputs[r, i0:i1] = prepare(tau).to(torch.float16)
                    bar.update(1)
        bar.close()
        if int(world) > 1:
            import torch.distributed as dist

            flat = self.inputs.view(-1)
            for i0 in range(0, flat.numel(), self.REDUCE_ELEMENTS):
                part = flat[i0:i0 + self.REDUCE_ELEMENTS].float()  # exact: one owner each
                dist.all_reduce(part)
                flat[i0:i0 + part.numel()] = part.to(torch.float16)
            dist.all_reduce(self.border)  # zeros where another process built the chunk
        self.k = int(k)
        self.seconds = time.perf_counter() - t0

    def gather(self, r: torch.Tensor, idx: torch.Tensor, dims=(), swap: bool = False
               ) -> torch.Tensor:
        """Realisation ``r[i]`` of scene ``idx[i]`` for each ``i``, flipped along ``dims`` and
        then, with ``swap``, its wall axes swapped: ``(B, C, H, W)`` float32, contiguous.

        The same values as ``cache.inputs[r, idx].float()`` with the flips and swap applied
        after, in one float16 -> float32 copy per item (advanced indexing of the float16
        cache goes element by element on a CPU, and the flips would copy the batch again).
        """
        out = torch.empty((len(idx), *self.inputs.shape[2:]), dtype=torch.float32)
        for q, (rq, iq) in enumerate(zip(r.tolist(), idx.tolist(), strict=True)):
            out[q].copy_(apply_symmetry(self.inputs[rq, iq], dims, swap))
        return out


def _symmetry(gen: torch.Generator, cfg: dict, shape) -> tuple[list[int], bool]:
    """The training symmetry of one batch, drawn from ``gen``: the wall axes to flip and
    whether to swap them (``data.flips``, ``data.transpose``; a swap only for a square
    scan)."""
    dims: list[int] = []
    if cfg["data"]["flips"]:
        fy, fx = torch.rand(2, generator=gen) < 0.5
        dims = [i for i, f in ((-2, fy), (-1, fx)) if f]
    swap = False
    if cfg["data"].get("transpose") and shape[-1] == shape[-2]:
        swap = bool(torch.rand(1, generator=gen) < 0.5)
    return dims, swap


def _apply_symmetry(xs, dims: list[int], swap: bool):
    """Each of ``xs`` flipped along ``dims`` and then, with ``swap``, its last two axes
    swapped (:func:`nlosnet.models.unet.apply_symmetry`)."""
    return tuple(apply_symmetry(x, dims, swap) for x in xs)


def batches(data: DatasetArrays, cfg: dict, epoch: int, *, train: bool, rank: int = 0,
            world: int = 1, cache: PreparedCache | None = None,
            augment: SensorAugment | None = None, border: EmptyBorder | None = None):
    """Yield ``(tau, depth, albedo, mask)`` batches for one epoch (this rank's share).

    With a training ``cache``, the first entry is instead the prepared inputs of one cached
    realisation per scene (``(B, C, H, W)`` float32), drawn from ``(seed, epoch, batch)``.
    """
    n = len(data)
    bs = int(cfg["optim"]["batch_size"])
    seed = int(cfg["seed"])
    if train:
        order = np.random.default_rng([seed, epoch]).permutation(n)
    else:
        order = np.arange(n)
    n_b = math.ceil(n / bs) if not train else n // bs // world * world  # equal per rank
    photons = cfg["data"]["photons"]
    threads = max(1, int(cfg.get("threads") or torch.get_num_threads()))
    for j in range(n_b):
        if j % world != rank:
            continue
        idx = torch.as_tensor(order[j * bs:(j + 1) * bs])
        gen = _generator(seed, epoch, j, 1 if train else 2)
        d, a, m = data.depth[idx], data.albedo[idx], data.mask[idx]
        if train and cache is not None:  # the symmetry drawn first: gen has no other use here
            r = torch.randint(cache.k, (len(idx),), generator=_generator(seed, epoch, j, 4))
            dims, swap = _symmetry(gen, cfg, d.shape)
            tau = cache.gather(r, idx, dims, swap)
            d, a, m = _apply_symmetry((d, a, m), dims, swap)
            if border is not None:  # the cache's own widths (a border is symmetric)
                d, a, m = border.targets(d, a, m, cache.border[r, idx])
        else:
            if train and photons is not None and data.clean is not None:
                item_gens = [_generator(seed, epoch, j, 3, k) for k in range(len(idx))]
                clean, per_point = data.clean[idx], data.per_point[idx]
                if augment is not None and augment.active:
                    clean = augment(clean, _generator(seed, epoch, j, 5))
                    per_point = per_point_counts(clean)
                tau = spad_resample(clean, per_point, photons,
                                    cfg["data"]["background"], gen, item_gens, threads)
                if border is not None and border.active:
                    wd = border.draw(len(idx), _generator(seed, epoch, j, 6))
                    tau = border.counts(tau, wd)
                    d, a, m = border.targets(d, a, m, wd)
            elif data.noisy is None:
                raise ValueError(f"{data.path}: the stored counts were not loaded "
                                 "(DatasetArrays(noisy=False))")
            else:
                tau = data.noisy[idx]
            if train:  # drawn after the photon draws, which take gen first
                dims, swap = _symmetry(gen, cfg, d.shape)
                tau, d, a, m = _apply_symmetry((tau, d, a, m), dims, swap)
        yield tau, d, a, m
