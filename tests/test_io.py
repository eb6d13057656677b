"""File formats: each foreign schema written here and read back; our format round-trips."""

import h5py
import numpy as np
import pytest

from baselines import registry
from nlosnet.errors import CaptureError
from nlosnet.io import DatasetFile, detect_format, read_capture, write_capture, write_dataset
from nlosnet.io.layout import remove_device_legs

from conftest import small_capture
from foreign import write_stanford, write_ytal, write_zaragoza

KINDS = list(registry.KINDS)


def _same_geometry(a, b, atol=1e-9):
    for name in ("sensor_grid_xyz", "laser_grid_xyz", "sensor_grid_normals",
                 "laser_grid_normals"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=atol, err_msg=name)
    assert a.kind == b.kind
    assert a.delta_t == pytest.approx(b.delta_t) and a.t_start == pytest.approx(b.t_start)


# ---------------------------------------------------------------- our format
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.uint16])
def test_nlosnet_roundtrip_bit_identical(tmp_path, kind, dtype):
    cap = small_capture(kind, dtype=dtype)
    p = write_capture(tmp_path / "c.h5", cap)
    assert detect_format(p) == "nlosnet"
    back = read_capture(p)
    assert back.transient.dtype == cap.transient.dtype
    assert back.transient.tobytes() == cap.transient.tobytes()
    _same_geometry(back, cap, atol=0)
    np.testing.assert_array_equal(back.volume_bounds, cap.volume_bounds)
    np.testing.assert_array_equal(back.sensor_xyz, cap.sensor_xyz)
    assert back.metadata["made_by"] == "tests"
    assert "layout" not in back.metadata, "our own files need no conversion on load"


def test_nlosnet_file_is_ytal_ordered_and_compressed(tmp_path):
    cap = small_capture("confocal")
    p = write_capture(tmp_path / "c.h5", cap)
    with h5py.File(p) as f:
        assert f["H"].shape == (cap.n_bins, cap.grid_shape[1], cap.grid_shape[0])  # (T, Sx, Sy)
        assert f["sensor_grid_xyz"].shape == (cap.grid_shape[1], cap.grid_shape[0], 3)
        assert f["H"].compression == "gzip" and f["H"].chunks is not None
        assert not bool(f["t_accounts_first_and_last_bounces"][()])
        assert f.attrs["nlosnet_format"] == "capture"


def test_write_is_atomic(tmp_path, monkeypatch):
    cap = small_capture("confocal")
    target = write_capture(tmp_path / "c.h5", cap)
    before = target.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr("nlosnet.io.nlosnet_h5._write_geometry", boom)
    with pytest.raises(RuntimeError):
        write_capture(target, cap.replace(transient=cap.transient * 2))
    assert target.read_bytes() == before, "a failed write must leave the old file intact"
    assert [p.name for p in tmp_path.iterdir()] == ["c.h5"], "no temporary file left behind"


def _random_split(n: int, seed: int):
    """A confocal template and ``n`` random transients, depths and masks (depth 0 off the
    mask)."""
    cap = small_capture("confocal")
    rng = np.random.default_rng(seed)
    tr = rng.random((n, *cap.transient.shape)).astype(np.float32)
    depth = rng.random((n, *cap.grid_shape)).astype(np.float32)
    mask = depth > 0.5
    depth[~mask] = 0
    return cap, tr, depth, mask


def test_dataset_roundtrip(tmp_path):
    n = 3
    cap, tr, depth, mask = _random_split(n, 1)
    p = write_dataset(tmp_path / "d.h5", cap, tr, depth, mask, depth * 0.5, seeds=[5, 6, 7],
                      scene_specs=[{"shape": "cube", "i": i} for i in range(n)],
                      extra={"transient_clean": tr * 2}, metadata={"split": "test", "seed": 0})
    assert detect_format(p) == "nlosnet-dataset"
    with DatasetFile(p) as ds:
        assert len(ds) == n and ds.metadata["split"] == "test"
        c1 = ds.capture(1)
        np.testing.assert_array_equal(c1.transient, tr[1])
        _same_geometry(c1, cap, atol=0)
        np.testing.assert_array_equal(ds.capture(2, "transient_clean").transient, tr[2] * 2)
        gt = ds.ground_truth(2)
        np.testing.assert_array_equal(gt["mask"], mask[2])
        assert ds.seed(1) == 6 and ds.scene_spec(2) == {"shape": "cube", "i": 2}
        with pytest.raises(IndexError):
            ds.capture(3)
    with h5py.File(p) as f:
        assert f["transient"].chunks == (1, *cap.transient.shape)
    np.testing.assert_array_equal(read_capture(p, index=2).transient, tr[2])


