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

With a ramped output (dac.shape = "ramp", n substeps; codegen/science/output.py) eps_mat walks from
the last period's demand u_prev to the new u in n steps, so over a period
eps_{k+1} = phi eps_k + (g - g_r) u_prev + g_r u (+ g e), g_r = sum_j g_j j / n the ramp's share
of the gain (g_j = phi_s^(n-j) (1 - phi_s)(-b/a), phi_s = exp(a T / n)): every law then targets the
reference the strain meets when the ramp ends, and the discrete law and the feedforward invert this
model instead. The aim is `lead` = T (1 - 1/(2n)) + 1/|a| ahead of the update: a staircase whose
substeps hold the value of their ends leads the line through them by half a substep, and the stack
follows eps_mat through its pole a, a lag of 1/|a| on a ramp; the reference there is extrapolated
from its value and rate at t_k and its curvature over the last period,
eps_d + L rate + L^2/(2T) (rate - rate_prev) (`ramp_target`).
With the held output both reduce to the hold's model; the hold's operations are kept as they are.

u is a desired eps_mat, handed to the inverse.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ..config import Config
from .inverse import BisectionInverse, HemPeriod, PeriodModel
from .model import PhaseFractions, inverse_model
from .notch import filtered


# the laws of a baseline (a PI(D), the inverse alone, both): their gains beside the SMC's
BASELINE_LAWS = ("pi", "feedforward", "pi_feedforward")

@dataclass(frozen=True)
class Measurement:
    """What the controller is given at an update: time, measured strain, reference and its rate."""
    t: float
    eps: float
    eps_ref: float
    eps_ref_dot: float


PI_LAWS = ("pi", "pi_feedforward")
INVERSE_LAWS = ("paper", "discrete", "feedforward", "pi_feedforward")   # the laws that use the inverse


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
    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    derivative_filter: float = 0.0
    d_plus: float = 1.0    # |d+| of the material: the poled slope d eps_mat / dE  [m/V]
    v_lo: float = 0.0      # the PI's output range (strain of eps): anti-windup
    v_hi: float = 0.0
    ramp: int = 0          # substeps of a ramped output (dac.shape = "ramp"); 0: the output is held
    notch: tuple = ()      # the notches on the measured strain (codegen/science/notch.py)

    @classmethod
    def from_config(cls, cfg: Config) -> "LawParams":
        c = cfg.controller
        d_plus = abs(cfg.material.d[0])
        static = -cfg.b / cfg.a
        lo, hi = cfg.inverse.search_min, cfg.inverse.search_max
        if c.law == "pi":               # the field of the search range
            v_lo, v_hi = static * d_plus * lo, static * d_plus * hi
        else:                           # a correction of the feedforward by at most the range's strain
            v_hi = static * d_plus * (hi - lo)
            v_lo = -v_hi
        from .notch import notches
        from .output import ramps
        return cls(c.law, c.lam, c.eta, c.e_max, cfg.a, cfg.b,
                   cfg.simulation.h * cfg.simulation.control_period, c.disturbance_gain,
                   c.kp, c.ki, c.kd, c.derivative_filter, d_plus, v_lo, v_hi,
                   cfg.dac.substeps if ramps(cfg) else 0, notches(cfg))

    @property
    def ki_t(self) -> float:
        return self.ki * self.period

    @property
    def kd_t(self) -> float:
        """kd / (Tf + T): the filtered derivative's gain on the error's change (backward Euler)."""
        return self.kd / (self.derivative_filter + self.period)

    @property
    def d_pole(self) -> float:
        """Tf / (Tf + T): the derivative filter's pole."""
        return self.derivative_filter / (self.derivative_filter + self.period)

    @property
    def inv_static(self) -> float:
        """-a/b: eps_mat per strain of eps at rest."""
        return -self.a / self.b

    @property
    def inv_d(self) -> float:
        """1/|d+|: field per eps_mat on the poled slope."""
        return 1.0 / self.d_plus

    @property
    def phi(self) -> float:
        """Strain carried over one held period, exp(a T)."""
        return math.exp(self.a * self.period)

    @property
    def gain(self) -> float:
        """Strain per unit eps_mat after one held period, (1 - phi)(-b/a)."""
        return (1.0 - self.phi) * (-self.b / self.a)

    @property
    def lead(self) -> float:
        """How far ahead of the update the law aims: the middle of the period (held); with a ramp the
        middle of its last substep and the stack's lag 1/|a| beyond it  [s]."""
        return self.period * (1.0 - 0.5 / self.ramp) - 1.0 / self.a if self.ramp else 0.5 * self.period

    @property
    def half_lead_sq(self) -> float:
        """L^2 / (2 T): the ramp's extrapolation per unit change of the reference's rate over a period."""
        return 0.5 * self.lead * self.lead / self.period

    @property
    def ramp_gain(self) -> float:
        """g_r: the strain after one period per unit of the ramp's end, sum_j g_j j / n (the rest of
        `gain` is the start's); `gain` when the output is held."""
        if not self.ramp:
            return self.gain
        n = self.ramp
        phi_s = math.exp(self.a * self.period / n)
        g_s = (1.0 - phi_s) * (-self.b / self.a)
        return sum(phi_s ** (n - j) * g_s * j / n for j in range(1, n + 1))


