"""The report of an evaluation: ``results.json``, figures, ``report.md`` and ``report.html``.

``results.json`` is written first (strict JSON: an undefined number is ``null``); the
Markdown and HTML reports are then rendered from the file read back, so every number they
show comes from it (:func:`render_markdown`, :func:`render_html`). ``report.html`` is one
self-contained file: styles inline and the figures embedded as PNG data, so it opens in any
browser without the folder. Figures (matplotlib, imported here only):

- ``time_vs_error.png``: median run time against depth RMSE, one curve per method over its
  settings, the Pareto front (no other (method, setting) is both faster and more accurate)
  marked;
- ``grid.png``: ground truth next to every method's default setting on a few captures;
- ``noise_photons.png`` / ``noise_jitter.png``: depth RMSE and mask IoU against the photon
  budget and the timing jitter;
- ``stress.png`` (when stress results are given): pass/fail per method and case.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

import numpy as np

from nlosnet.io.atomic import atomic_path

COLUMNS = (
    ("method", "method", None),
    ("setting", "setting", None),
    ("depth_rmse_mm", "depth RMSE (mm)", "{:.1f}"),
    ("depth_mae_mm", "depth MAE (mm)", "{:.1f}"),
    ("mask_iou", "mask IoU", "{:.3f}"),
    ("albedo_psnr_db", "albedo PSNR (dB)", "{:.2f}"),
    ("albedo_ssim", "albedo SSIM", "{:.3f}"),
    ("median_time_s", "median time (ms)", "ms"),
    ("peak_memory_mib", "peak memory (MiB)", "{:.1f}"),
    ("failed", "failed runs", "{:d}"),
)
CURVE_COLUMNS = (
    ("method", "method", None),
    ("level", "level", None),
    ("depth_rmse_mm", "depth RMSE (mm)", "{:.1f}"),
    ("depth_mae_mm", "depth MAE (mm)", "{:.1f}"),
    ("mask_iou", "mask IoU", "{:.3f}"),
    ("albedo_psnr_db", "albedo PSNR (dB)", "{:.2f}"),
    ("median_time_s", "median time (ms)", "ms"),
    ("failed", "failed runs", "{:d}"),
)


def fmt(value, spec) -> str:
    """A table cell: ``None`` as an en dash, times in ms."""
    if value is None:
        return "–"
    if spec is None:
        return str(value)
    if spec == "ms":
        ms = 1000 * float(value)
        return f"{ms:.2f}" if ms < 100 else f"{ms:.0f}"
    if spec == "{:d}":
        return str(int(value))
    return spec.format(float(value))


def write_results(results: dict, out) -> Path:
    """``out/results.json`` (strict JSON), atomically."""
    path = Path(out) / "results.json"
    text = json.dumps(_clean(results), indent=1, allow_nan=False)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path


def _clean(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    return obj


# ---------------------------------------------------------------------- figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colours(methods):
    plt = _plt()
    cmap = plt.get_cmap("tab10" if len(methods) <= 10 else "tab20")
    return {m: cmap(i % cmap.N) for i, m in enumerate(methods)}


def time_error_figure(results: dict, path) -> Path | None:
    rows = [r for r in results["table"]
            if r["median_time_s"] is not None and r["depth_rmse_mm"] is not None]
    if not rows:
        return None
    plt = _plt()
    methods = list(dict.fromkeys(r["method"] for r in results["table"]))
    col = _colours(methods)
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for m in methods:
        pts = sorted((1000 * r["median_time_s"], r["depth_rmse_mm"], r["setting"])
                     for r in rows if r["method"] == m)
        if not pts:
            continue
        xs, ys, labs = zip(*pts, strict=True)
        ax.plot(xs, ys, "-o", color=col[m], label=m, ms=5, lw=1.4)
        for x, y, lab in pts:
            if lab == "default":
                ax.plot([x], [y], "s", color=col[m], ms=7)
            else:
                ax.annotate(lab, (x, y), fontsize=6, xytext=(3, 3),
                            textcoords="offset points", color=col[m])
    front = sorted((1000 * r["median_time_s"], r["depth_rmse_mm"]) for r in rows
                   if r.get("pareto"))
    if front:
        fx, fy = zip(*front, strict=True)
        ax.step(fx, fy, where="post", color="k", ls="--", lw=1, label="Pareto front")
        ax.plot(fx, fy, "o", mfc="none", mec="k", ms=11, mew=1.2)
    ax.set_xscale("log")
    ax.set_xlabel("median run time per capture (ms, log)")
    ax.set_ylabel("depth RMSE on the true mask (mm)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, ncol=2)
    ax.set_title("error against run time (each method over its settings; square: default)",
                 fontsize=10)
    return _save(fig, path)


def _save(fig, path) -> Path:
    from nlosnet.figures import save_figure

    fig.tight_layout()
    return save_figure(fig, path, "", 110)


def grid_figure(results: dict, out, path) -> Path | None:
    from eval.evaluate import maps_path

    ids = results["figure_captures"]
    methods = list(dict.fromkeys(r["method"] for r in results["table"]))
    if not ids:
        return None
    plt = _plt()
    cols = ["ground_truth", *methods]
    fig, axes = plt.subplots(len(ids), len(cols) + 1,
                             figsize=(1.7 * (len(cols) + 1), 1.8 * len(ids) + 0.4),
                             squeeze=False)
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.85")
    for i, sid in enumerate(ids):
        gt = np.load(maps_path(out, "ground_truth", sid))
        d = gt["depth"][gt["mask"]]
        lo, hi = (float(d.min()) - 0.05, float(d.max()) + 0.05) if d.size else (0.3, 1.2)
        for j, m in enumerate(cols):
            ax = axes[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            p = maps_path(out, m, sid)
            if not p.exists():
                ax.text(0.5, 0.5, "failed", ha="center", va="center", transform=ax.transAxes)
            else:
                mp = np.load(p)
                img = np.where(mp["mask"], mp["depth"], np.nan)
                im = ax.imshow(img, cmap=cmap, vmin=lo, vmax=hi, origin="lower")  # +y up
            if i == 0:
                ax.set_title("truth" if m == "ground_truth" else m, fontsize=7)
            if m != "ground_truth":
                v = results["figure_metrics"].get(m, {}).get(sid)
                ax.set_xlabel("–" if v is None else f"{v:.0f} mm", fontsize=7)
            else:
                ax.set_ylabel(sid, fontsize=6)
        ax = axes[i, -1]
        ax.axis("off")
        fig.colorbar(im, ax=ax, fraction=0.8, label="depth (m)")
    fig.suptitle("depth where each method's mask is set (grey: background); "
                 "below: depth RMSE of that capture", fontsize=8)
    return _save(fig, path)


def curve_figure(results: dict, section: str, path) -> Path | None:
    rows = results["curves"].get(section) or []
    if not rows:
        return None
    plt = _plt()
    methods = list(dict.fromkeys(r["method"] for r in rows))
    col = _colours(list(dict.fromkeys(r["method"] for r in results["table"])))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10.5, 3.6))
    for m in methods:
        pts = sorted((r["value"], r["depth_rmse_mm"], r["mask_iou"]) for r in rows
                     if r["method"] == m)
        xs = [p[0] for p in pts]
        a1.plot(xs, [np.nan if p[1] is None else p[1] for p in pts], "-o", ms=4,
                color=col.get(m), label=m)
        a2.plot(xs, [np.nan if p[2] is None else p[2] for p in pts], "-o", ms=4,
                color=col.get(m), label=m)
    xl = ("photons per scan point" if section == "photons" else "timing jitter FWHM (ps)")
    for a, yl in ((a1, "depth RMSE (mm)"), (a2, "mask IoU")):
        if section == "photons":
            a.set_xscale("log")
        a.set_xlabel(xl)
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
    a2.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.suptitle(f"error against {'photon budget' if section == 'photons' else 'jitter'}",
                 fontsize=9)
    return _save(fig, path)


def stress_figure(stress: dict, path) -> Path | None:
    cases = stress.get("cases") or []
    if not cases:
        return None
    plt = _plt()
    names = list(dict.fromkeys(c["case"] for c in cases))
    methods = list(dict.fromkeys(c["method"] for c in cases))
    code = {"pass": 3, "rejected": 2, "n/a": 1, "fail": 0}
    grid = np.full((len(methods), len(names)), np.nan)
    for c in cases:
        grid[methods.index(c["method"]), names.index(c["case"])] = code[c["status"]]
    from matplotlib.colors import ListedColormap

    fig, ax = plt.subplots(figsize=(0.55 * len(names) + 2.5, 0.4 * len(methods) + 1.8))
    ax.imshow(grid, cmap=ListedColormap(["#d9534f", "#dddddd", "#f0ad4e", "#5cb85c"]), vmin=0,
              vmax=3, aspect="auto")
    ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(methods)), methods, fontsize=7)
    ax.set_title("stress cases: green pass, orange rejected with a reason, grey n/a, red fail",
                 fontsize=8)
    return _save(fig, path)


def write_figures(results: dict, out, stress: dict | None = None) -> dict[str, Path]:
    out = Path(out)
    figs = {}
    for name, fn in (("time_vs_error", lambda p: time_error_figure(results, p)),
                     ("grid", lambda p: grid_figure(results, out, p)),
                     ("noise_photons", lambda p: curve_figure(results, "photons", p)),
                     ("noise_jitter", lambda p: curve_figure(results, "jitter", p))):
        p = fn(out / f"{name}.png")
        if p is not None:
            figs[name] = p
    if stress:
        p = stress_figure(stress, out / "stress.png")
        if p is not None:
            figs["stress"] = p
    return figs


# ---------------------------------------------------------------------- text reports
def table_rows(rows, columns=COLUMNS) -> tuple[list[str], list[list[str]]]:
    """Header and formatted cells of a table (the Markdown and HTML reports share it)."""
    head = [c[1] for c in columns]
    body = []
    for r in rows:
        cells = [fmt(r.get(k), spec) for k, _, spec in columns]
        if r.get("pareto"):
            cells[1] += " ★"
        body.append(cells)
    return head, body


def _md_table(head, body) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines)


def _intro(results) -> list[str]:
    st = results["state"]
    data = ", ".join(d["file"] for d in st["data"])
    return [f"Data: {data}; {st['n']} captures ({results['with_ground_truth']} with ground "
            f"truth). Methods: {', '.join(st['methods'])}. Metrics on the ground-truth mask, "
            f"pooled over captures (depth RMSE/MAE), mask IoU pooled, albedo PSNR/SSIM "
            f"(scikit-image) averaged over captures after one least-squares albedo scale per "
            f"capture. Times: median wall time per capture on this machine, from the capture "
            f"in memory to the maps. Peak memory: resident set above the level before one "
            f"run, in a fresh process. ★: on the Pareto front of time against depth RMSE."]


def _stress_rows(stress):
    head = ["method", "case", "status", "measured", "detail"]
    body = [[c["method"], c["case"], c["status"], fmt(c.get("deviation"), "{:.3g}"),
             c.get("detail", "")] for c in stress.get("cases", [])]
    return head, body


def render_markdown(results: dict, stress: dict | None = None, figures=()) -> str:
    parts = ["# nlosnet evaluation report", "", *_intro(results), "",
             "## Error against run time", "", _md_table(*table_rows(results["table"])), ""]
    if "time_vs_error" in figures:
        parts += ["![time vs error](time_vs_error.png)", ""]
    if "grid" in figures:
        parts += ["## Ground truth and every method", "", "![grid](grid.png)", ""]
    for section, title in (("photons", "Error against photon budget (per scan point, "
                                       "60 ps jitter)"),
                           ("jitter", "Error against timing jitter (1e4 photons per scan "
                                      "point)")):
        rows = results["curves"].get(section) or []
        if rows:
            parts += [f"## {title}", "", _md_table(*table_rows(rows, CURVE_COLUMNS)), ""]
            if f"noise_{section}" in figures:
                parts += [f"![{section}](noise_{section}.png)", ""]
    if results["errors"]:
        parts += ["## Failed runs", "", _md_table(
            ["section", "method", "setting", "runs", "error"],
            [[e["section"], e["method"], e["setting"], str(e["runs"]), e["error"]]
             for e in results["errors"]]), ""]
    if stress:
        parts += ["## Stress tests of numerical stability", "", stress_summary(stress), "",
                  _md_table(*_stress_rows(stress)), ""]
    return "\n".join(parts)


def stress_summary(stress: dict) -> str:
    cases = stress.get("cases", [])
    n = {s: sum(c["status"] == s for c in cases) for s in ("pass", "rejected", "n/a", "fail")}
    return (f"{len(cases)} cases ({stress.get('size', '?')} size): {n['pass']} pass, "
            f"{n['rejected']} rejected with a reason, {n['n/a']} not applicable, "
            f"{n['fail']} fail.")


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2em auto;
max-width:1100px;color:#222;padding:0 1em}
table{border-collapse:collapse;margin:1em 0;font-size:13px}
th,td{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f3f3f3} td:nth-child(-n+2){text-align:left}
tr.pareto td{background:#eef7ee;font-weight:600}
tr.fail td{background:#fbeaea} tr.rejected td{background:#fdf4e3}
img{max-width:100%;border:1px solid #eee;margin:0.5em 0}
p.note{color:#555;font-size:13px}
"""


