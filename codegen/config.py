"""Configuration: TOML file -> validated, typed dataclasses in SI units.

Every key is required; an unknown key, a missing key, a wrong type or an
unphysical value raises :class:`ConfigError` whose message names the key, the
value and what is allowed. The ranges below are physical (a PZT stack actuator
driven by a DAC, simulated with a fixed step) and tight enough that every value
they admit can be computed: no division by zero, no non-finite table entry, no
unbounded allocation; what depends on several keys is checked in `_cross_checks`. ``--set section.key=value`` overrides are parsed as
TOML values and validated exactly like the file.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A config value is missing, unknown, mistyped or out of its allowed range."""


_REQUIRED = dataclasses.MISSING


def _num(lo=None, hi=None, lo_open=False, hi_open=False, unit="", integer=False, length=None, listed=False,
         default=_REQUIRED):
    """Field metadata: a number (or a list: of `length` numbers, or of any length with `listed`) in
    [lo, hi] (open where asked). A key with a `default` may be left out; it is then left out of the
    config's dict (and hash) too, so configs written before it existed keep their hash."""
    return field(default=default, metadata=dict(kind="int" if integer else "float", lo=lo, hi=hi, lo_open=lo_open,
                                                hi_open=hi_open, unit=unit, length=length, listed=listed,
                                                default=default))


def _choice(*choices, default=_REQUIRED):
    return field(default=default, metadata=dict(kind="choice", choices=choices, default=default))


def _text(default=_REQUIRED):
    return field(default=default, metadata=dict(kind="text", default=default))


def _bool():
    return field(metadata=dict(kind="bool"))


def _range_text(m) -> str:
    lo, hi = m["lo"], m["hi"]
    parts = []
    if lo is not None:
        parts.append(f"{'>' if m['lo_open'] else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if m['hi_open'] else '<='} {hi:g}")
    text = " and ".join(parts) if parts else "any finite value"
    return text + (f" ({m['unit']})" if m["unit"] else "")


@dataclass(frozen=True)
class Material:
    """Lattice constants, ordered (+, -, 90)."""
    P_R: tuple = _num(-10.0, 10.0, unit="C/m^2", length=3)
    eps_R: tuple = _num(-1e-1, 1e-1, length=3)
    d: tuple = _num(-1e-8, 1e-8, unit="m/V", length=3)
    chi_sigma: float = _num(1e-12, 1e-3, unit="F/m")
    s_E: float = _num(1e-13, 1e-9, unit="m^2/N")
    sigma0: float = _num(-1e10, 0.0, unit="Pa")
    gamma: float = _num(1e-9, 1.0, unit="m^3/J")
    tau: float = _num(1e-6, 1e3, unit="s")


@dataclass(frozen=True)
class Densities:
    """Lognormal mixture for the coercive force Fc, normal mixture for the interaction field E_I."""
    Fc_median: float = _num(1e2, 1e9, unit="J/m^3")
    sigma_c: float = _num(1e-2, 5.0)
    sigma_I: float = _num(1e2, 1e8, unit="V/m")
    Fc_scales: tuple = _num(1e-2, 10.0)
    Fc_weights: tuple = _num(1e-6, 1e6)          # relative: normalised to a unit mixture
    EI_scales: tuple = _num(1e-2, 10.0)
    EI_weights: tuple = _num(1e-6, 1e6)


@dataclass(frozen=True)
class Quadrature:
    """Composite Gauss-Legendre on Fc in (0, median*exp(k*sigma_c)], E_I in [-k*sigma_I, k*sigma_I]."""
    rule: str = _choice("gauss-legendre")
    points_per_panel: int = _num(1, 16, integer=True)
    n_Fc: int = _num(1, 512, integer=True)
    n_EI: int = _num(1, 512, integer=True)
    Fc_max_sigmas: float = _num(0.5, 10.0)
    EI_max_sigmas: float = _num(0.5, 10.0)


@dataclass(frozen=True)
class Actuator:
    area: float = _num(1e-8, 1.0, unit="m^2")
    length: float = _num(1e-4, 1.0, unit="m")
    stiffness: float = _num(0.0, 1e12, unit="N/m")
    damping: float = _num(1e-3, 1e12, unit="N s/m")


@dataclass(frozen=True)
class Dac:
    """An m-bit converter and its output stage: codes 0 .. 2^bits - 1, field = field_min + code * step.

    mapping 'reference': step = (field_max - field_min) / 2^bits, the converter's full scale is its
    reference, never reached (top code = field_max - step; a bipolar range has code 2^(bits-1) at
    the mid field exactly). 'endpoints': step = (field_max - field_min) / (2^bits - 1), the output
    stage trimmed so that the top code gives field_max.

    The output between two updates: shape 'hold' keeps the update's code for the whole control
    period (a zero-order hold, the default); 'ramp' walks the converter `substeps` times a period
    from the code it holds to the update's code, linear in the field, each substep rounded to a code
    (codegen/science/output.py), the update's code reached at the period's last substep. substeps
    must divide simulation.control_period (the plant steps the field at every substep)."""
    bits: int = _num(1, 16, integer=True)
    field_min: float = _num(-1e8, 1e8, unit="V/m")    # beyond the breakdown field of any PZT
    field_max: float = _num(-1e8, 1e8, unit="V/m")
    mapping: str = _choice("reference", "endpoints")
    shape: str = _choice("hold", "ramp", default="hold")
    substeps: int = _num(1, 1000, integer=True, unit="per control period", default=1)


