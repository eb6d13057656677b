"""The independent check set: hand-placed scenes rendered at a model's geometry.

A learned model is judged on scenes it was not fitted to. The scenes of
``data_gen/checkset/scenes.yaml`` are written by hand (planes at stated depths, tilted
planes, steps, glyphs, a sphere, a rotated cube, a cylinder, an occluder, several objects, a
back wall) and rendered with :func:`data_gen.render.render`, so they share the renderer and
its time convention with the training data but nothing of the training generator's random
scene draw (:func:`data_gen.config.random_scene`). The set is for reporting, never for
choosing between runs. It is written as a dataset file (``nlosnet.io.nlosnet_h5``) whose
``transient`` and ``transient_clean`` are the noise-free renders, so
``bench/bench_models.py --test`` re-noises it at its noise levels exactly as it does a test
split; ``metadata['checkset']`` names each scene and states its depth.

Run::

    nlosnet checkset --out data/checkset.h5                    # the default geometry
    nlosnet checkset --model physics_confocal32 --out data/checkset_physics.h5
"""

from __future__ import annotations

import copy
import json
import logging
from pathlib import Path

import numpy as np

from data_gen.config import ConfigError, check_scene

log = logging.getLogger(__name__)

SCENES = Path(__file__).with_name("checkset") / "scenes.yaml"
MAX_SPEC_BYTES = 1 << 20
ENTRY_KEYS = {"name", "depth", "objects", "clutter"}


def load_scenes(path=SCENES) -> list[dict]:
    """The check set's scene entries (``name``, ``depth``, ``objects``, optional
    ``clutter``), read with ``yaml.safe_load`` (at most 1 MiB) and checked for their keys."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise ConfigError("no such file", source=p)
    if p.stat().st_size > MAX_SPEC_BYTES:
        raise ConfigError(f"larger than {MAX_SPEC_BYTES} bytes", source=p)
    data = yaml.safe_load(p.read_text())
    scenes = data.get("scenes") if isinstance(data, dict) else None
    if not isinstance(scenes, list) or not scenes:
        raise ConfigError("expected a mapping with a non-empty list 'scenes'", field="scenes",
                          source=p)
    names = set()
    for i, s in enumerate(scenes):
        where = f"scenes[{i}]"
        if not isinstance(s, dict) or set(s) - ENTRY_KEYS or not {"name", "depth",
                                                                   "objects"} <= set(s):
            raise ConfigError(f"expected keys {sorted(ENTRY_KEYS)} (clutter optional)",
                              field=where, source=p)
        if s["name"] in names:
            raise ConfigError(f"scene name {s['name']!r} repeats", field=where + ".name",
                              source=p)
        names.add(s["name"])
    return scenes


def scene_spec(entry: dict, geometry, spp: int | None = None) -> dict:
    """A renderable scene spec (:func:`data_gen.config.check_scene`) of one entry at a
    :class:`nlosnet.geometry.CaptureGeometry` (confocal), its hidden volume the
    geometry's."""
    if geometry.kind != "confocal":
        raise ConfigError(f"the check set is rendered confocal, not {geometry.kind}",
                          field="geometry.kind")
    capture = {"kind": "confocal", "wall_size": geometry.wall_size,
               "n_points": geometry.n_points, "n_bins": geometry.n_bins,
               "delta_t": geometry.delta_t, "t_start": geometry.t_start}
    if spp is not None:
        capture["spp"] = int(spp)
    spec = {"capture": capture,
            "volume": {"z_min": geometry.z_min, "z_max": geometry.z_max,
                       "half_width": geometry.wall_size / 2},
            "objects": copy.deepcopy(entry["objects"]),
            "family": "checkset"}
    if "clutter" in entry:
        spec["clutter"] = dict(entry["clutter"])
    try:
        return check_scene(spec)
    except ConfigError as exc:
        raise ConfigError(f"check-set scene {entry['name']!r}: {exc}") from None


def write_checkset(out, geometry=None, *, scenes=SCENES, spp: int | None = None,
                   seed: int = 0, progress: bool = True, overwrite: bool = False) -> Path:
    """Render every scene of ``scenes`` at ``geometry`` (default: the default geometry) into
    the dataset file ``out`` (atomic; refuses another run's file unless ``overwrite``).

    The render seed of scene ``i`` is ``seed + i``; both transients are the noise-free
    render. Returns ``out``.
    """
    from tqdm import tqdm

    from data_gen.render import render, to_capture
    from nlosnet.geometry import DEFAULT_GEOMETRY
    from nlosnet.io.nlosnet_h5 import DatasetWriter
    from nlosnet.io.outputs import check_paths, claim, run_record

    geometry = geometry or DEFAULT_GEOMETRY
    out = Path(out)
    entries = load_scenes(scenes)
    specs = [scene_spec(e, geometry, spp) for e in entries]  # all checked before rendering
    check_paths({"--out": out}, {"--scenes": Path(scenes)})
    run = run_record("checkset", geometry=geometry.to_dict(), seed=int(seed), spp=spp,
                     scenes=json.loads(json.dumps(entries)))
    claim(out, run, overwrite=overwrite, label="--out")
    results = []
    for i, spec in enumerate(tqdm(specs, desc="checkset", disable=not progress)):
        results.append(render(spec, seed=int(seed) + i))
        log.info("%s: rendered in %.2f s", entries[i]["name"], results[-1]["render_s"])
    template = to_capture(results[0])
    template = template.replace(transient=np.zeros_like(results[0]["transient"]),
                                metadata={})
    clean = np.stack([r["transient"] for r in results])
    with DatasetWriter(out, template, len(results)) as w:
        w.append(clean, np.stack([r["depth"] for r in results]),
                 np.stack([r["mask"] for r in results]),
                 np.stack([r["albedo"] for r in results]), transient_clean=clean,
                 index=np.arange(len(results), dtype=np.int64))
        meta = {"checkset": [{"name": e["name"], "depth": e["depth"]} for e in entries],
                "geometry": geometry.to_dict(), "split": "checkset", "seed": int(seed),
                "noise": "none: the noise-free render (bench_models re-noises it)",
                "renderer": results[0]["metadata"]["renderer"], "run": run,
                "laser_falloff_divided_out": True}
        w.finish(seeds=[int(seed) + i for i in range(len(results))],
                 scene_specs=[r["spec"] for r in results], metadata=meta)
    log.info("%s: %d check-set scenes", out, len(results))
    return out
