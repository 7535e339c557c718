"""Fitted parameters: config keys, their scale (log for positive values), bounds and how to set them.

A key is `section.name` of [material] or [densities] (the sections that enter eps_mat and P), or one
entry of a list `section.name[i]`. A list key without an index is fitted as one common factor on the
whole list (e.g. `material.eps_R`: the three remanent strains scaled together, keeping their ratios).
Bounds default to the schema's ranges; positive parameters are fitted as ln(value).
With model 'inverse' the keys densities.Fc_median, sigma_c, sigma_I name the inverse model's values;
they are written back as the config's inverse.*_error relative to the plant's densities.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, fields

import numpy as np

from hemsmc.codegen.config import Config, ConfigError, Densities, Material
from hemsmc.codegen.science.model import perturbed_densities

from . import FitInputError

SECTIONS = {"material": Material, "densities": Densities}
INVERSE_KEYS = ("Fc_median", "sigma_c", "sigma_I")
_KEY = re.compile(r"^(\w+)\.(\w+)(?:\[(\d+)\])?$")


@dataclass(frozen=True)
class Param:
    key: str
    section: str
    name: str
    index: int | None       # list entry; None for a scalar, or for a common factor on a list
    factor: bool            # a common factor on a whole list
    log: bool               # fitted as ln(value)
    lower: float            # bounds of the value (the factor for a list)
    upper: float

    def to_z(self, value: float) -> float:
        return math.log(value) if self.log else value

    def from_z(self, z: float) -> float:
        return math.exp(z) if self.log else z

    @property
    def z_bounds(self) -> tuple[float, float]:
        if self.log:
            return (math.log(self.lower) if self.lower > 0 else -np.inf,
                    math.log(self.upper) if np.isfinite(self.upper) else np.inf)
        return self.lower, self.upper


def _schema(section: str, name: str) -> dict:
    for f in fields(SECTIONS[section]):
        if f.name == name:
            return f.metadata
    raise KeyError(name)


def parse_keys(text: str, cfg: Config, model: str = "plant", bounds: dict | None = None) -> list[Param]:
    keys = [k.strip() for k in text.split(",") if k.strip()]
    if not keys:
        raise FitInputError("--fit: name at least one key, e.g. --fit densities.Fc_median,densities.sigma_c")
    if len(set(keys)) != len(keys):
        raise FitInputError(f"--fit {text}: a key is named twice")
    params = [_param(k, cfg, model) for k in keys]
    for key, (lo, hi) in (bounds or {}).items():
        matches = [i for i, p in enumerate(params) if p.key == key]
        if not matches:
            raise FitInputError(f"--bounds {key}: not one of the fitted keys ({', '.join(keys)})")
        p = params[matches[0]]
        if not lo < hi or (p.log and lo <= 0):
            raise FitInputError(f"--bounds {key}={lo:g}:{hi:g}: need lower < upper"
                                f"{' and lower > 0 (fitted on a log scale)' if p.log else ''}")
        params[matches[0]] = dataclasses.replace(p, lower=lo, upper=hi)
    for p, v in zip(params, start_values(cfg, params, model)):
        if not p.lower <= v <= p.upper:
            raise FitInputError(f"--fit {p.key}: the start value {v!r} lies outside the bounds "
                                f"[{p.lower:g}, {p.upper:g}]")
    return params


def _param(key: str, cfg: Config, model: str) -> Param:
    m = _KEY.match(key)
    if not m:
        raise FitInputError(f"--fit {key}: must be section.key or section.key[i]")
    section, name, index = m.group(1), m.group(2), None if m.group(3) is None else int(m.group(3))
    if section not in SECTIONS:
        raise FitInputError(f"--fit {key}: [{section}] does not enter the material model (eps_mat, P); "
                            f"fit keys of [material] or [densities]")
    try:
        meta = _schema(section, name)
    except KeyError:
        allowed = ", ".join(f.name for f in fields(SECTIONS[section]))
        raise FitInputError(f"--fit {key}: unknown key; [{section}] has {allowed}") from None
    if meta["kind"] != "float":
        raise FitInputError(f"--fit {key}: not a real number (a {meta['kind']} key cannot be fitted)")
    if model == "inverse" and not (section == "densities" and name in INVERSE_KEYS and index is None):
        raise FitInputError(f"--fit {key}: with --model inverse only densities.{', densities.'.join(INVERSE_KEYS)} "
                            f"can be fitted (the inverse model differs from the plant only there)")
    value = getattr(getattr(cfg, section), name)
    is_list = isinstance(value, tuple)
    if index is not None and not is_list:
        raise FitInputError(f"--fit {key}: {section}.{name} is not a list")
    if index is not None and index >= len(value):
        raise FitInputError(f"--fit {key}: index out of range (the list has {len(value)} entries)")
    lo = -np.inf if meta["lo"] is None else float(meta["lo"])
    hi = np.inf if meta["hi"] is None else float(meta["hi"])
    if is_list and index is None:
        if not any(value):
            raise FitInputError(f"--fit {key}: all entries are 0; a common factor changes nothing")
        # the factor range that keeps every entry inside the schema's range
        f_hi = min((hi / v if v > 0 else lo / v) for v in value if v != 0)
        return Param(key, section, name, None, True, True, 0.0, f_hi)
    start = value[index] if index is not None else value
    if model == "inverse":
        plant = getattr(cfg.densities, name)
        lo, hi = plant * 0.1, plant * 10.0   # the schema range of inverse.*_error: [-0.9, 9]
    return Param(key, section, name, index, False, lo >= 0 and start > 0, lo, hi)


def start_values(cfg: Config, params: list[Param], model: str = "plant") -> list[float]:
    dens = perturbed_densities(cfg) if model == "inverse" else cfg.densities
    out = []
    for p in params:
        sec = dens if p.section == "densities" else getattr(cfg, p.section)
        v = getattr(sec, p.name)
        out.append(1.0 if p.factor else (v[p.index] if p.index is not None else v))
    return out


def apply(cfg: Config, params: list[Param], values, model: str = "plant") -> Config:
    """The config with the fitted values set (raises FitInputError when the set is not a valid config)."""
    changes: dict[str, dict] = {}
    for p, v in zip(params, values):
        v = float(v)
        sec = changes.setdefault(p.section if model != "inverse" else "inverse", {})
        if model == "inverse":
            sec[f"{p.name}_error"] = v / getattr(cfg.densities, p.name) - 1.0
            continue
        current = sec.get(p.name, getattr(getattr(cfg, p.section), p.name))
        if p.factor:
            sec[p.name] = tuple(x * v for x in current)
        elif p.index is not None:
            sec[p.name] = tuple(v if i == p.index else x for i, x in enumerate(current))
        else:
            sec[p.name] = v
    try:
        return cfg.replace(**{s: dataclasses.replace(getattr(cfg, s), **kv) for s, kv in changes.items()})
    except (ConfigError, TypeError) as exc:
        raise FitInputError(f"fitted values make an invalid config: {exc}") from None


def describe(cfg: Config, p: Param, model: str = "plant"):
    """The value a key has in cfg, as the config holds it (a list for a factor key)."""
    if model == "inverse":
        return getattr(perturbed_densities(cfg), p.name)
    v = getattr(getattr(cfg, p.section), p.name)
    return list(v) if p.factor else (v[p.index] if p.index is not None else v)
