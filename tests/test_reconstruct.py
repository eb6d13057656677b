"""nlosnet.reconstruct: every method with no options on the default capture configuration,
background and signal-support handling, and clear errors."""

import numpy as np
import pytest

from baselines.registry import names
from nlosnet.default_scene import render_scene, scene_ground_truth
from nlosnet.errors import CaptureError
from nlosnet.geometry import CaptureGeometry
from nlosnet.reconstruct import reconstruct_capture, signal_support

METHODS = names()


@pytest.fixture(scope="module")
def default_capture():
    cap = render_scene()  # the default configuration: confocal 32 x 32 x 256, 1 cm bins
    rng = np.random.default_rng(0)
    return cap.replace(transient=rng.poisson(cap.transient).astype(np.float32))


@pytest.mark.parametrize("method", METHODS)
def test_every_method_runs_with_no_options_on_the_default_scene(default_capture, method):
    """The T (0.55 m) and the square (0.85 m) come back at their depths: median error on
    each shape's pixels within 3 cm. Plain bp is unfiltered: the near T's blur outshines the
    far square in every column, so only the T is asked of it."""
    res = reconstruct_capture(default_capture, method)
    depth, mask, _ = scene_ground_truth()
    assert res.depth.shape == res.albedo.shape == res.mask.shape == (32, 32)
    assert res.runtime_s > 0 and res.metadata["z_range_m"] == [0.3, 1.2]
    for z in (0.55, 0.85) if method != "bp" else (0.55,):
        on = mask & (depth == z)
        err = abs(float(np.median(res.depth[on])) - z)
        assert err <= 0.03, (method, z, err)


def test_background_is_measured_outside_the_signal_and_subtracted():
    cfg = CaptureGeometry()
    cap = render_scene(config=cfg)
    clean = reconstruct_capture(cap, "lct")
    per_bin = cap.transient.sum(0).mean() / cfg.n_bins  # background as large as the signal
    noisy = cap.replace(transient=(cap.transient + per_bin).astype(np.float32))
    sup = signal_support(noisy)
    assert sup.background is not None
    # measured on the flat bins: within 2 % at every scan point (the far corners' faint
    # tails reach into them), 0.5 % on average
    np.testing.assert_allclose(sup.background, per_bin, rtol=0.02)
    assert sup.background.mean() == pytest.approx(per_bin, rel=0.005)
    k_first = int(np.nonzero(cap.transient.sum((1, 2)) > 0)[0][0])
    assert sup.k0 <= k_first < sup.k1
    res = reconstruct_capture(noisy, "lct")
    assert res.metadata["background_subtracted_per_bin"] == pytest.approx(per_bin, rel=0.005)
    np.testing.assert_allclose(res.depth[clean.mask], clean.depth[clean.mask], atol=0.01)
    kept = reconstruct_capture(noisy, "lct", subtract_background=False)
    assert "background_subtracted_per_bin" not in kept.metadata


def test_depth_range_ends_where_the_signal_does():
    """Without hidden-volume bounds, the far end of the depth range follows the latest
    return instead of the end of the time window."""
    cfg = CaptureGeometry(n_bins=400)
    cap = render_scene(config=cfg).replace(volume_bounds=None)
    res = reconstruct_capture(cap, "fk")
    hi = res.metadata["z_range_m"][1]
    assert "zmax_from_signal_support" in res.metadata
    assert 0.9 < hi < cfg.n_bins * cfg.delta_t / 2  # the square at 0.85 m stays inside
    depth, mask, _ = scene_ground_truth()
    on = mask & (depth == 0.85)
    assert abs(float(np.median(res.depth[on])) - 0.85) < 0.02


def test_errors_name_the_field(default_capture):
    with pytest.raises(CaptureError, match="unknown method"):
        reconstruct_capture(default_capture, "art")
    with pytest.raises(CaptureError, match="dtype"):
        reconstruct_capture(default_capture, "lct", dtype="float16")
    with pytest.raises(CaptureError, match="zmin/zmax"):
        reconstruct_capture(default_capture, "lct", zmin=0.9, zmax=0.4)
    with pytest.raises(CaptureError, match="unknown option"):
        reconstruct_capture(default_capture, "lct", filter="log")
