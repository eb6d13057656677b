"""The capture data model: validation, time/space operations, tensors."""

import numpy as np
import pytest

from nlosnet.capture import Capture
from nlosnet.errors import CaptureError
from nlosnet.grids import wall_grid

from conftest import small_capture


def test_pixel_centre_grid_matches_conventions():
    g = wall_grid(1.0, 32)
    assert g.shape == (32, 32, 3)
    assert np.isclose(g[0, 0, 0], -0.484375) and np.isclose(g[0, -1, 0], 0.484375)
    assert np.allclose(np.diff(g[0, :, 0]), 1 / 32)
    assert np.all(np.diff(g[:, 0, 1]) > 0), "rows run along +y"
    assert np.all(g[..., 2] == 0)


def test_baselines_grid_agrees_with_numpy_grid():
    import torch

    from baselines.geometry import wall_grid as torch_grid

    np.testing.assert_allclose(torch_grid(0.8, 7, 0.6, 5).numpy(), wall_grid(0.8, 7, 0.6, 5))
    assert torch_grid(1.0, 4).dtype == torch.float64


def test_kinds_and_defaults(any_capture):
    cap = any_capture
    assert cap.sensor_grid_normals.shape == cap.sensor_grid_xyz.shape
    assert np.allclose(cap.sensor_grid_normals[..., 2], 1)
    if cap.kind == "confocal":
        assert np.array_equal(cap.laser_grid_xyz, cap.sensor_grid_xyz)
    if cap.kind == "single_laser":
        assert cap.laser_grid_xyz.shape == (1, 1, 3)
    s = cap.summary()
    assert s["kind"] == cap.kind and s["shape"] == list(cap.transient.shape)
    assert np.isclose(s["total_counts"], cap.transient.sum(dtype=np.float64))


@pytest.mark.parametrize("field,value,message", [
    ("transient", np.full((4, 3, 3), np.nan), "NaN"),
    ("transient", -np.ones((4, 3, 3)), "negative"),
    ("transient", np.ones((4, 3)), "(T, H, W)"),
    ("transient", np.ones((4, 2, 3)), "does not match"),  # reported on the grid
    ("delta_t", 0.0, "> 0"),
    ("delta_t", float("inf"), "finite"),
    ("kind", "sideways", "unknown capture kind"),
    ("volume_bounds", np.array([[0, 0, 1], [1, 1, 0.5]]), "min < max"),
    ("sensor_grid_normals", np.ones((3, 3, 3)), "unit length"),
    ("transient", np.ones((4, 3, 3), dtype=complex), "real-valued"),
])
def test_validation_names_the_field(field, value, message):
    kwargs = dict(transient=np.ones((4, 3, 3)), kind="confocal",
                  sensor_grid_xyz=wall_grid(1.0, 3), delta_t=0.01, source="x.h5")
    kwargs[field] = value
    with pytest.raises(CaptureError) as err:
        Capture(**kwargs)
    assert message in str(err.value)
    assert err.value.file == "x.h5"
    assert err.value.field == ("sensor_grid_xyz" if message == "does not match" else field)


def test_single_laser_needs_one_point():
    with pytest.raises(CaptureError, match="laser_grid_xyz"):
        Capture(transient=np.ones((4, 3, 3)), kind="single_laser",
                sensor_grid_xyz=wall_grid(1.0, 3), delta_t=0.01,
                laser_grid_xyz=np.zeros((2, 1, 3)))


def test_crop_time_keeps_overlapping_bins(confocal_capture):
    cap = confocal_capture
    c = cap.crop_time(0.31, 0.62)
    assert c.t_start == pytest.approx(0.30)
    assert c.t_end == pytest.approx(0.63)
    np.testing.assert_array_equal(c.transient, cap.transient[10:21])
    with pytest.raises(CaptureError, match="outside"):
        cap.crop_time(10.0, 11.0)


def test_bin_time_sums_counts(confocal_capture):
    cap = confocal_capture
    b = cap.bin_time(4)
    assert b.n_bins == 12 and b.delta_t == pytest.approx(0.12)
    np.testing.assert_allclose(b.transient.sum(), cap.transient.sum(), rtol=1e-6)
    np.testing.assert_allclose(b.transient[1], cap.transient[4:8].sum(0), rtol=1e-6)
    b5 = cap.bin_time(5)  # 48 bins -> 9 bins, 3 dropped
    assert b5.n_bins == 9


def test_bin_space_sums_counts_and_averages_positions(any_capture):
    cap = any_capture.replace(transient=any_capture.transient[..., :4, :6],
                              sensor_grid_xyz=any_capture.sensor_grid_xyz[:4, :6],
                              sensor_grid_normals=any_capture.sensor_grid_normals[:4, :6],
                              laser_grid_xyz=None if any_capture.kind == "confocal"
                              else any_capture.laser_grid_xyz,
                              laser_grid_normals=None if any_capture.kind == "confocal"
                              else any_capture.laser_grid_normals)
    b = cap.bin_space(2, laser_factor=1)
    assert b.grid_shape == (2, 3)
    np.testing.assert_allclose(b.transient.sum(), cap.transient.sum(), rtol=1e-5)
    np.testing.assert_allclose(b.sensor_grid_xyz[0, 0], cap.sensor_grid_xyz[:2, :2].mean((0, 1)))
    np.testing.assert_allclose(b.transient[..., 0, 0], cap.transient[..., :2, :2].sum((-2, -1)),
                               rtol=1e-5)
    if cap.kind == "confocal":
        np.testing.assert_array_equal(b.laser_grid_xyz, b.sensor_grid_xyz)


def test_bin_space_exhaustive_bins_laser_grid_too():
    cap = small_capture("exhaustive")
    cap = cap.replace(transient=cap.transient[..., :4, :6],
                      sensor_grid_xyz=cap.sensor_grid_xyz[:4, :6],
                      sensor_grid_normals=cap.sensor_grid_normals[:4, :6])
    b = cap.bin_space(2)
    assert b.transient.shape[1:3] == (1, 1)
    np.testing.assert_allclose(b.transient.sum(), cap.transient[:, :2, :2].sum(), rtol=1e-5)


def test_to_tensor_device_dtype(confocal_capture):
    import torch

    t = confocal_capture.to_tensor(dtype=torch.float64, batch=True)
    assert t.shape == (1, *confocal_capture.transient.shape) and t.dtype == torch.float64
    np.testing.assert_array_equal(t[0].numpy(), confocal_capture.transient.astype(np.float64))
    cap16 = confocal_capture.replace(transient=confocal_capture.transient.astype(np.uint16))
    assert cap16.to_tensor().dtype == torch.float32


def test_crop_bins_keeps_exactly_the_bins_asked_for():
    """A window moved in bins keeps its bins: through metres, floor((t0 + k dt - t0) / dt)
    is k - 1 for many ordinary (dt, t0, k), and the window gains a bin."""
    import numpy as np

    from conftest import small_capture

    cap = small_capture("confocal", n_bins=200)
    slips = 0
    for dt in (1.2e-3, 3e-3, 0.01, 0.013):
        for t0 in (0.0, 0.1, 0.72, 1.3):
            c = cap.replace(delta_t=dt, t_start=t0)
            for k in range(0, 150, 7):
                out = c.crop_bins(k, k + 40)
                assert out.n_bins == 40 and out.t_start == t0 + k * dt
                np.testing.assert_array_equal(out.transient, c.transient[k:k + 40])
                slips += c.crop_time(t0 + k * dt, t0 + (k + 40) * dt).n_bins != 40
    assert slips > 0  # the round trip the bin window no longer takes does lose bins
