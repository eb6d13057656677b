"""Point-scatterer tour: two points rendered with the forward model, every method.

Run: ``.venv/bin/python examples/point_scatterer_tour.py [--small] [--out DIR]``; writes
``DIR/point_scatterer_tour.png`` (depth of each method where its mask is set, and each
method's depth error at the two points).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from baselines import METHODS, Reconstructor, Scan, ThreeBounceOperator, VoxelGrid, volume_maps
from nlosnet.grids import wall_grid


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true", help="16 x 16 x 128 (CI size)")
    ap.add_argument("--out", default="examples/out")
    args = ap.parse_args()
    n, t, dt = (16, 128, 0.02) if args.small else (32, 256, 0.01)
    grid = torch.as_tensor(wall_grid(1.0, n))
    scan = Scan("confocal", grid, dt, 0.0, t)
    points = [(-0.2, 0.1, 0.55), (0.2, -0.15, 0.85)]  # (x, y, z) in metres
    tau = torch.zeros(1, t, n, n, dtype=torch.float64)
    for x, y, z in points:
        vox = VoxelGrid(torch.tensor([x]), torch.tensor([y]), torch.tensor([z]))
        op = ThreeBounceOperator(Scan("confocal", grid, dt, 0.0, t), vox)
        tau = tau + op.A(torch.ones(1, 1, 1, 1, dtype=torch.float64))
    tau = tau.float()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METHODS), figsize=(1.9 * len(METHODS), 2.4))
    for ax, method in zip(axes, METHODS, strict=True):
        t0 = time.perf_counter()
        rec = Reconstructor(method, scan, (0.3, 1.2))
        with torch.no_grad():
            maps = volume_maps(rec(tau), rec.z)
        dt_s = time.perf_counter() - t0
        depth = maps.depth[0].numpy()
        errs = []
        for x, y, z in points:
            ix = int(np.argmin(np.abs(grid[0, :, 0].numpy() - x)))
            iy = int(np.argmin(np.abs(grid[:, 0, 1].numpy() - y)))
            errs.append(abs(float(depth[iy, ix]) - z))
        print(f"{method:5s} depth error at the points {1000 * max(errs):6.1f} mm, "
              f"{dt_s:.3f} s")
        ax.imshow(np.where(maps.mask[0].numpy(), depth, np.nan), vmin=0.3, vmax=1.2,
                  cmap="viridis", origin="lower")  # rows along +y: +y up
        ax.set_title(f"{method}\n{1000 * max(errs):.0f} mm", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("two point scatterers at 0.55 and 0.85 m: depth where each mask is set",
                 fontsize=9)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out / "point_scatterer_tour.png", dpi=100)
    print(f"-> {out / 'point_scatterer_tour.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
