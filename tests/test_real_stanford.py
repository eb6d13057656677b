"""The real Stanford captures in ../shared/data/real (skipped when the folder is absent)."""

import numpy as np
import pytest

from eval.real_checks import check, exit_sign_reads
from nlosnet.io import detect_format, read_capture

from conftest import REAL_DATA
from reference_lct import lct_numpy

pytestmark = pytest.mark.real

FILES = {"data_s_u.mat": (64, 2048, 0.35), "data_exit_sign.mat": (64, 2048, 0.40),
         "data_outdoor_s.mat": (32, 4096, 0.50)}


@pytest.mark.parametrize("name", sorted(FILES))
def test_real_captures_read(name):
    n, t, width = FILES[name]
    cap = read_capture(REAL_DATA / name)
    assert detect_format(REAL_DATA / name) == "stanford"
    assert cap.kind == "confocal" and cap.transient.shape == (t, n, n)
    assert cap.transient.dtype == np.uint16
    np.testing.assert_allclose(cap.wall_extent()[:, 0], [-width + width / n, width - width / n])
    # most counts are direct light in the first ~600 native bins (docs/concepts.md)
    tr = cap.transient.astype(np.float64)
    assert tr[:600].sum() / tr.sum() > 0.6  # 72 % (exit sign) to 99 %


def _exit_sign_image():
    cap = read_capture(REAL_DATA / "data_exit_sign.mat")
    gate = int(round(cap.metadata["direct_light_path_m"] / cap.delta_t))
    tr = cap.transient.astype(np.float64)
    tr[:gate] = 0
    cap4 = cap.replace(transient=tr).bin_time(4)
    spacing = cap4.sensor_grid_xyz[0, 1, 0] - cap4.sensor_grid_xyz[0, 0, 0]
    half_width = float(cap4.wall_extent()[1, 0] + spacing / 2)
    vol = lct_numpy(cap4.transient, half_width, cap4.delta_t, snr=10.0)
    return vol.max(0)  # (H, W) image order: rows along +y, columns along +x


@pytest.mark.slow
def test_exit_signexit_sign_reads(tmp_path):
    img = _exit_sign_image()
    assert exit_sign_reads(img) == (True, True)
    # the check is not blind: mirrored or upside-down mappings fail it
    assert exit_sign_reads(img[::-1]) == (False, True)
    assert exit_sign_reads(img[:, ::-1]) == (True, False)
    assert exit_sign_reads(img[::-1, ::-1]) == (False, False)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 4))
    ax.imshow(img, origin="lower", cmap="gray", extent=[-0.4, 0.4, -0.4, 0.4])
    ax.set(xlabel="x (m)", ylabel="y (m)", title="exit sign, LCT albedo")
    fig.savefig(tmp_path / "exit_sign.png", dpi=60)
    plt.close(fig)
    assert (tmp_path / "exit_sign.png").stat().st_size > 1000


def _figure_dir(tmp_path):
    """Where the real captures' figures go: ``$NLOSNET_FIGURES`` if set, else a tmp folder."""
    import os
    from pathlib import Path

    d = Path(os.environ.get("NLOSNET_FIGURES", tmp_path))
    d.mkdir(parents=True, exist_ok=True)
    return d


@pytest.mark.parametrize("name", sorted(FILES))
@pytest.mark.parametrize("method", ["lct", pytest.param("fk", marks=pytest.mark.slow)])
def test_real_captures_reconstruct_to_a_compact_object(name, method, tmp_path):
    """With no flags: direct light gated, depth range and background from the capture. The
    bright part (albedo >= 0.5 of the peak) covers under half the wall, its centroid lies in
    the middle 60 % of the wall, and its depth lies well inside the depth range. The LCT's
    albedo passes the capture's shape check (eval.real_checks)."""
    from nlosnet.figures import reconstruction_figure
    from nlosnet.reconstruct import reconstruct_capture

    cap = read_capture(REAL_DATA / name)
    res = reconstruct_capture(cap, method)
    bright = res.albedo >= 0.5
    assert 0 < bright.mean() < 0.5
    n = bright.shape[0]
    iy, ix = np.nonzero(bright)
    w = res.albedo[bright]
    cy, cx = (iy * w).sum() / w.sum(), (ix * w).sum() / w.sum()
    assert 0.2 * n <= cy <= 0.8 * n and 0.2 * n <= cx <= 0.8 * n, (cy, cx)
    z0, z1 = float(res.z[0]), float(res.z[-1])
    depth = float(np.median(res.depth[bright]))
    assert z0 + 0.1 * (z1 - z0) < depth < z1 - 0.1 * (z1 - z0), (depth, z0, z1)
    if method == "lct":
        assert check(name.removesuffix(".mat"), res.albedo)
    out = _figure_dir(tmp_path)
    stem = f"{name.removesuffix('.mat')}_{method}"
    res.write(out / f"{stem}.h5", with_volume=False)
    png = reconstruction_figure(out / f"{stem}.png", res.volume, res.z, res.depth,
                                res.albedo, res.mask, cap.sensor_grid_xyz,
                                title=f"{name}: {method} ({res.runtime_s:.2f} s)")
    assert (out / f"{stem}.png").stat().st_size > 20_000 and png is not None


@pytest.mark.parametrize("name", [n if n == "data_s_u.mat" else
                                  pytest.param(n, marks=pytest.mark.slow) for n in sorted(FILES)])
