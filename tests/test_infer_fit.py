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


def test_signal_past_the_models_window_is_reported():
    """A capture whose returns run past the model's time window once scaled is served, with
    a warning among the fitting steps naming the share of the signal it loses; one whose
    returns all lie inside gets none."""
    def with_return(k):
        cap = _capture(n_bins=192, dt=0.02)  # 3.84 m of path; the model's window: 2.56 m
        tr = np.array(cap.transient)
        tr[k:k + 4] += 400.0  # a strong return over 4 bins at path k * 0.02 m
        return cap.replace(transient=tr)

    inside = fit_capture(with_return(40), G)  # path 0.8 m
    assert not any("WARNING" in s for s in inside.steps)
    past = fit_capture(with_return(150), G)  # path 3.0 m: cropped away by the fit
    assert any("WARNING" in s and "not reconstructed" in s for s in past.steps), past.steps