@dataclass(frozen=True)
class Inverse:
    """Bisection inverse; the inverse model is the plant with relative errors on three density parameters."""
    search_min: float = _num(-1e8, 1e8, unit="V/m")
    search_max: float = _num(-1e8, 1e8, unit="V/m")
    tolerance: float = _num(0.0, 1e-2)
    Fc_median_error: float = _num(-0.9, 9.0)
    sigma_c_error: float = _num(-0.9, 9.0)
    sigma_I_error: float = _num(-0.9, 9.0)


@dataclass(frozen=True)
class Controller:
    """law 'paper' is (21); 'discrete' is the sampled-data sliding mode with disturbance estimation.
    The baselines: 'pi' a digital PI(D) on the tracking error (velocity form, the output clamped to the
    search range: anti-windup), its output a field; 'feedforward' the HEM inverse alone, open loop;
    'pi_feedforward' the inverse as feedforward, the PI(D) correcting its demand. The PI(D) acts in
    strain: kp (dimensionless), ki (1/s), kd (s) with a first-order filter derivative_filter (s);
    law 'pi' turns strain into field by the poled slope d+ (-b/a). Gains default to 0."""
    law: str = _choice("paper", "discrete", "pi", "feedforward", "pi_feedforward")
    lam: float = _num(1e-6, 1e6, unit="1/s")
    eta: float = _num(1e-12, 1e6, unit="1/s")
    e_max: float = _num(0.0, 1e6, unit="1/s")
    disturbance_gain: float = _num(0.0, 1.0)
    kp: float = _num(0.0, 1e3, default=0.0)
    ki: float = _num(0.0, 1e9, unit="1/s", default=0.0)
    kd: float = _num(0.0, 1.0, unit="s", default=0.0)
    derivative_filter: float = _num(0.0, 1.0, unit="s", default=0.0)
    # up to two second-order notches on the measured strain, every law (codegen/science/notch.py):
    # centre frequency (each <= 0.45 x the control rate), gain at the centre, -3 dB width
    notch_frequency: tuple = _num(0.0, 1e9, lo_open=True, unit="Hz", listed=True, default=None)
    notch_depth: tuple = _num(0.0, 1.0, listed=True, default=None)
    notch_width: tuple = _num(0.0, 1e9, lo_open=True, unit="Hz", listed=True, default=None)


@dataclass(frozen=True)
class Simulation:
    h: float = _num(1e-8, 1e-2, unit="s")
    steps: int = _num(1, 10_000_000, integer=True)
    control_period: int = _num(1, 1000, integer=True)   # steps of the plant per control update
    scheme: str = _choice("paper", "sampled")
    settle_time: float = _num(0.0, 1e5, unit="s")
    fixed_point_max_iter: int = _num(1, 10_000, integer=True)
    fixed_point_tol: float = _num(0.0, 1e-3)


@dataclass(frozen=True)
class Reference:
    """The reference strain eps_d(t), by kind (codegen/science/reference.py defines each): 'sine' (the
    default) offset + amplitude sin(2 pi frequency t); 'triangle' the same with straight ramps and
    turns rounded over `rounding` of the period; 'steps' `levels` held `dwell` s each, ramps at
    `rate_limit` (0: jumps); 'multisine' offset + sum of sines (`phases` default: Schroeder's);
    'file' a CSV t, eps_d interpolated, `file_end` 'repeat' (looped) or 'refuse' (must cover the run).
    Each kind takes its own keys only (reference.KIND_KEYS)."""
    kind: str = _choice("sine", "triangle", "steps", "multisine", "file", default="sine")
    offset: float = _num(-1e-1, 1e-1, default=None)
    amplitude: float = _num(0.0, 1e-1, default=None)
    frequency: float = _num(0.0, 1e6, unit="Hz", default=None)
    rounding: float = _num(0.0, 0.5, unit="of a period", default=None)
    levels: tuple = _num(-1e-1, 1e-1, listed=True, default=None)
    dwell: float = _num(1e-6, 1e5, unit="s", default=None)
    rate_limit: float = _num(0.0, 1e3, unit="strain/s", default=None)
    frequencies: tuple = _num(0.0, 1e6, lo_open=True, unit="Hz", listed=True, default=None)
    amplitudes: tuple = _num(0.0, 1e-1, listed=True, default=None)
    phases: tuple = _num(-1e3, 1e3, unit="rad", listed=True, default=None)
    file: str = _text(default=None)
    file_end: str = _choice("repeat", "refuse", default=None)


# poling runs on the simulation step: at least this many steps per cycle, at most this many in all
POLING_MIN_STEPS_PER_CYCLE = 20
POLING_MAX_STEPS = 10_000_000


@dataclass(frozen=True)
class Initial:
    """'virgin': x+ = 1 where E_I > 0, x- = 1 where E_I < 0 (half each at E_I = 0), x90 = 0."""
    state: str = _choice("virgin")


@dataclass(frozen=True)
class Poling:
    """Preconditioning before t = 0, plant and inverse model alike: E = peak/2 (1 - cos 2 pi f t)."""
    enabled: bool = _bool()
    peak_field: float = _num(0.0, 1e8, unit="V/m")
    frequency: float = _num(1e-3, 1e6, unit="Hz")
    cycles: int = _num(1, 1000, integer=True)


