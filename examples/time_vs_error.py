"""Time against error: nlosnet eval on the demo scenes, a few methods.

Run: ``.venv/bin/python examples/time_vs_error.py [--small] [--out DIR]``; writes the report
to ``DIR/report/`` and copies its plot to ``DIR/time_vs_error.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true", help="two scenes, no noise curves")
    ap.add_argument("--out", default="examples/out")
    args = ap.parse_args()
    out = Path(args.out)
    from eval.evaluate import evaluate
    from eval.report import write_report
    from nlosnet.default_scene import write_demo_dataset

    data = write_demo_dataset(out / "demo_scenes.h5")
    methods = ["rsd", "lct", "fk", "shipped"] if args.small else ["bp", "fbp", "pf", "rsd",
                                                                 "lct", "fk", "sart",
                                                                 "shipped"]
    res = evaluate([data], methods, out / "report", n=2 if args.small else None,
                   noise_n=0 if args.small else 2, figures=2, memory=not args.small,
                   progress=False, fresh=True,
                   settings={"lct": [{}, {"snr": 1.0}], "fk": [{}, {"time_binning": 2}],
                             "default": [{}]})
    paths = write_report(res, out / "report")
    (out / "time_vs_error.png").write_bytes(paths["time_vs_error"].read_bytes())
    for r in res["table"]:
        print(f"{r['method']:24s} {r['setting']:16s} {r['depth_rmse_mm']:7.1f} mm "
              f"{1000 * r['median_time_s']:8.1f} ms{' *' if r['pareto'] else ''}")
    print(f"-> {out / 'time_vs_error.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
