"""Benchmark the iterative solvers: time per iteration and to convergence.

Run: ``.venv/bin/python bench/bench_iterative.py [--sizes 32x256 64x512] [--threads 2]``.

For each confocal size (scan points per side x bins, the default wall and bin width scaled
so the window covers the default depth range), a capture of two patches rendered with the
three-bounce model at 1e4 photons per scan point (Poisson) is solved by every solver with
its defaults (``baselines.iterative_methods.DEFAULTS``) and with ``tol=None`` for a fixed
iteration count. Prints: median time per iteration (over the fixed-count run), iterations
and time until the solver's default stopping rule is met (or its default iteration cap),
the final relative residual, and the LCT's time for scale. Float32, CPU.
"""

from __future__ import annotations

import argparse
import time

import torch

from baselines import LCT, Scan, ThreeBounceOperator, VoxelGrid, wall_grid
from baselines.iterative_methods import DEFAULTS, SOLVERS, IterativeReconstruction


def capture(n: int, t: int, photons: float = 1e4, seed: int = 0):
    dt = 2.56 / t
    grid = torch.as_tensor(wall_grid(1.0, n))
    scan = Scan("confocal", grid, dt, 0.0, t)
    z = torch.tensor([0.55, 0.85], dtype=torch.float64)
    xs, ys = grid[0, :, 0].clone(), grid[:, 0, 1].clone()
    vox = VoxelGrid(xs, ys, z)
    rho = torch.zeros(1, 2, n, n, dtype=torch.float64)
    rho[0, 0, n // 4: n // 2, n // 4: n // 2] = 1.0
    rho[0, 1, n // 2: 3 * n // 4, n // 2: 7 * n // 8] = 0.7
    with torch.no_grad():
        tau = ThreeBounceOperator(Scan("confocal", grid, dt, 0.0, t), vox,
                                  wall_cosines=True).A(rho)
    tau = tau / tau.sum() * photons * n * n
    g = torch.Generator().manual_seed(seed)
    return scan, torch.poisson(tau, generator=g).float()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", default=["32x256", "64x512"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--fixed", type=int, default=10, help="iterations of the timed run")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for size in args.sizes:
        n, t = (int(v) for v in size.split("x"))
        scan, tau = capture(n, t)
        zr = (0.3, 1.2)
        lct = LCT(scan, zr)
        lct(tau)
        t0 = time.perf_counter()
        with torch.no_grad():
            lct(tau)
        t_lct = time.perf_counter() - t0
        for method in SOLVERS:
            fixed = IterativeReconstruction(method, scan, zr, tol=None, iterations=args.fixed)
            with torch.no_grad():
                fixed(tau)  # warm-up: FFT plans, spectra
                t0 = time.perf_counter()
                fixed(tau)
                per_it = (time.perf_counter() - t0) / args.fixed
                rec = IterativeReconstruction(method, scan, zr)
                rec(tau)
                t0 = time.perf_counter()
                rec(tau)
                t_conv = time.perf_counter() - t0
            info = rec.info
            rows.append((f"{n}x{n}x{t}", method, per_it, info.iterations, info.converged,
                         t_conv, info.residual[-1], t_lct))
            print(f"  {rows[-1]}", flush=True)
    print()
    print("| capture | solver | ms / iteration | iterations (default stop) | converged | "
          "time to stop (s) | final rel. residual | LCT (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for cap, m, per_it, its, conv, tc, res, tl in rows:
        print(f"| {cap} | {m} | {1000 * per_it:.1f} | {its} (cap {DEFAULTS[m]['iterations']}) "
              f"| {'yes' if conv else 'no'} | {tc:.2f} | {res:.3f} | {tl:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
