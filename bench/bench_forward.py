"""Benchmark the three-bounce forward model and what its skips save.

Run: ``.venv/bin/python bench/bench_forward.py [--repeats N]``. Prints a table: operator,
size, median time with and without skipping (zero voxels in A, all-zero traces in A^T),
and the largest difference between the two relative to the output's maximum (the skips
are exact; only float32 summation order differs).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from baselines import Scan, ThreeBounceOperator, VoxelGrid, wall_grid


def median_time(fn, repeats: int) -> tuple[float, torch.Tensor]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def rel_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    return ((a - b).abs().max() / b.abs().max().clamp_min(1e-30)).item()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.manual_seed(0)
    rows = []
    grid = wall_grid(1.0, 32)
    vox = VoxelGrid.regular((-0.5, 0.5), (-0.5, 0.5), (0.3, 1.2), (45, 32, 32))
    ops = {skip: ThreeBounceOperator(Scan("confocal", grid, 0.01, 0.0, 256), vox,
                                     skip_zeros=skip)
           for skip in (True, False)}
    # a sparse scene: two planar patches (2 % of the voxels)
    rho = torch.zeros(1, *vox.shape)
    rho[0, 10, 8:20, 6:14] = 1.0
    rho[0, 30, 18:26, 18:30] = 0.5
    res = {skip: median_time(lambda op=op: op.A(rho), args.repeats) for skip, op in ops.items()}
    rows.append(("A (forward), 2 % non-zero voxels", "32x32x256 <- 45x32x32",
                 res[True][0], res[False][0], rel_diff(res[True][1], res[False][1])))
    y = ops[False].A(rho)
    y[..., :, :16] = 0  # half the scan points carry no counts
    res = {skip: median_time(lambda op=op: op.A_adjoint(y), args.repeats)
           for skip, op in ops.items()}
    rows.append(("A^T (adjoint), half the scan empty", "45x32x32 <- 32x32x256",
                 res[True][0], res[False][0], rel_diff(res[True][1], res[False][1])))
    print(f"{'operator':38s} {'size':24s} {'skip (s)':>9s} {'no skip (s)':>12s} "
          f"{'saved':>7s} {'rel. diff':>11s}")
    for name, size, t_skip, t_full, diff in rows:
        print(f"{name:38s} {size:24s} {t_skip:9.3f} {t_full:12.3f} "
              f"{1 - t_skip / t_full:7.0%} {diff:11.2e}")
    print(f"(float32, {torch.get_num_threads()} threads, median of {args.repeats})")


if __name__ == "__main__":
    main()
