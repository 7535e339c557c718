"""Tune a baseline's PI gains (``hemsmc tune``): the gains that minimise the settled rms tracking error
on the config's reference in simulation, under a robustness constraint.

The constraint, as a control engineer would set it: with the loop's small-signal gain 30 % low and
30 % high the loop stays stable (no saturation, the error below the reference's range) and its error
within 1.5 times the nominal error, times 1 / gain below 1 (a loop with a third less gain tracks a slow
reference with about 1 / 0.7 of the error, which is no instability: the constraint allows that and
1.5 times more; taken as a plain 1.5 it would bind on every gain and detune the loop for the wrong
reason). The loop gain is varied by the PI's gains (x0.7 and x1.3 on the
nominal plant): for the small-signal loop that is the plant's gain +-30 %, without the stroke the
reference needs (case 1's reference spans nearly the whole stroke of its field range: with plant.gain
= 0.7 no controller reaches its peaks, every gain saturates).

The search, over kp (dimensionless) and ki T (the integral gain per control period; the
sampled loop on this nearly static plant is deadbeat near ki T = d+ / local slope):
1. a grid, ki T geometric over [0.02, 6] x kp in {0, 0.3, 0.6, 1}, on the nominal plant;
2. the grid's points by nominal error, each checked on the +-30 % plants until one holds;
3. a pattern search from there (ki T x/÷ a factor, kp +- a step; a move is kept when it lowers the
   nominal error and holds the constraint), the steps halved until they are small.
Every run is recorded (tune_report.json says what was tried). The derivative is not tuned (kd = 0).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from hemsmc.codegen import config as C
from hemsmc.codegen.config import Config, ConfigError

ROBUST_GAINS = (0.7, 1.3)
ROBUST_FACTOR = 1.5
GRID_KIT = tuple(0.02 * 300 ** (i / 10) for i in range(11))   # 0.02 .. 6, geometric
GRID_KP = (0.0, 0.3, 0.6, 1.0)
KP_MAX = 1e3
LAWS = ("pi", "pi_feedforward")


@dataclass
class Trial:
    kp: float
    ki_t: float
    loop_gain: float           # the gains' factor: 1 nominal, 0.7 and 1.3 for the constraint
    rms: float                 # settled rms error, fraction of the reference's range
    max: float
    status: str                # ok, saturated, unstable
    stage: str

    @property
    def stable(self) -> bool:
        return self.status == "ok"


@dataclass
class Search:
    """The search's state: every trial, by (kp, ki T, loop gain)."""
    evaluate: Callable[[float, float, float], tuple[float, float, str]]
    trials: dict = field(default_factory=dict)
    log: Callable[[str], None] = lambda s: None

    def run(self, kp: float, ki_t: float, gain: float, stage: str) -> Trial:
        key = (round(kp, 12), round(ki_t, 12), gain)
        if key not in self.trials:
            rms, mx, status = self.evaluate(kp, ki_t, gain)
            if not math.isfinite(rms):
                status = "unstable"
            self.trials[key] = Trial(kp, ki_t, gain, rms, mx, status, stage)
            self.log(f"tune: {stage}: kp {kp:.4g}, ki T {ki_t:.4g}, loop gain x{gain:g}: rms {100 * rms:.4g} % "
                     f"({status})")
        return self.trials[key]

    def robust(self, kp: float, ki_t: float, stage: str) -> bool:
        nominal = self.run(kp, ki_t, 1.0, stage)
        if not nominal.stable:
            return False
        for g in ROBUST_GAINS:
            t = self.run(kp, ki_t, g, stage)
            if not t.stable or t.rms > ROBUST_FACTOR * max(1.0, 1.0 / g) * nominal.rms:
                return False
        return True


def search(evaluate, log=lambda s: None, grid_kit=GRID_KIT, grid_kp=GRID_KP, min_factor: float = 1.02,
           min_kp_step: float = 0.01) -> tuple[Trial | None, Search]:
    """The robust gains of least nominal error (None if no grid point holds the constraint)."""
    s = Search(evaluate, log=log)
    grid = [s.run(kp, kit, 1.0, "grid") for kit in grid_kit for kp in grid_kp]
    best = None
    for t in sorted((t for t in grid if t.stable), key=lambda t: t.rms):
        if s.robust(t.kp, t.ki_t, "robustness"):
            best = t
            break
    if best is None:
        return None, s
    factor, kp_step = 1.5, 0.2
    while factor > min_factor or kp_step > min_kp_step:
        moved = False
        for kp, kit in ((best.kp, best.ki_t * factor), (best.kp, best.ki_t / factor),
                        (best.kp + kp_step, best.ki_t), (best.kp - kp_step, best.ki_t)):
            if kp < 0 or kp > KP_MAX:
                continue
            t = s.run(kp, kit, 1.0, "refine")
            if t.stable and t.rms < best.rms and s.robust(kp, kit, "refine"):
                best, moved = t, True
                break
        if not moved:
            factor, kp_step = math.sqrt(factor), kp_step / 2
    return best, s


