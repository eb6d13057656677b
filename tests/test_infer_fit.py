"""Fitting any confocal capture to a model's geometry (nlosnet.infer.fit_rescaled): the
rescaling is exact where the geometry already matches, conserves counts, follows the scale
invariance of confocal transients, and refuses what a model cannot serve."""

import numpy as np
import pytest

from nlosnet.capture import Capture
from nlosnet.errors import CaptureError
from nlosnet.geometry import CaptureGeometry
from nlosnet.grids import wall_grid
from nlosnet.infer import fit_capture, fit_exact, fit_rescaled, overlap_matrix

G = CaptureGeometry(wall_size=1.0, n_points=8, n_bins=64, delta_t=0.04, z_min=0.3, z_max=1.2)


def _capture(wall=1.0, n=8, n_bins=64, dt=0.04, t0=0.0, seed=0, **kw):
    rng = np.random.default_rng(seed)
    tr = rng.poisson(3.0, size=(n_bins, n, n)).astype(np.float32)
    return Capture(transient=tr, kind="confocal", sensor_grid_xyz=wall_grid(wall, n),
                   delta_t=dt, t_start=t0, **kw)


def test_overlap_matrix_splits_each_bin_and_conserves_counts():
    src = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    dst = np.array([0.0, 0.4, 1.0])
    w = overlap_matrix(src, dst)
    np.testing.assert_allclose(w, [[1.0, 0.6, 0.0, 0.0], [0.0, 0.4, 1.0, 1.0]])
    np.testing.assert_allclose(w.sum(0), 1.0)  # every source bin lands whole


def test_the_model_geometry_itself_comes_through_unchanged():
    cap = _capture()
    fit = fit_rescaled(cap, G)
    np.testing.assert_array_equal(fit.transient, cap.transient)
    assert fit.depth_scale == 1.0 and (fit.rows == np.arange(8)).all()
    # and the exact fit is tried first: the same capture fits exactly, with no steps
    assert fit_capture(cap, G).steps == [] and fit_exact(cap, G).rows is None


def test_a_smaller_wall_is_the_same_scene_scaled():
    """Wall, path and depth scale together: a 0.5 m wall with 2 cm bins is the 1 m capture
    with 4 cm bins; its depths come back halved."""
    big = _capture()
    small = big.replace(sensor_grid_xyz=wall_grid(0.5, 8), delta_t=0.02)
    fit = fit_capture(small, G)
    np.testing.assert_allclose(fit.transient, big.transient, rtol=1e-6)
    assert fit.depth_scale == pytest.approx(0.5)
    assert "scaled by 2" in fit.steps[0]


@pytest.mark.parametrize("dt,t0", [(0.01, 0.0), (0.013, 0.005), (0.0333, -0.02)])
def test_finer_and_offset_bins_are_rebinned_conserving_counts(dt, t0):
    n_bins = int(np.ceil((G.n_bins * G.delta_t - t0) / dt)) + 3
    cap = _capture(n_bins=n_bins, dt=dt, t0=t0)
    fit = fit_capture(cap, G)
    assert fit.transient.shape == (64, 8, 8)
    # the counts of the capture bins inside the model's window all arrive
    edges = t0 + np.arange(n_bins + 1) * dt
    inside = (edges[:-1] >= 0) & (edges[1:] <= G.n_bins * G.delta_t)
    want = cap.transient[inside].sum(0)
    assert (fit.transient.sum(0) >= want - 1e-3).all()
    assert fit.transient.sum() <= cap.transient.sum() + 1e-3


@pytest.mark.parametrize("n", [5, 12, 16, 48])
def test_other_scan_densities_are_resampled_conserving_counts(n):
    cap = _capture(n=n)
    fit = fit_capture(cap, G)
    assert fit.transient.shape == (64, 8, 8)
    np.testing.assert_allclose(fit.transient.sum(), cap.transient.sum(), rtol=1e-5)
    depth = np.arange(64, dtype=np.float32).reshape(8, 8)
    back = fit.back(depth, (n, n))
    assert back.shape == (n, n) and back[0, 0] == 0 and back[-1, -1] == 63


def _peaked(n, peak, counts, seed=0):
    """An ``n x n`` scan of the 1 m wall whose every point sees one return (bin 30, about
    ``5 peak`` in all over a background of 0.05 a bin): expected values, or Poisson counts."""
    t = np.arange(64, dtype=np.float64)[:, None, None]
    y = 0.05 + peak * np.exp(-0.5 * ((t - 30) / 2.0) ** 2) * np.ones((1, n, n))
    if counts:
        y = np.random.default_rng(seed).poisson(y)
    return Capture(transient=y.astype(np.float32), kind="confocal",
                   sensor_grid_xyz=wall_grid(1.0, n), delta_t=0.04)