def test_dataset_rejects_bad_ground_truth(tmp_path):
    cap = small_capture("confocal")
    tr = np.zeros((2, *cap.transient.shape), np.float32)
    bad = np.zeros((2, 3, 3), np.float32)
    with pytest.raises(CaptureError, match="depth"):
        write_dataset(tmp_path / "d.h5", cap, tr, bad, bad > 0, bad, seeds=[0, 1],
                      scene_specs=[{}, {}])
    assert not (tmp_path / "d.h5").exists()


def test_dataset_writer_writes_blocks_into_the_same_file_and_leaves_nothing_on_error(tmp_path):
    """DatasetWriter (bounded memory: a block at a time) gives the file write_dataset gives;
    a bad block names the field, and a failed or unfinished write leaves no file behind."""
    from nlosnet.io.nlosnet_h5 import DatasetWriter

    n = 5
    cap, tr, depth, mask = _random_split(n, 2)
    kw = {"seeds": list(range(n)), "scene_specs": [{"i": i} for i in range(n)],
          "metadata": {"split": "train"}}
    whole = write_dataset(tmp_path / "whole.h5", cap, tr, depth, mask, depth / 2,
                          extra={"transient_clean": tr + 1}, **kw)
    with DatasetWriter(tmp_path / "blocks.h5", cap, n) as wr:
        for b0, b1 in ((0, 2), (2, 3), (3, 5)):
            wr.append(tr[b0:b1], depth[b0:b1], mask[b0:b1], depth[b0:b1] / 2,
                      transient_clean=tr[b0:b1] + 1)
        blocks = wr.finish(**kw)
    with h5py.File(whole) as a, h5py.File(blocks) as b:
        assert sorted(a) == sorted(b)
        for k in a:
            np.testing.assert_array_equal(a[k][()], b[k][()], err_msg=k)
        assert dict(a.attrs) == dict(b.attrs)
    with pytest.raises(CaptureError, match="transient_clean"):  # extra field of a wrong size
        with DatasetWriter(tmp_path / "bad.h5", cap, n) as wr:
            wr.append(tr[:2], depth[:2], mask[:2], depth[:2], transient_clean=tr[:1])
    with pytest.raises(CaptureError, match=r"'transient_clean': expected \(N, \.\.\.\)"):
        with DatasetWriter(tmp_path / "bad.h5", cap, n) as wr:  # later block, other shape
            wr.append(tr[:2], depth[:2], mask[:2], depth[:2], transient_clean=tr[:2])
            wr.append(tr[2:], depth[2:], mask[2:], depth[2:], transient_clean=tr[2:, :-1])
    bad = tr[:2].copy()
    bad[0, 0, 0, 0] = np.nan
    with pytest.raises(CaptureError, match="finite"):
        with DatasetWriter(tmp_path / "bad.h5", cap, n) as wr:
            wr.append(bad, depth[:2], mask[:2], depth[:2])
    with pytest.raises(CaptureError, match="expected 5 samples, got 2"):
        with DatasetWriter(tmp_path / "bad.h5", cap, n) as wr:
            wr.append(tr[:2], depth[:2], mask[:2], depth[:2])
            wr.finish(**kw)
    with pytest.raises(RuntimeError, match="without finish"):
        with DatasetWriter(tmp_path / "bad.h5", cap, n) as wr:
            wr.append(tr, depth, mask, depth)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocks.h5", "whole.h5"]


# ---------------------------------------------------------------- y-tal
def _early_capture(kind):
    """Counts only in bins 3-59 of 160, so shifts by device legs (~1.8 m) keep them in range."""
    cap = small_capture(kind, n_bins=160)
    tr = cap.transient.copy()
    tr[60:] = 0
    tr[:3] = 0
    return cap.replace(transient=tr)


