"""Models shipped with the package: ``NAME.pt`` (weights, config, geometry) and
``NAME.json`` (its card: training run, curve, held-out results, how to reproduce it).

:func:`load` imports torch; listing needs nothing.
"""

from __future__ import annotations

import json
from pathlib import Path

ZOO = Path(__file__).resolve().parent
DEFAULT = "physics_confocal32"  # the most accurate shipped model on the test split


def available() -> list[str]:
    """Names of the shipped models."""
    return sorted(p.stem for p in ZOO.glob("*.pt") if (ZOO / f"{p.stem}.json").exists())


def card(name: str = DEFAULT) -> dict:
    """The model card (JSON) of a shipped model."""
    path = ZOO / f"{name}.json"
    if not path.exists():
        raise FileNotFoundError(f"no shipped model {name!r}; available: {available()}")
    return json.loads(path.read_text())


def load(name: str = DEFAULT):
    """A shipped model in eval mode (imports torch), with ``.geometry`` to check captures."""
    from nlosnet.models import load_checkpoint

    path = ZOO / f"{name}.pt"
    if not path.exists():
        raise FileNotFoundError(f"no shipped model {name!r}; available: {available()}")
    return load_checkpoint(path)
