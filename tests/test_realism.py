"""What brings simulated captures closer to real ones: the widened scene draw (flat planes,
partial objects, occluded back panels, painted plates), retroreflective surfaces, and the
gating of a real capture's direct light for a model."""

import numpy as np
import pytest
import torch

from baselines.filters import retroreflective_gain
from data_gen.config import ConfigError, check_scene, load_config, object_mesh, random_scene

from conftest import mitsuba_ok

WIDE = {"scenes": {"flat_probability": 1.0, "partial_probability": 1.0,
                   "layer_probability": 1.0, "paint_probability": 1.0,
                   "retroreflective_probability": 1.0}}


def test_the_default_draw_is_unchanged_by_the_new_options():
    a = random_scene(load_config(), np.random.default_rng(7))
    off = {"scenes": {k: 0.0 for k in WIDE["scenes"]}}
    b = random_scene(load_config(off), np.random.default_rng(7))
    assert a == b and "material" not in a


def test_the_widened_draw_gives_flat_partial_and_layered_scenes():
    cfg = load_config(WIDE)
    rng = np.random.default_rng(0)
    hw = cfg["volume"]["half_width"]
    flat = partial = layered = 0
    for _ in range(40):
        spec = check_scene(random_scene(cfg, rng))  # every draw is a valid scene
        assert spec["material"] == "retroreflective"
        objs = spec["objects"]
        for o in objs:
            v = object_mesh(o)[0]
            partial += bool((np.abs(v[:, :2]) > hw + 1e-6).any())
            if o["shape"] in ("rect", "letter", "digit", "polygon"):
                flat += o["rotation"][:2] == [0.0, 0.0]
        deepest_front = max(object_mesh(o)[0][:, 2].max() for o in objs[:-1]) \
            if len(objs) > 1 else None
        panel = objs[-1]
        if (panel["shape"] == "rect" and deepest_front is not None
                and object_mesh(panel)[0][:, 2].min() > deepest_front):
            layered += 1
    assert flat > 5 and partial > 5 and layered > 5


PAINTED = {"scenes": {"paint_probability": 1.0, "families": ["rect", "plane", "digit"],
                      "held_out": ["digit"]}}


def test_painted_plates_carry_glyphs_of_another_albedo_on_their_face():
    from data_gen.config import PAINT_OFFSET_M
    from data_gen.shapes import rotation

    cfg = load_config(PAINTED)
    rng = np.random.default_rng(3)
    plates = painted = 0
    for _ in range(60):
        objs = check_scene(random_scene(cfg, rng))["objects"]  # every draw is valid
        for i, plate in enumerate(objs):
            if plate["shape"] not in ("rect", "plane"):
                continue
            plates += 1
            k = i + 1
            while k < len(objs) and objs[k]["shape"] == "letter":
                k += 1
            painted += k > i + 1
            R = rotation(*np.radians(plate["rotation"]))
            w, h = (plate["size"],) * 2 if np.isscalar(plate["size"]) else plate["size"]
            for j, g in enumerate(objs[i + 1:k]):
                assert g["rotation"] == plate["rotation"]
                lo, hi = cfg["scenes"]["albedo"]
                assert abs(g["albedo"] - plate["albedo"]) >= 0.3 - 1e-9
                assert lo <= g["albedo"] <= hi
                # in the plate's frame: on its face, towards the wall, inside its outline
                local = R.T @ (np.asarray(g["position"]) - plate["position"])
                assert local[2] == pytest.approx(-PAINT_OFFSET_M * (1 + j / 2))
                gv = (object_mesh(g)[0] - plate["position"]) @ R
                assert (np.abs(gv[:, 0]) <= w / 2 + 1e-9).all()
                assert (np.abs(gv[:, 1]) <= h / 2 + 1e-9).all()
        assert not any(o["shape"] == "digit" for o in objs)  # held out of training
    assert plates > 40 and painted > 0.8 * plates


def test_painted_digits_only_where_digits_may_be_drawn():
    from data_gen.config import _paint

    cfg = load_config(PAINTED)
    plate = {"shape": "rect", "size": [0.5, 0.4], "rotation": [0.0, 0.0, 0.0],
             "albedo": 0.8, "position": [0.0, 0.0, 0.7]}
    rng = np.random.default_rng(0)

    def shapes(split):
        return {g["shape"] for _ in range(40)
                for g in _paint(plate, cfg["volume"], cfg["scenes"], rng, split)}

    assert shapes("train") == {"letter"} and shapes("test") == {"letter", "digit"}
    # the glyphs' size share, and plates too small to paint
    big = load_config({"scenes": {**PAINTED["scenes"], "paint_glyph": [0.5, 0.6]}})
    sizes = [g["size"] for _ in range(20)
             for g in _paint(plate, big["volume"], big["scenes"], rng, "train")]
    assert sizes and all(0.5 * 0.4 - 1e-9 <= x <= 0.6 * 0.4 + 1e-9 for x in sizes)
    small = load_config({"scenes": {**PAINTED["scenes"], "paint_min_side": 0.45}})
    assert _paint(plate, small["volume"], small["scenes"], rng, "train") == []
    # no glyph where no albedo 0.3 away fits in the range
    narrow = load_config({"scenes": {**PAINTED["scenes"], "albedo": [0.6, 0.8]}})
    assert _paint({**plate, "albedo": 0.7}, cfg["volume"], narrow["scenes"], rng, "train") == []