@dataclass(frozen=True)
class LawState:
    integral: float = 0.0       # e1 = int e2 dt
    started: bool = False       # a previous update exists (discrete law, the baselines)
    eps_prev: float = 0.0
    u_prev: float = 0.0
    target_prev: float = 0.0    # mid-period reference aimed at by the previous update
    u_from: float = 0.0         # ramp: the demand the last period's ramp started from
    rate_prev: float = 0.0      # ramp: the reference's rate at the last update
    disturbance: float = 0.0    # low-passed inversion error estimate (strain)
    e_prev: float = 0.0         # PI(D): the previous tracking error, its filtered derivative, the output
    d_prev: float = 0.0
    v: float = 0.0
    notch: tuple | None = None  # the notches' state (notch.filtered); None: at rest on the next strain


def sign(x: float) -> float:
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


def ramp_target(p: LawParams, st: LawState, m: Measurement) -> float:
    """The reference `lead` ahead of the update, from its value, rate and the rate's change over the
    last period (none at the first update), as the C core computes it."""
    curvature = m.eps_ref_dot - st.rate_prev if st.started else 0.0
    return m.eps_ref + p.lead * m.eps_ref_dot + p.half_lead_sq * curvature


def law_update(p: LawParams, st: LawState, m: Measurement) -> tuple[float, float, LawState]:
    """One control update: (u, s, next state); with notches every law is given the filtered strain."""
    if p.notch:
        eps, state = filtered(p.notch, st.notch, m.eps)
        u, s, new = _law_update(p, st, replace(m, eps=eps))
        return u, s, replace(new, notch=state)
    return _law_update(p, st, m)


def _law_update(p: LawParams, st: LawState, m: Measurement) -> tuple[float, float, LawState]:
    if p.law in BASELINE_LAWS:
        return baseline_update(p, st, m)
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
        if p.ramp:
            observed = (m.eps - phi * st.eps_prev - (g - p.ramp_gain) * st.u_from - p.ramp_gain * st.u_prev) / g
        else:
            observed = (m.eps - phi * st.eps_prev) / g - st.u_prev
        disturbance += p.disturbance_gain * (observed - disturbance)
        e2 = m.eps - st.target_prev
    else:
        e2 = m.eps - m.eps_ref
    integral = st.integral + p.period * e2
    s = p.lam * integral + e2
    target = ramp_target(p, st, m) if p.ramp else m.eps_ref + 0.5 * p.period * m.eps_ref_dot
    e2_next = -p.lam * integral / (1.0 + p.lam * p.period)
    if p.ramp and st.started:           # the period ramps from u_prev (the first one is held)
        u = (target + e2_next - phi * m.eps - (g - p.ramp_gain) * st.u_prev - g * disturbance) / p.ramp_gain
    else:
        u = (target + e2_next - phi * m.eps) / g - disturbance
    return u, s, LawState(integral, True, m.eps, u, target, st.u_prev if st.started else u, m.eps_ref_dot,
                          disturbance)