@dataclass(frozen=True)
class Firmware:
    """The generated core: real type, reduced quadrature (n_Fc = 0: chosen for `accuracy`), the
    effective-field spacing of its period maps (a power-of-two number of DAC codes, at most
    map_spacing; codes in between blend the two neighbouring maps' results), budgets.
    `search_window`: how far the inverse's search may move the code in one update, in map spacings
    from the grid point nearest the last code (0: the whole search range); a bound on the period
    passes of every update (1: two passes where the maps are map_spacing apart), a slew limit of
    W - 1/2 to W + 1/2 map spacings a control period. Where the E_I stride makes the maps finer than
    map_spacing the window takes as many more grid points (and passes) as it must to reach as far."""
    real: str = _choice("float", "double")
    accuracy: float = _num(0.0, 0.1, lo_open=True)
    n_Fc: int = _num(0, 512, integer=True)
    map_spacing: float = _num(0.0, 1e9, lo_open=True, unit="V/m")
    flash_budget: int = _num(1024, 1 << 30, integer=True, unit="bytes")
    ram_budget: int = _num(1024, 1 << 30, integer=True, unit="bytes")
    search_window: int = _num(0, 1 << 16, integer=True, default=0)
    # the QEMU image's virtual actuator (codegen/vplant.py): its forward accuracy against the converged
    # plant; 0 = firmware.accuracy, the core's (identify asks for vplant.IDENTIFY_ACCURACY then). Not
    # the controller's: left out of the config's hash (HASH_EXCLUDED), in the image's build key.
    vplant_accuracy: float = _num(0.0, 0.1, default=0.0)


@dataclass(frozen=True)
class Link:
    """Serial link of a HIL session; the firmware drives the safe field after safe_timeout of silence.
    Every try of a request ends before the firmware can go safe: timeout * (retries + 1) < safe_timeout
    (`_cross_checks`), so a retry never reaches a target that has left the state it answered from."""
    baud: int = _num(300, 20_000_000, integer=True, unit="bit/s")
    timeout: float = _num(1e-3, 60.0, unit="s")
    retries: int = _num(0, 100, integer=True)
    safe_timeout: float = _num(1e-3, 60.0, unit="s")
    safe_field: float = _num(-1e8, 1e8, unit="V/m")


@dataclass(frozen=True)
class Sensor:
    """Strain sensor of a real-time run: strain = offset + gain * counts, counts 0 .. 2^adc_bits - 1."""
    adc_bits: int = _num(8, 24, integer=True)
    gain: float = _num(0.0, 1e-3, lo_open=True, unit="strain/count")
    offset: float = _num(-1e-1, 1e-1, unit="strain")


@dataclass(frozen=True)
class Realtime:
    """Real-time mode: the firmware's own control timer, the reference stream, telemetry."""
    reference: str = _choice("stream", "target", "table")   # default source of the reference
    buffer: int = _num(2, 4096, integer=True, unit="samples")
    underrun: str = _choice("safe", "hold")         # DAC on a period with no reference sample
    link_loss: str = _choice("finish", "safe")      # no host frame for link.safe_timeout while running
    decimation: int = _num(1, 10_000, integer=True, unit="periods")
    # a streamed reference: one sample every this many periods, the target interpolates between them
    reference_step: int = _num(1, 10_000, integer=True, unit="periods")
    # entries of the target's wave table (RT_TABLE, played looped by --reference target): 0 = none
    table: int = _num(0, 8192, integer=True, unit="entries")
    # an excitation run (open loop, identify): the largest field rate it may command; 0 = the DAC's
    # range the only limit. The target refuses a table with a faster step (RT_ACK LIMIT).
    field_rate_max: float = _num(0.0, 1e15, unit="V/m/s", default=0.0)


@dataclass(frozen=True)
class Plant:
    """What the simulated plant adds to the model the controller knows, every option off by default
    (the section may be left out): `gain` scales the change of eps_mat about the strain that holds the
    reference's start (the plant's small-signal gain); the amplifier between DAC and stack follows the code's field at most `slew_rate` V/m per s
    and through a first-order lag of `amplifier_bandwidth` Hz; a mechanical resonance of
    `resonance_frequency` Hz, damping `resonance_damping`, between the stack's strain and the stage;
    the sensor sees the stage through a first-order lag of `sensor_bandwidth` Hz, plus white noise of
    `noise_sigma` (strain) from a generator seeded by `noise_seed`. 0 turns an option off.
    `switching`: the plant's switching mechanism, "90" (the model the controller knows), "180" or
    "180_norelax" (180-degree switching with or without relaxation, codegen/science/hem180.py)."""
    switching: str = _choice("90", "180", "180_norelax", default="90")
    gain: float = _num(0.1, 10.0, default=1.0)
    slew_rate: float = _num(0.0, 1e15, unit="V/m/s", default=0.0)
    amplifier_bandwidth: float = _num(0.0, 1e9, unit="Hz", default=0.0)
    resonance_frequency: float = _num(0.0, 1e9, unit="Hz", default=0.0)
    resonance_damping: float = _num(1e-4, 10.0, default=0.05)
    sensor_bandwidth: float = _num(0.0, 1e9, unit="Hz", default=0.0)
    noise_sigma: float = _num(0.0, 1e-3, unit="strain", default=0.0)
    noise_seed: int = _num(0, 2 ** 63 - 1, integer=True, default=0)

    @property
    def ideal(self) -> bool:
        """Nothing beyond the model: the plant the tool always had."""
        return self == Plant()


STEPS_LEVELS_MAX = 1024      # reference.levels of a steps reference

# A plant config (--plant): the sections the plant takes from it; the controller, the inverse and the
# firmware take every section from --config. SHARED_KEYS: what both need, equal in the two configs.
PLANT_SECTIONS = ("material", "densities", "quadrature", "actuator", "initial", "poling", "plant")
SHARED_KEYS = (("simulation", "h"), ("simulation", "control_period"), ("simulation", "steps"),
               ("dac", "bits"), ("dac", "field_min"), ("dac", "field_max"), ("dac", "mapping"),
               ("sensor", "adc_bits"), ("sensor", "gain"), ("sensor", "offset"))

OPTIONAL_SECTIONS = ("plant",)     # may be left out (all keys default); left out of the dict when all are


