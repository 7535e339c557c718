"""The paper's experiment (section 4), end to end, with a metrics summary.

1. Both cases in the paper's scheme, e_max calibrated by the paper's procedure
   (starting from the paper's value).
2. Both cases in the causal sampled scheme, with law (21) and with the
   discrete law designed for that loop.
3. The DAC floor: the sampled loop with the discrete law for several DAC widths m,
   against half a DAC level and half a period of reference motion.

Every run writes its own directory (log.csv, metrics.json, figures);
summary.json and summary.md collect the numbers.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Callable

from hemsmc.codegen.config import Config, load

from .calibrate import calibrate_e_max
from .log import dac_half_level_strain
from .plots import plot_run
from .run import run_to_dir

HOST_FLASH_BUDGET = 64 << 20


def reference_motion_floor(cfg: Config) -> float:
    """Half the reference's largest motion over one held period, A w T / 2 (strain)."""
    r, sim = cfg.reference, cfg.simulation
    return 0.5 * r.amplitude * 2 * math.pi * r.frequency * sim.h * sim.control_period


def run_experiment(case_configs: dict[str, Path], out: Path, engine,
                   floor_bits=(6, 8, 10, 12), overrides: list[str] | None = None,
                   report: Callable[[str], None] = print) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"runs": {}, "calibration": {}, "floor": []}

    def record(name: str, cfg: Config, scheme: str) -> dict:
        report(f"== {name}")
        m = run_to_dir(cfg, engine, out / name, scheme)
        summary["runs"][name] = _row(m)
        report(_line(m))
        return m

    for case, path in case_configs.items():
        cfg = load(path, overrides)
        report(f"== {case}_paper: calibrating e_max from {cfg.controller.e_max:g}")
        cal = calibrate_e_max(cfg, engine, out / f"{case}_paper", "paper", report=report)
        summary["calibration"][case] = {k: v for k, v in cal.items() if k != "metrics"}
        summary["runs"][f"{case}_paper"] = _row(cal["metrics"])      # the last calibration run
        plot_run(out / f"{case}_paper")
        report(_line(cal["metrics"]))
        tuned = _with(cfg, controller=dict(e_max=cal["e_max"]))
        record(f"{case}_sampled_law21", tuned, "sampled")
        record(f"{case}_sampled_discrete", _with(tuned, controller=dict(law="discrete")), "sampled")

    first = load(next(iter(case_configs.values())), overrides)
    for bits in floor_bits:
        # a host study: wide DACs need larger period-map tables than an MCU budget allows
        cfg = _with(first, controller=dict(law="discrete"), dac=dict(bits=bits),
                    firmware=dict(flash_budget=max(first.firmware.flash_budget, HOST_FLASH_BUDGET)))
        m = run_to_dir(cfg, engine, out / f"floor_m{bits}", "sampled")
        floor = dac_half_level_strain(cfg) + reference_motion_floor(cfg)
        row = dict(bits=bits, max_abs_err_settled=m["max_abs_err_settled"],
                   half_level=dac_half_level_strain(cfg), half_period_motion=reference_motion_floor(cfg),
                   floor=floor, ratio_to_floor=m["max_abs_err_settled"] / floor,
                   max_rel_err_settled=m["max_rel_err_settled"], rms_rel_err=m["rms_rel_err"])
        summary["floor"].append(row)
        report(f"== floor m={bits}: max|eps-eps_d| = {row['max_abs_err_settled']:.3g} vs floor "
               f"{floor:.3g} (x{row['ratio_to_floor']:.2f})")

    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(summary_markdown(summary))
    return summary


def _with(cfg: Config, **sections) -> Config:
    return cfg.replace(**{name: dataclasses.replace(getattr(cfg, name), **values)
                          for name, values in sections.items()})


_ROW_KEYS = ("engine", "scheme", "law", "e_max", "max_rel_err_settled", "rms_rel_err",
             "max_abs_inv_err_settled", "e_max_bound_held", "fixed_point_cycles", "fixed_point_cap_hits",
             "wall_s")


def _row(m: dict) -> dict:
    return {k: m.get(k) for k in _ROW_KEYS}


def _line(m: dict) -> str:
    return (f"   max rel err settled {m['max_rel_err_settled']:.4f}, rms {m['rms_rel_err']:.4f}, "
            f"max|e| settled {m['max_abs_inv_err_settled']:.3g}, bound held {m['e_max_bound_held']}, "
            f"{m['wall_s']:.2f} s ({m['engine']})")


def summary_markdown(summary: dict) -> str:
    lines = ["# hemsmc experiment summary", "", "## Runs", "",
             "| run | engine | scheme | law | e_max | max rel err (settled) | rms rel err | "
             "max abs inv err (settled) | b·max abs e ≤ e_max | fixed-point cycles / cap hits | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in summary["runs"].items():
        lines.append(f"| {name} | {r['engine']} | {r['scheme']} | {r['law']} | {r['e_max']:.5g} | "
                     f"{100 * r['max_rel_err_settled']:.2f} % | {100 * r['rms_rel_err']:.2f} % | "
                     f"{r['max_abs_inv_err_settled']:.3g} | {r['e_max_bound_held']} | "
                     f"{r['fixed_point_cycles']} / {r['fixed_point_cap_hits']} | {r['wall_s']:.2f} |")
    lines += ["", "## e_max calibration (paper scheme)", ""]
    for case, cal in summary["calibration"].items():
        steps = ", ".join(f"{it['e_max']:.5g} → {it['measured_b_max_e']:.5g}" for it in cal["iterations"])
        lines.append(f"- {case}: e_max = {cal['e_max']:.5g} after {len(cal['iterations'])} run(s) "
                     f"(used → measured b·max|e|: {steps})")
    lines += ["", "## Tracking against the physical floor (sampled loop, discrete law, case 1; "
              "flash budget lifted for wide DACs)", "",
              "| m | max abs err (settled) | half DAC level | half period of motion | floor | ratio | "
              "max rel err | rms rel err |", "|---|---|---|---|---|---|---|---|"]
    for r in summary["floor"]:
        lines.append(f"| {r['bits']} | {r['max_abs_err_settled']:.3g} | {r['half_level']:.3g} | "
                     f"{r['half_period_motion']:.3g} | {r['floor']:.3g} | {r['ratio_to_floor']:.2f} | "
                     f"{100 * r['max_rel_err_settled']:.2f} % | {100 * r['rms_rel_err']:.2f} % |")
    return "\n".join(lines) + "\n"
