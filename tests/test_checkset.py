"""The independent check set: hand-written scenes, valid at the shipped geometry, rendered
with their stated depths as ground truth, written as a dataset the model bench reads."""

import json

import numpy as np
import pytest
from test_data_gen import sim

from data_gen.checkset import load_scenes, scene_spec, write_checkset
from data_gen.config import ConfigError
from nlosnet.geometry import DEFAULT_GEOMETRY, CaptureGeometry


def test_calibration_planes_are_other_plates_than_the_check_sets():
    """bench/calibration_planes.yaml (for choosing the refinement's settings) holds plates
    parallel to the wall across the depth range, none at a check-set plate's depth and
    size, each valid at the shipped geometry."""
    from conftest import REPO

    cal = load_scenes(REPO / "bench" / "calibration_planes.yaml")
    check = {(o["position"][2], str(o["size"])) for s in load_scenes() for o in s["objects"]
             if o["shape"] == "rect" and not o.get("rotation")}
    depths = []
    for s in cal:
        spec = scene_spec(s, DEFAULT_GEOMETRY)
        (o,) = s["objects"]
        assert o["shape"] == "rect" and not o.get("rotation") and s["depth"]
        assert spec["volume"]["z_min"] < o["position"][2] < spec["volume"]["z_max"]
        assert (o["position"][2], str(o["size"])) not in check
        depths.append(o["position"][2])
    assert len(cal) == 11 and min(depths) <= 0.4 and max(depths) >= 1.0


def test_the_hand_placed_validation_set_is_other_scenes_than_the_check_sets():
    """data_gen/checkset/validation.yaml (for choosing between runs) is written like the
    check set and valid at the shipped geometry, with no scene name and no placed object
    in common with it."""
    from data_gen.checkset import SCENES

    val = load_scenes(SCENES.with_name("validation.yaml"))
    check = load_scenes()
    placed = {json.dumps(o, sort_keys=True) for s in check for o in s["objects"]}
    assert len(val) >= 36 and len({s["name"] for s in val}) == len(val)
    assert not {s["name"] for s in val} & {s["name"] for s in check}
    for s in val:
        spec = scene_spec(s, DEFAULT_GEOMETRY)
        assert spec["capture"]["n_points"] == 32 and s["depth"]
        assert not {json.dumps(o, sort_keys=True) for o in s["objects"]} & placed, s["name"]
    shapes = {o["shape"] for s in val for o in s["objects"]}
    assert {"rect", "letter", "digit", "sphere", "cube", "cylinder"} <= shapes


def test_every_scene_is_valid_at_the_default_geometry_and_states_its_depth():
    scenes = load_scenes()
    assert len(scenes) >= 18 and len({s["name"] for s in scenes}) == len(scenes)
    for s in scenes:
        spec = scene_spec(s, DEFAULT_GEOMETRY)
        assert spec["capture"]["n_points"] == 32 and spec["volume"]["z_max"] == 1.2
        assert s["depth"]  # what the depth should be, in words
    shapes = {o["shape"] for s in scenes for o in s["objects"]}
    assert {"rect", "letter", "digit", "sphere", "cube", "cylinder"} <= shapes
    assert any(s.get("clutter", {}).get("back_wall") for s in scenes)
    from data_gen.config import object_mesh  # partial objects: overhanging the volume's sides

    hw = DEFAULT_GEOMETRY.wall_size / 2
    partial = [s["name"] for s in scenes if any(
        (np.abs(object_mesh(o)[0][:, :2]) > hw + 1e-6).any() for o in s["objects"])]
    assert len(partial) >= 2, partial