@dataclass(frozen=True)
class Config:
    material: Material
    densities: Densities
    quadrature: Quadrature
    actuator: Actuator
    dac: Dac
    inverse: Inverse
    controller: Controller
    simulation: Simulation
    reference: Reference
    initial: Initial
    poling: Poling
    firmware: Firmware
    link: Link
    sensor: Sensor
    realtime: Realtime
    plant: Plant = Plant()

    # --- derived quantities -------------------------------------------------
    @property
    def a(self) -> float:
        """Actuator pole a = -(A + s^E L k) / (s^E L c)  [1/s]."""
        act, s = self.actuator, self.material.s_E
        return -(act.area + s * act.length * act.stiffness) / (s * act.length * act.damping)

    @property
    def b(self) -> float:
        """Actuator input gain b = A / (s^E L c)  [1/s]."""
        act, s = self.actuator, self.material.s_E
        return act.area / (s * act.length * act.damping)

    @property
    def dac_codes(self) -> int:
        """Codes of the m-bit DAC, 0 .. 2^m - 1."""
        return 2 ** self.dac.bits

    def hash(self) -> str:
        """sha256 of the canonical JSON of every validated value (hex, 64 chars)."""
        return digest(self)

    def replace(self, **sections) -> "Config":
        """A copy with whole sections replaced, every value checked again like a file's."""
        return from_dict(to_dict(dataclasses.replace(self, **sections)))

    def with_plant(self, plant: "Config", where: str = "--plant") -> "Config":
        """The config of the plant that this controller's config runs against: the plant-side sections
        (PLANT_SECTIONS) of `plant`, everything else of this config. What both need (SHARED_KEYS) must
        be equal in the two; ConfigError naming the first field that is not (`where`: the option)."""
        for section, key in SHARED_KEYS:
            mine, theirs = getattr(getattr(self, section), key), getattr(getattr(plant, section), key)
            if mine != theirs:
                raise ConfigError(f"{where}: {section}.{key} = {theirs!r} differs from --config's {mine!r}; "
                                  f"the plant and the controller share it: make them equal")
        try:
            return self.replace(**{s: getattr(plant, s) for s in PLANT_SECTIONS})
        except ConfigError as exc:
            raise ConfigError(f"{where} with --config: {exc}") from None


_SECTION_TYPES = {
    "material": Material, "densities": Densities, "quadrature": Quadrature, "actuator": Actuator,
    "dac": Dac, "inverse": Inverse, "controller": Controller, "simulation": Simulation,
    "reference": Reference, "initial": Initial, "poling": Poling, "firmware": Firmware, "link": Link,
    "sensor": Sensor, "realtime": Realtime, "plant": Plant,
}


def _check_value(key: str, value: Any, m: dict) -> Any:
    kind = m["kind"]
    if kind == "choice":
        if isinstance(value, int) and not isinstance(value, bool) and str(value) in m["choices"]:
            value = str(value)      # switching = 180 (TOML's integer, --set's bare word) is the choice "180"
        if not isinstance(value, str) or value not in m["choices"]:
            raise ConfigError(f"{key} = {value!r}: must be one of {', '.join(map(repr, m['choices']))}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {value!r}: must be true or false")
        return value
    if kind == "text":
        if not isinstance(value, str) or not value.strip():
            raise ConfigError(f"{key} = {value!r}: must be a non-empty string (a path)")
        return value
    if m.get("length") is not None or m.get("listed") or isinstance(value, list):
        if not isinstance(value, list) or not value:
            raise ConfigError(f"{key} = {value!r}: must be a non-empty list of numbers")
        if m.get("length") is not None and len(value) != m["length"]:
            raise ConfigError(f"{key} = {value!r}: must be a list of {m['length']} numbers")
        return tuple(_check_scalar(f"{key}[{i}]", v, m) for i, v in enumerate(value))
    return _check_scalar(key, value, m)


def _check_scalar(key: str, value: Any, m: dict):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{key} = {value!r}: must be {'an integer' if m['kind'] == 'int' else 'a number'}, "
                          f"{_range_text(m)}")
    if m["kind"] == "int":
        if not isinstance(value, int):
            raise ConfigError(f"{key} = {value!r}: must be an integer, {_range_text(m)}")
    else:
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{key} = {value!r}: must be finite, {_range_text(m)}")
    lo, hi = m["lo"], m["hi"]
    bad = (lo is not None and (value < lo or (m["lo_open"] and value == lo))) or \
          (hi is not None and (value > hi or (m["hi_open"] and value == hi)))
    if bad:
        raise ConfigError(f"{key} = {value!r}: must be {_range_text(m)}")
    return value


def _build_section(name: str, cls, raw: Any):
    if not isinstance(raw, dict):
        raise ConfigError(f"{name} = {raw!r}: must be a table [{name}]")
    known = {f.name: f for f in fields(cls)}
    for key in raw:
        if key not in known:
            raise ConfigError(f"{name}.{key}: unknown key; allowed: {', '.join(known)}")
    values = {}
    for key, f in known.items():
        if key not in raw:
            if f.metadata.get("default", _REQUIRED) is not _REQUIRED:
                continue
            raise ConfigError(f"{name}.{key}: missing; {_describe(f.metadata)}")
        values[key] = _check_value(f"{name}.{key}", raw[key], f.metadata)
    return cls(**values)


