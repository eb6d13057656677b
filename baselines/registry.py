"""The method registry: one entry per reconstruction method (torch-free).

Every place that needs to know the methods reads them here: :class:`baselines.methods.
Reconstructor` (which builds them), ``nlosnet reconstruct`` (its ``--method`` choices and one
flag per option), ``nlosnet eval`` (``--methods all`` and the settings it accepts), the docs'
method table (:func:`markdown_table`, in ``docs/concepts.md``) and the tests. This module
imports no torch, so the command line can read it.

Adding a method is one module that defines its builder plus one :class:`Method` entry in
:data:`METHODS` (or a :func:`register` call)::

    def build(scan, z_range, *, depth_planes, radiometry, xy_upsample, **options):
        # returns an nn.Module: forward(tau (B, T, H, W)) -> volume (B, Z, H', W'),
        # with the depth planes as its ``z`` attribute (Z,) and, when it reconstructs
        # on its own lateral voxels, those as ``voxels`` (a VoxelGrid)

The builder receives every option of its entry, defaults filled in, and a ``scan`` of the
kind it takes directly: a virtual confocal scan when the entry says it sees the capture's
kind through normal moveout.

Examples
--------
>>> from baselines import registry
>>> registry.names(iterative=False)
('bp', 'fbp', 'pf', 'rsd', 'lct', 'fk')
>>> lct = registry.get("lct")
>>> lct.defaults["snr"], lct.uses_moveout("single_laser"), lct.map_power
(10.0, True, 1)
>>> lct.resolve({"snr": 3})
{'snr': 3.0, 'lct_method': 'wiener', 'oversample': None}
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

#: The capture kinds (``docs/concepts.md``, "Capture kinds"): one laser and sensor spot that
#: move together; one fixed laser spot and a sensor grid; every laser spot with every sensor
#: spot.
KINDS = ("confocal", "single_laser", "exhaustive")

#: How a method takes a capture kind: ``'direct'`` on its own geometry, ``'moveout'`` as the
#: virtual confocal scan normal moveout makes of it (only the region in front of the
#: laser-sensor midpoints is imaged).
HOW = ("direct", "moveout")


@dataclass(frozen=True)
class Option:
    """One option of a method.

    Attributes
    ----------
    name : str
        Keyword of the builder (``--name-with-dashes`` on the command line).
    type : type
        ``float``, ``int``, ``str`` or ``bool``.
    default : Any
        The default (``None``: computed from the capture, as ``default_help`` says).
    help : str
        One line: what it does.
    choices : tuple, optional
        Allowed values of a ``str`` option.
    default_help : str, optional
        What a ``None`` default means.
    nullable : bool
        ``None`` is a value too (``tol=None``: no stopping test).
    """

    name: str
    type: type
    default: Any
    help: str
    choices: tuple | None = None
    default_help: str | None = None
    nullable: bool = False

    def describe_default(self) -> str:
        """The default as the docs and ``--help`` print it."""
        if self.default is None:
            return self.default_help or "automatic"
        return str(self.default)

    def check(self, value: Any, method: str) -> Any:
        """``value`` converted to the option's type, or a ``ValueError`` that names it."""
        what = f"{method}: {self.name}"
        if value is None and (self.default is None or self.nullable):
            return None
        if self.type is bool:
            if not isinstance(value, bool):
                raise ValueError(f"{what}: expected true or false, got {value!r}")
            return value
        if self.type in (int, float):
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            if self.type is int:
                ok = ok and float(value).is_integer()
            if not ok or value != value:
                want = "an integer" if self.type is int else "a number"
                raise ValueError(f"{what}: expected {want}, got {value!r}")
            return self.type(value)
        if not isinstance(value, str):
            raise ValueError(f"{what}: expected a string, got {value!r}")
        if self.choices is not None and value not in self.choices:
            raise ValueError(f"{what}: expected one of {self.choices}, got {value!r}")
        return value


