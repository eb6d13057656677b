"""Simulated NLOS captures with ground truth: Mitsuba 3 + mitransient, on the CPU.

- :mod:`data_gen.shapes`: triangle meshes of the hidden objects (font glyphs A-Z, 0-9,
  rectangles, boxes, spheres, cylinders, tilted planes, pyvista's shipped meshes);
- :mod:`data_gen.config`: dataset configs and scene specs (dicts / YAML), validated before
  rendering; seeded random scenes with held-out families for the test split;
- :mod:`data_gen.render`: one ``render()`` call per capture (confocal, single laser,
  exhaustive) and the ground truth by ray casting;
- :mod:`data_gen.noise`: the SPAD measurement model, applied after rendering;
- :mod:`data_gen.dataset`: resumable, shardable dataset generation and merging;
- :mod:`data_gen.cli`: ``nlosnet data-gen``, ``data-merge`` and ``simulate``.

Mitsuba and mitransient are imported only in :mod:`data_gen.render`, on first use.
"""