def _build_reference(raw: Any) -> Reference:
    """[reference]: the keys of its kind (reference.KIND_KEYS), each checked like any other key."""
    from .science.reference import KIND_KEYS
    if not isinstance(raw, dict):
        raise ConfigError(f"reference = {raw!r}: must be a table [reference]")
    kind = _check_value("reference.kind", raw.get("kind", "sine"), _meta(Reference, "kind"))
    required, optional = KIND_KEYS[kind]
    for key in raw:
        if key != "kind" and key not in required + optional:
            known = {f.name for f in fields(Reference)}
            what = "unknown key" if key not in known else f"not a key of kind {kind!r}"
            raise ConfigError(f"reference.{key}: {what}; kind {kind!r} takes: {', '.join(required + optional)}"
                              f" (reference.kind: {', '.join(KIND_KEYS)})")
    for key in required:
        if key not in raw:
            raise ConfigError(f"reference.{key}: missing for kind {kind!r}; {_describe(_meta(Reference, key))}")
    return _build_section("reference", Reference, raw)


def _meta(cls, name: str) -> dict:
    return next(f.metadata for f in fields(cls) if f.name == name)


def _describe(m: dict) -> str:
    if m["kind"] == "text":
        return "a string"
    if m["kind"] == "choice":
        return "one of " + ", ".join(map(repr, m["choices"]))
    if m["kind"] == "bool":
        return "true or false"
    prefix = f"a list of {m['length']} numbers each " if m.get("length") else ""
    return prefix + _range_text(m)


def _cross_checks(cfg: Config) -> None:
    d = cfg.densities
    for name in ("Fc", "EI"):
        scales, weights = getattr(d, f"{name}_scales"), getattr(d, f"{name}_weights")
        if len(scales) != len(weights):
            raise ConfigError(f"densities.{name}_weights = {list(weights)!r}: must have as many entries "
                              f"as densities.{name}_scales ({len(scales)})")
    q = cfg.quadrature
    for key in ("n_Fc", "n_EI"):
        n = getattr(q, key)
        if n % q.points_per_panel:
            raise ConfigError(f"quadrature.{key} = {n}: must be a multiple of quadrature.points_per_panel "
                              f"({q.points_per_panel})")
    dac = cfg.dac
    if not dac.field_max > dac.field_min:
        raise ConfigError(f"dac.field_max = {dac.field_max!r}: must be > dac.field_min ({dac.field_min!r})")
    inv = cfg.inverse
    for key in ("search_min", "search_max"):
        v = getattr(inv, key)
        if not dac.field_min <= v <= dac.field_max:
            raise ConfigError(f"inverse.{key} = {v!r}: must lie in the DAC range "
                              f"[{dac.field_min:g}, {dac.field_max:g}] V/m")
    if not inv.search_max > inv.search_min:
        raise ConfigError(f"inverse.search_max = {inv.search_max!r}: must be > inverse.search_min "
                          f"({inv.search_min!r})")
    if not dac_code_range(cfg)[1] > dac_code_range(cfg)[0]:
        raise ConfigError(f"inverse.search_max = {inv.search_max!r}: the search range must hold at least "
                          f"two DAC levels at dac.bits = {dac.bits}")
    if not dac.field_min <= cfg.link.safe_field <= dac.field_max:
        raise ConfigError(f"link.safe_field = {cfg.link.safe_field!r}: must lie in the DAC range "
                          f"[{dac.field_min:g}, {dac.field_max:g}] V/m")
    sim = cfg.simulation
    if sim.steps % sim.control_period:
        raise ConfigError(f"simulation.steps = {sim.steps}: must be a multiple of simulation.control_period "
                          f"({sim.control_period})")
    if sim.control_period % dac.substeps:
        raise ConfigError(f"dac.substeps = {dac.substeps}: must divide simulation.control_period "
                          f"({sim.control_period}): the plant steps the field at every substep")
    _notch_checks(cfg)
    if dac.shape == "ramp" and (cfg.controller.law == "paper" or sim.scheme == "paper"):
        key = "controller.law" if cfg.controller.law == "paper" else "simulation.scheme"
        raise ConfigError(f"{key} = \"paper\": the paper's law (21) and its implicit scheme assume the field held "
                          f"over the period; dac.shape = \"ramp\" runs the sampled scheme with the discrete law "
                          f"or a baseline")
    _reference_checks(cfg)
    _physical_cross_checks(cfg)
    _realtime_checks(cfg)


NOTCH_MAX = 2                     # notches on the measured strain
NOTCH_NYQUIST_SHARE = 0.45        # a notch's frequency at most this share of the control rate


def _notch_checks(cfg: Config) -> None:
    c = cfg.controller
    keys = ("notch_frequency", "notch_depth", "notch_width")
    given = [k for k in keys if getattr(c, k) is not None]
    if not given:
        return
    if len(given) != 3:
        missing = next(k for k in keys if k not in given)
        raise ConfigError(f"controller.{missing}: missing; a notch takes controller.notch_frequency, notch_depth "
                          f"and notch_width, lists of one value a notch")
    n = len(c.notch_frequency)
    if n > NOTCH_MAX:
        raise ConfigError(f"controller.notch_frequency = {list(c.notch_frequency)!r}: at most {NOTCH_MAX} notches")
    for key in keys[1:]:
        if len(getattr(c, key)) != n:
            raise ConfigError(f"controller.{key} = {list(getattr(c, key))!r}: must have as many entries as "
                              f"controller.notch_frequency ({n})")
    rate = 1.0 / (cfg.simulation.h * cfg.simulation.control_period)
    for f, w in zip(c.notch_frequency, c.notch_width):
        if f > NOTCH_NYQUIST_SHARE * rate:
            raise ConfigError(f"controller.notch_frequency = {f!r}: must be <= {NOTCH_NYQUIST_SHARE * rate:g} Hz, "
                              f"{NOTCH_NYQUIST_SHARE} x the control rate 1 / (simulation.h * simulation.control_period)")
        if w >= 2 * f or f + 0.5 * w >= 0.5 * rate:
            top = min(2 * f, 2 * (0.5 * rate - f))
            raise ConfigError(f"controller.notch_width = {w!r}: must be < {top:g} Hz, so that its edges "
                              f"notch_frequency -+ width / 2 lie between 0 and half the control rate")
    if c.law == "paper":
        raise ConfigError("controller.notch_frequency: the paper's law (21) takes the measured strain as it is; "
                          "a notch runs with the discrete law or a baseline")


