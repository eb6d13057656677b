"""The slow tail of the SPAD timing response: one kernel, used by data generation and by
training's re-noising alike, absent by default."""

import math

import numpy as np
import pytest
import torch

from baselines.filters import spad_tail, temporal_jitter, timing_response


def test_the_tail_conserves_counts_and_decays_with_its_length():
    dt, length, f = 0.01, 0.07, 0.3
    x = torch.zeros(1, 400, 2, 2, dtype=torch.float64)
    x[0, 50] = 1.0
    y = spad_tail(x, dt, length, f)
    assert float(y.sum()) == pytest.approx(4.0, rel=1e-9)  # nothing leaves the window
    assert (y[0, :50] == 0).all()  # causal: nothing arrives early
    assert float(y[0, 50, 0, 0]) > 1 - f
    tail = y[0, 51:, 0, 0]
    ratio = float(tail[20] / tail[10])  # ten bins of 1 cm further on
    assert ratio == pytest.approx(math.exp(-10 * dt / length), rel=1e-6)


def test_without_a_tail_the_response_is_the_jitter_exactly():
    x = torch.rand(2, 64, 3, 3, dtype=torch.float64)
    torch.testing.assert_close(timing_response(x, 0.01, 0.018), temporal_jitter(x, 0.01, 0.018),
                               rtol=0, atol=0)
    with pytest.raises(ValueError, match="tail"):
        spad_tail(x, 0.01, 0.05, 1.5)


def test_the_config_checks_the_tail_and_the_noise_draws_it():
    from data_gen.config import DEFAULT_CONFIG, ConfigError, load_config
    from data_gen.noise import spad_counts

    cfg = {"noise": {"tail_m": 0.07, "tail_fraction": 1.5}}
    with pytest.raises(ConfigError, match="noise.tail_fraction"):
        load_config(cfg)
    assert DEFAULT_CONFIG["noise"]["tail_fraction"] == 0.0  # none unless asked
    clean = np.zeros((200, 2, 2))
    clean[40] = 1.0
    rng = np.random.default_rng(0)
    mean = np.mean([spad_counts(clean, 0.01, photons=1e3, jitter_fwhm=0.0, tail_m=0.07,
                                tail_fraction=0.3, rng=rng)[0] for _ in range(200)], axis=0)
    want = 1e3 * timing_response(torch.as_tensor(clean)[None], 0.01, 0.0, 0.07, 0.3)[0].numpy()
    np.testing.assert_allclose(mean[40:80], want[40:80], rtol=0.1, atol=2.0)


def test_training_blurs_the_clean_transients_with_the_datasets_tail(tmp_path):
    from nlosnet.capture import Capture
    from nlosnet.grids import wall_grid
    from nlosnet.io.nlosnet_h5 import DatasetWriter
    from train.data import DatasetArrays

    rng = np.random.default_rng(0)
    clean = rng.random((3, 64, 4, 4)).astype(np.float32)
    tmpl = Capture(transient=np.zeros((64, 4, 4), np.float32), kind="confocal",
                   sensor_grid_xyz=wall_grid(1.0, 4), delta_t=0.02, t_start=0.0)
    path = tmp_path / "d.h5"
    with DatasetWriter(path, tmpl, 3) as w:
        w.append(clean, np.full((3, 4, 4), 0.5, np.float32), np.ones((3, 4, 4), bool),
                 np.ones((3, 4, 4), np.float32), transient_clean=clean)
        w.finish(seeds=[0, 1, 2], scene_specs=[{}] * 3,
                 metadata={"config": {"noise": {"tail_m": 0.06, "tail_fraction": 0.25}}})
    data = DatasetArrays(path)
    assert data.tail == (0.06, 0.25)
    want = timing_response(torch.as_tensor(clean), 0.02, data.jitter_fwhm, 0.06, 0.25)
    torch.testing.assert_close(data.clean, want.clamp_min(0).float(), rtol=1e-5, atol=1e-6)
