"""Sliding-mode control laws and the reference (numpy) controller: law + inverse.

Two laws share the surface s = lam * int(e2) + e2 (paper 13-15):

* ``paper`` is (21): u = (deps_d - a eps - lam e2)/b - (e_max + eta)/b sign(s).
  It presumes the implicit evaluation at t_{k+1} of the paper's simulation; in a
  causal sampled loop the stiff pole (|a| T >> 1) makes the plant static over a
  period and (21) barely moves the strain.
* ``discrete`` is a sampled-data sliding mode for that causal loop. Over a
  period with eps_mat held, eps_{k+1} = phi eps_k + g (u_k + e_k) with
  phi = exp(a T), g = (1 - phi)(-b/a). The law asks for s_{k+1} = 0 about the
  reference at the middle of the coming period (the best a held input can do
  against a moving reference) and removes a low-passed estimate of the
  inversion error observed over the last period (disturbance estimation in the
  manner of Su, Drakunov and Ozguner, 2000).

u is a desired eps_mat, handed to the inverse.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .config import Config
from .inverse import BisectionInverse, HemPeriod, PeriodModel
from .model import PhaseFractions, inverse_model


@dataclass(frozen=True)
class Measurement:
    """What the controller is given at an update: time, measured strain, reference and its rate."""
    t: float
    eps: float
    eps_ref: float
    eps_ref_dot: float


@dataclass(frozen=True)
class LawParams:
    law: str
    lam: float
    eta: float
    e_max: float
    a: float
    b: float
    period: float          # control period T  [s]
    disturbance_gain: float

    @classmethod
    def from_config(cls, cfg: Config) -> "LawParams":
        c = cfg.controller
        return cls(c.law, c.lam, c.eta, c.e_max, cfg.a, cfg.b,
                   cfg.simulation.h * cfg.simulation.control_period, c.disturbance_gain)

    @property
    def phi(self) -> float:
        """Strain carried over one held period, exp(a T)."""
        return math.exp(self.a * self.period)

    @property
    def gain(self) -> float:
        """Strain per unit eps_mat after one held period, (1 - phi)(-b/a)."""
        return (1.0 - self.phi) * (-self.b / self.a)


@dataclass(frozen=True)
class LawState:
    integral: float = 0.0       # e1 = int e2 dt
    started: bool = False       # a previous update exists (discrete law)
    eps_prev: float = 0.0
    u_prev: float = 0.0
    target_prev: float = 0.0    # mid-period reference aimed at by the previous update
    disturbance: float = 0.0    # low-passed inversion error estimate (strain)


def sign(x: float) -> float:
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


def law_update(p: LawParams, st: LawState, m: Measurement) -> tuple[float, float, LawState]:
    """One control update: (u, s, next state)."""
    if p.law == "paper":
        e2 = m.eps - m.eps_ref
        integral = st.integral + p.period * e2
        s = p.lam * integral + e2
        u = (m.eps_ref_dot - p.a * m.eps - p.lam * e2) / p.b - (p.e_max + p.eta) / p.b * sign(s)
        return u, s, replace(st, integral=integral)
    # discrete
    phi, g = p.phi, p.gain
    disturbance = st.disturbance
    if st.started:
        observed = (m.eps - phi * st.eps_prev) / g - st.u_prev
        disturbance += p.disturbance_gain * (observed - disturbance)
        e2 = m.eps - st.target_prev
    else:
        e2 = m.eps - m.eps_ref
    integral = st.integral + p.period * e2
    s = p.lam * integral + e2
    target = m.eps_ref + 0.5 * p.period * m.eps_ref_dot
    e2_next = -p.lam * integral / (1.0 + p.lam * p.period)
    u = (target + e2_next - phi * m.eps) / g - disturbance
    return u, s, LawState(integral, True, m.eps, u, target, disturbance)


@dataclass(frozen=True)
class Response:
    """What a controller answers for one update."""
    code: int
    field: float
    u: float
    s: float
    eps_mat_est: float
    evaluations: int
    cost: int = 0          # target-measured cost of the update (ticks), 0 where not measured


class ReferenceController:
    """The numpy controller: a law, the bisection inverse and the inverse model's saved state.

    The inverse model defaults to the config's HEM (its quadrature, the inverse's
    densities); the generated core's numpy twin passes a TableModel instead.
    """
    engine = "numpy"

    def __init__(self, cfg: Config, model: PeriodModel | None = None):
        self.params = LawParams.from_config(cfg)
        self.model = model if model is not None else HemPeriod(inverse_model(cfg), cfg)
        # the core's twin brings its own search, warm-started at the last committed code
        self.warm = hasattr(self.model, "solve")
        self.inverse = self.model if self.warm else BisectionInverse(self.model, cfg)
        self.code = self.model.start_code if self.warm else None
        self.state: PhaseFractions = self.model.initial_state()
        self.law_state = LawState()

    def update(self, m: Measurement, commit: bool = True) -> Response:
        u, s, law_state = law_update(self.params, self.law_state, m)
        res = self.inverse.solve(self.state, u, self.code) if self.warm else self.inverse.solve(self.state, u)
        if commit:
            self.state, self.law_state = res.state, law_state
            if self.warm:
                self.code = res.code
        return Response(res.code, res.field, u, s, res.eps_mat, res.evaluations)

    def close(self) -> None:
        pass