MAX_POLE = 1e12                  # 1/s: a mechanical time constant of at least 1 ps
LINK_PROBE_BYTES = 2 * 64        # a request and its answer, wire bytes of the largest control frames


def _physical_cross_checks(cfg: Config) -> None:
    """Constraints between sections: a computable actuator, a resolved reference and poling run,
    and link timeouts the firmware's watchdog can honour."""
    if not (abs(cfg.a) <= MAX_POLE and abs(cfg.b) <= MAX_POLE):
        raise ConfigError(f"actuator.damping = {cfg.actuator.damping!r}: the actuator pole a = {cfg.a:.3g} 1/s, "
                          f"gain b = {cfg.b:.3g} 1/s must have |a|, |b| <= {MAX_POLE:g} 1/s "
                          f"(a = -(area + s_E length stiffness) / (s_E length damping))")
    sim = cfg.simulation
    pol = cfg.poling
    if pol.enabled:
        per_cycle = 1.0 / (pol.frequency * sim.h)
        if per_cycle < POLING_MIN_STEPS_PER_CYCLE:
            raise ConfigError(f"poling.frequency = {pol.frequency!r}: must be <= "
                              f"{1.0 / (POLING_MIN_STEPS_PER_CYCLE * sim.h):g} Hz, so that a poling cycle "
                              f"takes >= {POLING_MIN_STEPS_PER_CYCLE} steps of simulation.h = {sim.h:g} s")
        if pol.cycles * per_cycle > POLING_MAX_STEPS:
            raise ConfigError(f"poling.frequency = {pol.frequency!r}: the poling run would take "
                              f"{pol.cycles * per_cycle:.3g} steps of simulation.h; allowed: <= {POLING_MAX_STEPS} "
                              f"(poling.cycles / (poling.frequency * simulation.h))")
    link = cfg.link
    if not link.timeout * (link.retries + 1) < link.safe_timeout:
        raise ConfigError(f"link.timeout = {link.timeout!r}: every try of a request must end before the firmware "
                          f"goes safe: link.timeout * (link.retries + 1) = {link.timeout * (link.retries + 1):g} s "
                          f"must be < link.safe_timeout ({link.safe_timeout:g} s)")
    wire = LINK_PROBE_BYTES * 10 / link.baud
    if link.timeout <= wire:
        raise ConfigError(f"link.timeout = {link.timeout!r}: must be > {wire:.3g} s, the time a request and "
                          f"its answer take on the wire at link.baud = {link.baud} bit/s")


def _reference_checks(cfg: Config) -> None:
    """The reference of any kind: readable, positive, within half the control rate, covering the run."""
    from .science import reference as R
    r, sim = cfg.reference, cfg.simulation
    period = sim.h * sim.control_period
    run_time = sim.h * sim.steps
    if r.kind == "file":
        try:
            t, _ = R.read_file(r.file)
        except FileNotFoundError:
            raise ConfigError(f"reference.file = {r.file!r}: no such file") from None
        except (OSError, R.ReferenceFileError) as exc:
            raise ConfigError(str(exc) if isinstance(exc, R.ReferenceFileError) else
                              f"reference.file = {r.file!r}: cannot read ({exc.strerror or exc})") from None
        if r.file_end == "refuse" and t[-1] < run_time * (1 - 1e-12):
            raise ConfigError(f"reference.file = {r.file!r}: covers {t[-1]:g} s, shorter than the run "
                              f"(simulation.steps * simulation.h = {run_time:g} s); allowed: a longer file, or "
                              f"reference.file_end = \"repeat\"")
    if r.kind == "multisine":
        n = len(r.frequencies)
        for key in ("amplitudes", "phases"):
            v = getattr(r, key)
            if v is not None and len(v) != n:
                raise ConfigError(f"reference.{key} = {list(v)!r}: must have as many entries as "
                                  f"reference.frequencies ({n})")
    if r.kind == "steps":
        if not 2 <= len(r.levels) <= STEPS_LEVELS_MAX:
            raise ConfigError(f"reference.levels = {list(r.levels)!r}: must hold 2 .. {STEPS_LEVELS_MAX} levels "
                              f"(a real-time target holds them in its flash)")
        if r.dwell < 2 * period:
            raise ConfigError(f"reference.dwell = {r.dwell!r}: must be >= {2 * period:g} s, two control periods")
        if r.rate_limit:
            moves = [abs(b - a) for a, b in zip(r.levels, r.levels[1:] + r.levels[:1])]
            if max(moves) / r.rate_limit > r.dwell:
                raise ConfigError(f"reference.rate_limit = {r.rate_limit!r}: the largest move "
                                  f"({max(moves):g}) must take <= reference.dwell ({r.dwell:g} s); allowed: "
                                  f">= {max(moves) / r.dwell:g} strain/s, or 0 (jumps)")
    top = R.top_frequency(r)
    if top is not None and top * period > 0.5:
        key = "frequency" if r.kind in ("sine", "triangle") else "frequencies"
        raise ConfigError(f"reference.{key} = {top!r}: must be <= {0.5 / period:g} Hz, half the "
                          f"control rate 1 / (simulation.h * simulation.control_period)")
    lo, _ = R.span(r, run_time)
    if lo <= 0:
        if r.kind in ("sine", "triangle"):
            raise ConfigError(f"reference.amplitude = {r.amplitude!r}: must be < reference.offset "
                              f"({r.offset!r}) so that the reference strain stays positive "
                              f"(relative error is |eps - eps_d| / |eps_d|)")
        key = {"steps": "levels", "multisine": "amplitudes", "file": "file"}[r.kind]
        raise ConfigError(f"reference.{key}: the reference reaches {lo:g}; it must stay positive "
                          f"(relative error is |eps - eps_d| / |eps_d|)")
    if R.max_rate(r) > REFERENCE_RATE_MAX:
        raise ConfigError(f"reference.{ {'steps': 'rate_limit', 'file': 'file'}.get(r.kind, 'amplitude') }: the "
                          f"reference's rate reaches {R.max_rate(r):g} strain/s; allowed: <= {REFERENCE_RATE_MAX:g} "
                          f"(the core's input bound)")