@dataclass(frozen=True)
class Method:
    """One reconstruction method.

    Attributes
    ----------
    name : str
        Its name (``--method NAME``).
    summary : str
        One line for ``--help`` and the docs' table.
    builder : str
        ``'module:function'`` that builds it (imported when it is built; see the module
        docstring for the signature).
    options : tuple of Option
        Its options, with their defaults.
    kinds : mapping
        Capture kind -> ``'direct'`` or ``'moveout'`` (:data:`HOW`); a kind not listed is
        refused.
    map_power : int
        The power of the field amplitude its volume holds (1: amplitude, 2: f-k's
        ``|phi|^2``): its albedo map is that power.
    iterative : bool
        An iterative solver of the linear model (its cost grows with the iterations).
    lateral_voxels : bool
        Reconstructs on its own lateral voxels (``xy_upsample`` may refine them); otherwise
        on the scan grid.
    reference : str
        The paper it comes from.
    sweep : tuple of dict
        Settings ``nlosnet eval`` tries besides the default: the method's options, and
        eval's ``space_binning``, ``time_binning`` and ``depth_planes``.
    """

    name: str
    summary: str
    builder: str
    options: tuple[Option, ...] = ()
    kinds: Mapping[str, str] = field(default_factory=lambda: dict.fromkeys(KINDS, "direct"))
    map_power: int = 1
    iterative: bool = False
    lateral_voxels: bool = False
    reference: str = ""
    sweep: tuple[dict, ...] = ()

    def __post_init__(self):
        bad = {k: v for k, v in self.kinds.items() if k not in KINDS or v not in HOW}
        if bad:
            raise ValueError(f"method {self.name}: kinds must map {KINDS} to {HOW}, got {bad}")
        names = [o.name for o in self.options]
        if len(set(names)) != len(names):
            raise ValueError(f"method {self.name}: option names repeat: {names}")

    @property
    def defaults(self) -> dict[str, Any]:
        """Option name -> default."""
        return {o.name: o.default for o in self.options}

    def option(self, name: str) -> Option:
        """The option called ``name``."""
        for o in self.options:
            if o.name == name:
                return o
        raise KeyError(name)

    def resolve(self, options: Mapping[str, Any]) -> dict[str, Any]:
        """``options`` checked against this method and completed with the defaults."""
        unknown = set(options) - set(self.defaults)
        if unknown:
            raise ValueError(f"{self.name}: unknown option(s) {sorted(unknown)}; expected some "
                             f"of {sorted(self.defaults)}")
        return {o.name: o.check(options[o.name], self.name) if o.name in options
                else o.default for o in self.options}

    def takes(self, kind: str) -> bool:
        """Whether it reconstructs captures of ``kind`` at all."""
        return kind in self.kinds

    def uses_moveout(self, kind: str) -> bool:
        """Whether it sees a capture of ``kind`` through normal moveout."""
        return self.kinds.get(kind) == "moveout"

    def load_builder(self) -> Callable:
        """The builder function (imports its module, and so torch)."""
        module, _, name = self.builder.partition(":")
        return getattr(importlib.import_module(module), name)


def _o(name, type_, default, help_, choices=None, default_help=None, nullable=False) -> Option:
    return Option(name, type_, default, help_, choices, default_help, nullable)


_SKIP_EMPTY = _o("skip_empty", bool, True, "skip scan points without counts (exact)")
_WAVELENGTH = _o("wavelength", float, None, "phasor-field wavelength (m)",
                 default_help="twice the scan spacing")
_CYCLES = _o("cycles", float, 4.0, "cycles of the Morlet wavelet (its temporal width)")
_WEIGHTING = _o("weighting", str, "none", "radiometric weighting of each path",
                ("none", "diffuse", "retroreflective", "adjoint"))
_WALL_COSINES = _o("wall_cosines", bool, False, "weight by the wall's Lambertian cosines")
_WARM = _o("warm_start", str, "none", "start from the LCT or f-k solution (confocal)",
           ("none", "lct", "fk"))
_LIGHT_CONE = {"confocal": "direct", "single_laser": "moveout", "exhaustive": "moveout"}
_SOLVER_KINDS = {"confocal": "direct", "single_laser": "direct", "exhaustive": "moveout"}
_SOLVER_REF = ("O'Toole et al. 2018 (light-cone form); the general three-bounce operator "
               "otherwise")


