"""eval: metrics, settings, the report (numbers from results.json), resume, stress cases."""

import json
import math
import re

import numpy as np
import pytest

from eval import metrics as M
from eval.settings import SettingsError, label, sweep_for, validate


# ----------------------------------------------------------------------- metrics
def _maps(h=16, w=16):
    gt_m = np.zeros((h, w), bool)
    gt_m[4:12, 3:9] = True
    gt_d = np.where(gt_m, 0.6, 0.0).astype(np.float32)
    gt_a = np.where(gt_m, 0.8, 0.0).astype(np.float32)
    return gt_d, gt_a, gt_m


def test_perfect_maps_score_zero_error_and_undefined_psnr():
    d, a, m = _maps()
    r = M.pool([M.capture_metrics(d, a / 0.8, m, d, a, m)])  # relative albedo: rescaled
    assert r["depth_rmse_mm"] == 0 and r["depth_mae_mm"] == 0 and r["mask_iou"] == 1
    assert r["albedo_psnr_db"] is None  # infinite PSNR is undefined, not inf
    assert r["albedo_ssim"] == pytest.approx(1.0)


def test_depth_errors_pool_over_pixels_and_iou_over_counts():
    d, a, m = _maps()
    e1 = M.capture_metrics(d + 0.1, a, m, d, a, m)  # 48 pixels, 100 mm off
    m2 = np.zeros_like(m)
    m2[0:2, 0:8] = True  # 16 pixels, 20 mm off; predicted mask half right
    pred_m2 = np.zeros_like(m)
    pred_m2[0:2, 0:4] = True
    e2 = M.capture_metrics(np.where(m2, 0.52, 0), a, pred_m2, np.where(m2, 0.5, 0), a, m2)
    r = M.pool([e1, e2])
    want = 1000 * math.sqrt((48 * 0.1 ** 2 + 16 * 0.02 ** 2) / 64)
    assert r["depth_rmse_mm"] == pytest.approx(want, rel=1e-5)
    assert r["depth_mae_mm"] == pytest.approx(1000 * (48 * 0.1 + 16 * 0.02) / 64, rel=1e-5)
    assert r["mask_iou"] == pytest.approx((48 + 8) / (48 + 16))
    assert r["n_captures"] == 2


def test_empty_ground_truth_gives_none_not_nan():
    d, a, m = _maps()
    e = M.capture_metrics(d, a, m, d * 0, a * 0, np.zeros_like(m))
    r = M.pool([e])
    assert r["depth_rmse_mm"] is None and r["albedo_psnr_db"] is None
    json.dumps(r, allow_nan=False)


def test_pareto_front():
    pts = [(1.0, 10.0), (2.0, 5.0), (3.0, 6.0), (0.5, 20.0), (2.0, 5.0), (None, 1.0)]
    assert M.pareto_front(pts) == [3, 0, 1, 4]


# ----------------------------------------------------------------------- settings
def test_settings_validate_and_name():
    assert label({}) == "default" and label({"snr": 1.0, "a": 2}) == "a=2,snr=1.0"
    with pytest.raises(SettingsError, match="lct: unknown option.*'wavelength'"):
        validate("lct", {"wavelength": 0.1})
    with pytest.raises(SettingsError, match="space_binning must be a positive integer"):
        validate("fk", {"space_binning": 0})
    with pytest.raises(SettingsError, match="unknown method 'xyz'"):
        validate("xyz", {})
    sw = sweep_for(["lct", "m.onnx"], {"lct": [{}, {"snr": 1}, {"snr": 1}], "default": [{}]})
    assert sw == {"lct": [{}, {"snr": 1}], "m.onnx": [{}]}


def test_settings_file_errors(tmp_path):
    from eval.settings import load_settings

    p = tmp_path / "s.yaml"
    p.write_text("- just a list\n")
    with pytest.raises(SettingsError, match="s.yaml: expected a mapping"):
        load_settings(p)
    p.write_text("lct: [{snr: [}\n")
    with pytest.raises(SettingsError, match="not valid YAML"):
        load_settings(p)


# ----------------------------------------------------------------------- report
@pytest.fixture(scope="module")
def demo_data(tmp_path_factory):
    from nlosnet.default_scene import write_demo_dataset

    return write_demo_dataset(tmp_path_factory.mktemp("demo") / "demo_scenes.h5")


