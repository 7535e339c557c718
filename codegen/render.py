"""Render the C99 core (and the host plant) from Jinja2 templates.

Strict templates (a missing value is an error, never an empty string in C),
byte-identical output for the same config (no timestamps; the config hash is in
every header), lossless literals: doubles as repr (shortest round trip, <= 17
digits), floats as %.9g with an f suffix.
"""
from __future__ import annotations

import functools
import json
import re
from dataclasses import dataclass
from pathlib import Path

import jinja2
import numpy as np

from .config import Config, dac_field, real_size, to_dict
from .science.control import BASELINE_LAWS
from .science.model import prepared_state, strain_coefficients, switching_force_coefficients
from .tables import CoreTables, choose_core_tables

TEMPLATES = Path(__file__).resolve().parent / "templates"
CORE_FILES = ("hemsmc_config.h", "hemsmc_tables.h", "hemsmc_hem.h", "hemsmc_core.h", "hemsmc_core.c")
PLANT_FILES = ("hemsmc_plant.h", "hemsmc_plant.c")
EXAMPLE_FILE = "hemsmc_example.c"     # the call sequence as a program (init, update, advance)
REALTIME_FILES = ("hemsmc_realtime.h",)


def c_double(x) -> str:
    v = float(x)
    if not np.isfinite(v):
        raise ValueError(f"non-finite value {v!r} cannot be a C literal")
    return repr(v)


def to_float32(x):
    """float32 of x with subnormals flushed to zero: they are below 1.2e-38 of quantities bounded by
    one (phase fractions, weights, map entries) and would only put the FPU on its slow path."""
    v = np.asarray(x, dtype=np.float32)
    return np.where(np.abs(v) < np.finfo(np.float32).tiny, np.float32(0), v)


def c_float(x) -> str:
    v = to_float32(x)
    if not np.isfinite(v):
        raise ValueError(f"non-finite value {x!r} cannot be a C literal")
    return _float_literal(float(v))


def _float_literal(v: float) -> str:
    """%.9g + f of a value that is already a float32."""
    text = "%.9g" % v
    if not any(ch in text for ch in ".e"):
        text += ".0"
    return text + "f"


def c_float_array(values) -> str:
    """The float literals of an array, narrowed in one numpy call (c_float of each element)."""
    v = to_float32(values)
    if not np.all(np.isfinite(v)):
        raise ValueError("non-finite value cannot be a C literal")
    return _array(v.ravel().tolist(), _float_literal)


def _array(values, fmt, per_line: int = 6) -> str:
    flat = [fmt(v) for v in np.asarray(values).ravel()]
    return ",\n".join("    " + ", ".join(flat[i:i + per_line]) for i in range(0, len(flat), per_line))


@functools.lru_cache(maxsize=None)
def environment(real: str) -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
                             autoescape=False)
    c_real = c_float if real == "float" else c_double
    c_real_array = c_float_array if real == "float" else (lambda v: _array(v, c_double))
    env.filters.update(c_real=c_real, c_double=c_double, c_array=c_real_array,
                       c_double_array=lambda v: _array(v, c_double),
                       c_int_array=lambda v: _array(v, lambda x: str(int(x)), 16))
    env.globals.update(baseline_laws=BASELINE_LAWS)
    return env


@dataclass(frozen=True)
class Generated:
    files: dict            # name -> text
    tables: CoreTables
    report: dict


_PLANT_SECTIONS = ("material", "densities", "quadrature", "actuator", "dac", "simulation", "initial", "poling",
                   "plant")
_plant_contexts: dict = {}


def plant_context(cfg: Config) -> dict:
    """The plant's template values. They depend on the sections in _PLANT_SECTIONS only (not on the
    inverse model, the controller or the firmware), so configs that differ elsewhere (a sweep over
    the inverse model) share one, kept for the process's last few plants."""
    d = to_dict(cfg)
    key = json.dumps({s: d.get(s) for s in _PLANT_SECTIONS}, sort_keys=True)
    if key not in _plant_contexts:
        if len(_plant_contexts) >= 4:
            _plant_contexts.pop(next(iter(_plant_contexts)))
        _plant_contexts[key] = _plant_context(cfg)
    return _plant_contexts[key]


def _plant_context(cfg: Config) -> dict:
    from .science.hem180 import simulated_plant_model, template_values
    model = simulated_plant_model(cfg)
    init = prepared_state(model, cfg)
    slope, offset = switching_force_coefficients(cfg.material)
    n = model.nodes
    from .science.plant import TWO_PI, PlantConstants
    x = PlantConstants.of(cfg)
    extra = dict(x.__dict__, dynamic=int(x.dynamic), two_pi=TWO_PI,
                 slew_step=x.slew_step if x.slew_step != float("inf") else 1e300)
    return dict(x=extra, kernel=template_values(cfg, model), n=n.count, n_Fc=n.Fc_axis.size, n_EI=n.EI_axis.size, Fc=n.Fc, EI=n.E_I, weight=n.weight,
                init_plus=init.x_plus, init_minus=init.x_minus,
                dac_field=dac_field(cfg, np.arange(cfg.dac_codes)),
                slope=slope, offset=offset, gamma=cfg.material.gamma, tau=cfg.material.tau,
                h=cfg.simulation.h, a=cfg.a, b=cfg.b, strain=strain_coefficients(cfg.material),
                fp_max_iter=cfg.simulation.fixed_point_max_iter, fp_tol=cfg.simulation.fixed_point_tol)