def _iterations(n: int) -> Option:
    return _o("iterations", int, n, "most iterations")


def _tol(t: float) -> Option:
    return _o("tol", float, t, "stop when the relative change falls below this (none: run "
              "every iteration)", nullable=True)


#: Every method, in the order tables list them. The solvers' defaults (iterations,
#: stopping and prior weights) were chosen once on 12 captures of the validation split of
#: the default configuration, never per capture (``baselines.iterative_methods``).
METHODS: dict[str, Method] = {m.name: m for m in (
    Method("bp", "back-projection", "baselines.backprojection:build_bp",
           (_WEIGHTING, _WALL_COSINES, _SKIP_EMPTY), lateral_voxels=True,
           reference="Velten et al. 2012", sweep=({"space_binning": 2},)),
    Method("fbp", "filtered back-projection (Laplacian / LoG, attenuation compensated)",
           "baselines.backprojection:build_fbp",
           (_o("filter", str, "laplacian", "volume filter", ("laplacian_z", "laplacian",
                                                             "log")),
            _o("sigma", float, 1.0, "width of the LoG's Gaussian (voxels)"),
            _WALL_COSINES, _SKIP_EMPTY), lateral_voxels=True,
           reference="Velten et al. 2012; Arellano et al. 2017",
           sweep=({"depth_planes": 45}, {"space_binning": 2})),
    Method("pf", "phasor-field (Morlet-filtered) back-projection",
           "baselines.phasor:build_pf", (_WAVELENGTH, _CYCLES, _WEIGHTING, _SKIP_EMPTY),
           lateral_voxels=True, reference="Liu et al. 2019",
           sweep=({"wavelength": 0.04}, {"wavelength": 0.125})),
    Method("rsd", "fast phasor-field RSD propagation", "baselines.phasor:build_rsd",
           (_WAVELENGTH, _CYCLES, _o("pad", int, 2, "lateral zero-padding factor")),
           reference="Liu et al. 2020", sweep=({"wavelength": 0.04}, {"wavelength": 0.125})),
    Method("lct", "light-cone transform (Wiener)", "baselines.lct:build",
           (_o("snr", float, 10.0, "Wiener signal-to-noise ratio"),
            _o("lct_method", str, "wiener", "inverse filter", ("wiener", "bp")),
            _o("oversample", float, None, "time oversampling of the v grid",
               default_help="from the depth planes")),
           kinds=_LIGHT_CONE, reference="O'Toole et al. 2018",
           sweep=({"snr": 1.0}, {"snr": 100.0}, {"time_binning": 2})),
    Method("fk", "f-k migration", "baselines.fk:build",
           (_o("amplitude", str, "sqrt", "amplitude correction", ("sqrt", "linear")),),
           kinds=_LIGHT_CONE, map_power=2, reference="Lindell et al. 2019",
           sweep=({"time_binning": 2}, {"space_binning": 2})),
    Method("cgls", "least squares with Tikhonov damping (CGLS)",
           "baselines.iterative_methods:build_cgls",
           (_iterations(30), _tol(1e-3),
            _o("damp", float, 1e-2, "Tikhonov weight (relative to ||A||^2)"), _WARM),
           kinds=_SOLVER_KINDS, iterative=True, reference=_SOLVER_REF,
           sweep=({"iterations": 5},)),
    Method("sart", "SART (simultaneous algebraic reconstruction)",
           "baselines.iterative_methods:build_sart",
           (_iterations(15), _tol(1e-4), _o("relax", float, 1.5, "relaxation factor"), _WARM),
           kinds=_SOLVER_KINDS, iterative=True, reference=_SOLVER_REF,
           sweep=({"iterations": 5},)),
    Method("admm", "ADMM with non-negativity, L1 and 3-D total variation",
           "baselines.iterative_methods:build_admm",
           (_iterations(15), _tol(1e-3),
            _o("l1", float, 0.0, "L1 weight (fraction of lambda_max)"),
            _o("tv", float, 3e-2, "3-D TV weight (fraction of lambda_max)"),
            _o("rho", float, 0.5, "ADMM penalty (fraction of lambda_max)"),
            _o("inner", int, 2, "inner CG steps per iteration"), _WARM),
           kinds=_SOLVER_KINDS, iterative=True, reference=_SOLVER_REF,
           sweep=({"iterations": 5},)),
)}