def _other_geometry_capture(folder):
    """A capture the shipped model must refuse (16 x 16 scan), with ground truth beside."""
    from nlosnet.default_scene import render_scene, scene_ground_truth
    from nlosnet.geometry import CaptureGeometry
    from nlosnet.io import write_capture
    from nlosnet.io.recon import write_reconstruction

    cfg = CaptureGeometry(n_points=16, n_bins=128, delta_t=0.02)
    p = write_capture(folder / "small16.h5", render_scene(config=cfg, samples_per_m=32))
    d, m, a = scene_ground_truth(config=cfg)
    write_reconstruction(folder / "small16_gt.h5", d, m, a, method="ground_truth",
                         runtime_s=None)
    return p


SWEEP = {"lct": [{}, {"snr": 1.0}], "fk": [{}, {"space_binning": 2}], "default": [{}]}


@pytest.fixture(scope="module")
def report(demo_data, tmp_path_factory):
    from eval.evaluate import evaluate
    from eval.report import write_report
    from eval.stress import stress

    folder = tmp_path_factory.mktemp("report")
    extra = _other_geometry_capture(folder)
    out = folder / "rep"
    kw = dict(settings=SWEEP, noise_n=2, photons=(1e2, 1e4), jitters_ps=(0.0, 240.0),
              figures=2, memory=False, progress=False)
    res = evaluate([demo_data, extra], ["lct", "fk", "rsd", "shipped"], out, **kw)
    st = stress(["pf", "lct"], cases=("all_zero", "prime_bins"), progress=False)
    paths = write_report(res, out, st)
    return out, res, paths, kw, [demo_data, extra]


def test_report_files_and_strict_json(report):
    out, res, paths, _, _ = report
    for name in ("report.html", "report.md", "results.json", "time_vs_error.png",
                 "grid.png", "noise_photons.png", "noise_jitter.png", "stress.png"):
        assert (out / name).stat().st_size > 500, name

    def no_constants(c):
        raise AssertionError(f"non-finite number {c} in results.json")

    data = json.loads((out / "results.json").read_text(), parse_constant=no_constants)
    assert data["format"] == "nlosnet-eval"
    keys = {(r["method"], r["setting"]) for r in data["table"]}
    assert keys == {("lct", "default"), ("lct", "snr=1.0"), ("fk", "default"),
                    ("fk", "space_binning=2"), ("rsd", "default"),
                    ("physics_confocal32.onnx", "default")}
    assert any(r["pareto"] for r in data["table"])
    # 4 demo scenes + one capture of another geometry
    assert data["captures"][-1] == "small16.h5" and len(data["captures"]) == 5
    # the model refuses the 16 x 16 capture with a reason; the others run everywhere
    model = next(r for r in data["table"] if r["method"] == "physics_confocal32.onnx")
    assert model["failed"] == 1 and model["runs"] == 5
    err = [e for e in data["errors"] if e["method"] == "physics_confocal32.onnx"]
    assert len(err) == 1 and "small16.h5: field 'delta_t'" in err[0]["error"]
    assert all(r["failed"] == 0 for r in data["table"] if r["method"] != model["method"])
    # LCT recovers the planar demo scenes well; curves span the levels asked for
    lct = next(r for r in data["table"] if r["method"] == "lct" and r["setting"] == "default")
    assert lct["depth_rmse_mm"] < 30 and lct["mask_iou"] > 0.5
    levels = {(r["method"], r["level"]) for r in data["curves"]["photons"]}
    assert ("lct", "1e2") in levels and ("rsd", "1e4") in levels
    assert {r["level"] for r in data["curves"]["jitter"]} == {"0 ps", "240 ps"}


def test_every_number_of_the_report_comes_from_results_json(report):
    from eval.report import CURVE_COLUMNS, fmt, render_html, render_markdown

    out, _, paths, _, _ = report
    data = json.loads((out / "results.json").read_text())
    page = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", page, flags=re.S)
    cells = [re.findall(r"<td>(.*?)</td>", r) for r in rows]
    for r in data["table"]:
        want = [r["method"], r["setting"] + (" ★" if r["pareto"] else ""),
                fmt(r["depth_rmse_mm"], "{:.1f}"), fmt(r["depth_mae_mm"], "{:.1f}"),
                fmt(r["mask_iou"], "{:.3f}"), fmt(r["albedo_psnr_db"], "{:.2f}"),
                fmt(r["albedo_ssim"], "{:.3f}"), fmt(r["median_time_s"], "ms"),
                fmt(r["peak_memory_mib"], "{:.1f}"), str(r["failed"])]
        assert want in cells, want
        assert "| " + " | ".join(want) + " |" in md
    for r in data["curves"]["photons"]:
        assert [fmt(r.get(k), s) if s else str(r[k]) for k, _, s in CURVE_COLUMNS] in cells
    # rendering the file read back reproduces the report exactly (nothing else feeds it)
    figs = {k: v for k, v in paths.items() if k.endswith(("error", "grid", "photons",
                                                          "jitter", "stress"))}
    assert render_html(data, data["stress"], figs) == page
    assert render_markdown(data, data["stress"], figs) == md