def config_with(cfg: Config, law: str, kp: float, ki: float) -> Config:
    raw = C.to_dict(cfg)
    raw["controller"].update(law=law, kp=kp, ki=ki, kd=0.0, derivative_filter=0.0)
    return C.from_dict(raw)


def native_evaluator(cfg: Config, law: str, cache: Path | None = None, plant=None):
    """(kp, ki T, loop gain) -> (settled rms and max error as fractions of the range, status), by a run
    of the native build (the generated C) in the sampled scheme, the gains times the loop gain."""
    from .log import loop_status
    from .sweep.sample import native_metrics
    period = cfg.simulation.h * cfg.simulation.control_period

    from .link.session import TargetLost

    def evaluate(kp: float, ki_t: float, gain: float):
        c = config_with(cfg, law, kp * gain, ki_t * gain / period)
        try:
            m, _ = native_metrics(c, "sampled", cache, plant)
        except TargetLost:            # the host's load stalled the batch process past the link timeout:
            evaluate.lost += 1        # once more (counted in the report), a second loss ends the tune
            m, _ = native_metrics(c, "sampled", cache, plant)
        return m["rms_range_err_settled"], m["max_range_err_settled"], loop_status(m)
    evaluate.lost = 0
    return evaluate


def tune(cfg: Config, law: str, out: Path, cache: Path | None = None, log=print, plant=None) -> dict:
    """Tune, write out/tuned.toml (a complete config) and out/tune_report.json; returns the report.
    `plant`: a PlantSpec (host/engines.py, --plant): the runs' plant, not cfg's model."""
    if law not in LAWS:
        raise ConfigError(f"--law {law}: must be one of {', '.join(LAWS)}")
    from .inputs import check_out_dir, output_dir
    out = Path(out)
    check_out_dir(out)
    period = cfg.simulation.h * cfg.simulation.control_period
    start = time.perf_counter()
    evaluate = native_evaluator(cfg, law, cache) if plant is None else native_evaluator(cfg, law, cache, plant)
    best, s = search(evaluate, log=log)
    wall = time.perf_counter() - start
    report = dict(law=law, base_config_hash=cfg.hash(), reference_kind=cfg.reference.kind,
                  control_rate_hz=1.0 / period, objective="settled rms error, fraction of the reference's range",
                  constraint=dict(loop_gains=list(ROBUST_GAINS), within=ROBUST_FACTOR,
                                  text="stable, unsaturated and within 1.5x max(1, 1/g) of the nominal error with "
                                       "the loop's small-signal gain g 30 % low and 30 % high (the PI's gains "
                                       "x0.7, x1.3)"),
                  derivative="not tuned (kd = 0)", engine="native", scheme="sampled", wall_s=wall,
                  runs=len(s.trials), runs_lost_and_rerun=getattr(evaluate, "lost", 0), found=best is not None,
                  trials=[dict(t.__dict__) for t in s.trials.values()])
    if plant is not None:
        report["plant_config_hash"] = plant.config.hash()
    if best is not None:
        tuned = config_with(cfg, law, best.kp, best.ki_t / period)
        robust = {g: s.trials[(round(best.kp, 12), round(best.ki_t, 12), g)] for g in ROBUST_GAINS}
        report.update(kp=best.kp, ki=best.ki_t / period, ki_t=best.ki_t, rms_range_err_settled=best.rms,
                      max_range_err_settled=best.max,
                      robust={str(g): dict(rms=t.rms, max=t.max, status=t.status) for g, t in robust.items()},
                      tuned_config_hash=tuned.hash())
    with output_dir(out) as wrote:
        out.mkdir(parents=True, exist_ok=True)
        if best is not None:
            (out / "tuned.toml").write_text(C.to_toml(tuned, f"{law} tuned by hemsmc tune (kp {best.kp:.4g}, ki "
                                                              f"{best.ki_t / period:.4g} 1/s) from config "
                                                              f"{cfg.hash()[:12]}; see tune_report.json"))
        (out / "tune_report.json").write_text(json.dumps(report, indent=2) + "\n")
        wrote()
    return report