REFERENCE_RATE_MAX = 1000.0        # strain/s: HEMSMC_INPUT_RATE_MAX of the core


def _realtime_checks(cfg: Config) -> None:
    from .science.reference import span
    s, r = cfg.sensor, cfg.reference
    lo, hi = span(r, cfg.simulation.h * cfg.simulation.steps)
    top = s.offset + s.gain * (2 ** s.adc_bits - 1)
    if not s.offset <= lo or not hi <= top:
        raise ConfigError(f"sensor.gain = {s.gain!r}: the sensor range [{s.offset:g}, {top:g}] (sensor.offset "
                          f"+ gain * (2^adc_bits - 1)) must hold the reference [{lo:g}, {hi:g}]")
    from .science.reference import TARGET_KINDS
    if cfg.realtime.reference == "table" or (cfg.realtime.reference == "target" and r.kind not in TARGET_KINDS):
        from .science.reference import table_plan      # the target plays it from its wave table: one period fits
        try:
            table_plan(r, cfg.simulation.h * cfg.simulation.control_period, cfg.realtime.table)
        except ValueError as exc:
            raise ConfigError(f"realtime.reference = \"{cfg.realtime.reference}\" (the target's wave table): {exc}") from None
    rt = cfg.realtime
    if rt.buffer < 2 * rt.decimation:
        raise ConfigError(f"realtime.buffer = {rt.buffer}: must be >= 2 x realtime.decimation ({2 * rt.decimation}): "
                          f"the host refills the buffer from the telemetry, one row every decimation periods")


# keys left out of the config's hash: they change nothing of the controller and its firmware, only a
# simulated stand-in for the actuator (the build key of an image that carries it has them)
HASH_EXCLUDED = (("firmware", "vplant_accuracy"),)


def digest(cfg: Config, without: tuple = ()) -> str:
    """sha256 of the config's values but the sections `without` (Config.hash: all of them) and the
    keys of HASH_EXCLUDED."""
    d = {k: v for k, v in to_dict(cfg).items() if k not in without}
    for section, key in HASH_EXCLUDED:
        d.get(section, {}).pop(key, None)
    if cfg.reference.kind == "file" and "reference" in d:   # the run follows the file's contents, not its name
        from .science.reference import file_digest
        d["reference"]["file_sha256"] = file_digest(cfg.reference.file)
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


def real_size(cfg: Config) -> int:
    """Bytes of the generated core's real type (firmware.real), as frames carry it."""
    return 4 if cfg.firmware.real == "float" else 8


def dac_step(cfg: Config) -> float:
    """Field of one DAC code step (the output stage's gain), per dac.mapping  [V/m]."""
    n = 2 ** cfg.dac.bits
    return (cfg.dac.field_max - cfg.dac.field_min) / (n if cfg.dac.mapping == "reference" else n - 1)


def dac_field(cfg: Config, code):
    """Field of DAC code(s) 0 .. 2^m - 1: field_min + code * step  [V/m]."""
    return cfg.dac.field_min + code * dac_step(cfg)


def dac_code_of(cfg: Config, field: float) -> int:
    """The code nearest to `field`, clamped to 0 .. 2^m - 1."""
    return min(max(int(round((field - cfg.dac.field_min) / dac_step(cfg))), 0), 2 ** cfg.dac.bits - 1)


def dac_code_range(cfg: Config) -> tuple[int, int]:
    """DAC codes inside the inverse's search range (inclusive), within 0 .. 2^m - 1."""
    step, top = dac_step(cfg), 2 ** cfg.dac.bits - 1
    lo = math.ceil((cfg.inverse.search_min - cfg.dac.field_min) / step - 1e-9)
    hi = math.floor((cfg.inverse.search_max - cfg.dac.field_min) / step + 1e-9)
    return min(max(lo, 0), top), min(max(hi, 0), top)


def to_dict(cfg: Config) -> dict:
    """Plain nested dict (lists for tuples), the TOML shape."""
    out = {}
    for name in _SECTION_TYPES:
        sec = getattr(cfg, name)
        out[name] = {f.name: list(v) if isinstance(v := getattr(sec, f.name), tuple) else v
                     for f in fields(sec)
                     if f.metadata.get("default", _REQUIRED) is _REQUIRED or getattr(sec, f.name) != f.default}
        if not out[name] and name in OPTIONAL_SECTIONS:
            del out[name]
    return out


def to_toml(cfg: Config, header: str = "") -> str:
    """The config as a TOML document that loads back to the same config (and hash)."""
    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        return "[" + ", ".join(value(x) for x in v) + "]"
    lines = [f"# {line}" for line in header.splitlines()]
    for name, section in to_dict(cfg).items():
        lines += ["", f"[{name}]"] + [f"{k} = {value(v)}" for k, v in section.items()]
    return "\n".join(lines).lstrip("\n") + "\n"