def test_html_is_self_contained(report):
    page = (report[0] / "report.html").read_text()
    assert page.startswith("<!DOCTYPE html>")
    srcs = re.findall(r'src="([^"]*)"', page)
    assert len(srcs) >= 5 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "http://" not in page and "https://" not in page and "<link" not in page


def test_resume_reruns_only_what_is_missing(report):
    from eval.evaluate import evaluate

    out, res, _, kw, data = report
    rec = out / "records.jsonl"
    lines = rec.read_text().splitlines()
    before = {json.loads(x)["key"]: json.loads(x) for x in lines}
    # a killed run: the last two records lost, the one before cut mid-line
    rec.write_text("\n".join(lines[:-3]) + "\n" + lines[-3][: len(lines[-3]) // 2])
    res2 = evaluate(data, ["lct", "fk", "rsd", "shipped"], out, **kw)
    after = {json.loads(x)["key"]: json.loads(x) for x in rec.read_text().splitlines()}
    assert set(after) == set(before)
    kept = [k for k in before if k not in {json.loads(x)["key"] for x in lines[-3:]}]
    assert all(after[k]["time_s"] == before[k]["time_s"] for k in kept)

    def metrics_only(rows):
        return [{k: v for k, v in r.items() if k != "median_time_s"} for r in rows]

    assert metrics_only(res2["table"]) == metrics_only(res["table"])


def test_other_settings_in_the_same_folder_are_refused(report):
    from eval.evaluate import evaluate
    from eval.records import StateMismatch

    out, _, _, kw, data = report
    with pytest.raises(StateMismatch, match="noise_n.*--fresh"):
        evaluate(data, ["lct", "fk", "rsd", "shipped"], out, **{**kw, "noise_n": 1})


def test_peak_memory_is_measured_in_a_fresh_process(demo_data):
    from eval.memory import peak_memory_mib

    mib = peak_memory_mib("lct", {}, demo_data, 0)
    assert mib is not None and 1 < mib < 2000


def test_eval_cli(demo_data, tmp_path):
    from nlosnet.cli import main

    out = tmp_path / "r"
    assert main(["eval", "--data", str(demo_data), "--methods", "lct,shipped", "--out",
                 str(out), "--defaults-only", "--noise-n", "0", "--no-memory", "--n", "2",
                 "--no-progress"]) == 0
    data = json.loads((out / "results.json").read_text())
    assert [r["method"] for r in data["table"]] == ["lct", "physics_confocal32.onnx"]
    assert data["curves"] == {"photons": [], "jitter": []}
    assert main(["eval", "--data", str(demo_data), "--methods", "nope", "--out",
                 str(tmp_path / "x")]) == 2


# ----------------------------------------------------------------------- stress
@pytest.mark.slow
def test_every_stress_case_passes_or_is_rejected_with_a_reason():
    from eval.cli import default_methods
    from eval.stress import CASES, stress

    methods = list(default_methods())  # every registered method and the shipped model
    res = stress(methods, size="small", progress=False)
    assert len(res["cases"]) == len(methods) * len(CASES)
    bad = [c for c in res["cases"] if c["status"] == "fail"]
    assert not bad, bad
    for c in res["cases"]:
        if c["status"] == "rejected":
            assert "field" in c["detail"], c  # the reason names what is wrong
    classical = [c for c in res["cases"] if c["method"] != "physics_confocal32.onnx"]
    assert all(c["status"] in ("pass", "n/a") for c in classical)
    json.dumps(res, allow_nan=False)


def test_stress_catches_a_nan(monkeypatch):
    """A method that returns NaN fails the case: the check is not vacuous."""
    from eval import stress as S
    from eval.runners import ClassicalRunner
    from nlosnet.result import Reconstruction

    def broken(self, cap, setting):
        h, w = cap.grid_shape
        return Reconstruction("x", np.full((h, w), np.nan), np.zeros((h, w)),
                              np.zeros((h, w), bool), 0.0)

    monkeypatch.setattr(ClassicalRunner, "__call__", broken)
    res = S.stress(["lct"], cases=("hot_pixel", "prime_bins"), progress=False)
    assert [c["status"] for c in res["cases"]] == ["fail", "fail"]
