"""The depth range's near end from the signal's earliest return: time saved, error unchanged.

Run::

    .venv/bin/python bench/bench_near_range.py                 # 36 scenes + a two-plane one
    .venv/bin/python bench/bench_near_range.py --n 8 --kind single_laser

Captures that record no hidden-volume bounds (y-tal files of other tools, for example) are
reconstructed by ``nlosnet reconstruct`` over a depth range chosen from the signal
(``docs/concepts.md``, "Defaults"). This benchmark renders ``--n`` scenes of one to three
random rectangles parallel to the wall at 0.40-1.00 m with the three-bounce forward model
(``nlosnet.default_scene.render_scene``; its own draw, not data_gen's), Poisson counts at
``--photons`` per scan point, drops the bounds, and runs every classical method twice:
with the near end at the wall (the old default, ``near_from_support=False``) and at the
nearest depth the earliest return allows (the default). It prints the mean masked depth RMSE
and the median time of each, and a scene of two planes (0.45 and 0.95 m) alone.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from baselines import registry

METHODS = registry.names(iterative=False)  # the direct methods of the registry


def random_scene(rng: np.random.Generator) -> tuple:
    """One to three rectangles ``(x0, x1, y0, y1, z, albedo)`` at 0.40-1.00 m."""
    rects = []
    for _ in range(int(rng.integers(1, 4))):
        w, h = rng.uniform(0.12, 0.45, 2)
        cx, cy = rng.uniform(-0.45 + w / 2, 0.45 - w / 2), rng.uniform(-0.45 + h / 2,
                                                                       0.45 - h / 2)
        rects.append((cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2,
                      float(rng.uniform(0.40, 1.00)), float(rng.uniform(0.4, 1.0))))
    return tuple(rects)


def capture_of(rects, config, photons: float, rng):
    from nlosnet.default_scene import render_scene, scene_ground_truth

    cap = render_scene(rects, config, photons_per_point=photons)
    noisy = rng.poisson(np.clip(cap.transient, 0, None)).astype(np.float32)
    cap = cap.replace(transient=noisy, volume_bounds=None, metadata={})
    return cap, scene_ground_truth(rects, config)


def run(cap, gt, method: str, near: bool) -> tuple[float, float, float]:
    """Masked depth RMSE (mm), run time (s) and the near end (m) of one reconstruction."""
    from nlosnet.reconstruct import quiet_log, reconstruct_capture

    depth, mask, _ = gt
    t0 = time.perf_counter()
    with quiet_log():
        res = reconstruct_capture(cap, method, near_from_support=near)
    dt = time.perf_counter() - t0  # the whole call: range choice, method, maps
    err = 1000 * float(np.sqrt(np.mean((res.depth[mask] - depth[mask]) ** 2)))
    return err, dt, float(res.z[0])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=36, help="random scenes (default 36)")
    ap.add_argument("--seed", type=int, default=0, help="scene and noise seed (default 0)")
    ap.add_argument("--photons", type=float, default=1e4,
                    help="expected counts per scan point (default 1e4)")
    ap.add_argument("--kind", choices=("confocal", "single_laser"), default="confocal")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    args = ap.parse_args()
    import dataclasses

    from nlosnet.geometry import DEFAULT_GEOMETRY

    config = dataclasses.replace(DEFAULT_GEOMETRY, kind=args.kind, laser_spot=(0.2, 0.0))
    rng = np.random.default_rng(args.seed)
    scenes = [random_scene(rng) for _ in range(args.n)]
    two_planes = ((-0.40, 0.40, -0.40, 0.0, 0.45, 0.8), (-0.40, 0.40, 0.0, 0.40, 0.95, 0.8))
    t0 = time.perf_counter()
    caps = [capture_of(r, config, args.photons, rng) for r in scenes]
    two = capture_of(two_planes, config, args.photons, rng)
    print(f"# near end of the depth range: {args.n} random scenes ({args.kind}, 32 x 32 x "
          f"256, 1 cm bins, {args.photons:g} photons per point, no volume bounds; rendered "
          f"in {time.perf_counter() - t0:.0f} s) and a two-plane scene\n")
    print("| method | near end from | mean near end m | mean depth RMSE mm | median time s "
          "| two planes: RMSE mm |")
    print("|---|---|---|---|---|---|")
    for m in args.methods:
        for near in (False, True):
            res = [run(c, g, m, near) for c, g in caps]
            err2, _, _ = run(*two, m, near)
            print(f"| {m} | {'earliest return' if near else 'wall'} | "
                  f"{np.mean([r[2] for r in res]):.3f} | {np.mean([r[0] for r in res]):.1f} | "
                  f"{np.median([r[1] for r in res]):.4f} | {err2:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