@pytest.mark.parametrize("n", [16, 24, 48])
def test_a_dense_scan_with_counts_to_spare_is_served_at_twice_the_density(n):
    """At least twice the model's points per side, and expected values (a noise-free
    render) or enough counts a point: fitted onto 2n x 2n points (counts conserved) and
    served as four interleaved n x n sub-scans whose maps interleave back on that grid."""
    from nlosnet.infer import PHASE_MIN_COUNTS, whole_counts

    for cap in (_peaked(n, 0.3, counts=False), _peaked(n, 200.0, counts=True)):
        assert whole_counts(cap) == (cap.transient.max() > 1)
        fit = fit_capture(cap, G)
        assert fit.phases == 2 and fit.transient.shape == (64, 16, 16), fit.steps
        assert "served at 2x the model's density" in fit.steps[-1]
        np.testing.assert_allclose(fit.transient.sum(), cap.transient.sum(), rtol=1e-5)
        x = fit.inputs()
        assert x.shape == (4, 64, 8, 8)
        np.testing.assert_array_equal(x[1], fit.transient[:, 0::2, 1::2])
        np.testing.assert_array_equal(fit.interleave(x[:, 30]), fit.transient[30])
        marks = np.arange(4 * 64, dtype=np.float32).reshape(4, 8, 8)
        full = fit.interleave(marks)  # each sub-scan's value lands on its own points
        assert full[1, 0] == marks[2, 0, 0] and full[1, 3] == marks[3, 0, 1]
        back = fit.back(full, (n, n))
        assert back.shape == (n, n) and back[0, 0] == marks[0, 0, 0]
    # too few counts a point: the blocks are summed (4 counts a sub-scan point cut the noise)
    few = _peaked(n, 20.0, counts=True)
    fit = fit_capture(few, G)
    assert fit.phases == 1 and fit.transient.shape == (64, 8, 8) and len(fit.inputs()) == 1
    assert any("summed in blocks" in s and f"under {PHASE_MIN_COUNTS:g}" in s
               for s in fit.steps), fit.steps


def test_a_scan_under_twice_the_models_density_is_not_interleaved():
    fit = fit_capture(_peaked(12, 0.3, counts=False), G)
    assert fit.phases == 1 and fit.transient.shape == (64, 8, 8)


def test_direct_light_is_gated():
    cap = _capture(dt=0.01, n_bins=256)
    cap = cap.replace(metadata={"direct_light_path_m": 0.2})
    hot = cap.transient.copy()
    hot[:20] = 1e6  # the direct light
    fit = fit_capture(cap.replace(transient=hot), G)
    assert fit.transient.max() < 1e3 and any("gated" in s for s in fit.steps)


@pytest.mark.parametrize("cap,field,words", [
    (_capture(wall=3.0), "sensor_grid_xyz", "serves walls of 0.5-2 m"),
    (_capture(dt=0.05, n_bins=64), "delta_t", "bins up to 0.04 m"),
    (_capture(n_bins=20), "t_start", "depths need [0.6, 2.4) m"),
    (_capture(dt=0.05, n_bins=64), "delta_t", "bins up to 0.04 m"),
    (_capture(volume_bounds=np.array([[-0.5, -0.5, 0.2], [0.5, 0.5, 1.5]])), "volume_bounds",
     "this model covers 0.3-1.2 m"),
])
def test_what_a_model_cannot_serve_is_refused_naming_the_field(cap, field, words):
    cap = cap.replace(t_start=cap.t_start - 0.001)  # off the model's bin edges: no exact fit
    with pytest.raises(CaptureError, match="nor can it be rescaled|outside|covers") as exc:
        fit_capture(cap, G)
    assert words in str(exc.value) and field in str(exc.value)


def test_a_non_confocal_capture_gets_the_exact_error_only():
    cap = _capture()
    single = Capture(transient=cap.transient, kind="single_laser",
                     sensor_grid_xyz=cap.sensor_grid_xyz, laser_grid_xyz=np.zeros((1, 1, 3)),
                     delta_t=cap.delta_t, t_start=cap.t_start)
    with pytest.raises(CaptureError, match="this model takes confocal captures") as exc:
        fit_capture(single, G)
    assert "rescaled" not in str(exc.value)


def _with_return(k, n_bins=192, **kw):
    """A 1 m, 8 x 8 capture of 2 cm bins with a strong return over 4 bins at path
    ``k * 0.02`` m (the model's window: 2.56 m)."""
    cap = _capture(n_bins=n_bins, dt=0.02, **kw)
    tr = np.array(cap.transient)
    tr[k:k + 4] += 400.0
    return cap.replace(transient=tr)


def test_signal_past_the_models_window_is_reported():
    """A capture whose returns run past the model's time window is served, with a warning
    among the fitting steps naming the share of the signal it loses; one whose returns all
    lie inside gets none. With its hidden volume stated (inside the model's range) it is
    not shrunk: the late returns are clutter behind it."""
    inside = fit_capture(_with_return(40), G)  # path 0.8 m
    assert not any("WARNING" in s for s in inside.steps)
    vb = np.array([[-0.5, -0.5, 0.3], [0.5, 0.5, 1.2]])
    past = fit_capture(_with_return(150, volume_bounds=vb), G)  # path 3.0 m: cropped away
    assert past.depth_scale == 1.0
    assert any("WARNING" in s and "not reconstructed" in s for s in past.steps), past.steps
    # deeper than even the smallest scale (0.5, half the model's wall) can bring inside
    far = fit_capture(_with_return(300, n_bins=384), G)  # path 6.0 m
    assert far.depth_scale == pytest.approx(2.0) and any("WARNING" in s for s in far.steps)


