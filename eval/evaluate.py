"""Run every method on the same captures and collect the numbers of a report.

Sections of an evaluation (each a list of runs of (method, setting, level, capture)):

- ``captures``: the captures as given (a dataset's stored noisy counts), every method with
  every setting of its sweep;
- ``photons``: each method's first (default) setting on the clean transients re-noised at
  photon budgets of 1e2 to 1e6 per scan point (timing jitter 60 ps FWHM, no background);
- ``jitter``: the same at 1e4 photons per scan point with a timing jitter of 0 to 240 ps
  FWHM.

The noise curves run on the first ``noise_n`` captures that have a clean transient. Each run
is appended to ``records.jsonl`` as it finishes (:mod:`eval.records`), so a killed evaluation
resumes where it stopped; :func:`summarise` pools the records into ``results.json``.
"""

from __future__ import annotations

import logging
import math
import traceback
from pathlib import Path

import numpy as np

from eval import metrics as M
from eval.data import Sample, level_seed, load_samples, renoise
from eval.records import Records, record_key
from eval.runners import make_runner, method_key, resolve_method
from eval.settings import is_model, label, sweep_for
from nlosnet.errors import NlosError
from nlosnet.infer import progress_bar
from nlosnet.io.sidecar import sha256_file

log = logging.getLogger(__name__)

C_M_PER_PS = 2.99792458e-4  # metres of path per picosecond
DEFAULT_PHOTONS = (1e2, 1e3, 1e4, 1e5, 1e6)
DEFAULT_JITTER_PS = (0.0, 60.0, 120.0, 240.0)
JITTER_PHOTONS = 1e4
BASE_JITTER_PS = 60.0
AS_GIVEN = "as given"


def photon_label(p: float) -> str:
    return f"{p:.0e}".replace("e+0", "e").replace("e+", "e")


def jitter_label(ps: float) -> str:
    return f"{ps:g} ps"


def plan(samples: list[Sample], methods: list[str], sweeps: dict, noise_n: int,
         photons, jitters_ps) -> list[tuple]:
    """Every run of an evaluation: ``(section, method, setting, level, sample, capture_fn)``."""
    jobs = []
    for m in methods:
        for s in sweeps[m]:
            for smp in samples:
                jobs.append(("captures", m, s, AS_GIVEN, smp, None))
    noisy = [smp for smp in samples if smp.clean is not None][:noise_n]
    for m in methods:
        s = sweeps[m][0]
        for p in photons:
            for smp in noisy:
                jobs.append(("photons", m, s, photon_label(p), smp,
                             (float(p), BASE_JITTER_PS * C_M_PER_PS)))
        for ps in jitters_ps:
            for smp in noisy:
                jobs.append(("jitter", m, s, jitter_label(ps), smp,
                             (JITTER_PHOTONS, float(ps) * C_M_PER_PS)))
    return jobs


def evaluate(data, methods, out, *, settings: dict | None = None,
             settings_source=None, n: int | None = None, noise_n: int = 20,
             photons=DEFAULT_PHOTONS, jitters_ps=DEFAULT_JITTER_PS, figures: int = 4,
             seed: int = 0, memory: bool = True, progress: bool = True,
             fresh: bool = False) -> dict:
    """Run the evaluation and return ``results`` (also written to ``out/results.json``).

    Parameters
    ----------
    data : list of path-like
        Dataset and capture files.
    methods : list of str
        Classical method names, model files (``.onnx``, ``.pt``) or ``'shipped'``.
    out : path-like
        Report folder (records, maps of the figure captures, the report).
    settings : dict, optional
        A loaded settings file (:mod:`eval.settings`); default the built-in sweep.
    n : int, optional
        Evaluate at most ``n`` captures (default all).
    noise_n : int
        Captures of the noise curves (0: no curves).
    photons, jitters_ps : sequence of float
        Levels of the noise curves.
    figures : int
        Captures shown in the figure grid.
    seed : int
        Seed of the re-noising.
    memory : bool
        Measure each (method, setting)'s peak memory in a fresh process.
    progress : bool
        tqdm progress bar on stderr.
    fresh : bool
        Discard the records of an earlier evaluation in ``out``.
    """
    from nlosnet.reconstruct import quiet_log

    with quiet_log():  # one log line per reconstruction is noise in an evaluation
        return _evaluate(data, methods, Path(out), settings, settings_source, n, noise_n,
                         photons, jitters_ps, figures, seed, memory, progress, fresh)