def names(*, iterative: bool | None = None) -> tuple[str, ...]:
    """The method names, in registry order (``iterative``: only those, or only the others)."""
    return tuple(n for n, m in METHODS.items() if iterative is None or m.iterative == iterative)


def get(name: str) -> Method:
    """The entry of ``name``, or a ``ValueError`` that lists the methods."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"method: expected one of {names()}, got {name!r}") from None


def register(method: Method) -> Method:
    """Add a method (a plug-in, or a test's toy); its name must be new."""
    if method.name in METHODS:
        raise ValueError(f"method {method.name!r} is already registered")
    METHODS[method.name] = method
    return method


@contextmanager
def registered(method: Method) -> Iterator[Method]:
    """Register ``method`` for a block, then remove it."""
    register(method)
    try:
        yield method
    finally:
        METHODS.pop(method.name, None)


def moveout_methods(kind: str) -> tuple[str, ...]:
    """The methods that see a capture of ``kind`` through normal moveout."""
    return tuple(n for n, m in METHODS.items() if m.uses_moveout(kind))


def option_names() -> dict[str, list[str]]:
    """Every option name -> the methods that take it (registry order)."""
    out: dict[str, list[str]] = {}
    for m in METHODS.values():
        for o in m.options:
            out.setdefault(o.name, []).append(m.name)
    return out


def option_help(name: str) -> str:
    """``--help`` text of an option shared by several methods: what it does and each
    method's default."""
    users = [METHODS[m] for m in option_names()[name]]
    first = users[0].option(name)
    each = [m.option(name).describe_default() for m in users]
    defaults = each[0] if len(set(each)) == 1 else "; ".join(
        f"{m.name} {d}" for m, d in zip(users, each, strict=True))
    return f"{', '.join(m.name for m in users)}: {first.help} (default {defaults})"


def markdown_table() -> str:
    """The docs' method table (``docs/concepts.md``, "Methods"), from the registry."""
    how = {"direct": "yes", "moveout": "moveout"}
    rows = ["| method | what | confocal | single-laser | exhaustive | options (default) | "
            "reference |", "|---|---|---|---|---|---|---|"]
    for m in METHODS.values():
        kinds = " | ".join(how.get(m.kinds.get(k), "no") for k in KINDS)
        opts = ", ".join(f"`{o.name}` ({o.describe_default()})" for o in m.options) or "none"
        what = m.summary + (" (iterative)" if m.iterative else "")
        rows.append(f"| `{m.name}` | {what} | {kinds} | {opts} | {m.reference} |")
    return "\n".join(rows)


TABLE_START, TABLE_END = "<!-- method-table: start -->", "<!-- method-table: end -->"


def update_docs(path) -> bool:
    """Rewrite the method table between :data:`TABLE_START` and :data:`TABLE_END` in
    ``path``; returns whether the file changed."""
    from pathlib import Path

    p = Path(path)
    text = p.read_text()
    try:
        head, rest = text.split(TABLE_START, 1)
        _, tail = rest.split(TABLE_END, 1)
    except ValueError:
        raise ValueError(f"{p}: expected the markers {TABLE_START} and {TABLE_END}") from None
    new = f"{head}{TABLE_START}\n{markdown_table()}\n{TABLE_END}{tail}"
    if new != text:
        p.write_text(new)
    return new != text


if __name__ == "__main__":  # python -m baselines.registry [--update docs/concepts.md]
    import sys

    if sys.argv[1:2] == ["--update"]:
        for f in sys.argv[2:] or ["docs/concepts.md"]:
            print(f"{f}: {'updated' if update_docs(f) else 'up to date'}")
    else:
        print(markdown_table())