def baseline_update(p: LawParams, st: LawState, m: Measurement) -> tuple[float, float, LawState]:
    """The baselines, in the operation order of the C core: (u, s = the tracking error, next state).

    feedforward: the actuator's exact discrete inverse towards the mid-period reference from where the
    last demand left it, u = (target - phi target_prev) / g, no measurement (ramp: towards the end of
    the ramp, u = (target - phi target_prev - (g - g_r) u_prev) / g_r, u_prev the last demand, and the
    PI's error against that target). PI(D), velocity form:
    dv = kp (e - e_prev) + ki T e + (d - d_prev), d the derivative kd s / (Tf s + 1) by backward Euler,
    v clamped to [v_lo, v_hi] (anti-windup); law pi asks eps_mat = v (-a/b), pi_feedforward the
    feedforward plus that."""
    target = ramp_target(p, st, m) if p.ramp else m.eps_ref + 0.5 * p.period * m.eps_ref_dot
    e = target - m.eps if p.ramp else m.eps_ref - m.eps
    u, e_prev, d_prev, v = 0.0, st.e_prev, st.d_prev, st.v
    if p.law in PI_LAWS:
        if not st.started:
            e_prev, d_prev = e, 0.0
        d = p.d_pole * d_prev + p.kd_t * (e - e_prev)
        v = v + (p.kp * (e - e_prev) + p.ki_t * e + (d - d_prev))
        v = p.v_lo if v < p.v_lo else (p.v_hi if v > p.v_hi else v)
        u = v * p.inv_static
        e_prev, d_prev = e, d
    if p.law in ("feedforward", "pi_feedforward"):
        before = st.target_prev if st.started else target
        if p.ramp and st.started:
            u = u + (target - p.phi * before - (p.gain - p.ramp_gain) * st.u_prev) / p.ramp_gain
        else:
            u = u + (target - p.phi * before) / p.gain
    return u, e, replace(st, started=True, target_prev=target, e_prev=e_prev, d_prev=d_prev, v=v,
                         u_prev=u if p.ramp else st.u_prev, rate_prev=m.eps_ref_dot)


def pi_start(p: LawParams, field: float) -> float:
    """The PI's output that holds `field` (law pi): bumpless from the code the DAC holds."""
    return field / (p.inv_static * p.inv_d) if p.law == "pi" else 0.0


def pi_code(p: LawParams, u: float, field_min: float, step: float, code_lo: int, code_hi: int) -> int:
    """Law pi: the DAC code nearest to the field u / |d+|, within the search range (as the C core)."""
    c = int((u * p.inv_d - field_min) / step + 0.5)
    return code_lo if c < code_lo else (code_hi if c > code_hi else c)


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
        if self.params.law == "pi":
            from ..config import dac_code_range, dac_field, dac_step
            from ..tables import reference_offset
            # the core's search range (its top a whole number of map cells), or the config's
            t = getattr(self.model, "t", None)
            self.code_range = (t.code_lo, t.code_hi) if t is not None else dac_code_range(cfg)
            self.field_min, self.step = cfg.dac.field_min, dac_step(cfg)
            start = self.code if self.warm else self.inverse.solve(self.state, reference_offset(cfg)).code
            self.law_state = LawState(v=pi_start(self.params, float(dac_field(cfg, start))))

    def update(self, m: Measurement, commit: bool = True) -> Response:
        u, s, law_state = law_update(self.params, self.law_state, m)
        if self.params.law == "pi":            # no inverse: the field of u on the poled slope
            code = pi_code(self.params, u, self.field_min, self.step, *self.code_range)
            if commit:
                self.law_state = law_state
            return Response(code, self.field_min + code * self.step, u, s, u, 0)
        res = self.inverse.solve(self.state, u, self.code) if self.warm else self.inverse.solve(self.state, u)
        if commit:
            self.state, self.law_state = res.state, law_state
            if self.warm:
                self.code = res.code
        return Response(res.code, res.field, u, s, res.eps_mat, res.evaluations)

    def close(self) -> None:
        pass
