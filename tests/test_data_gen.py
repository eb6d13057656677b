"""data_gen: shapes, configs, Mitsuba rendering against the forward model, ground truth,
noise, datasets that resume after kill -9, shards and merging, and the CLI.

Renders are small (16 x 16 scans, 128-200 bins, low spp) so the whole file takes well under a
minute; marked ``sim`` (skipped when Mitsuba's LLVM variant is unavailable).
"""

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
import torch

from data_gen import shapes as S
from data_gen.config import ConfigError, check_scene, load_config, random_scene
from data_gen.noise import spad_counts

from conftest import REPO, mitsuba_ok

sim = pytest.mark.skipif(not mitsuba_ok(), reason="mitsuba llvm_ad_mono unavailable")
SMALL = {"capture": {"n_points": 16, "n_bins": 128, "delta_t": 0.02, "spp": 64},
         "scenes": {"objects": [1, 2]}}


# --------------------------------------------------------------------------- shapes
def test_every_letter_and_digit_is_a_real_glyph_facing_the_wall():
    for ch in S.LETTERS + S.DIGITS:
        v, f = S.glyph(ch, 0.4)
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        assert (n[:, 2] < 0).all(), ch  # normal -z: towards the wall
        area = 0.5 * np.linalg.norm(n, axis=1).sum()
        ext = v.max(0) - v.min(0)
        assert abs(max(ext[:2]) - 0.4) < 1e-6
        assert 0.05 * 0.16 < area < 0.8 * 0.16, (ch, area)  # a glyph, not its bounding box
    # holes are kept: an O covers less than a filled outline would
    ao = 0.5 * np.linalg.norm(np.cross(*(lambda v, f: (v[f[:, 1]] - v[f[:, 0]],
                                                       v[f[:, 2]] - v[f[:, 0]]))(
        *S.glyph("O"))), axis=1).sum()
    assert ao < 0.6


@pytest.mark.parametrize("build", [lambda: S.box(0.2, 0.3, 0.4), lambda: S.uv_sphere(0.1),
                                   lambda: S.cylinder(0.1, 0.3),
                                   *[lambda s=s: S.blob(0.3, s) for s in range(6)]])
def test_solids_are_closed_with_outward_normals(build):
    v, f = build()
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    volume = (v[f[:, 0]] * n).sum() / 6
    assert volume > 0
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()  # watertight


def test_generic_families_are_seeded_random_shapes_of_the_given_size():
    for seed in range(20):
        v, f = S.polygon(0.4, seed)
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        assert (n[:, 2] < 0).all() and np.abs(v[:, 2]).max() == 0  # planar, facing the wall
        assert abs((v.max(0) - v.min(0))[:2].max() - 0.4) < 1e-9
        area = 0.5 * np.linalg.norm(n, axis=1).sum()
        assert 0.1 * 0.16 < area < 0.8 * 0.16  # a polygon, not its bounding box
        v, f = S.blob(0.4, seed)
        assert abs((v.max(0) - v.min(0)).max() - 0.4) < 1e-9
    for build in (S.polygon, S.blob):
        a, b, c = build(0.4, 7), build(0.4, 7), build(0.4, 8)
        assert np.array_equal(a[0], b[0]) and not np.array_equal(a[0], c[0])
    # the default configuration does not draw them; a config that lists them does
    cfg = load_config(None)
    assert not {"polygon", "blob"} & set(cfg["scenes"]["families"])
    cfg = load_config({"scenes": {"families": ["rect", "polygon", "blob", "digit"],
                                  "held_out": ["digit"]}})
    rng = np.random.default_rng(0)
    drawn = [o for _ in range(40) for o in random_scene(cfg, rng, "train")["objects"]]
    assert {"polygon", "blob"} <= {o["shape"] for o in drawn}
    for o in drawn:
        if o["shape"] in ("polygon", "blob"):
            check_scene({"objects": [o]})  # inside the volume, seed valid
    bad = {"shape": "blob", "size": 0.2, "position": [0, 0, 0.6], "albedo": 0.5, "seed": -1}
    with pytest.raises(ConfigError, match=r"objects\[0\].seed.*non-negative integer"):
        check_scene({"objects": [bad]})


def test_pyvista_meshes_ship_with_the_package():
    for name in S.PYVISTA_MESHES:
        v, f = S.pyvista_mesh(name, 0.3)
        assert len(f) > 50 and np.abs(v).max() <= 0.15 + 1e-9


