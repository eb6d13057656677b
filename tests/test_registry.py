"""The method registry is the one definition of a method: the command line, reconstruct,
eval and the docs' table are derived from it, and a new method is a module plus an entry."""

import inspect
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baselines import registry

ROOT = Path(__file__).resolve().parents[1]
TOY = registry.Method("toy", "time of flight at each plane (a test's toy)", "toy_method:build",
                      (registry.Option("gain", float, 2.0, "scale of the volume"),),
                      kinds={"confocal": "direct"}, reference="none (a test)",
                      sweep=({"gain": 0.5},))


def _help(capsys, argv) -> str:
    from nlosnet.cli import main

    with pytest.raises(SystemExit):
        main(argv)
    return capsys.readouterr().out


def test_a_toy_method_is_one_module_plus_one_entry(tmp_path, capsys):
    from eval.cli import _methods
    from nlosnet.cli import main
    from nlosnet.default_scene import render_scene, scene_ground_truth
    from nlosnet.io import write_capture
    from nlosnet.io.recon import read_reconstruction

    assert "toy" not in _help(capsys, ["reconstruct", "--help"])
    with registry.registered(TOY):
        text = _help(capsys, ["reconstruct", "--help"])
        flat = " ".join(text.split())
        assert "toy time of flight" in flat and "--gain GAIN" in flat
        assert "toy: scale of the volume (default 2.0)" in flat
        assert "toy" in _methods("all")
        from eval.settings import default_sweep

        assert default_sweep()["toy"] == [{}, {"gain": 0.5}]
        assert "| `toy` | time of flight at each plane" in registry.markdown_table()
        # it runs from the command line, with its option checked there and in the builder
        cap = tmp_path / "scene.h5"
        write_capture(cap, render_scene())
        assert main(["reconstruct", str(cap), "--method", "toy", "--gain", "3",
                     "--out", str(tmp_path / "toy.h5")]) == 0
        rec = read_reconstruction(tmp_path / "toy.h5")
        assert rec.metadata["method_options"] == {"gain": 3.0}
        depth, mask, _ = scene_ground_truth()
        err = np.abs(rec.depth - depth)[mask & rec.mask]
        assert np.median(err) < 0.02  # a time-of-flight read finds the planes
        assert main(["reconstruct", str(cap), "--method", "lct", "--gain", "3",
                     "--out", str(tmp_path / "x.h5")]) == 2
        assert "--gain applies to --method toy only, not lct" in capsys.readouterr().err
        assert not (tmp_path / "x.h5").exists()
        from eval.settings import SettingsError, validate

        with pytest.raises(SettingsError, match="toy: gain: expected a number"):
            validate("toy", {"gain": "loud"})
    assert "toy" not in registry.METHODS and "toy" not in _methods("all")


def test_every_builder_takes_exactly_its_entry_options():
    common = {"depth_planes", "radiometry", "xy_upsample"}
    for m in registry.METHODS.values():
        sig = inspect.signature(m.load_builder())
        params = [p for p in sig.parameters.values() if p.kind is not p.VAR_KEYWORD]
        if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
            continue  # a thin wrapper (the solvers'): checked by running it
        names = {p.name for p in params[2:]}
        assert names == common | set(m.defaults), m.name


def test_the_docs_method_table_is_the_registry():
    text = (ROOT / "docs" / "concepts.md").read_text()
    block = text.split(registry.TABLE_START)[1].split(registry.TABLE_END)[0].strip()
    assert block == registry.markdown_table(), (
        "run: python -m baselines.registry --update docs/concepts.md")


def test_the_registry_and_the_cli_help_need_no_torch():
    code = ("import sys, json; from baselines import registry; from nlosnet.cli import "
            "build_parser; from eval.settings import validate; build_parser(); "
            "validate('lct', {'snr': 3}); print(json.dumps(sorted(m for m in sys.modules "
            "if m == 'torch' or m.startswith('baselines.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    assert json.loads(out) == ["baselines.registry"]


def test_options_are_checked_and_completed_from_the_entry():
    lct = registry.get("lct")
    assert lct.resolve({"snr": 3}) == {"snr": 3.0, "lct_method": "wiener", "oversample": None}
    with pytest.raises(ValueError, match=r"lct: unknown option\(s\) \['cycles'\]"):
        lct.resolve({"cycles": 2})
    with pytest.raises(ValueError, match="lct: lct_method: expected one of"):
        lct.resolve({"lct_method": "magic"})
    with pytest.raises(ValueError, match="admm: inner: expected an integer"):
        registry.get("admm").resolve({"inner": 1.5})
    assert registry.get("cgls").resolve({"tol": None})["tol"] is None
    with pytest.raises(ValueError, match="expected one of"):
        registry.get("nope")
    with pytest.raises(ValueError, match="already registered"):
        registry.register(registry.get("bp"))
    with pytest.raises(ValueError, match="kinds must map"):
        registry.Method("x", "x", "m:f", kinds={"confocal": "sideways"})


def test_moveout_and_kinds_follow_the_entries():
    assert registry.moveout_methods("confocal") == ()
    assert registry.moveout_methods("single_laser") == ("lct", "fk")
    assert registry.moveout_methods("exhaustive") == ("lct", "fk", "cgls", "sart", "admm")
    from nlosnet.reconstruct import moveout_warning

    cap = type("C", (), {"kind": "single_laser"})()
    assert "bp, fbp, pf, rsd, cgls, sart, admm use the whole scan" in moveout_warning(cap, "lct")
    assert moveout_warning(cap, "rsd") is None