def _evaluate(data, methods, out: Path, settings, settings_source, n, noise_n, photons,
              jitters_ps, figures, seed, memory, progress, fresh) -> dict:
    methods = [resolve_method(m) for m in methods]
    keys = [method_key(m) for m in methods]
    if len(set(keys)) != len(keys):
        raise NlosError(f"methods: two methods share a name: {keys}")
    sweeps = sweep_for(methods, settings, settings_source)
    samples = load_samples(data, n)
    state = {
        "data": [{"file": Path(d).name, "sha256": sha256_file(d)} for d in data],
        "n": len(samples), "methods": keys,
        "models_sha256": {method_key(m): sha256_file(m) for m in methods if is_model(m)},
        "settings": {method_key(m): [label(s) for s in sweeps[m]] for m in methods},
        "noise_n": int(noise_n), "photons": [float(p) for p in photons],
        "jitter_ps": [float(j) for j in jitters_ps], "seed": int(seed),
        "figures": int(figures),
    }
    jobs = plan(samples, methods, sweeps, noise_n, photons, jitters_ps)
    fig_ids = [smp.id for smp in samples if smp.gt is not None][:figures]
    (out / "maps").mkdir(parents=True, exist_ok=True)
    for smp in samples:
        if smp.id in fig_ids:
            _save_maps(out, "ground_truth", smp.id, smp.gt["depth"], smp.gt["albedo"],
                       smp.gt["mask"])
    runners: dict[tuple, object] = {}
    with Records(out, state, fresh=fresh) as records:
        todo = [j for j in jobs if record_key(j[0], method_key(j[1]), label(j[2]), j[3],
                                              j[4].id) not in records]
        log.info("%d runs (%d done before)", len(jobs), len(jobs) - len(todo))
        bar = progress_bar(len(todo), progress, "eval")
        try:
            for section, m, s, level, smp, noise in todo:
                rkey = (m, s.get("threads")) if is_model(m) else (m, None)
                if rkey not in runners:
                    runners[rkey] = make_runner(m, s)
                bar.set_postfix_str(f"{method_key(m)} {label(s)} {level}")
                rec = _run_one(runners[rkey], section, m, s, level, smp, noise, seed,
                               save_maps=(section == "captures" and s is sweeps[m][0]
                                          and smp.id in fig_ids), out=out)
                records.add(rec)
                bar.update()
        finally:
            bar.close()
        done = dict(records.done)
    mem = {}
    if memory:
        mem = _memory(out, methods, sweeps, samples, progress)
    return summarise(done, methods, sweeps, state, mem, samples, fig_ids)


def _run_one(runner, section, m, s, level, smp: Sample, noise, seed, save_maps, out) -> dict:
    key = record_key(section, method_key(m), label(s), level, smp.id)
    rec = {"key": key, "section": section, "method": method_key(m), "setting": label(s),
           "level": level, "sample": smp.id, "ok": False, "error": None, "time_s": None,
           "metrics": None}
    try:
        cap = smp.capture
        if noise is not None:
            cap = renoise(smp, noise[0], noise[1], level_seed(seed, section, level, smp.id))
        o = runner(cap, s)
    except (NlosError, ValueError) as exc:
        rec["error"] = str(exc).replace("\n", " ")
        return rec
    except Exception as exc:  # a method that breaks must not stop the evaluation
        log.debug("%s", traceback.format_exc())
        rec["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        return rec
    rec["time_s"] = float(o.runtime_s)
    if not o.finite():
        rec["error"] = "returned NaN or Inf"
        return rec
    rec["ok"] = True
    if smp.gt is not None:
        rec["metrics"] = M.capture_metrics(o.depth, o.albedo, o.mask, smp.gt["depth"],
                                           smp.gt["albedo"], smp.gt["mask"])
    if save_maps:
        _save_maps(out, method_key(m), smp.id, o.depth, o.albedo, o.mask)
    return rec


def maps_path(out, method: str, sample_id: str) -> Path:
    return Path(out) / "maps" / f"{_safe(method)}__{_safe(sample_id)}.npz"


def _save_maps(out, method, sample_id, depth, albedo, mask) -> None:
    from nlosnet.io.atomic import atomic_path

    with atomic_path(maps_path(out, method, sample_id)) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, depth=np.asarray(depth, np.float32), albedo=np.asarray(albedo, np.float32),
                 mask=np.asarray(mask, bool))


def _safe(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in s)


