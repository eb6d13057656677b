"""What brings simulated captures closer to real ones: the widened scene draw (flat planes,
partial objects, occluded back panels), retroreflective surfaces, and the gating of a real
capture's direct light for a model."""

import numpy as np
import pytest
import torch

from baselines.filters import retroreflective_gain
from data_gen.config import ConfigError, check_scene, load_config, object_mesh, random_scene

WIDE = {"scenes": {"flat_probability": 1.0, "partial_probability": 1.0,
                   "layer_probability": 1.0, "retroreflective_probability": 1.0}}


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
