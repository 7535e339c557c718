"""The paper's experiment (section 4), end to end, with a report.

1. Both cases in the paper's scheme, e_max calibrated by the paper's procedure
   (starting from the paper's value).
2. Both cases in the causal sampled scheme, with law (21) and with the
   discrete law designed for that loop.
3. The DAC floor: the first case's sampled loop with the discrete law for each
   variant of FLOOR_STUDY (DAC widths m, ...), against half a DAC level and half
   a period of reference motion.
4. Against the baselines (CompareStep): a short `hemsmc compare` (the command
   line's default: configs/compare_short.toml on fast12_case1, the discrete SMC,
   a tuned PI, the inverse alone and the inverse under a tuned PI, on four
   references) into compare/, its table quoted in the report. Without dask (the [sweep] extra) it is
   skipped, in one line that says so.

Every run writes its own directory (log.csv, metrics.json, figures); a run asked
for twice (the floor at the config's m is the first case's discrete run) is
computed once and referenced. summary.json holds the numbers, summary.md (and
summary.html, figures inlined) the report, results.md the tables README quotes.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Callable

from hemsmc.codegen.config import SHIPPED_DIR, Config, ConfigError, load

from .calibrate import calibrate_e_max
from .inputs import check_out_dir
from .log import dac_half_level_strain, read_metrics
from .plots import plot_run
from .progress import phase
from .report import overview, readme, summary as summary_doc
from .report.text import run_line
from .run import run_to_dir
from .signals import Terminated

HOST_FLASH_BUDGET = 64 << 20
ROW_KEYS = ("case", "engine", "scheme", "law", "dac_bits", "control_rate_hz", "e_max", "real", "core_n_Fc",
            "core_n_EI", "max_rel_err_settled", "rms_rel_err", "max_abs_inv_err_settled", "max_abs_err_settled",
            "e_max_bound_held", "inv_err_bound_ratio", "settle_time", "fixed_point_cycles",
            "fixed_point_cap_hits", "control_updates", "wall_s")


@dataclasses.dataclass(frozen=True)
class CompareStep:
    """The experiment's comparison: `hemsmc compare --config base --spec spec --workers workers` into
    OUT/compare (native runs, whatever the experiment's engine; --set applies to its base too)."""
    base: Path
    spec: Path
    workers: int = 2


@dataclasses.dataclass(frozen=True)
class FloorVariant:
    """One row of the floor study: the base run (case 1, sampled, discrete law) with `sections` replaced."""
    label: str                  # names the row, e.g. "m = 8"
    name: str                   # its run directory
    sections: dict              # section -> {key: value}, as for Config.replace


# 10 kHz: control period 0.1 ms, 5 plant steps of 20 us (enough, see configs/fast12_case1.toml);
# a variant that changes h without giving steps keeps the base run's duration
FAST_SIMULATION = dict(h=2e-5, control_period=5)


FAST_BITS = 16        # the 16-bit DAC at 10 kHz is a row of every floor study
# 25 kHz (configs/fast16_case1.toml): control period 40 us, 2 plant steps of 20 us, the core's search
# bounded to two passes on 6 x 17 nodes (the update within 6,720 instructions, 40 us at 168 MHz)
RATE25_SIMULATION = dict(h=2e-5, control_period=2)
RATE25_FIRMWARE = dict(search_window=1, accuracy=2e-3)


def floor_study(floor_bits=(6, 8, 10, 12)) -> list[FloorVariant]:
    """The floor study's rows: one per DAC width (append variants for other control rates etc.),
    then at 10 kHz the widest and m = 16, and m = 16 at 25 kHz with the bounded search."""
    rows = [FloorVariant(f"m = {bits}", f"floor_m{bits}", dict(dac=dict(bits=bits))) for bits in floor_bits]
    return rows + [FloorVariant(f"m = {bits}, 10 kHz", f"floor_m{bits}_10kHz",
                                dict(dac=dict(bits=bits), simulation=FAST_SIMULATION))
                   for bits in sorted({max(floor_bits), FAST_BITS})] + [
        FloorVariant(f"m = {FAST_BITS}, 25 kHz", f"floor_m{FAST_BITS}_25kHz",
                     dict(dac=dict(bits=FAST_BITS), simulation=RATE25_SIMULATION, firmware=RATE25_FIRMWARE))]


def reference_motion_floor(cfg: Config) -> float:
    """Half the reference's largest motion over one held period, A w T / 2 for a sine (strain)."""
    from hemsmc.codegen.science.reference import max_rate
    r, sim = cfg.reference, cfg.simulation
    if r.kind == "sine":
        return 0.5 * r.amplitude * 2 * math.pi * r.frequency * sim.h * sim.control_period
    return 0.5 * max_rate(r) * sim.h * sim.control_period


def predicted_floor(cfg: Config) -> float:
    return dac_half_level_strain(cfg) + reference_motion_floor(cfg)


def run_experiment(case_configs: dict[str, Path], out: Path, engine,
                   floor_bits=(6, 8, 10, 12), overrides: list[str] | None = None,
                   report: Callable[[str], None] = print, floor: list[FloorVariant] | None = None,
                   html: bool = True, compare: CompareStep | None = None) -> dict:
    out = Path(out)
    variants = floor if floor is not None else floor_study(floor_bits)
    _check_inputs(case_configs, out, variants, overrides, compare)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"engine": engine.name, "cases": {}, "runs": {}, "calibration": {}, "floor": []}
    try:
        return _experiment(summary, case_configs, out, engine, variants, overrides, report, html, compare)
    except (KeyboardInterrupt, Terminated) as exc:
        exc.add_note(f"no report written; runs finished in {out}: {', '.join(summary['runs']) or 'none'}")
        raise


