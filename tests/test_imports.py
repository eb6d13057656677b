"""Import hygiene: light package imports, one-way dependencies."""

import subprocess
import sys

from conftest import REPO, small_capture

HEAVY = ("mitsuba", "drjit", "onnxruntime", "matplotlib")
#: the torch-free modules of baselines that nlosnet may read (the method registry, KINDS)
TORCH_FREE_BASELINES = {"baselines", "baselines.registry"}


def _no_torch_side_of_baselines(mods: set[str]) -> bool:
    return "torch" not in mods and {m for m in mods if m.split(".")[0] == "baselines"} <= \
        TORCH_FREE_BASELINES


def _modules_after(code: str) -> set[str]:
    code += "\nimport sys\nprint(' '.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=REPO, check=True)
    return set(out.stdout.split())


def test_nlosnet_imports_neither_torch_nor_heavy_dependencies():
    mods = _modules_after("import nlosnet, nlosnet.cli, nlosnet.io, nlosnet.capture; "
                          "nlosnet.cli.build_parser()")
    assert _no_torch_side_of_baselines(mods)
    assert not any(m.split(".")[0] in HEAVY for m in mods)


def test_reading_and_info_need_no_torch(tmp_path):
    from nlosnet.io import write_capture

    p = write_capture(tmp_path / "c.h5", small_capture("confocal"))
    mods = _modules_after(f"from nlosnet.cli import main\nmain(['info', r'{p}'])")
    assert "torch" not in mods


def test_the_inference_modules_import_no_torch():
    mods = _modules_after("import nlosnet.infer, nlosnet.geometry, nlosnet.result, "
                          "nlosnet.io.sidecar, nlosnet.io.recon, nlosnet.figures, "
                          "nlosnet.models")
    assert _no_torch_side_of_baselines(mods)


def test_baselines_imports_torch_only():
    mods = _modules_after("import baselines.registry")
    assert "torch" not in mods  # the registry is read without torch
    mods = _modules_after("import baselines; baselines.Reconstructor")
    assert "torch" in mods
    assert "nlosnet" not in mods
    assert not any(m.split(".")[0] in HEAVY for m in mods)


def test_baselines_source_does_not_import_nlosnet():
    for path in (REPO / "baselines").rglob("*.py"):
        text = path.read_text()
        assert "import nlosnet" not in text and "from nlosnet" not in text, path