@pytest.mark.parametrize("kind", KINDS)
def test_ytal_without_legs_is_exact(tmp_path, kind):
    cap = small_capture(kind)
    write_ytal(tmp_path / "y.hdf5", cap, legs=False)
    assert detect_format(tmp_path / "y.hdf5") == "ytal"
    back = read_capture(tmp_path / "y.hdf5")
    assert back.transient.tobytes() == cap.transient.tobytes()
    _same_geometry(back, cap)
    np.testing.assert_allclose(back.volume_bounds, [[-0.4, -0.3, 0.3], [0.4, 0.3, 0.6]])
    assert back.metadata["scene_info"]["original_format"] == "HDF5_TAL"


@pytest.mark.parametrize("kind", KINDS)
def test_ytal_with_legs_shifts_to_hidden_path(tmp_path, kind):
    cap = _early_capture(kind)
    write_ytal(tmp_path / "y.hdf5", cap, legs=True)
    back = read_capture(tmp_path / "y.hdf5")
    legs = back.metadata["layout"]["device_legs_removed_m"]
    assert 0 < legs[0] <= legs[1]
    # counts are conserved and each trace's centroid comes back to within 0.05 bins
    src = cap.transient.reshape(cap.n_bins, -1).astype(np.float64)
    got = back.transient.reshape(cap.n_bins, -1)
    np.testing.assert_allclose(got.sum(0), src.sum(0), rtol=1e-6)
    k = np.arange(cap.n_bins)[:, None]
    np.testing.assert_allclose((got * k).sum(0) / got.sum(0), (src * k).sum(0) / src.sum(0),
                               atol=0.05)
    assert np.array_equal(got.argmax(0), src.argmax(0))


def test_remove_device_legs_integer_shift_is_exact():
    tr = np.zeros((10, 2))
    tr[6, 0], tr[3, 1] = 5, 7
    out = remove_device_legs(tr, np.array([0.02, 0.0]), 0.01)
    assert out[4, 0] == 5 and out[3, 1] == 7 and out.sum() == 12


@pytest.mark.parametrize("case,field", [
    ("drop:delta_t", "delta_t"),
    ("drop:H", "H"),
    ("drop:sensor_grid_xyz", "sensor_grid_xyz"),
    ("nan", "transient"),
    ("negative", "transient"),
    ("zero_dt", "delta_t"),
    ("grid_mismatch", "sensor_grid_xyz"),
    ("bad_hformat", "H_format"),
])
def test_ytal_bad_input(tmp_path, case, field):
    cap = small_capture("confocal")
    p = tmp_path / "y.hdf5"
    H = cap.transient.transpose(0, 2, 1).astype(np.float32)
    override, drop = {}, ()
    if case.startswith("drop:"):
        drop = (case[5:],)
    elif case == "nan":
        H[3, 1, 1] = np.nan
        override = {"H": H}
    elif case == "negative":
        H[3, 1, 1] = -1
        override = {"H": H}
    elif case == "zero_dt":
        override = {"delta_t": 0.0}
    elif case == "grid_mismatch":
        override = {"sensor_grid_xyz": np.zeros((2, 2, 3)),
                    "sensor_grid_normals": np.zeros((2, 2, 3))}
    elif case == "bad_hformat":
        override = {"H_format": np.int32(3)}
    write_ytal(p, cap, drop=drop, override=override)
    with pytest.raises(CaptureError) as err:
        read_capture(p)
    assert err.value.file == str(p)
    assert err.value.field == field, str(err.value)


# ---------------------------------------------------------------- Zaragoza
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("order,layout", [("colors", "3yx"), ("space", "xy3")])
def test_zaragoza_reads_into_wall_frame(tmp_path, kind, order, layout):
    cap = _early_capture(kind)
    p = tmp_path / "z.hdf5"
    write_zaragoza(p, cap, order=order, grid_layout=layout)
    assert detect_format(p) == "zaragoza"
    back = read_capture(p)
    _same_geometry(back, cap, atol=1e-9)
    assert "wall_frame" in back.metadata["layout"]
    np.testing.assert_allclose(back.sensor_xyz, cap.sensor_xyz, atol=1e-12)
    np.testing.assert_allclose(back.volume_bounds[:, 2], [0.3, 0.6], atol=1e-9)
    src = cap.transient.reshape(cap.n_bins, -1).astype(np.float64)
    got = back.transient.reshape(cap.n_bins, -1)
    np.testing.assert_allclose(got.sum(0), src.sum(0), rtol=1e-6)
    assert np.array_equal(got.argmax(0), src.argmax(0))


