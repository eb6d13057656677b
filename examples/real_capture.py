"""A Stanford confocal capture reconstructed by every classical method.

Run: ``.venv/bin/python examples/real_capture.py [--capture FILE.mat] [--small] [--out DIR]``.
Uses ``../shared/data/real/data_exit_sign.mat`` when it exists (O'Toole et al. 2018); without
it (a clean clone, CI) the built-in scene is rendered at the Stanford captures' 4 ps bins and
written as a Stanford ``.mat`` first, so the same reader, direct-light gate and radiometry
run. Writes ``DIR/real_capture.png``: each method's albedo (maximum over depth, where the
letters of the exit sign read) with its time and the depth of its brightest point.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def synthetic_stanford(path: Path, n: int) -> Path:
    """The built-in scene as a Stanford ``.mat``: ``rect_data (N, N, T)``, ``width``."""
    import scipy.io

    from nlosnet.default_scene import render_scene
    from nlosnet.geometry import CaptureGeometry

    cfg = CaptureGeometry(n_points=n, n_bins=2048, delta_t=0.0012)
    cap = render_scene(config=cfg, samples_per_m=2 * n, photons_per_point=2e3)
    from nlosnet.io.stanford import transient_to_rect

    counts = np.random.default_rng(0).poisson(cap.transient).astype(np.uint16)
    scipy.io.savemat(path, {"rect_data": transient_to_rect(counts),
                            "width": np.array([[cfg.wall_size / 2]])})
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--capture", help="a Stanford .mat (default: the exit sign, if present)")
    ap.add_argument("--small", action="store_true", help="synthetic 16 x 16 capture (CI)")
    ap.add_argument("--out", default="examples/out")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from baselines.registry import names
    from nlosnet.io import read_capture
    from nlosnet.reconstruct import reconstruct_capture

    METHODS = names()

    path = Path(args.capture) if args.capture else REAL / "data_exit_sign.mat"
    if args.small or not path.exists():
        path = synthetic_stanford(out / "synthetic_stanford.mat", 16 if args.small else 32)
    cap = read_capture(path)
    print(f"{path.name}: {cap.transient.shape}, {cap.delta_t * 1000:.1f} mm bins")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METHODS), figsize=(1.9 * len(METHODS), 2.4))
    for ax, method in zip(axes, METHODS, strict=True):
        t0 = time.perf_counter()
        res = reconstruct_capture(cap, method)
        dt = time.perf_counter() - t0
        print(f"{method:5s} {dt:7.2f} s, depth of the brightest point "
              f"{float(res.depth.flat[np.argmax(res.albedo)]):.3f} m")
        z = float(res.depth.flat[np.argmax(res.albedo)])
        ax.imshow(res.albedo, cmap="inferno", vmin=0, vmax=1, origin="lower")
        ax.set_title(f"{method}\n{dt:.2f} s, {z:.2f} m", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"{path.name}: albedo of every method (time, depth of the brightest point)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "real_capture.png", dpi=100)
    print(f"-> {out / 'real_capture.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
