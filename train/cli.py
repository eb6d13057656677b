"""``nlosnet train`` (registered through the ``nlosnet.commands`` entry point).

``nlosnet train --config CFG.yaml [key.sub=value ...] --out runs/NAME [--resume]``; under
``torchrun --nproc_per_node N -m nlosnet.cli train ...`` it trains with DDP (gloo).
"""

from __future__ import annotations


def cmd_train(args) -> int:
    from train.config import load
    from train.loop import train

    cfg = load(args.config, args.overrides)
    best = train(cfg, args.out, resume=args.resume, progress=not args.no_progress,
                 overwrite=args.overwrite)
    if best:
        print(f"train: {args.out}: best epoch {best['epoch']}, val loss {best['val_loss']:.4f}, "
              f"depth RMSE {1000 * best['val_depth_rmse_m']:.1f} mm, mask IoU "
              f"{best['val_mask_iou']:.3f}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("train", help="train a model on nlosnet datasets (CPU; DDP with "
                                     "torchrun)",
                       description="Train a U-Net, physics-informed or unrolled model. The "
                                   "config file is merged over the defaults, then the "
                                   "key.sub=value overrides.")
    p.add_argument("--config", help="config YAML (see train/config.py)")
    p.add_argument("overrides", nargs="*", help="key.sub=value overrides, e.g. optim.lr=1e-3")
    p.add_argument("--out", required=True, help="run folder (made once the data are read)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run of the same config in OUT from OUT/last.pt")
    p.add_argument("--overwrite", action="store_true",
                   help="discard the run in OUT (its checkpoints, metrics and exported "
                        "models) and start afresh")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bars (tqdm on stderr)")
    p.set_defaults(func=cmd_train)