@pytest.mark.parametrize("case,field", [
    ("drop:cameraGridPositions", "cameraGridPositions"),
    ("drop:deltaT", "deltaT"),
    ("drop:laserPosition", "laserPosition"),
    ("data4d", "data"),
])
def test_zaragoza_bad_input(tmp_path, case, field):
    cap = small_capture("confocal")
    p = tmp_path / "z.hdf5"
    override, drop = {}, ()
    if case.startswith("drop:"):
        drop = (case[5:],)
    elif case == "data4d":
        override = {"data": np.zeros((3, 4, 5, 6))}
    write_zaragoza(p, cap, drop=drop, override=override)
    with pytest.raises(CaptureError) as err:
        read_capture(p)
    assert err.value.field == field and err.value.file == str(p)


# ---------------------------------------------------------------- Stanford
def _square_capture():
    from nlosnet.capture import Capture
    from nlosnet.grids import wall_grid

    rng = np.random.default_rng(3)
    tr = rng.integers(0, 50, size=(40, 5, 5)).astype(np.uint16)
    tr[:, 0, 4] += 1000  # a marker at (iy=0, ix=4): low y, high x
    return Capture(transient=tr, kind="confocal", sensor_grid_xyz=wall_grid(0.7, 5),
                   delta_t=1.2e-3)


@pytest.mark.parametrize("version", ["v5", "v73"])
def test_stanford_reads_both_mat_versions(tmp_path, version):
    cap = _square_capture()
    p = tmp_path / "scene.mat"
    write_stanford(p, cap, version=version)
    assert detect_format(p) == "stanford"
    back = read_capture(p)
    assert back.kind == "confocal" and back.transient.dtype == np.uint16
    np.testing.assert_array_equal(back.transient, cap.transient)
    np.testing.assert_allclose(back.sensor_grid_xyz, cap.sensor_grid_xyz)
    assert back.delta_t == pytest.approx(3e8 * 4e-12)
    assert back.metadata["direct_light_path_m"] == pytest.approx(0.72)
    # rect_data[i, j] with i, j running against x, y: the marker is at i = 0, j = N-1
    import scipy.io

    rect = (scipy.io.loadmat(p)["rect_data"] if version == "v5"
            else np.transpose(h5py.File(p)["rect_data"][()]))
    assert rect[0, 4].sum() > 1000 * 40


@pytest.mark.parametrize("case,field", [
    ("drop:width", "width"), ("drop:rect_data", "rect_data"), ("neg_width", "width"),
    ("not_square", "rect_data"),
])
def test_stanford_bad_input(tmp_path, case, field):
    cap = _square_capture()
    p = tmp_path / "s.mat"
    override, drop = {}, ()
    if case.startswith("drop:"):
        drop = (case[5:],)
    elif case == "neg_width":
        override = {"width": np.array([[-1.0]])}
    elif case == "not_square":
        override = {"rect_data": np.zeros((4, 5, 10), np.uint16)}
    write_stanford(p, cap, drop=drop, override=override)
    with pytest.raises(CaptureError) as err:
        read_capture(p)
    assert err.value.field == field and err.value.file == str(p)


# ---------------------------------------------------------------- detection and corrupt files
def test_format_detected_from_content_not_extension(tmp_path):
    cap = small_capture("confocal")
    write_ytal(tmp_path / "looks_like.mat", cap)
    write_capture(tmp_path / "capture.hdf5.txt", cap)
    write_stanford(tmp_path / "stanford.h5", _square_capture())
    assert detect_format(tmp_path / "looks_like.mat") == "ytal"
    assert detect_format(tmp_path / "capture.hdf5.txt") == "nlosnet"
    assert detect_format(tmp_path / "stanford.h5") == "stanford"


@pytest.mark.parametrize("writer", ["nlosnet", "ytal", "zaragoza", "stanford"])
def test_truncated_files_are_rejected(tmp_path, writer):
    p = tmp_path / "f.h5"
    cap = small_capture("confocal", n_bins=200)
    {"nlosnet": lambda: write_capture(p, cap), "ytal": lambda: write_ytal(p, cap),
     "zaragoza": lambda: write_zaragoza(p, cap),
     "stanford": lambda: write_stanford(p, _square_capture())}[writer]()
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(CaptureError) as err:
        read_capture(p)
    assert str(p) in str(err.value)