def _experiment(summary, case_configs, out, engine, variants, overrides, report, html, compare) -> dict:
    done: dict[tuple, str] = {}          # run identity -> directory name of the run computed for it

    def record(name: str, cfg: Config, scheme: str, case: str, part: str = "cases", heading: str = "") -> str:
        """Run cfg (or find the run already made of it); returns the directory name that holds it."""
        key = _identity(cfg, scheme)
        heading = heading or f"== {name}"
        if key in done:
            report(f"{heading}: the same run as {done[key]}, not computed again")
            return done[key]
        report(heading)
        m = run_to_dir(cfg, engine, out / name, scheme, case=case)
        summary["runs"][name] = dict(_row(m), part=part)
        report("   " + run_line(m))
        done[key] = name
        return name

    summary["provenance"] = summary_doc.provenance({c: load(p, overrides).hash() for c, p in case_configs.items()})
    cases = {}
    for case, path in case_configs.items():
        cfg = load(path, overrides)
        summary["cases"][case] = _config_label(path)
        report(f"== {case}_paper: calibrating e_max from {cfg.controller.e_max:g}")
        cal = calibrate_e_max(cfg, engine, out / f"{case}_paper", "paper", report=report, case=case)
        summary["calibration"][case] = {k: v for k, v in cal.items() if k not in ("metrics", "config")}
        summary["runs"][f"{case}_paper"] = dict(_row(cal["metrics"]), part="cases")  # the last calibration run
        with phase(f"figures of {case}_paper"):
            plot_run(out / f"{case}_paper")
        report("   " + run_line(cal["metrics"]))
        done[_identity(cal["config"], "paper")] = f"{case}_paper"
        tuned = _with(cfg, controller=dict(e_max=cal["e_max"]))
        record(f"{case}_sampled_law21", tuned, "sampled", case)
        cases[case] = _with(tuned, controller=dict(law="discrete"))
        record(f"{case}_sampled_discrete", cases[case], "sampled", case)

    first = next(iter(case_configs))
    for variant in variants:
        cfg = _floor_config(cases[first], variant)
        name = record(variant.name, cfg, "sampled", first, part="floor",
                      heading=f"== floor {variant.label} ({variant.name}: {first}, sampled, discrete law)")
        m = read_metrics(out / name / "metrics.json")
        row = dict(label=variant.label, run=name, case=first, bits=cfg.dac.bits,
                   control_rate_hz=m["control_rate_hz"], max_abs_err_settled=m["max_abs_err_settled"],
                   half_level=dac_half_level_strain(cfg), half_period_motion=reference_motion_floor(cfg),
                   floor=predicted_floor(cfg), max_rel_err_settled=m["max_rel_err_settled"],
                   rms_rel_err=m["rms_rel_err"], e_max=m["e_max"])
        row["ratio_to_floor"] = row["max_abs_err_settled"] / row["floor"]
        summary["floor"].append(row)
        report(f"   max|eps - eps_d| settled = {row['max_abs_err_settled']:.3g} against the floor "
               f"{row['floor']:.3g} (x{row['ratio_to_floor']:.2f})")

    if compare is not None:
        from .sweep.run import has_dask
        if has_dask():
            summary["compare"] = _compare(compare, overrides, out / "compare", report)
        else:
            report("== comparison skipped: it runs on dask, the [sweep] extra: pip install 'hemsmc[sweep]'")

    with phase("overview figures and report"):
        summary["overview"] = overview.draw(summary, out)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        doc = summary_doc.document(summary, out)
        (out / "summary.md").write_text(doc.markdown())
        if html:
            (out / "summary.html").write_text(doc.html(out))
        (out / "results.md").write_text(readme.tables(summary, readme.out_label(out)))
    return summary


