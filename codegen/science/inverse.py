"""Approximate hysteresis inverse by bisection over the DAC levels (paper section 2.3).

Each trial steps the inverse model's phase fractions one control period from
the state saved at the previous update, with the trial level held, and compares
eps_mat at the end of the period with the target. Bisection stops when a trial
is within the tolerance or the levels are exhausted; the closest trial is kept,
with its phase fractions. On a monotone eps_mat the two levels that bracket the
target are both tried before the levels run out, so the kept level is the
nearer of them. Cost: at most ceil(log2(levels + 1)) model evaluations.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from ..config import Config, dac_code_range, dac_field
from .model import HemModel, PhaseFractions, prepared_state


class PeriodModel(Protocol):
    """A model the inverse can try levels on: one control period at a held DAC code."""

    def advance(self, state: PhaseFractions, code: int) -> PhaseFractions: ...

    def strain(self, state: PhaseFractions, E: float) -> float: ...

    def initial_state(self) -> PhaseFractions: ...


class HemPeriod:
    """The HEM reference as a PeriodModel: `control_period` implicit Euler steps of size h."""

    def __init__(self, model: HemModel, cfg: Config):
        self.model, self.cfg = model, cfg

    def advance(self, state: PhaseFractions, code: int) -> PhaseFractions:
        sim = self.cfg.simulation
        return self.model.step(state, float(dac_field(self.cfg, code)), sim.h, sim.control_period)

    def strain(self, state: PhaseFractions, E: float) -> float:
        return self.model.strain(state, E)

    def initial_state(self) -> PhaseFractions:
        return prepared_state(self.model, self.cfg)


@dataclass(frozen=True)
class InverseResult:
    code: int                # accepted DAC code
    field: float             # its field  [V/m]
    eps_mat: float           # inverse model's eps_mat at the end of the period
    state: PhaseFractions    # inverse model's phase fractions for the accepted level
    evaluations: int         # model evaluations spent


class BisectionInverse:
    def __init__(self, model: PeriodModel, cfg: Config):
        self.model = model
        self.cfg = cfg
        self.code_lo, self.code_hi = dac_code_range(cfg)
        self.tolerance = cfg.inverse.tolerance

    @property
    def max_evaluations(self) -> int:
        return math.ceil(math.log2(self.code_hi - self.code_lo + 2))

    def trial(self, state: PhaseFractions, code: int) -> tuple[float, PhaseFractions]:
        """eps_mat and phase fractions after one control period at DAC code `code`."""
        new = self.model.advance(state, code)
        return self.model.strain(new, float(dac_field(self.cfg, code))), new

    def solve(self, state: PhaseFractions, target: float) -> InverseResult:
        lo, hi = self.code_lo, self.code_hi
        best = None
        evaluations = 0
        while lo <= hi:
            mid = (lo + hi) // 2
            eps_mat, new = self.trial(state, mid)
            evaluations += 1
            err = abs(eps_mat - target)
            if best is None or err < best[0]:
                best = (err, mid, eps_mat, new)
            if err <= self.tolerance:
                break
            if eps_mat < target:
                lo = mid + 1
            else:
                hi = mid - 1
        _, code, eps_mat, new = best
        return InverseResult(code, float(dac_field(self.cfg, code)), eps_mat, new, evaluations)