@pytest.mark.parametrize("content", [b"", b"hello, not a capture\n" * 10, b"\x89HDF\r\n\x1a\n"])
def test_non_capture_files_are_rejected(tmp_path, content):
    p = tmp_path / "x.h5"
    p.write_bytes(content)
    with pytest.raises(CaptureError, match="x.h5"):
        read_capture(p)


def test_unknown_hdf5_schema_is_rejected(tmp_path):
    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as f:
        f["something"] = np.zeros(3)
    with pytest.raises(CaptureError, match="no known capture format"):
        read_capture(p)


def test_size_limit(tmp_path, monkeypatch):
    cap = small_capture("confocal")
    p = write_capture(tmp_path / "c.h5", cap)
    monkeypatch.setattr("nlosnet.io.h5util.MAX_ELEMENTS", 100)
    with pytest.raises(CaptureError, match="limit"):
        read_capture(p)


# ----------------------------------------------------------------- MATLAB v5 without scipy
@pytest.mark.parametrize("compress", [False, True])
def test_mat5_reader_matches_scipy(tmp_path, compress):
    """nlosnet.io.mat5 gives what scipy.io.loadmat gives (shape, stored type, values) for
    the numeric classes, compressed (v7) or not (v6); other classes are skipped."""
    import scipy.io

    from nlosnet.io.mat5 import loadmat

    rng = np.random.default_rng(0)
    data = {"d": rng.random((2, 3, 4)), "f": rng.random((5, 7)).astype(np.float32),
            "u": rng.integers(0, 60000, (4, 3, 9)).astype(np.uint16),
            "i": rng.integers(-9, 9, (3,)).astype(np.int64), "s": np.array([[2.5]]),
            "c": np.array([1 + 2j, 3 - 1j]), "b": np.array([True, False, True]),
            "text": "not numeric", "cell": np.array([[1, 2], [3]], dtype=object)}
    path = tmp_path / "m.mat"
    scipy.io.savemat(path, data, do_compression=compress)
    ours, ref = loadmat(path), scipy.io.loadmat(path)
    assert set(ours) == {"d", "f", "u", "i", "s", "c", "b"}
    for k, v in ours.items():
        want = ref[k].astype(bool) if k == "b" else ref[k]
        assert v.shape == want.shape and v.dtype == want.dtype, k
        np.testing.assert_array_equal(v, want, err_msg=k)
    assert set(loadmat(path, variable_names=["u"])) == {"u"}


def test_mat5_reader_refuses_truncated_and_oversized_files(tmp_path, monkeypatch):
    import scipy.io

    from nlosnet.io import mat5

    path = tmp_path / "m.mat"
    scipy.io.savemat(path, {"rect_data": np.ones((8, 8, 64))}, do_compression=False)
    cut = tmp_path / "cut.mat"
    cut.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(CaptureError, match="truncated"):
        mat5.loadmat(cut)
    monkeypatch.setattr(mat5, "MAX_ELEMENTS", 100)
    with pytest.raises(CaptureError, match="rect_data.*limit"):
        mat5.loadmat(path)
    junk = tmp_path / "x.mat"
    junk.write_bytes(b"not a mat file" * 20)
    with pytest.raises(CaptureError, match="MATLAB v5"):
        mat5.loadmat(junk)


def test_stanford_v5_reads_without_scipy(tmp_path):
    """The torch-free install (docs/howto/deploy.md) has no scipy: a Stanford v5 capture
    must still read, and give the transient that was written."""
    import subprocess
    import sys

    from nlosnet.capture import Capture
    from nlosnet.grids import wall_grid

    tr = np.random.default_rng(0).integers(0, 9, (30, 6, 6)).astype(np.uint16)
    path = tmp_path / "s.mat"
    write_stanford(path, Capture(transient=tr, kind="confocal",
                                 sensor_grid_xyz=wall_grid(0.5, 6), delta_t=1.2e-3))
    code = ("import sys; sys.modules['scipy'] = None\n"
            "from nlosnet.io import read_capture\n"
            f"c = read_capture({str(path)!r})\n"
            "import numpy as np; np.save(sys.argv[1], c.transient)\n")
    out = tmp_path / "t.npy"
    proc = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr
    np.testing.assert_array_equal(np.load(out), read_capture(path).transient)
    np.testing.assert_array_equal(np.load(out), tr)
