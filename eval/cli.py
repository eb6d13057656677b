"""``nlosnet eval`` and ``nlosnet stress``.

Registered with the ``nlosnet`` command line through the ``nlosnet.commands`` entry point
(pyproject.toml), so that :mod:`nlosnet` never imports :mod:`eval`.
"""

from __future__ import annotations

import argparse
import sys

from eval.settings import classical


def default_methods() -> tuple[str, ...]:
    """``all``: every registered method and the shipped model."""
    return (*classical(), "shipped")


def _methods(text: str) -> list[str]:
    items = [m.strip() for m in text.split(",") if m.strip()]
    if not items:
        raise argparse.ArgumentTypeError("expected a comma-separated list of methods")
    out = []
    for m in items:
        out.extend(default_methods() if m == "all" else [m])
    return list(dict.fromkeys(out))


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}"
                                         ) from None


def cmd_eval(args) -> int:
    from eval.evaluate import evaluate
    from eval.report import write_report
    from eval.settings import SettingsError, load_settings
    from nlosnet.io.outputs import check_paths

    if args.settings and args.defaults_only:
        raise SettingsError("--settings and --defaults-only exclude each other")
    check_paths({}, {f"--data {d}": d for d in args.data}, folders={"--out": args.out})
    settings = load_settings(args.settings) if args.settings else None
    if args.defaults_only:
        settings = {"default": [{}]}
    if args.methods is None:
        args.methods = list(default_methods())
    results = evaluate(args.data, args.methods, args.out, settings=settings,
                       settings_source=args.settings, n=args.n, noise_n=args.noise_n,
                       photons=args.photons, jitters_ps=args.jitter, figures=args.figures,
                       seed=args.seed, memory=not args.no_memory,
                       progress=not args.no_progress, fresh=args.fresh or args.overwrite)
    stress = None
    if args.stress:
        from eval.stress import stress as run_stress

        stress = run_stress(args.methods, size=args.stress, seed=args.seed,
                            progress=not args.no_progress)
    paths = write_report(results, args.out, stress)
    from eval.report import fmt

    print(f"eval: {len(results['captures'])} captures, {len(results['table'])} "
          f"(method, setting) rows -> {paths['report.html']} (+ report.md, results.json)")
    print()
    print(f"{'method':24s} {'setting':22s} {'RMSE mm':>8s} {'MAE mm':>7s} {'IoU':>6s} "
          f"{'ms':>8s}")
    for r in results["table"]:
        star = " *" if r.get("pareto") else ""
        print(f"{r['method'][:24]:24s} {r['setting'][:22]:22s} "
              f"{fmt(r['depth_rmse_mm'], '{:.1f}'):>8s} {fmt(r['depth_mae_mm'], '{:.1f}'):>7s} "
              f"{fmt(r['mask_iou'], '{:.3f}'):>6s} {fmt(r['median_time_s'], 'ms'):>8s}{star}")
    print("(* on the Pareto front of time against depth RMSE)")
    if stress is not None:
        from eval.report import stress_summary

        print(f"\nstress: {stress_summary(stress)}")
    missing = results.get("without_ground_truth") or []
    if missing:
        shown = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3
                                          else "")
        print(f"\neval: {len(missing)} of {len(results['captures'])} captures have no ground "
              f"truth ({shown}), so no error is scored on them (only times); a capture's "
              f"ground truth is read from <stem>_gt.h5 beside it", file=sys.stderr)
    if results["errors"]:
        print(f"\neval: {sum(e['runs'] for e in results['errors'])} runs failed; see the "
              f"report's 'Failed runs' ({paths['report.html']})", file=sys.stderr)
        return 1
    return 0