def _compare(step: CompareStep, overrides, out: Path, report) -> dict:
    """Run the comparison into `out`; returns what the report quotes (tables, standing against the PI,
    tuned gains, the directory relative to the experiment's)."""
    import io
    from hemsmc.codegen import config as C
    from .sweep import compare as CP
    from .sweep import compare_report as CR
    report(f"== comparison: {_config_label(step.base)} with spec {_config_label(step.spec)} "
           f"(hemsmc compare, {step.workers} worker(s)) -> {out.name}/")
    lines = io.StringIO()
    counts = CP.run_compare(step.base, overrides, step.spec, out, workers=step.workers, stream=lines)
    for line in lines.getvalue().splitlines():
        report("   " + line)
    base_raw = C.to_dict(load(step.base, overrides))
    spec = CP.load(step.spec, base_raw)
    tuned = json.loads((out / "compare.json").read_text())["tuned"]
    by = CR.cells(out)
    lo, hi, stand = CR.against_pi(by, base_raw, spec)
    first_plant = next(iter(spec.plants))
    report(f"   {counts['ok']} runs ok, {counts['failed']} failed"
           + "".join(f"; {s['reference']}: {s['law']} {100 * s['rms']:.3f} % rms against the PI's "
                     f"{100 * s['pi_rms']:.3f} % (x{s['ratio']:.2f})" for s in stand if s["plant"] == first_plant))
    return dict(base=_config_label(step.base), spec=_config_label(step.spec), dir=out.name, counts=counts,
                tables=CR.tables(by, spec), against_pi=stand, lowest_rate=lo, highest_rate=hi, tuned=tuned,
                figures=[p.name for p in sorted(out.glob("compare_*.png"))])


def _floor_config(base: Config, variant: FloorVariant) -> Config:
    sections, sim0 = dict(variant.sections), base.simulation
    sim = dict(sections.get("simulation", {}))
    if "h" in sim and "steps" not in sim:        # keep the base run's duration
        n = sim.get("control_period", sim0.control_period)
        sections["simulation"] = dict(sim, steps=max(n, round(sim0.steps * sim0.h / sim["h"] / n) * n))
    cfg = _with(base, **sections)
    if cfg.dac.bits > base.dac.bits:
        # a host study: wide DACs need larger period-map tables than an MCU budget allows
        cfg = _with(cfg, firmware=dict(flash_budget=max(cfg.firmware.flash_budget, HOST_FLASH_BUDGET)))
    return cfg


def _check_inputs(case_configs: dict[str, Path], out: Path, variants: list[FloorVariant], overrides,
                  compare: CompareStep | None = None) -> None:
    """Everything the experiment will run, validated before the first run: the output directory,
    each case's config, each floor variant (ConfigError naming the variant), the comparison's base
    config and spec."""
    check_out_dir(out)
    if not case_configs:
        raise ConfigError("experiment: no case to run")
    for path in case_configs.values():
        load(path, overrides)
    base = _with(load(next(iter(case_configs.values())), overrides), controller=dict(law="discrete"))
    for variant in variants:
        try:
            _floor_config(base, variant)
        except (ConfigError, TypeError) as exc:
            raise ConfigError(f"floor {variant.label} ({variant.name}): {exc}") from None
    if compare is not None:
        from hemsmc.codegen import config as C
        from .sweep import compare as CP
        if compare.workers < 1:
            raise ConfigError(f"experiment --workers {compare.workers}: must be >= 1")
        CP.load(compare.spec, C.to_dict(load(compare.base, overrides)))


def _config_label(path) -> str:
    """A shipped config by its name (as --config takes it), any other by its path."""
    path = Path(path)
    return path.stem if path.parent.resolve() == SHIPPED_DIR.resolve() else str(path)


def _with(cfg: Config, **sections) -> Config:
    return cfg.replace(**{name: dataclasses.replace(getattr(cfg, name), **values)
                          for name, values in sections.items()})


def _identity(cfg: Config, scheme: str) -> tuple:
    """What decides a run's result: the config with its flash budget (a refusal limit only) set aside."""
    return _with(cfg, firmware=dict(flash_budget=HOST_FLASH_BUDGET)).hash(), scheme


def _row(m: dict) -> dict:
    return {k: m.get(k) for k in ROW_KEYS}
