"""e_max calibration, the paper's procedure automated.

Run with a guess of e_max, measure b * max|e| over the whole run, and run again
with that value (plus a margin) until the measured bound is under the e_max the
run used. Every iteration is reported; out_dir keeps the last run (log and metrics).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

from hemsmc.codegen.config import Config

from .report.text import percent
from .run import run_to_dir


def calibrate_e_max(cfg: Config, engine, out_dir: Path,
                    scheme: str | None = None, margin: float = 0.02, max_iter: int = 10,
                    start: float | None = None, report: Callable[[str], None] = print,
                    case: str = "") -> dict:
    """Returns converged, e_max, margin, iterations, and the last run's metrics and config."""
    e_max = cfg.controller.e_max if start is None else start
    iterations = []
    for i in range(1, max_iter + 1):
        trial = cfg.replace(controller=dataclasses.replace(cfg.controller, e_max=e_max))
        metrics = run_to_dir(trial, engine, out_dir, scheme, figures=False, case=case)
        measured = trial.b * metrics["max_abs_inv_err"]
        held = measured <= e_max
        iterations.append(dict(iteration=i, e_max=e_max, measured_b_max_e=measured, held=held,
                               max_abs_inv_err=metrics["max_abs_inv_err"],
                               max_rel_err_settled=metrics["max_rel_err_settled"]))
        report(f"iteration {i}: e_max = {e_max:.6g}, measured b*max|e| = {measured:.6g} "
               f"({'held' if held else 'exceeded'}), max rel err settled {percent(metrics['max_rel_err_settled'])}")
        if held:
            break
        e_max = measured * (1.0 + margin)
    return dict(converged=iterations[-1]["held"], e_max=iterations[-1]["e_max"], margin=margin,
                iterations=iterations, metrics=metrics, config=trial)