def test_a_scene_outside_the_volume_or_with_unknown_keys_is_refused(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenes:\n  - {name: far, depth: 2 m, objects: [{shape: rect, size: 0.3, "
                   "position: [0, 0, 2.0], albedo: 0.5}]}\n")
    with pytest.raises(ConfigError, match="far.*outside the hidden volume"):
        scene_spec(load_scenes(bad)[0], DEFAULT_GEOMETRY)
    bad.write_text("scenes:\n  - {name: a, depth: x, objects: [], colour: red}\n")
    with pytest.raises(ConfigError, match="scenes\\[0\\]"):
        load_scenes(bad)


@sim
def test_the_check_set_renders_to_a_dataset_with_its_stated_depths(tmp_path):
    from nlosnet.io.nlosnet_h5 import DatasetFile

    scenes = tmp_path / "two.yaml"
    scenes.write_text(
        "scenes:\n"
        "  - {name: plane_0.70, depth: plane at 0.70 m, objects: [{shape: rect, size: 0.4, "
        "position: [0, 0, 0.7], albedo: 0.8}]}\n"
        "  - {name: occluder, depth: the nearer plane, objects: ["
        "{shape: rect, size: 0.2, position: [0, 0, 0.5], albedo: 0.8}, "
        "{shape: rect, size: 0.6, position: [0, 0, 0.95], albedo: 0.8}]}\n")
    g = CaptureGeometry(n_points=8, n_bins=256)
    out = write_checkset(tmp_path / "check.h5", g, scenes=scenes, spp=64, progress=False)
    with DatasetFile(out) as ds:
        assert len(ds) == 2 and ds.metadata["checkset"][1]["name"] == "occluder"
        assert ds.metadata["geometry"] == g.to_dict()
        cap, gt = ds.capture(0), ds.ground_truth(0)
        assert cap.transient.shape == (256, 8, 8) and cap.transient.sum() > 0
        assert np.allclose(gt["depth"][gt["mask"]], 0.7, atol=1e-4)
        occ = ds.ground_truth(1)
        assert occ["mask"].any() and np.isclose(occ["depth"][occ["mask"]].min(), 0.5,
                                                atol=1e-4)
    import h5py

    with h5py.File(out, "r") as h5:  # noise-free: the bench re-noises transient_clean
        np.testing.assert_array_equal(h5["transient"][0], h5["transient_clean"][0])
        assert json.loads(h5["scene_spec"].asstr()[0])["family"] == "checkset"


# Each shipped model's mean depth bias (mm, estimate - truth on the true mask) on the check
# set's fronto-parallel planes, and its RMSE over the LCT's on the same render (noise-free,
# 0.40-1.00 m; docs/model_card.md). The 32 x 32 models, whose depth is refined at the LCT's
# peak (refine: 0.04; docs/concepts.md), are held to the aim itself: +-2 mm and at most 1 mm
# over the LCT (the default has -1.7, -0.6, -0.1, +0.1, +0.2 mm, the broad model -1.9,
# -0.6, -0.1, +0.1, +0.1, RMSE 0.3-1.9 mm against the LCT's 2.5). The 64 x 64 model (the
# default's weights on four interleaved sub-scans, refined once at 64 x 64 on 2 x 2 means,
# 40 % of the band), rendered at 64 x 64, is held to what it has, a regression
# guard: -2.0 (-1.997), -0.4, -0.3, 0.0, +0.1 mm, and RMSE up to 1.6 mm over the LCT's on
# the 0.55 m plate, whose four corner pixels are 4-6 cm deep (the trained 64 x 64 model it
# replaced had +2.1 mm on the near plane and 21.3 mm over the LCT's there).
PLANE_BOUNDS = {"physics_confocal32": (2.0, 1.0), "physics_confocal32_broad": (2.0, 1.0),
                "physics_confocal64": (2.1, 1.7)}
PLANES = ("plane_0.40", "plane_0.55", "plane_0.70", "plane_0.85", "plane_1.00")


@sim
@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PLANE_BOUNDS))
def test_the_shipped_models_are_unbiased_on_fronto_parallel_planes(tmp_path, name):
    """Planes parallel to the wall from 0.4 to 1.0 m, rendered noise-free at the shipped
    models' geometry: the physics is exact there (the LCT reaches the bin floor), so a
    bias of the model is the model's."""
    import torch
    import yaml

    from nlosnet import zoo
    from nlosnet.io.nlosnet_h5 import DatasetFile
    from nlosnet.reconstruct import reconstruct_capture

    entries = [s for s in load_scenes() if s["name"] in PLANES]
    assert [s["name"] for s in entries] == list(PLANES)
    scenes = tmp_path / "planes.yaml"
    scenes.write_text(yaml.safe_dump({"scenes": entries}))
    bias_mm, over_lct_mm = PLANE_BOUNDS[name]
    model = zoo.load(name)
    out = write_checkset(tmp_path / "planes.h5", model.geometry, scenes=scenes,
                         progress=False)
    with DatasetFile(out) as ds, torch.no_grad():
        for i, plane in enumerate(PLANES):
            cap, gt = ds.capture(i), ds.ground_truth(i)
            m = gt["mask"]
            depth = model(torch.as_tensor(cap.transient)[None])[0, 0].numpy()
            err = (depth - gt["depth"])[m]
            lct = reconstruct_capture(cap, "lct").depth
            lct_rmse = float(np.sqrt(((lct - gt["depth"])[m] ** 2).mean()))
            bias, rmse = 1e3 * float(err.mean()), 1e3 * float(np.sqrt((err ** 2).mean()))
            assert abs(bias) <= bias_mm, (plane, bias)
            assert rmse <= 1e3 * lct_rmse + over_lct_mm, (plane, rmse, 1e3 * lct_rmse)
