"""Where the depth error is: masked depth RMSE split by pixel kind, models against methods.

Run::

    .venv/bin/python bench/bench_error_anatomy.py --test data/default_test.h5 --n 100 \
        --model nlosnet/zoo/physics_confocal32.pt --methods lct

On the first ``--n`` samples' clean transients (noise-free: the split is about the scenes,
not the noise), every masked pixel is one of: **depth jump** (a 4-neighbour inside the mask
whose true depth differs by more than ``--jump`` m: an occlusion edge between two surfaces),
**silhouette** (a 4-neighbour outside the mask, no jump) or **other**. For each kind the table
gives its share of the masked pixels, its share of the squared error and its RMSE; a second
table splits by the scan-border ring. Classical methods run through
``nlosnet.reconstruct.reconstruct_capture`` with no options, models on the same transients.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def pixel_kinds(depth: np.ndarray, mask: np.ndarray, jump: float) -> dict[str, np.ndarray]:
    """Boolean ``(N, H, W)`` maps of the depth-jump, silhouette and other masked pixels of a
    bool ``mask``."""
    sil = np.zeros_like(mask)
    jmp = np.zeros_like(mask)
    for axis in (1, 2):  # each pair of 4-neighbours along rows, then columns
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        lo, hi = tuple(lo), tuple(hi)
        both = mask[lo] & mask[hi]
        step = both & (np.abs(depth[lo] - depth[hi]) > jump)
        jmp[lo] |= step
        jmp[hi] |= step
        sil[lo] |= mask[lo] & ~mask[hi]
        sil[hi] |= mask[hi] & ~mask[lo]
    return {"depth jump": jmp, "silhouette": sil & ~jmp, "other": mask & ~sil & ~jmp}


def border_rings(shape: tuple[int, int, int], mask: np.ndarray) -> dict[str, np.ndarray]:
    h, w = shape[1:]
    iy, ix = np.arange(h)[:, None], np.arange(w)[None, :]
    ring = np.minimum(np.minimum(iy, h - 1 - iy), np.minimum(ix, w - 1 - ix))
    ring = np.broadcast_to(ring, shape)
    return {"border ring 0": mask & (ring == 0), "border ring 1": mask & (ring == 1),
            "inner": mask & (ring >= 2)}


def split_rows(name: str, err: np.ndarray, parts: dict[str, np.ndarray], m: np.ndarray):
    total = float((err[m] ** 2).sum())
    rows = [(name, "all", 1.0, 1.0, 1000 * np.sqrt((err[m] ** 2).mean()))]
    for kind, sel in parts.items():
        if not sel.any():
            continue
        sq = float((err[sel] ** 2).sum())
        rows.append((name, kind, sel.sum() / m.sum(), sq / total,
                     1000 * np.sqrt((err[sel] ** 2).mean())))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--test", required=True, help="test-split dataset file")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--model", action="append", default=[], help="checkpoint (.pt); repeat")
    ap.add_argument("--methods", nargs="*", default=["lct"])
    ap.add_argument("--jump", type=float, default=0.08, help="depth jump threshold (m)")
    args = ap.parse_args(argv)

    import h5py
    import torch

    from nlosnet.io.nlosnet_h5 import DatasetFile
    from nlosnet.models import load_checkpoint
    from nlosnet.reconstruct import reconstruct_capture

    with DatasetFile(args.test) as ds:  # geometry once; samples as in bench_models.py
        tmpl = ds.capture(0)
    with h5py.File(args.test, "r") as h5:
        n = min(args.n, h5["transient"].shape[0])
        clean = h5["transient_clean"][:n].astype(np.float32)
        depth, mask = h5["depth"][:n], h5["mask"][:n].astype(bool)
    tau = torch.from_numpy(clean)
    preds = {}
    for method in args.methods:
        preds[method] = np.stack([
            np.asarray(reconstruct_capture(tmpl.replace(transient=clean[i]), method).depth)
            for i in range(n)])
    for path in args.model:
        model = load_checkpoint(path).eval()
        with torch.no_grad():
            out = torch.cat([model(tau[i:i + 10]) for i in range(0, n, 10)])
        preds["/".join(str(path).split("/")[-2:])] = out[:, 0].numpy()
    kinds = pixel_kinds(depth, mask, args.jump)
    rings = border_rings(depth.shape, mask)
    print(f"## {args.test}: first {n} samples, clean transients; depth jump > {args.jump} m\n")
    for title, parts in (("pixel kind", kinds), ("scan border", rings)):
        print(f"| method | {title} | share of pixels | share of squared error | RMSE mm |")
        print("|---|---|---|---|---|")
        for name, p in preds.items():
            for row in split_rows(name, p - depth, parts, mask):
                print(f"| {row[0]} | {row[1]} | {row[2]:.3f} | {row[3]:.3f} | {row[4]:.1f} |")
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