def test_an_object_may_overhang_the_sides_but_not_leave_the_volume():
    o = {"shape": "rect", "size": 0.4, "position": [0.45, 0.0, 0.6], "albedo": 0.5}
    check_scene({"objects": [o]})  # 0.25-0.65 m across: overhangs x = 0.5
    with pytest.raises(ConfigError, match=r"objects\[0\].position.*centre within"):
        check_scene({"objects": [{**o, "position": [0.6, 0.0, 0.6]}]})
    with pytest.raises(ConfigError, match="material"):
        check_scene({"objects": [o], "material": "mirror"})
    with pytest.raises(ConfigError, match="material.*confocal"):
        check_scene({"objects": [o], "material": "retroreflective",
                     "capture": {"kind": "single_laser"}})


def test_the_retroreflective_gain_is_the_square_of_the_distance():
    g = retroreflective_gain(4, 0.5, 0.0, dtype=torch.float64)
    r = (np.arange(4) + 0.5) * 0.5 / 2
    np.testing.assert_allclose(g.numpy(), r ** 2)
    # a confocal bin at path 2r: diffuse ~ 1/r^4, retroreflective ~ 1/r^2
    assert retroreflective_gain(1, 0.01, 1.995, r_ref=1.0).item() == pytest.approx(1.0)


def test_gating_fills_the_direct_light_with_each_points_background():
    """A model measures the background on its earliest bins: gated bins at zero would leave
    a real capture's background in. They get each point's level, measured on flat bins."""
    from nlosnet.capture import Capture
    from nlosnet.geometry import CaptureGeometry
    from nlosnet.grids import wall_grid
    from nlosnet.infer import fit_capture

    rng = np.random.default_rng(0)
    n, t, dt = 8, 512, 0.005
    level = rng.uniform(2.0, 6.0, (n, n))  # background per bin, different at every point
    lam = np.broadcast_to(level, (t, n, n)).copy()
    lam[:60] += 500.0  # the direct light (to 0.3 m of path)...
    lam[60:90] += 50.0 * np.exp(-np.arange(30) / 6.0)[:, None, None]  # ...and its decay
    lam[300:330] += 40.0  # a hidden return
    tr = rng.poisson(lam).astype(np.float32)
    cap = Capture(transient=tr, kind="confocal", sensor_grid_xyz=wall_grid(1.0, n),
                  delta_t=dt, t_start=0.0, metadata={"direct_light_path_m": 0.3})
    g = CaptureGeometry(wall_size=1.0, n_points=n, n_bins=128, delta_t=0.02, z_min=0.3,
                        z_max=1.2)
    fit = fit_capture(cap, g)
    assert "background" in fit.steps[0] and "decay" in fit.steps[0]
    early = fit.transient[:10]  # 0.2 m of path: gated
    np.testing.assert_allclose(early.mean(0), 4 * level, rtol=0.25)  # 4 native bins each
    assert abs(early.mean() / (4 * level.mean()) - 1) < 0.05
    # with nothing but the direct light (no signal after it to tell the background from),
    # the gated bins are zero as before
    flat = np.zeros((t, n, n), np.float32)
    flat[:60] = 500.0
    fit0 = fit_capture(cap.replace(transient=flat), g)
    assert "set to 0" in fit0.steps[0] and fit0.transient[:10].max() == 0


@pytest.mark.skipif(not mitsuba_ok(), reason="mitsuba llvm_ad_mono unavailable")
def test_a_painted_plate_renders_its_pattern_and_its_ground_truth():
    from data_gen.render import render

    # a plate painted by hand as _paint paints it: a dark L on its face, 2 mm in front
    plate = {"shape": "rect", "size": [0.7, 0.7], "rotation": [0.0, 0.0, 0.0],
             "albedo": 0.9, "position": [0.0, 0.0, 0.6]}
    glyph = {"shape": "letter", "char": "L", "size": 0.5, "rotation": [0.0, 0.0, 0.0],
             "albedo": 0.1, "position": [0.0, 0.0, 0.598]}
    cap = {"n_points": 16, "n_bins": 128, "delta_t": 0.02, "spp": 256}
    bare = render({"capture": cap, "objects": [plate]}, seed=1)
    sign = render({"capture": cap, "objects": [plate, glyph]}, seed=1)
    assert (sign["mask"] == bare["mask"]).all()
    dark = sign["mask"] & (sign["albedo"] < 0.5)
    assert 10 < dark.sum() < 0.5 * sign["mask"].sum()  # the L, inside the plate
    np.testing.assert_allclose(sign["albedo"][dark], 0.1, atol=1e-6)
    np.testing.assert_allclose(sign["depth"][sign["mask"]], 0.6, atol=0.0025)
    # the pattern is in the measurement: the first returns (path 1.2 m, bins 59-61 of 2 cm)
    # fall most in front of the dark glyph
    first = slice(59, 62)
    ratio = sign["transient"][first].sum(0) / np.maximum(bare["transient"][first].sum(0),
                                                          1e-12)
    light = bare["mask"] & ~dark
    assert np.median(ratio[dark]) < 0.8 * np.median(ratio[light])  # 0.70 measured