def _html_table(head, body, row_classes=None) -> str:
    out = ["<table>", "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"]
    for i, row in enumerate(body):
        cls = f' class="{row_classes[i]}"' if row_classes and row_classes[i] else ""
        out.append(f"<tr{cls}>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def render_html(results: dict, stress: dict | None = None, figures: dict | None = None) -> str:
    figures = figures or {}
    b = ["<!DOCTYPE html>", "<html lang='en'><head><meta charset='utf-8'>",
         "<title>nlosnet evaluation report</title>", f"<style>{_CSS}</style></head><body>",
         "<h1>nlosnet evaluation report</h1>"]
    b += [f"<p class='note'>{html.escape(t)}</p>" for t in _intro(results)]
    b.append("<h2>Error against run time</h2>")
    head, body = table_rows(results["table"])
    b.append(_html_table(head, body, ["pareto" if r.get("pareto") else ""
                                      for r in results["table"]]))
    if "time_vs_error" in figures:
        b.append(_img(figures["time_vs_error"], "time vs error"))
    if "grid" in figures:
        b += ["<h2>Ground truth and every method</h2>", _img(figures["grid"], "grid")]
    for section, title in (("photons", "Error against photon budget"),
                           ("jitter", "Error against timing jitter")):
        rows = results["curves"].get(section) or []
        if rows:
            b.append(f"<h2>{title}</h2>")
            if f"noise_{section}" in figures:
                b.append(_img(figures[f"noise_{section}"], section))
            b.append(_html_table(*table_rows(rows, CURVE_COLUMNS)))
    if results["errors"]:
        b.append("<h2>Failed runs</h2>")
        b.append(_html_table(["section", "method", "setting", "runs", "error"],
                             [[e["section"], e["method"], e["setting"], str(e["runs"]),
                               e["error"]] for e in results["errors"]]))
    if stress:
        b += ["<h2>Stress tests of numerical stability</h2>",
              f"<p>{html.escape(stress_summary(stress))}</p>"]
        if "stress" in figures:
            b.append(_img(figures["stress"], "stress"))
        head, body = _stress_rows(stress)
        b.append(_html_table(head, body, [c["status"] if c["status"] in ("fail", "rejected")
                                          else "" for c in stress["cases"]]))
    b.append("</body></html>")
    return "\n".join(b)


def write_report(results: dict, out, stress: dict | None = None) -> dict[str, Path]:
    """Write ``results.json`` (with the stress results under ``stress`` when given), the
    figures, ``report.md`` and ``report.html`` (both rendered from ``results.json`` as read
    back)."""
    out = Path(out)
    if stress is not None:
        results = {**results, "stress": stress}
    rpath = write_results(results, out)
    res = json.loads(rpath.read_text())
    st = res.get("stress")
    figs = write_figures(res, out, st)
    md = render_markdown(res, st, figs)
    page = render_html(res, st, figs)
    paths = {"results": rpath, **figs}
    for name, text in (("report.md", md), ("report.html", page)):
        with atomic_path(out / name) as tmp:
            tmp.write_text(text, encoding="utf-8")
        paths[name] = out / name
    return paths