def _memory(out, methods, sweeps, samples, progress) -> dict:
    """Peak memory per (method, setting) on the first capture, cached in memory.json."""
    import json

    from eval.memory import peak_memory_mib
    from nlosnet.io.atomic import atomic_path

    path = out / "memory.json"
    cache = json.loads(path.read_text()) if path.exists() else {}
    file, index = samples[0].path, samples[0].index
    todo = [(m, s) for m in methods for s in sweeps[m]
            if f"{method_key(m)}|{label(s)}" not in cache]
    bar = progress_bar(len(todo), progress, "memory")
    for m, s in todo:
        bar.set_postfix_str(f"memory {method_key(m)} {label(s)}")
        cache[f"{method_key(m)}|{label(s)}"] = peak_memory_mib(m, s, file, index)
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(cache, indent=1))
        bar.update()
    bar.close()
    return cache


def _median(xs):
    xs = [x for x in xs if x is not None]
    return float(np.median(xs)) if xs else None


def summarise(done: dict, methods, sweeps, state, mem, samples, fig_ids) -> dict:
    """Pool the records into the results (every number of the report)."""
    by = {}
    for rec in done.values():
        by.setdefault((rec["section"], rec["method"], rec["setting"], rec["level"]),
                      []).append(rec)
    rows = []
    curves = {"photons": [], "jitter": []}
    for m in methods:
        mk = method_key(m)
        for s in sweeps[m]:
            lab = label(s)
            recs = by.get(("captures", mk, lab, AS_GIVEN), [])
            rows.append(_row(mk, lab, s, recs, mem.get(f"{mk}|{lab}")))
        for section, levels in (("photons", [photon_label(p) for p in state["photons"]]),
                                ("jitter", [jitter_label(j) for j in state["jitter_ps"]])):
            for lev in levels:
                recs = by.get((section, mk, label(sweeps[m][0]), lev), [])
                if not recs:
                    continue
                r = _row(mk, label(sweeps[m][0]), sweeps[m][0], recs, None)
                r["level"] = lev
                r["value"] = (float(lev) if section == "photons"
                              else float(lev.split()[0]))
                curves[section].append(r)
    pts = [(r["median_time_s"], r["depth_rmse_mm"]) for r in rows]
    for i in M.pareto_front(pts):
        rows[i]["pareto"] = True
    return {
        "format": "nlosnet-eval", "version": 1,
        "state": state,
        "captures": [s.id for s in samples],
        "with_ground_truth": sum(s.gt is not None for s in samples),
        "without_ground_truth": [s.id for s in samples if s.gt is None],
        "table": rows,
        "curves": curves,
        "figure_captures": fig_ids,
        "figure_metrics": _figure_metrics(done, methods, sweeps, fig_ids),
        "errors": _errors(done),
    }


def _figure_metrics(done, methods, sweeps, fig_ids) -> dict:
    """Per-capture depth RMSE (mm) of each method's default setting on the figure captures."""
    out = {}
    for m in methods:
        mk, lab = method_key(m), label(sweeps[m][0])
        for sid in fig_ids:
            rec = done.get(record_key("captures", mk, lab, AS_GIVEN, sid))
            val = None
            if rec and rec["ok"] and rec["metrics"] and rec["metrics"]["n_mask"]:
                val = 1000 * math.sqrt(rec["metrics"]["sq_err"] / rec["metrics"]["n_mask"])
            out.setdefault(mk, {})[sid] = val
    return out


def _errors(done) -> list[dict]:
    """Failed runs grouped by (section, method, setting, message), with counts."""
    groups: dict[tuple, int] = {}
    for r in done.values():
        if r["error"]:
            k = (r["section"], r["method"], r["setting"], r["error"])
            groups[k] = groups.get(k, 0) + 1
    return [{"section": k[0], "method": k[1], "setting": k[2], "error": k[3], "runs": c}
            for k, c in sorted(groups.items())]


def _row(mk, lab, setting, recs, mem) -> dict:
    ok = [r for r in recs if r["ok"]]
    pooled = M.pool([r["metrics"] for r in ok if r["metrics"] is not None])
    row = {"method": mk, "setting": lab, "options": setting, **pooled,
           "median_time_s": _median([r["time_s"] for r in ok]),
           "peak_memory_mib": mem, "runs": len(recs), "failed": len(recs) - len(ok),
           "pareto": False}
    for k, v in list(row.items()):
        if isinstance(v, float) and not math.isfinite(v):
            row[k] = None
    return row
