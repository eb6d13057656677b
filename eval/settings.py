"""Settings sweeps: which options each method runs with.

A sweep maps a method name to a list of settings; a setting is a mapping of options. Keys a
setting may hold:

- for every method: ``space_binning`` (sum ``f x f`` blocks of scan points before the
  reconstruction, the maps are repeated back to the capture's grid: a coarser lateral
  resolution) and ``time_binning`` (sum ``k`` consecutive bins: a coarser time resolution);
- for the registered methods, the keyword arguments of
  :func:`nlosnet.reconstruct.reconstruct_capture`: ``depth_planes``, ``zmin``, ``zmax``,
  ``dtype``, ``mask_fraction``, ``subtract_background``, and the method's options as its
  registry entry (:mod:`baselines.registry`) lists and checks them (lct ``snr``, pf/rsd
  ``wavelength`` and ``cycles``, fbp ``filter`` and ``sigma``, ...);
- for a model (``*.onnx`` or ``*.pt``): ``threads`` (onnxruntime / torch threads).

The file given to ``nlosnet eval --settings`` is YAML (read with ``yaml.safe_load``, at most
1 MiB)::

    lct: [{}, {snr: 1}, {snr: 100}]
    fk: [{}, {time_binning: 2}]
    default: [{}]            # every method not named

Methods missing from the file run with their default settings only (``[{}]``) unless a
``default`` entry says otherwise. The built-in sweep (:func:`default_sweep`, from each
method's registry entry) covers lateral and time resolution, depth planes, the LCT's Wiener
SNR, the phasor-field wavelength and the iterative solvers' iteration counts.
"""

from __future__ import annotations

import json
from pathlib import Path

from baselines import registry  # torch-free
from nlosnet.errors import NlosError

COMMON_KEYS = {"space_binning", "time_binning"}
CLASSICAL_KEYS = {"depth_planes", "zmin", "zmax", "dtype", "mask_fraction",
                  "subtract_background", "max_bins"}


def classical() -> tuple[str, ...]:
    """The registered methods (:mod:`baselines.registry`), in registry order."""
    return registry.names()


def method_options(method: str) -> set[str]:
    """The options of a registered method."""
    return set(registry.get(method).defaults)


MODEL_KEYS = {"threads"}

def default_sweep() -> dict[str, list[dict]]:
    """The built-in sweep: per registered method, the default then its registry entry's
    ``sweep`` settings; models run with their default only."""
    return {**{n: [{}, *map(dict, m.sweep)] for n, m in registry.METHODS.items()},
            "model": [{}]}


MAX_SETTINGS_BYTES = 1 << 20


class SettingsError(NlosError):
    """A settings file or setting that cannot be used."""


def is_model(method: str) -> bool:
    """A model file (``.onnx``, ``.pt``) rather than a classical method name."""
    return method.endswith((".onnx", ".pt"))


def label(setting: dict) -> str:
    """A short stable name: ``default`` or ``key=value,...`` in key order."""
    if not setting:
        return "default"
    return ",".join(f"{k}={setting[k]}" for k in sorted(setting))


def validate(method: str, setting, source=None) -> dict:
    """Check one setting's keys and values for a method; returns it as a plain dict."""
    src = f"{source}: " if source else ""
    if not isinstance(setting, dict):
        raise SettingsError(f"{src}{method}: a setting is a mapping of options, got "
                            f"{type(setting).__name__}")
    if is_model(method):
        allowed = COMMON_KEYS | MODEL_KEYS
    else:
        if method not in registry.METHODS:
            raise SettingsError(f"{src}unknown method {method!r}; expected one of "
                                f"{classical()} or a model file (.onnx, .pt)")
        allowed = COMMON_KEYS | CLASSICAL_KEYS | method_options(method)
    unknown = set(setting) - allowed
    if unknown:
        raise SettingsError(f"{src}{method}: unknown option(s) {sorted(unknown)}; expected "
                            f"some of {sorted(allowed)}")
    if not is_model(method):
        entry = registry.get(method)
        for key in set(setting) & set(entry.defaults):
            try:
                entry.option(key).check(setting[key], method)
            except ValueError as exc:
                raise SettingsError(f"{src}{exc}") from None
    for key in ("space_binning", "time_binning", "depth_planes", "threads", "max_bins"):
        if key in setting:
            v = setting[key]
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise SettingsError(f"{src}{method}: {key} must be a positive integer, got "
                                    f"{v!r}")
    for key in ("zmin", "zmax", "mask_fraction"):
        if key in setting:
            v = setting[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or not v == v:
                raise SettingsError(f"{src}{method}: {key} must be a number, got {v!r}")
    try:
        json.dumps(setting, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise SettingsError(f"{src}{method}: setting not representable as JSON ({exc})") from None
    return dict(setting)


def sweep_for(methods: list[str], spec: dict | None = None, source=None) -> dict[str, list]:
    """Settings per method: from ``spec`` (a loaded settings file) or the built-in sweep."""
    spec = default_sweep() if spec is None else spec
    out = {}
    for m in methods:
        key = m if m in spec else ("model" if is_model(m) and "model" in spec else None)
        if key is None:
            key = "default" if "default" in spec else None
        settings = spec[key] if key is not None else [{}]
        if not isinstance(settings, list) or not settings:
            raise SettingsError(f"{source or 'settings'}: {key}: expected a non-empty list "
                                f"of settings")
        seen, checked = set(), []
        for s in settings:
            s = validate(m, s, source)
            if label(s) not in seen:
                seen.add(label(s))
                checked.append(s)
        out[m] = checked
    return out


def load_settings(path) -> dict:
    """Read a settings YAML file (``yaml.safe_load``, at most 1 MiB)."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise SettingsError(f"{p}: no such settings file")
    if p.stat().st_size > MAX_SETTINGS_BYTES:
        raise SettingsError(f"{p}: larger than {MAX_SETTINGS_BYTES} bytes")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise SettingsError(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise SettingsError(f"{p}: expected a mapping of method -> list of settings")
    return data