def realtime_context(cfg: Config) -> dict:
    """Values of hemsmc_realtime.h: the control timer rate, [sensor], [realtime] and the reference."""
    import math
    period = cfg.simulation.h * cfg.simulation.control_period
    s, rt, r = cfg.sensor, cfg.realtime, target_sine(cfg)
    ctx = dict(rate_hz=max(1, int(round(1.0 / period))), buffer=rt.buffer, decimation=rt.decimation, table=rt.table,
               underrun_safe=int(rt.underrun == "safe"), link_loss_safe=int(rt.link_loss == "safe"),
               source_target=int(rt.reference == "target"), adc_bits=s.adc_bits, gain=s.gain, offset=s.offset,
               ref_kind=0, ref_offset=r.offset, ref_amplitude=r.amplitude, ref_omega=2 * math.pi * r.frequency,
               ref_frequency=r.frequency, ref_step=r.frequency * period, ref_rounding=0.0, ref_levels=[0.0],
               ref_rate_limit=0.0, ref_dwell=1.0, field_step_max=rt.field_rate_max * period)
    ref = cfg.reference
    if ref.kind == "triangle":          # the phase as the sine's, f T cycles a period
        ctx.update(ref_kind=1, ref_offset=ref.offset, ref_amplitude=ref.amplitude, ref_frequency=ref.frequency,
                   ref_omega=2 * math.pi * ref.frequency, ref_step=ref.frequency * period, ref_rounding=ref.rounding)
    elif ref.kind == "steps":           # the phase: the fraction of a dwell, T / dwell a period
        ctx.update(ref_kind=2, ref_offset=0.0, ref_amplitude=0.0, ref_frequency=0.0, ref_omega=0.0,
                   ref_step=period / ref.dwell, ref_levels=list(ref.levels), ref_rate_limit=ref.rate_limit or 0.0,
                   ref_dwell=ref.dwell)
    return ctx


def target_sine(cfg: Config):
    """The sine a target's example generates (and the real-time mode's 'target' source for a sine): the
    config's sine; for another kind a constant eps_d(0) (the real-time mode generates triangle and
    steps itself, realtime_context)."""
    import types
    r = cfg.reference
    if r.kind == "sine":
        return r
    from .science.reference import value
    return types.SimpleNamespace(offset=value(r, 0.0)[0], amplitude=0.0, frequency=0.0)


def generate(cfg: Config, plant: bool = True, tables: CoreTables | None = None,
             example: bool = False, vplant: bool = False, plant_cfg: Config | None = None,
             tables_loaded: bool = False) -> Generated:
    """All generated files for cfg (the core and the real-time constants; with `plant`, the host plant
    and closed loop; with `example`, hemsmc_example.c; with `vplant`, the MCU's virtual actuator,
    codegen/vplant.py). `plant_cfg`: the config of the plant and the virtual actuator when it is not
    cfg (Config.with_plant: the plant config's material, densities, actuator, ...); the core is cfg's.
    `tables_loaded`: for the host batch build, which loads the core's arrays from tables_blob: its
    hemsmc_tables.h declares them only (the literals are most of a sweep sample's rendering)."""
    real = cfg.firmware.real
    size = real_size(cfg)
    t = tables if tables is not None else choose_core_tables(cfg)
    h = cfg.hash()
    from hemsmc import __version__
    ctx = dict(version=__version__, cfg=cfg, hash=h, hash_bytes=[f"0x{h[i:i + 2]}" for i in range(0, 16, 2)], dac_bits=cfg.dac.bits,
               dac_codes=cfg.dac_codes, dac_mapping=cfg.dac.mapping, t=t, real=real, real_size=size,
               control_period=cfg.simulation.control_period,
               control_period_ns=int(round(cfg.simulation.h * cfg.simulation.control_period * 1e9)),
               safe_timeout_us=int(round(cfg.link.safe_timeout * 1e6)), reference=target_sine(cfg),
               tables_loaded=tables_loaded)
    names = CORE_FILES + REALTIME_FILES + (PLANT_FILES if plant else ()) + ((EXAMPLE_FILE,) if example else ())
    ctx["rt"] = realtime_context(cfg)
    if plant:
        ctx["p"] = plant_context(plant_cfg or cfg)
    if vplant:
        from . import vplant as vplant_mod
        # its tables take what the image's flash leaves them besides the core's tables and the code
        vt = vplant_mod.build_vplant_tables(plant_cfg or cfg, room=min(
            vplant_mod.VPLANT_FLASH_BYTES, vplant_mod.IMAGE_FLASH - vplant_mod.IMAGE_CODE - t.flash_bytes(size)))
        ctx.update(v=vt, vc=vt.core)
        names += vplant_mod.FILES
    env = environment(real)
    files = {name: env.get_template(name + ".j2").render(**ctx) for name in names}
    report = dict(config_hash=h, real=real, dac_bits=cfg.dac.bits, n_Fc=t.n_Fc, n_EI=t.n_EI,
                  n_nodes=t.n_nodes, ei_stride_levels=t.stride, n_grid=t.n_grid,
                  forward_error=t.forward_error, accuracy=cfg.firmware.accuracy,
                  study=[dict(n_Fc=n, n_EI=j, forward_error=e) for n, j, e in t.study],
                  map_pitch_codes=t.pitch, code_range=[t.code_lo, t.code_hi], start_code=t.start_code,
                  flash_bytes=t.flash_bytes(size), ram_bytes=t.ram_bytes(size),
                  max_trials=t.max_trials, search_window=t.window,
                  m4_update_instructions=t.update_instructions() if real == "float" else None)
    if plant_cfg is not None:
        report["plant_config_hash"] = plant_cfg.hash()
    if vplant:
        report["vplant"] = dict(n_Fc=vt.core.n_Fc, n_EI=vt.core.n_EI, forward_error=vt.core.forward_error,
                                accuracy=cfg.firmware.vplant_accuracy or cfg.firmware.accuracy,
                                flash_bytes=vt.flash_bytes(size))
    return Generated(files, t, report)