def cmd_stress(args) -> int:
    import json
    from pathlib import Path

    from eval.report import stress_figure
    from eval.stress import markdown, stress
    from nlosnet.io.atomic import atomic_path
    from nlosnet.io.outputs import OutputError, check_paths, claim, run_record

    if args.methods is None:
        args.methods = list(default_methods())
    out = Path(args.out) if args.out else None
    run = run_record("stress", methods=list(map(str, args.methods)), size=args.size,
                     seed=args.seed, cases=args.cases)
    files = ("stress.json", "stress.md", "stress.png")
    if out is not None:  # before any case runs: stress.json records the run of all three
        check_paths({f: out / f for f in files}, folders={"--out": out})
        claim(out / "stress.json", run, overwrite=args.overwrite)
        others = [f for f in files[1:] if (out / f).exists()]
        if others and not (out / "stress.json").exists() and not args.overwrite:
            raise OutputError(f"--out {out}: holds {', '.join(others)} of another run; pass "
                              f"--overwrite to replace them, or choose another --out")
    res = stress(args.methods, size=args.size, seed=args.seed, progress=not args.no_progress,
                 **({"cases": args.cases} if args.cases else {}))
    text = markdown(res)
    if out is not None:
        from eval.report import _clean

        with atomic_path(out / "stress.json") as tmp:
            tmp.write_text(json.dumps({**_clean(res), "run": run}, indent=1,
                                      allow_nan=False))
        with atomic_path(out / "stress.md") as tmp:
            tmp.write_text("# Stress tests\n\n" + text + "\n")
        stress_figure(res, out / "stress.png")
    print(text)
    return 1 if any(c["status"] == "fail" for c in res["cases"]) else 0


def register(sub) -> None:
    """Add ``eval`` and ``stress`` to the ``nlosnet`` subcommands."""
    p = sub.add_parser(
        "eval", help="compare methods and models on the same captures: report.html/md, "
                     "results.json",
        description="Run classical methods and models (every setting of a sweep) on the same "
                    "captures and write REPORT_DIR/report.html (self-contained), report.md "
                    "and results.json: error against run time, a figure grid, noise curves. "
                    "Resumes after being killed (runs are recorded as they finish). Exits 1 "
                    "when any run failed (the report is still written).")
    p.add_argument("--data", nargs="+", required=True,
                   help="dataset files and/or capture files (ground truth of a capture from "
                        "<stem>_gt.h5 beside it)")
    p.add_argument("--methods", type=_methods, default=None,
                   help=f"comma-separated: {','.join(classical())}, model files (.onnx, .pt), "
                        f"'shipped' (the shipped model) or 'all' (default: all)")
    p.add_argument("--settings", help="settings sweep YAML (default: the built-in sweep)")
    p.add_argument("--defaults-only", action="store_true",
                   help="each method with its default setting only (no sweep)")
    p.add_argument("--out", required=True, help="report folder")
    p.add_argument("--n", type=int, help="evaluate at most N captures")
    p.add_argument("--noise-n", type=int, default=20,
                   help="captures of the noise curves (default 20; 0: none)")
    p.add_argument("--photons", type=_floats, default=[1e2, 1e3, 1e4, 1e5, 1e6],
                   help="photon budgets per scan point of the noise curve")
    p.add_argument("--jitter", type=_floats, default=[0.0, 60.0, 120.0, 240.0],
                   help="timing jitter FWHM (ps) of the jitter curve")
    p.add_argument("--figures", type=int, default=4, help="captures in the figure grid")
    p.add_argument("--stress", choices=("small", "full"),
                   help="also run the stress tests at this size and add them to the report")
    p.add_argument("--seed", type=int, default=0, help="seed of the re-noising (default 0)")
    p.add_argument("--no-memory", action="store_true",
                   help="skip the peak-memory measurement (one process per setting)")
    p.add_argument("--fresh", action="store_true",
                   help="discard the records of an earlier evaluation in --out")
    p.add_argument("--overwrite", action="store_true",
                   help="the same as --fresh (the flag every command takes)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_eval)

    from eval.stress import CASES

    q = sub.add_parser(
        "stress", help="numerical stability stress tests, pass/fail per method and case",
        description="Run every stress case (dtype, extreme Wiener SNR, zero, huge, saturated "
                    "and hot-pixel counts, few photons, odd/prime sizes, tiny and huge bins) "
                    "for every method; exit 1 if any case fails.")
    q.add_argument("--methods", type=_methods, default=None,
                   help=f"comma-separated: {','.join(classical())}, model files (.onnx, .pt), "
                        f"'shipped' or 'all' (default: all)")
    q.add_argument("--size", choices=("small", "full"), default="small",
                   help="small: 12 x 12 scans of 64-160 bins (CI); full: the default "
                        "configuration, 32 x 32 x 256 (default small)")
    q.add_argument("--cases", nargs="+", choices=CASES, help="a subset of the cases")
    q.add_argument("--out", help="folder for stress.json, stress.md, stress.png")
    q.add_argument("--overwrite", action="store_true",
                   help="replace the files of a stress run with other options in --out")
    q.add_argument("--seed", type=int, default=0,
                   help="seed of the cases' random counts (default 0)")
    q.add_argument("--no-progress", action="store_true", help="no progress bar")
    q.set_defaults(func=cmd_stress)