def test_a_signal_deeper_than_the_models_depths_is_shrunk_into_them():
    """A capture without a stated volume whose returns lie past the model's window at the
    wall's scale is scaled down to bring 95 % of its signal inside ``2 z_max`` (rounded down
    to whole model pixels), its scan padded with empty points around the model's centre."""
    fit = fit_capture(_with_return(150), G)  # path 3.0 m: s = 2.4 / 3.0 -> 6 of 8 pixels
    assert fit.depth_scale == pytest.approx(1 / 0.75)
    assert "6x6 of the 8x8 points on the model's wall" in fit.steps[0], fit.steps
    assert not any("WARNING" in s for s in fit.steps)
    t = fit.transient
    pad = np.ones((8, 8), bool)
    pad[1:7, 1:7] = False
    assert (t[:, pad] == 0).all() and (t[:, ~pad] > 0).all()
    src = _with_return(150).transient.sum((1, 2), dtype=np.float64)
    inside = src[:170].sum() + src[170] * (2.56 / 0.75 / 0.02 - 170)  # the window's counts
    np.testing.assert_allclose(t.sum(dtype=np.float64), inside, rtol=1e-5)
    assert set(fit.rows) == set(range(1, 7)) and (fit.cols == fit.rows).all()
    late = t.reshape(64, -1).sum(1)
    assert late.argmax() == int(3.04 * 0.75 / G.delta_t)  # the return (its centre), scaled


def test_a_retroreflective_capture_is_brought_to_the_diffuse_fall_off():
    """A retroreflective confocal capture is its diffuse one with each bin's signal times
    ``(r / r_ref)^2``: divided back, on a flat background, the two agree up to a gain."""
    from nlosnet.infer import _to_diffuse

    t = np.full((128, 4, 4), 5.0)
    r = (np.arange(128) + 0.5) * 0.02 / 2
    for k, a in ((40, 300.0), (90, 80.0)):  # two diffuse returns, at r = 0.4 and 0.9 m
        t[k:k + 3] += a
    diffuse = Capture(transient=t.astype(np.float32), kind="confocal",
                      sensor_grid_xyz=wall_grid(1.0, 4), delta_t=0.02, t_start=0.0)
    retro = diffuse.replace(transient=(5.0 + (t - 5.0) * r[:, None, None] ** 2).astype(
        np.float32), metadata={"radiometry": "retroreflective"})
    back, steps = _to_diffuse(retro)
    assert steps and "1/r^2" in steps[0]
    assert _to_diffuse(diffuse) == (diffuse, [])  # a diffuse capture is left as it is
    sig = np.asarray(back.transient, np.float64) - 5.0
    want = t - 5.0
    gain = sig[40, 0, 0] / want[40, 0, 0]
    np.testing.assert_allclose(sig, want * gain, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(np.asarray(back.transient)[:30], 5.0, rtol=1e-6)  # flat


def test_the_shipped_model_finds_a_surface_beyond_its_depths_at_the_walls_scale():
    """Two planes on a 0.7 m wall (forward-model render, no stated volume): at the wall's
    scale (x 1.43) the one at 1.05 m lies at 1.50 m, past the model's 1.2 m; shrunk into
    its depths, the shipped model finds it at its depth."""
    pytest.importorskip("onnxruntime")
    from nlosnet import zoo
    from nlosnet.default_scene import render_scene, scene_ground_truth
    from nlosnet.infer import OnnxModel, infer_capture

    rects = ((-0.30, -0.05, -0.25, 0.25, 0.65, 0.9), (0.05, 0.30, -0.25, 0.25, 1.05, 0.9))
    g = CaptureGeometry(wall_size=0.7, n_points=32, n_bins=512, delta_t=0.005, z_min=0.3,
                        z_max=1.2)
    cap = render_scene(rects, g, samples_per_m=48, photons_per_point=None).replace(
        volume_bounds=None)
    depth, mask, _ = scene_ground_truth(rects, g)
    res = infer_capture(cap, OnnxModel(zoo.ZOO / f"{zoo.DEFAULT}.onnx"))
    assert any("padded" in s for s in res.metadata["fitted"]), res.metadata["fitted"]
    far = mask & (depth == 1.05)
    found = res.mask & far
    assert found.sum() >= 0.9 * far.sum()
    assert abs(np.median(res.depth[found]) - 1.05) < 0.015
    near = res.mask & mask & (depth == 0.65)
    assert near.sum() >= 0.9 * (mask & (depth == 0.65)).sum()
    assert abs(np.median(res.depth[near]) - 0.65) < 0.04