# --------------------------------------------------------------------------- configs
@pytest.mark.parametrize("cfg,field", [
    ({"capture": {"n_bins": -5}}, "capture.n_bins"),
    ({"capture": {"delta_t": 0}}, "capture.delta_t"),
    ({"capture": {"kind": "sideways"}}, "capture.kind"),
    ({"scenes": {"families": ["rect", "teapot"]}}, "scenes.families"),
    ({"volume": {"z_min": 1.0, "z_max": 0.5}}, "volume.z_max"),
    ({"noise": {"photons": [100, 10]}}, "noise.photons"),
    ({"capture": {"nbins": 3}}, "capture.nbins"),
])
def test_bad_configs_name_the_field(cfg, field):
    with pytest.raises(ConfigError, match=f"field '{field}'"):
        load_config(cfg)


def test_bad_scenes_fail_before_rendering():
    ok = {"objects": [{"shape": "rect", "size": [0.2, 0.2], "position": [0, 0, 0.5],
                       "albedo": 0.5}]}
    check_scene(ok)
    outside = {"objects": [{**ok["objects"][0], "position": [0.0, 0.0, 1.5]}]}
    with pytest.raises(ConfigError, match=r"objects\[0\].position.*outside the hidden volume"):
        check_scene(outside)
    with pytest.raises(ConfigError, match=r"objects\[0\].shape.*unknown shape 'teapot'"):
        check_scene({"objects": [{**ok["objects"][0], "shape": "teapot"}]})
    with pytest.raises(ConfigError, match=r"objects\[0\].char"):
        check_scene({"objects": [{**ok["objects"][0], "shape": "digit", "char": "A"}]})


def test_random_scenes_are_seeded_and_hold_out_families():
    cfg = load_config(None)
    a = random_scene(cfg, np.random.default_rng(3))
    b = random_scene(cfg, np.random.default_rng(3))
    assert a == b
    held = set(cfg["scenes"]["held_out"])
    seen = {"train": set(), "test": set()}
    for split in seen:
        rng = np.random.default_rng(0)
        for _ in range(150):
            spec = random_scene(cfg, rng, split)
            check_scene(spec)  # every drawn scene lies inside the volume
            seen[split] |= {o["shape"] for o in spec["objects"]}
    assert not (seen["train"] & held)
    assert held <= seen["test"]


