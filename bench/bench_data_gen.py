"""Benchmark dataset generation: captures per minute, ground truth and noise included.

Run: ``.venv/bin/python bench/bench_data_gen.py [--n 60] [--workers 1 2]``. For each size
(confocal 32x32x256 and 64x64x512 at 1024 samples per scan point, the default scene
families) it runs :func:`data_gen.dataset.generate` on ``n`` samples in a temporary folder
(render, ground-truth ray casting, SPAD noise, the atomic part files and the final HDF5
file) and prints captures per minute, seconds per capture spent in Mitsuba, and the file
size per sample.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

SIZES = {"confocal 32x32x256": {"n_points": 32, "n_bins": 256, "delta_t": 0.01},
         "confocal 64x64x512": {"n_points": 64, "n_bins": 512, "delta_t": 0.005}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=60, help="captures per size (default 60)")
    ap.add_argument("--n64", type=int, default=20, help="captures for 64x64 (default 20)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--spp", type=int, default=1024)
    args = ap.parse_args()
    from data_gen.dataset import generate
    from nlosnet.io.nlosnet_h5 import DatasetFile

    rows = []
    for label, cap in SIZES.items():
        n = args.n if "32x32" in label else args.n64
        for w in args.workers:
            cfg = {"capture": {**cap, "spp": args.spp}}
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "d.h5"
                t0 = time.perf_counter()
                generate(cfg, n, out, seed=0, workers=w, progress=False)
                dt = time.perf_counter() - t0
                with DatasetFile(out) as ds:
                    render_s = ds.metadata.get("render_s_mean", float("nan"))
                size = os.path.getsize(out) / n / 1e6
            rows.append((label, args.spp, w, n, dt, 60 * n / dt, render_s, size))
            print(f"  {label} workers={w}: {60 * n / dt:.0f} captures/min", flush=True)
    print()
    print(f"| {'capture':20s} | {'spp':>5s} | {'workers':>7s} | {'n':>4s} | {'wall s':>7s} | "
          f"{'captures/min':>12s} | {'render s':>8s} | {'MB/sample':>9s} |")
    print("|" + "|".join("-" * (k + 2) for k in (20, 5, 7, 4, 7, 12, 8, 9)) + "|")
    for label, spp, w, n, dt, rate, rs, size in rows:
        print(f"| {label:20s} | {spp:5d} | {w:7d} | {n:4d} | {dt:7.1f} | {rate:12.0f} | "
              f"{rs:8.3f} | {size:9.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