def test_the_shipped_model_accepts_every_real_capture(name):
    """A 0.7-1 m wall, 4 ps bins, 32 x 32 or 64 x 64 points, retroreflective: the capture is
    rescaled into the model's frame (gated, brought to the diffuse fall-off, rebinned,
    resampled) and the maps come back on its own grid, with depths in the model's range
    scaled back. The S-U's U (about 1.05 m) lies past the model's depths at its wall's
    scale: the capture is shrunk into them, and the U is found."""
    pytest.importorskip("onnxruntime")
    from nlosnet import zoo
    from nlosnet.infer import OnnxModel, infer_capture

    model = OnnxModel(zoo.ZOO / f"{zoo.DEFAULT}.onnx")
    cap = read_capture(REAL_DATA / name)
    res = infer_capture(cap, model)
    n = FILES[name][0]
    assert res.depth.shape == res.mask.shape == (n, n) and res.finite()
    steps = " ".join(res.metadata["fitted"])
    assert "direct light gated" in steps and "rebinned" in steps and "scaled by" in steps
    assert "diffuse one" in steps and "WARNING" not in steps
    k = res.metadata.get("depth_scale", 1.0)
    g = model.geometry
    assert (res.depth >= g.z_min * k - 1e-4).all() and (res.depth <= g.z_max * k + 1e-4).all()
    if name == "data_s_u.mat":
        assert "padded" in steps
        deep = res.mask & (res.depth > 0.9)
        assert deep[:, n // 2:].sum() >= 200 and deep[:, :n // 2].sum() <= 50  # the U, right


@pytest.mark.parametrize("name", [n if n == "data_exit_sign.mat" else
                                  pytest.param(n, marks=pytest.mark.slow) for n in sorted(FILES)])
def test_the_64_point_model_serves_a_64_point_capture_at_full_resolution(name):
    """physics_confocal64 takes the 64 x 64 Stanford captures at full resolution (no block
    sums, no spatial resampling unless shrunk: its graph splits them into sub-scans), and
    the 32 x 32 outdoor S resampled up;
    its maps are not 2 x 2 blocks, the S-U's U is found, and its maps predict each
    measurement about as well as the LCT's do (consistency)."""
    pytest.importorskip("onnxruntime")
    from nlosnet import zoo
    from nlosnet.infer import OnnxModel, infer_capture

    model = OnnxModel(zoo.ZOO / "physics_confocal64.onnx")
    assert model.geometry.n_points == 64
    cap = read_capture(REAL_DATA / name)
    res = infer_capture(cap, model)
    n = FILES[name][0]
    steps = " ".join(res.metadata["fitted"])
    assert res.depth.shape == (n, n) and res.finite() and "WARNING" not in steps
    assert "scan points summed" not in steps
    if n == 64 and "shrunk" not in steps:
        assert "resampled" not in steps
        d = np.where(res.mask, res.depth, 0.0)
        blocks = d.reshape(32, 2, 32, 2)
        uneven = (blocks.max((1, 3)) - blocks.min((1, 3))) > 1e-6
        assert uneven.mean() > 0.2  # full resolution: most object blocks are not flat
    assert res.mask.sum() >= 0.02 * n * n
    if name == "data_s_u.mat":  # the U (about 1.05 m), right of the S
        deep = res.mask & (res.depth > 0.9)
        assert deep[:, n // 2:].sum() >= 200 and deep[:, :n // 2].sum() <= 50
    # the correlation of the measurement with the transient its maps predict: it has
    # 0.943 / 0.795 / 0.745 on the exit sign, the outdoor S and the S-U, the LCT 0.949 /
    # 0.812 / 0.841 (docs/model_card.md); a regression guard
    from eval.consistency import consistency

    assert consistency(cap, res) >= CONSISTENCY_64[name]


CONSISTENCY_64 = {"data_exit_sign.mat": 0.94, "data_outdoor_s.mat": 0.79, "data_s_u.mat": 0.74}


@pytest.mark.parametrize("name", ["data_exit_sign.mat", "data_s_u.mat"])
def test_the_lct_reads_the_sign_and_the_two_letters_only_with_bins_finer_than_the_models(name):
    """The model card's "What its bins can show": the LCT passes the exit sign's and the
    S-U's checks with 4.8 mm bins and fails both with 9.6 mm ones (the default is given 8.0
    and 9.3 mm bins of them); on the exit sign the arrow still lies below the text."""
    from nlosnet import zoo
    from nlosnet.geometry import CaptureGeometry
    from nlosnet.infer import fit_capture
    from nlosnet.reconstruct import quiet_log, reconstruct_capture

    cap = read_capture(REAL_DATA / name)
    stem = name.removesuffix(".mat")
    g = CaptureGeometry.from_dict(zoo.card(zoo.DEFAULT)["geometry"])
    given = g.delta_t * fit_capture(cap, g).depth_scale  # its bins in the capture's frame
    assert given > 6 * cap.delta_t  # 7.2 mm: the LCT fails from there on
    albedo = {}
    for k in (4, 8):
        with quiet_log():
            albedo[k] = reconstruct_capture(cap.bin_time(k), "lct",
                                            max_bins=cap.n_bins // k).albedo
    assert check(stem, albedo[4]) and not check(stem, albedo[8])
    if stem == "data_exit_sign":
        assert exit_sign_reads(albedo[8]) == (True, False)