# --------------------------------------------------------------------------- noise
def test_spad_noise_budget_background_and_seed():
    clean = np.zeros((200, 4, 4))
    clean[80:90] = np.linspace(1, 3, 16).reshape(4, 4)
    a, p = spad_counts(clean, 0.01, photons=1e4, background=0.5, rng=np.random.default_rng(1))
    b, _ = spad_counts(clean, 0.01, photons=1e4, background=0.5, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.float32 and (a >= 0).all() and (a == np.round(a)).all()
    assert a.sum(0).mean() == pytest.approx(1.5e4, rel=0.01)  # signal + background
    assert p["background_per_bin"] == pytest.approx(0.5 * 1e4 / 200)
    # radiometry between points is kept: no per-point normalisation
    sig = a[60:110].sum(0) - 50 * p["background_per_bin"]
    assert sig.flat[-1] / sig.flat[0] == pytest.approx(3.0, rel=0.1)


# --------------------------------------------------------------------------- rendering
def _forward(result, spec):
    """The forward model of the spec's rectangle, sampled every 4 mm (a surface, not points)."""
    from baselines import Scan, ThreeBounceOperator, VoxelGrid

    o = spec["objects"][0]
    (w, h), (px, py, pz) = o["size"], o["position"]
    n_sub = max(10, int(round(max(w, h) / 0.004)))
    xs = px - w / 2 + (np.arange(n_sub) + 0.5) * w / n_sub
    ys = py - h / 2 + (np.arange(n_sub) + 0.5) * h / n_sub
    vox = VoxelGrid(torch.tensor(xs), torch.tensor(ys), torch.tensor([float(pz)],
                                                                     dtype=torch.float64))
    nrm = torch.zeros(1, n_sub, n_sub, 3, dtype=torch.float64)
    nrm[..., 2] = -1
    cap = spec["capture"]
    lg = result["laser_grid"]
    op = ThreeBounceOperator(Scan(cap["kind"], result["sensor_grid"], cap["delta_t"], 0.0,
                                  cap["n_bins"], lg), vox, wall_cosines=True,
                             voxel_normals=nrm)
    return op.A(torch.ones(1, 1, n_sub, n_sub, dtype=torch.float64))[0].numpy()


@sim
@pytest.mark.parametrize("kind", ["confocal", "single_laser", "exhaustive"])
@pytest.mark.parametrize("size", [0.1, 0.4])  # a small patch and a plane
def test_mitsuba_matches_the_forward_model(kind, size):
    """Stated (measured at 4096 spp): shape correlation with the Lambertian-surface forward
    model (the surface sampled every 4 mm) of 0.998-0.999 for every kind and both sizes; the
    summed histogram peaks in the same bin (the plane's top is flat: its half-maximum rising
    edge agrees within half a bin); at every scan point carrying at least 20 % of the
    peak the mean return time agrees within half a bin; the fall-off between scan points
    agrees within 10 % (one global scale)."""
    from data_gen.render import render

    n = 4 if kind == "exhaustive" else 16
    spec = {"capture": {"kind": kind, "n_points": n, "n_bins": 200, "delta_t": 0.01,
                        "laser_spot": [0.1, 0.1], "spp": 4096},
            "objects": [{"shape": "rect", "size": [size, size], "position": [0.15, -0.2, 0.5],
                         "albedo": 0.8}]}
    spec = check_scene(spec)
    res = render(spec, seed=1)
    a = res["transient"].astype(np.float64)
    b = _forward(res, spec)
    assert a.shape == b.shape
    corr = (a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum())
    assert corr > 0.99, corr
    t = a.shape[0]
    fa, fb = a.reshape(t, -1), b.reshape(t, -1)
    strong = fb.max(0) >= 0.2 * fb.max()
    ha, hb = fa.sum(1), fb.sum(1)
    if size < 0.2:  # the patch's summed histogram peaks in the same bin
        assert ha.argmax() == hb.argmax()
    # the plane's top is flat to 1 %: compare the rising edge (interpolated half maximum)
    def edge(h):
        k = int(np.argmax(h >= h.max() / 2))
        return k - 1 + (h.max() / 2 - h[k - 1]) / (h[k] - h[k - 1])

    assert abs(edge(ha) - edge(hb)) <= 0.5
    k = np.arange(t)[:, None]
    ca = (fa * k).sum(0)[strong] / fa.sum(0)[strong]
    cb = (fb * k).sum(0)[strong] / fb.sum(0)[strong]
    assert np.abs(ca - cb).max() <= 0.5, np.abs(ca - cb).max()
    # fall-off between scan points matches (one global scale)
    ratio = fa.sum(0)[strong] / fb.sum(0)[strong]
    assert ratio.std() / ratio.mean() < 0.1


@sim
def test_ground_truth_agrees_with_the_transient():
    """At every foreground pixel the earliest return is at or before 2 x depth: the nearest
    hidden point is never farther than the one straight ahead (measured: within 1 bin at
    >= 256 spp; at 64 spp up to 1.8 bins late where the nearest points go unsampled, so 2
    bins are allowed); for a fronto-parallel rectangle it equals 2 x depth within 1 bin
    under the rectangle."""
    from data_gen.render import render

    cfg = load_config(SMALL)
    rng = np.random.default_rng(0)
    dt = cfg["capture"]["delta_t"]
    for _ in range(4):
        res = render(random_scene(cfg, rng), seed=0)
        x = res["transient"]
        fg = res["mask"] & (x.max(0) > 0)
        first = np.argmax(x > 0, axis=0)
        assert (first[fg] * dt <= 2 * res["depth"][fg] + 2 * dt).all()
    spec = check_scene({"capture": SMALL["capture"], "objects": [
        {"shape": "rect", "size": [0.5, 0.4], "position": [0.0, 0.05, 0.6], "albedo": 0.7}]})
    res = render(spec, seed=0)
    assert res["mask"].sum() > 20 and np.allclose(res["depth"][res["mask"]], 0.6, atol=1e-5)
    assert np.allclose(res["albedo"][res["mask"]], 0.7, atol=1e-5)
    x = res["transient"]
    first = np.argmax(x > 0, axis=0)
    inner = res["mask"].copy()
    inner[[0, -1], :] = inner[:, [0, -1]] = False
    assert (np.abs(first[inner] - int(2 * 0.6 / dt)) <= 1).all()


@sim
def test_generic_families_render_where_their_ground_truth_says():
    from data_gen.render import render

    spec = check_scene({"capture": SMALL["capture"], "objects": [
        {"shape": "blob", "size": 0.35, "position": [-0.2, 0.0, 0.6], "albedo": 0.8,
         "rotation": [20.0, 40.0, 0.0], "seed": 3},
        {"shape": "polygon", "size": 0.35, "position": [0.25, 0.1, 0.9], "albedo": 0.6,
         "seed": 4}]})
    res = render(spec, seed=0)
    m, dt = res["mask"], SMALL["capture"]["delta_t"]
    left, right = m[:, :8].sum(), m[:, 8:].sum()  # x grows with the column index
    assert left > 5 and right > 5
    assert res["depth"][m].min() > 0.6 - 0.2 and res["depth"][m].max() < 0.9 + 1e-5
    x = res["transient"]
    fg = m & (x.max(0) > 0)
    assert fg.sum() > 10
    first = np.argmax(x > 0, axis=0)
    assert (first[fg] * dt <= 2 * res["depth"][fg] + 2 * dt).all()


# --------------------------------------------------------------------------- datasets
def _cli(*args, **kw):
    exe = [sys.executable, "-m", "nlosnet.cli"]
    return subprocess.Popen([*exe, *map(str, args)], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONWARNINGS": "ignore"}, **kw)


def _read(path):
    with h5py.File(path, "r") as h5:
        return {k: h5[k][()] for k in ("transient", "transient_clean", "depth", "mask",
                                       "albedo", "seed", "index")} | {
            "spec": list(h5["scene_spec"].asstr()[()])}


@pytest.fixture(scope="module")
def small_cfg(tmp_path_factory):
    import yaml

    p = tmp_path_factory.mktemp("cfg") / "small.yaml"
    p.write_text(yaml.safe_dump(SMALL))
    return p


@sim
@pytest.mark.slow  # kills a renderer mid-dataset: CI only
def test_resume_after_kill_gives_the_same_dataset(small_cfg, tmp_path):
    n = 8
    ref = tmp_path / "ref.h5"
    proc = _cli("data-gen", "--config", small_cfg, "--n", n, "--out", ref, "--no-progress")
    assert proc.wait() == 0, proc.stderr.read()
    out = tmp_path / "killed.h5"
    parts = tmp_path / "killed.h5.parts"
    proc = _cli("data-gen", "--config", small_cfg, "--n", n, "--out", out, "--no-progress")
    while proc.poll() is None:  # kill -9 once a few samples are on disk (however long)
        if parts.exists() and len(list(parts.glob("sample_*.npz"))) >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    assert 0 < len(list(parts.glob("sample_*.npz"))) < n  # killed mid-run
    # a torn temporary file is ignored, a corrupt part is rendered again
    (parts / "sample_0000000.npz").write_bytes(b"PK\x03\x04 not a zip")
    proc = _cli("data-gen", "--config", small_cfg, "--n", n, "--out", out, "--no-progress")
    assert proc.wait() == 0, proc.stderr.read()
    assert not parts.exists()
    a, b = _read(ref), _read(out)
    for k in a:
        if k == "spec":
            assert a[k] == b[k]
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert a["transient"].shape == (n, 128, 16, 16)
    np.testing.assert_array_equal(a["index"], np.arange(n))
    # every sample's ground truth agrees with its clean transient (see the test above)
    dt = SMALL["capture"]["delta_t"]
    for x, d, m in zip(a["transient_clean"], a["depth"], a["mask"], strict=True):
        fg = m & (x.max(0) > 0)
        assert fg.sum() >= 0.9 * m.sum()  # foreground pixels see their object
        # at 64 spp the nearest points may go unsampled: up to 2 bins late (see below)
        assert (np.argmax(x > 0, axis=0)[fg] * dt <= 2 * d[fg] + 2 * dt).all()
    # running again is a no-op
    proc = _cli("data-gen", "--config", small_cfg, "--n", n, "--out", out, "--no-progress")
    assert proc.wait() == 0


@sim
def test_shards_merge_into_the_unsharded_dataset(small_cfg, tmp_path):
    from data_gen.dataset import generate, merge

    cfg = load_config(SMALL)
    whole = generate(cfg, 5, tmp_path / "whole.h5", seed=7, progress=False)
    shards = [generate(cfg, 5, tmp_path / f"s{i}.h5", seed=7, shard=(i, 2), progress=False)
              for i in range(2)]
    merged = merge(shards[::-1], tmp_path / "merged.h5")
    a, b = _read(whole), _read(merged)
    for k in ("transient", "depth", "mask", "albedo", "seed", "index"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    with pytest.raises(ConfigError, match="missing"):
        merge(shards[:1], tmp_path / "partial.h5")
    with pytest.raises(ConfigError, match="more than one shard"):
        merge([shards[0], shards[0], shards[1]], tmp_path / "dup.h5")
    other = generate(cfg, 5, tmp_path / "other.h5", seed=8, shard=(1, 2), progress=False)
    with pytest.raises(ConfigError, match="different runs"):
        merge([shards[0], other], tmp_path / "mixed.h5")


@sim
def test_splits_draw_disjoint_seeds_and_test_holds_out_families(tmp_path):
    from data_gen.dataset import generate

    cfg = load_config({**SMALL, "scenes": {"objects": [1, 1]}})
    tr = _read(generate(cfg, 6, tmp_path / "train.h5", progress=False))
    te = _read(generate(cfg, 6, tmp_path / "test.h5", split="test", progress=False))
    assert not set(tr["seed"].tolist()) & set(te["seed"].tolist())
    fam = [json.loads(s)["objects"][0]["shape"] for s in tr["spec"]]
    assert not set(fam) & set(cfg["scenes"]["held_out"])
    with h5py.File(tmp_path / "train.h5") as h5:
        meta = json.loads(h5.attrs["metadata"])
    assert meta["split"] == "train" and meta["seed"] == 0 and meta["renderer"]["mitsuba"]
    assert meta["laser_falloff_divided_out"] is True


def test_bad_config_fails_before_rendering_from_the_cli(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("capture:\n  n_bins: -4\n")
    out = tmp_path / "d.h5"
    proc = _cli("data-gen", "--config", bad, "--n", 2, "--out", out)
    _, err = proc.communicate()
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "capture.n_bins" in lines[0] and str(bad) in lines[0]
    assert not out.exists() and not (tmp_path / "d.h5.parts").exists()


@sim
def test_simulate_writes_a_capture_and_its_ground_truth(tmp_path):
    import yaml

    from nlosnet.io import read_capture
    from nlosnet.io.recon import read_reconstruction

    scene = tmp_path / "scene.yaml"
    scene.write_text(yaml.safe_dump({
        "capture": {"kind": "single_laser", "n_points": 16, "n_bins": 128, "delta_t": 0.02,
                    "spp": 64, "laser_spot": [0.2, 0.0]},
        "objects": [{"shape": "letter", "char": "F", "size": 0.4, "position": [0, 0, 0.6],
                     "albedo": 0.9}]}))
    out = tmp_path / "f.h5"
    proc = _cli("simulate", scene, "--out", out, "--photons", 1000)
    assert proc.wait() == 0, proc.stderr.read()
    cap = read_capture(out)
    assert cap.kind == "single_laser" and cap.transient.shape == (128, 16, 16)
    assert cap.transient.sum(0).mean() == pytest.approx(1000, rel=0.05)
    gt = read_reconstruction(tmp_path / "f_gt.h5")
    assert gt.mask.sum() > 10 and np.allclose(gt.depth[gt.mask], 0.6, atol=1e-4)


@sim
def test_clutter_adds_multipath_returns_and_stays_out_of_the_ground_truth():
    from data_gen.render import render

    base = {"capture": SMALL["capture"], "objects": [
        {"shape": "cube", "size": 0.2, "position": [0.0, 0.0, 0.6], "albedo": 0.8,
         "rotation": [20, 10, 0]}]}
    plain = render(check_scene(base), seed=0)
    back = render(check_scene({**base, "clutter": {"back_wall": True}, "max_bounces": 4}),
                  seed=0)
    floor = render(check_scene({**base, "clutter": {"floor": True}}), seed=0)
    dt = SMALL["capture"]["delta_t"]
    late = int(2 * 1.25 / dt)  # paths the back wall (z = 1.25 m) produces, the cube cannot
    assert plain["transient"][late:].sum() == 0 < back["transient"][late:].sum()
    assert floor["transient"].sum() > plain["transient"].sum()
    for r in (back, floor):  # clutter lies outside the hidden volume: not in the mask
        np.testing.assert_array_equal(r["mask"], plain["mask"])