def from_dict(raw: dict) -> Config:
    if not isinstance(raw, dict):
        raise ConfigError("config: must be a TOML document of tables")
    for key in raw:
        if key not in _SECTION_TYPES:
            raise ConfigError(f"{key}: unknown section; allowed: {', '.join(_SECTION_TYPES)}")
    sections = {}
    for name, cls in _SECTION_TYPES.items():
        if name not in raw:
            if name in OPTIONAL_SECTIONS:
                continue
            raise ConfigError(f"[{name}]: missing section")
        sections[name] = _build_reference(raw[name]) if cls is Reference else _build_section(name, cls, raw[name])
    cfg = Config(**sections)
    _cross_checks(cfg)
    return cfg


def parse_override(text: str, option: str = "--set") -> tuple[list[str], Any]:
    """'section.key=value' -> (['section', 'key'], value), value parsed as TOML."""
    if "=" not in text:
        raise ConfigError(f"{option} {text!r}: must be section.key=value")
    path, value_text = text.split("=", 1)
    parts = path.strip().split(".")
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"{option} {text!r}: the key must be section.key")
    try:
        value = tomllib.loads(f"v = {value_text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = value_text.strip()  # a bare word is a string, e.g. law=discrete
    except RecursionError:
        raise ConfigError(f"{option} {path.strip()}: value nested too deeply") from None
    return parts, value


def apply_overrides(raw: dict, overrides: list[str], option: str = "--set") -> dict:
    raw = json.loads(json.dumps(raw))  # deep copy of plain data
    for text in overrides or []:
        (section, key), value = parse_override(text, option)
        set_key(raw, section, key, value, f"{option} {text!r}")
    return raw


def set_key(raw: dict, section: str, key: str, value: Any, where: str) -> None:
    """raw[section][key] = value for a known key (ConfigError naming `where` otherwise). Setting
    reference.kind replaces the reference: the base's keys of other kinds go."""
    if section not in _SECTION_TYPES:
        raise ConfigError(f"{where}: unknown section {section!r}; allowed: {', '.join(_SECTION_TYPES)}")
    if key not in {f.name for f in fields(_SECTION_TYPES[section])}:
        raise ConfigError(f"{where}: unknown key {section}.{key}; [{section}] has: "
                          f"{', '.join(f.name for f in fields(_SECTION_TYPES[section]))}")
    if (section, key) == ("reference", "kind") and isinstance(raw.get("reference"), dict):
        from .science.reference import KIND_KEYS
        keys = sum(KIND_KEYS.get(value, ((), ())), ())
        raw["reference"] = {k: v for k, v in raw["reference"].items() if k in keys}
    raw.setdefault(section, {})[key] = value


# The configs shipped with the package (the checkout's configs/, installed as hemsmc/configs).
SHIPPED_DIR = Path(__file__).resolve().parent.parent / "configs"


def shipped_configs() -> dict[str, Path]:
    """Name -> path of every shipped config, e.g. 'paper_case1'."""
    return {p.stem: p for p in sorted(SHIPPED_DIR.glob("*.toml"))}


def describe(path: Path) -> str:
    """A config's first comment line: what it is."""
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
    return ""


def resolve(path_or_name: str | Path, option: str = "--config") -> Path:
    """A config given as a path, or as the name of a shipped config (with or without .toml);
    an existing path wins over a shipped name."""
    path = Path(path_or_name)
    if path.exists():
        return path
    shipped = shipped_configs()
    name = path.name[:-5] if path.name.endswith(".toml") else path.name
    if path.parent == Path(".") and name in shipped:
        return shipped[name]
    raise ConfigError(f"{option} {path_or_name}: no such file, nor a shipped config; shipped: "
                      f"{', '.join(shipped)} (hemsmc configs lists them)")


def read_toml(path: str | Path, option: str = "--config") -> dict:
    """A TOML file as data; ConfigError naming the option for a file that cannot be read or bad TOML."""
    return _parse_toml(read_text_file(Path(path), option, ConfigError), str(path))


def load(path: str | Path, overrides: list[str] | None = None, option: str = "--config",
         set_option: str = "--set") -> Config:
    """Read, override and validate a TOML config (a path or a shipped config's name); `option` and
    `set_option` name the file's and the overrides' options in errors."""
    path = resolve(path, option)
    raw = read_toml(path, option)
    ref = raw.get("reference")
    if isinstance(ref, dict) and isinstance(ref.get("file"), str):   # relative to the config file
        ref["file"] = str((path.parent / ref["file"]).resolve())
    raw = apply_overrides(raw, overrides or [], set_option)
    ref = raw.get("reference")
    if isinstance(ref, dict) and isinstance(ref.get("file"), str):   # an override: relative to here
        ref["file"] = str(Path(ref["file"]).resolve())
    return from_dict(raw)


def read_text_file(path: Path, what: str, error=ConfigError) -> str:
    """The UTF-8 text of a file, or `error` saying in one line why not (missing, a directory, ...)."""
    try:
        return Path(path).read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise error(f"{what} {path}: no such file") from None
    except IsADirectoryError:
        raise error(f"{what} {path}: is a directory, not a file") from None
    except UnicodeDecodeError as exc:
        raise error(f"{what} {path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset "
                    f"{exc.start})") from None
    except OSError as exc:
        raise error(f"{what} {path}: cannot read ({exc.strerror or exc})") from None


def _parse_toml(text: str, where: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{where}: nested too deeply to be a config (tables of numbers)") from None
