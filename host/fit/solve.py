"""The optimiser: scipy.optimize.least_squares (trust-region reflective) from several starts.

Start 1 is the config's values; the others are drawn (seeded) around it: a factor in [1/1.5, 1.5] for
log-scale keys, +-30 % of the magnitude for linear ones, inside the bounds. The best cost wins.
Stopping: a relative change of the cost or of the step below 1e-6 (the cost is about half the number of
residuals at the noise level, so a statistically meaningful change is about 1e-4 of it; a flat,
poorly determined direction would otherwise keep the optimiser wandering).
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np
try:
    from scipy.optimize import least_squares
except ImportError:                      # the [fit] extra is not installed
    least_squares = None


def require_scipy() -> None:
    """FitInputError in one line when the optimiser is not installed."""
    if least_squares is None:
        from . import FitInputError
        raise FitInputError("fitting needs scipy, the [fit] extra: pip install 'hemsmc[fit]'")

from .objective import Objective


def draw_starts(objective: Objective, z0: np.ndarray, count: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    lo = np.array([p.z_bounds[0] for p in objective.params])
    hi = np.array([p.z_bounds[1] for p in objective.params])
    starts = [z0]
    for _ in range(count - 1):
        z = np.array([zi + rng.uniform(-np.log(1.5), np.log(1.5)) if p.log
                      else zi + rng.uniform(-0.3, 0.3) * max(abs(zi), t)
                      for p, zi, t in zip(objective.params, z0, objective.typical)])
        span = hi - lo
        margin = np.where(np.isfinite(span), 1e-6 * span, 0.0)
        starts.append(np.clip(z, lo + margin, hi - margin))
    return starts


def polish(objective: Objective, z0: np.ndarray, max_nfev: int, report: Callable[[str], None] = print):
    """A few least-squares iterations from z0 (on the config's own quadrature): removes the bias of the
    coarse quadrature of the fit."""
    lo = np.array([p.z_bounds[0] for p in objective.params])
    hi = np.array([p.z_bounds[1] for p in objective.params])
    t0 = time.perf_counter()

    def progress(z, r):
        report(f"polish at {objective.n_Fc} x {objective.n_EI} nodes: cost {0.5 * float(r @ r):.6g}; "
               f"{time.perf_counter() - t0:.1f} s")

    objective.on_jacobian = progress
    res = least_squares(objective.residuals, np.clip(z0, lo, hi), jac=objective.jacobian, bounds=(lo, hi),
                        method="trf", x_scale="jac", max_nfev=max_nfev, xtol=1e-6, ftol=1e-6, gtol=1e-8)
    objective.on_jacobian = None
    return res


def fit(objective: Objective, z0: np.ndarray, starts: int = 1, seed: int = 0, max_nfev: int = 100,
        report: Callable[[str], None] = print) -> dict:
    """Run least_squares from each start; returns the best result and one summary per start."""
    lo = np.array([p.z_bounds[0] for p in objective.params])
    hi = np.array([p.z_bounds[1] for p in objective.params])
    runs, best = [], None
    for i, zs in enumerate(draw_starts(objective, np.asarray(z0, dtype=float), starts, seed), 1):
        t0 = time.perf_counter()
        counter = {"iter": 0}

        def progress(z, r, i=i, counter=counter):
            counter["iter"] += 1
            values = ", ".join(f"{p.key.split('.', 1)[1]}={p.from_z(v):.5g}" for p, v in zip(objective.params, z))
            report(f"fit start {i}/{starts} iteration {counter['iter']}: cost {0.5 * float(r @ r):.6g}, "
                   f"rms {np.sqrt(np.mean(r * r)):.4g}; {values}; {time.perf_counter() - t0:.1f} s")

        objective.on_jacobian = progress
        res = least_squares(objective.residuals, zs, jac=objective.jacobian, bounds=(lo, hi), method="trf",
                            x_scale="jac", max_nfev=max_nfev, xtol=1e-6, ftol=1e-6, gtol=1e-8)
        objective.on_jacobian = None
        run = dict(start=[p.from_z(z) for p, z in zip(objective.params, zs)],
                   values=[p.from_z(z) for p, z in zip(objective.params, res.x)],
                   cost=float(res.cost), nfev=int(res.nfev), njev=int(res.njev or 0), status=int(res.status),
                   message=str(res.message), wall_s=time.perf_counter() - t0)
        report(f"fit start {i}/{starts}: cost {res.cost:.6g} after {res.nfev} evaluations ({res.message})")
        runs.append(run)
        if best is None or res.cost < best.cost:
            best = res
    return dict(result=best, runs=runs)