PREFIX = "hemsmc"
PREFIX_PATTERN = re.compile(r"[a-z][a-z0-9_]{0,23}")
_NAMES = re.compile(r"\b(hemsmc|HEMSMC)_")


def check_prefix(prefix: str) -> None:
    """ValueError unless `prefix` can start the generated names."""
    if not PREFIX_PATTERN.fullmatch(prefix):
        raise ValueError(f"{prefix!r}: a C identifier of lowercase letters, digits and '_', starting with a "
                         f"letter, 1-24 characters")


def with_prefix(gen: Generated, prefix: str) -> Generated:
    """gen with every generated name under `prefix` instead of hemsmc: files (hemsmc_core.c ->
    PREFIX_core.c), functions and types (hemsmc_update -> PREFIX_update) and macros (HEMSMC_N_NODES
    -> PREFIX_N_NODES, include guards), so that cores of two configs link into one image and their
    headers meet in one translation unit. The text is otherwise the same, byte for byte."""
    check_prefix(prefix)
    if prefix == PREFIX:
        return gen
    def rename(text: str) -> str:
        return _NAMES.sub(lambda m: (prefix if m.group(1) == "hemsmc" else prefix.upper()) + "_", text)
    return Generated({rename(name): rename(text) for name, text in gen.files.items()}, gen.tables,
                     dict(gen.report, prefix=prefix))


TABLES_BLOB = "hemsmc_tables.bin"


def tables_blob(t: CoreTables, real: str) -> bytes:
    """The core's arrays, start code and the law's gains as the host batch process loads them
    (hemsmc_tables.h under HEMSMC_TABLES_LOADED): maps, the nodes' weighted affine terms, E_I offsets
    (int16), the weighted initial x+ and x- in the core's real type, the start code (uint16), then lambda, eta, e_max, disturbance_gain and, for
    a baseline law, kp, ki T, kd T, the derivative's pole; little-endian, in this order; each value the
    one its C literal in hemsmc_tables.h has (float: to_float32, as c_float_array; double: exact)."""
    def reals(v):
        return (to_float32(v).astype("<f4") if real == "float" else np.asarray(v, dtype="<f8")).tobytes()
    law = t.law
    gains = [law.lam, law.eta, law.e_max, law.disturbance_gain]
    if law.law in BASELINE_LAWS:
        gains += [law.kp, law.ki_t, law.kd_t, law.d_pole]
    return b"".join([reals(t.core_maps), reals(t.core_consts), np.asarray(t.ei_offsets, dtype="<i2").tobytes(),
                     *(reals(x) for x in t.core_init), np.uint16(t.start_code).astype("<u2").tobytes(),
                     reals(np.array(gains, dtype=float))])


def write(gen: Generated, out_dir: Path) -> list[Path]:
    """Write every file of gen and its report (hemsmc_report.json, or PREFIX_report.json under
    with_prefix); returns the paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in gen.files.items():
        path = out_dir / name
        path.write_text(text)
        paths.append(path)
    report = out_dir / f"{gen.report.get('prefix', PREFIX)}_report.json"
    report.write_text(json.dumps(gen.report, indent=2) + "\n")
    return paths + [report]
