"""The captures an evaluation runs on, with their ground truth and clean transients.

Inputs (``nlosnet eval --data``):

- a dataset file (``nlosnet data-gen``): every sample (or the first ``n``), its ground truth,
  and its ``transient_clean`` when the file has one;
- a capture file in any supported format: ground truth from ``<stem>_gt.h5`` beside it (a
  reconstruction file such as ``nlosnet demo`` writes) when that exists, and the capture
  itself as the clean transient when its metadata says ``noise: none`` (a noise-free render).

Noise curves re-noise the clean transients with the SPAD model of ``docs/concepts.md``
(:func:`data_gen.noise.spad_counts`), with one seed per (curve, level, capture), so a rerun
or a resumed run draws the same counts.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nlosnet.errors import CaptureError


@dataclass
class Sample:
    """One capture of an evaluation."""

    id: str  # unique key: "<file name>" or "<file name>[i]"
    capture: object  # nlosnet.capture.Capture, the counts as stored
    clean: np.ndarray | None  # (T, H, W) noise-free transient, or None
    gt: dict | None  # {'depth', 'mask', 'albedo'} (H, W), or None
    scene: dict | None = None
    path: Path | None = None  # the file it came from
    index: int | None = None  # its sample index in a dataset file


def _gt_beside(path: Path, shape) -> dict | None:
    cand = path.with_name(f"{path.stem}_gt.h5")
    if not cand.is_file():
        return None
    from nlosnet.io.recon import read_reconstruction

    rec = read_reconstruction(cand)
    gt = {"depth": np.asarray(rec.depth, np.float32), "mask": np.asarray(rec.mask, bool),
          "albedo": np.asarray(rec.albedo, np.float32)}
    for name, arr in gt.items():
        if arr.shape != tuple(shape):
            raise CaptureError(f"ground truth {arr.shape} does not match the capture's grid "
                               f"{tuple(shape)}", file=cand, field=name)
    return gt


def load_samples(paths, n: int | None = None) -> list[Sample]:
    """The samples of the given dataset and capture files (at most ``n`` in all)."""
    from nlosnet.io import detect_format, read_capture
    from nlosnet.io.nlosnet_h5 import DatasetFile

    out: list[Sample] = []
    names = set()
    for spec in paths:
        p = Path(spec)
        if not p.is_file():
            raise CaptureError("no such file", file=p)
        if p.name in names:
            raise CaptureError("two inputs share this file name (results are keyed by it)",
                               file=p)
        names.add(p.name)
        if detect_format(p) == "nlosnet-dataset":
            with DatasetFile(p) as ds:
                has_clean = ds.has_field("transient_clean")
                for i in range(len(ds)):
                    if n is not None and len(out) >= n:
                        break
                    cap = ds.capture(i)
                    clean = (np.asarray(ds.capture(i, "transient_clean").transient,
                                        np.float32) if has_clean else None)
                    try:
                        scene = ds.scene_spec(i)
                    except (ValueError, KeyError):
                        scene = None
                    out.append(Sample(f"{p.name}[{i}]", cap, clean, ds.ground_truth(i), scene,
                                      p, i))
        else:
            if n is not None and len(out) >= n:
                break
            cap = read_capture(p)
            clean = None
            if str(cap.metadata.get("noise", "")).lower() == "none":
                clean = np.asarray(cap.transient, np.float32)
            out.append(Sample(p.name, cap, clean, _gt_beside(p, cap.grid_shape),
                              cap.metadata.get("scene"), p))
    if not out:
        raise CaptureError("no captures to evaluate", field="data")
    return out


def level_seed(base: int, section: str, level: str, sample_id: str) -> list[int]:
    """A stable seed sequence for one (curve, level, capture)."""
    return [int(base), zlib.crc32(section.encode()), zlib.crc32(level.encode()),
            zlib.crc32(sample_id.encode())]


def renoise(sample: Sample, photons: float, jitter_fwhm: float, seed: list[int],
            background: float = 0.0):
    """The sample's capture with its clean transient re-drawn by the SPAD model."""
    from data_gen.noise import spad_counts

    if sample.clean is None:
        raise CaptureError("no clean transient to re-noise", file=sample.id,
                           field="transient_clean")
    rng = np.random.default_rng(seed)
    counts, _ = spad_counts(sample.clean, sample.capture.delta_t, photons=photons,
                            background=background, jitter_fwhm=jitter_fwhm, rng=rng)
    return sample.capture.replace(transient=counts)
