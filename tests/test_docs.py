"""The documentation builds with no warnings, and every example runs and writes its figure."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO

EXAMPLES = sorted((REPO / "examples").glob("*.py"))


def _env():
    return {**os.environ, "PYTHONWARNINGS": "ignore", "MPLBACKEND": "Agg"}


#: the fast lane runs this one example; CI runs them all
QUICK_EXAMPLE = "point_scatterer_tour"


@pytest.mark.parametrize("example", [
    p if p.stem == QUICK_EXAMPLE else pytest.param(p, marks=pytest.mark.slow)
    for p in EXAMPLES], ids=[p.stem for p in EXAMPLES])
def test_example_runs_and_writes_its_figure(example, tmp_path):
    proc = subprocess.run([sys.executable, str(example), "--small", "--out", str(tmp_path)],
                          cwd=REPO, capture_output=True, text=True, env=_env())
    assert proc.returncode == 0, proc.stderr[-2000:]
    png = tmp_path / f"{example.stem}.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5_000


def test_docs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    exe = Path(sys.executable).with_name("mkdocs")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "mkdocs"]
    proc = subprocess.run([*cmd, "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=REPO, capture_output=True, text=True, env=_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "WARNING" not in proc.stderr, proc.stderr[-3000:]
    assert (tmp_path / "site" / "api" / "baselines" / "index.html").exists()
    shutil.rmtree(tmp_path / "site")


def _quickstart_commands() -> list[str]:
    import re

    text = (REPO / "docs" / "quickstart.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
    return [line for b in blocks for line in b.strip().splitlines() if line.strip()]


@pytest.mark.slow
def test_quickstart_commands_run_as_written(tmp_path):
    """Each command of docs/quickstart.md, in order, from the root of a clone of the
    repository (its committed files; the existing .venv linked in, so set-up is a no-op)."""
    if not (REPO / ".venv" / "bin" / "nlosnet").exists() or shutil.which("git") is None:
        pytest.skip("needs the repository's .venv and git")
    root = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(REPO), str(root)], check=True)
    # the clone shares this .venv: its set-up step must be the no-op it is after
    # scripts/setup.sh (as in CI), or it would reinstall the package from the clone
    import hashlib

    stamp = REPO / ".venv" / ".nlosnet-setup"
    want = hashlib.sha256((root / "pyproject.toml").read_bytes()
                          + (root / "constraints.txt").read_bytes()).hexdigest()
    if not stamp.exists() or stamp.read_text().strip() != want:
        pytest.skip(".venv was not set up by scripts/setup.sh for this commit's "
                    "pyproject.toml (run it first)")
    (root / ".venv").symlink_to(REPO / ".venv")
    cmds = _quickstart_commands()
    assert len(cmds) >= 10
    for cmd in cmds:
        proc = subprocess.run(["bash", "-c", cmd], cwd=root, capture_output=True, text=True,
                              env=_env())  # no wall-clock limit: the work is bounded
        assert proc.returncode == 0, (cmd, proc.stdout[-1500:], proc.stderr[-1500:])
    assert (root / "report" / "report.html").exists()
    assert (root / "recon" / "default_scene.h5").exists()


def _doc_numbers():
    import importlib.util

    spec = importlib.util.spec_from_file_location("doc_numbers", REPO / "bench" /
                                                  "doc_numbers.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quoted_numbers_come_from_the_numbers_file():
    """Every marked number on a page equals docs/numbers.json, which equals what the shipped
    card's test table gives (``python bench/doc_numbers.py`` rewrites both)."""
    assert _doc_numbers().stale() == []


def test_marked_numbers_are_written_as_they_were_rounded():
    """A depth of 44.04 mm rounded to tenths is written 44.0 beside 43.6 in the card's
    column, not 44; ratios, counts and method names as they are."""
    mod = _doc_numbers()
    assert [mod.fmt(v) for v in (44.0, 43.6, 0.494, 521674, "lct")] == [
        "44.0", "43.6", "0.494", "521674", "lct"]


def test_choose_page_quotes_only_marked_numbers():
    """choose.md once quoted the model at 57 mm and f-k at 98 mm where other pages said 43.9
    and 88.2: a measured number (mm, ms, x) on it must come through a mark."""
    import re

    mod = _doc_numbers()
    text = mod.MARK.sub("", (REPO / "docs" / "howto" / "choose.md").read_text())
    loose = re.findall(r"\b\d+(?:\.\d+)?(?:\s*(?:mm|ms)\b|x\b|×)", text)
    assert loose == []
    nums = json.loads((REPO / "docs" / "numbers.json").read_text())
    assert "model.rmse_mm.1e4" in nums and nums["model.rmse_mm.1e4"] < nums["lct.rmse_mm.1e4"]


def test_the_repository_cites_only_itself():
    """Code and docs cite the conventions page of this repository (docs/concepts.md), never a
    file outside it, and state what they mean instead of an issue number."""
    import re

    bad = []
    for path in [*REPO.glob("*/**/*.py"), *REPO.glob("*/**/*.yaml"), *REPO.glob("docs/**/*.md"),
                 REPO / "README.md"]:
        if ".venv" in path.parts or path.parts[len(REPO.parts)] == "site" or \
                path.name == "test_docs.py":
            continue
        text = path.read_text()
        for m in re.finditer(r"(?<![\w/])conventions\.md|\b[Ii]ssue \d+|issue notes", text):
            bad.append(f"{path.relative_to(REPO)}: {m.group(0)}")
    assert bad == []
    assert "## Units and the time reference" in (REPO / "docs" / "concepts.md").read_text()
