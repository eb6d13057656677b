"""A training curve and predictions: a small physics-informed model trained on the demo
scenes (``nlosnet train``'s engine), then its predictions next to the ground truth.

Run: ``.venv/bin/python examples/training_curve.py [--small] [--out DIR]``. The four demo
scenes are both the training and the validation set here (an overfitting demonstration, not
a held-out result: see the model card for those). Writes ``DIR/run/`` (config, metrics.csv,
checkpoints) and ``DIR/training_curve.png`` (losses and validation depth RMSE per epoch, and
depth truth vs prediction per scene).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true", help="fewer epochs (CI)")
    ap.add_argument("--out", default="examples/out")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import torch

    from nlosnet.default_scene import write_demo_dataset
    from nlosnet.io.nlosnet_h5 import DatasetFile
    from train.config import load
    from train.loop import load_model, train

    data = write_demo_dataset(out / "demo_scenes.h5")
    epochs = 6 if args.small else 40
    cfg = load(None, [f"data.train={data}", f"data.val={data}", "model.family=physics",
                      "model.options.features=0", "model.options.time_binning=8",
                      "model.options.base=8", f"optim.epochs={epochs}",
                      f"optim.patience={epochs}", "optim.batch_size=2", "optim.lr=3e-3",
                      "loss.depth_norm=rmse", "threads=2"])
    train(cfg, out / "run", progress=False)
    rows = list(csv.DictReader(open(out / "run" / "metrics.csv")))
    model = load_model(out / "run" / "best.pt")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with DatasetFile(data) as ds:
        n = len(ds)
        fig, axes = plt.subplots(2, n + 1, figsize=(2.2 * (n + 1), 4.4))
        ep = [int(r["epoch"]) for r in rows]
        axes[0, 0].plot(ep, [float(r["train_loss"]) for r in rows], label="train loss")
        axes[0, 0].plot(ep, [float(r["val_loss"]) for r in rows], label="val loss")
        axes[0, 0].legend(fontsize=7)
        axes[0, 0].set_xlabel("epoch")
        axes[1, 0].plot(ep, [1000 * float(r["val_depth_rmse_m"]) for r in rows], "o-")
        axes[1, 0].set_xlabel("epoch")
        axes[1, 0].set_ylabel("depth RMSE (mm)")
        for i in range(n):
            gt = ds.ground_truth(i)
            with torch.no_grad():
                p = model(torch.as_tensor(ds.capture(i).transient)[None])[0].numpy()
            for row, img in ((0, np.where(gt["mask"], gt["depth"], np.nan)),
                             (1, np.where(p[2] > 0, p[0], np.nan))):
                ax = axes[row, i + 1]
                ax.imshow(img, vmin=0.3, vmax=1.2, cmap="viridis", origin="lower")
                ax.set_xticks([])
                ax.set_yticks([])
            axes[0, i + 1].set_title(f"scene {i}: truth", fontsize=8)
            axes[1, i + 1].set_title("prediction", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "training_curve.png", dpi=100)
    print(f"{len(rows)} epochs: train loss {rows[0]['train_loss'][:6]} -> "
          f"{rows[-1]['train_loss'][:6]}, val depth RMSE "
          f"{1000 * float(rows[-1]['val_depth_rmse_m']):.1f} mm -> {out / 'training_curve.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
