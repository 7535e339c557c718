"""Closed-loop runs: the plant (numpy reference) against any controller, in two schemes.

* ``paper``: implicit Euler (23) on the actuator; at a control update the new
  field depends on eps_{k+1}, found by fixed-point iteration from eps_k. The
  iteration is capped; when the cap is hit the iterate with the smallest
  residual |g(eps_j) - eps_j| is kept and counted.
* ``sampled``: the causal loop a target runs: measure eps at t_k, compute the
  law and the inverse, hold the field for the control period.

The controller is anything with ``update(Measurement, commit) -> Response``:
the numpy :class:`ReferenceController`, or firmware reached through a
transport; the loop is the same for all of them.
"""
from __future__ import annotations


import numpy as np
from dataclasses import dataclass, field
from typing import Callable, Protocol

from . import reference
from ..config import Config, ConfigError, dac_field, to_dict
from .control import Measurement, Response
from .hem180 import simulated_plant_model
from .model import Actuator, HemModel, prepared_state
from .output import period_codes
from .plant import Noise, PlantConstants, amplifier_step, gained, resonance_step, sensor_step

LOG_COLUMNS = ("t", "eps_ref", "eps", "E", "dac_code", "u", "inv_err", "s")


class Controller(Protocol):
    engine: str

    def update(self, m: Measurement, commit: bool = True) -> Response: ...


def reference_strain(cfg: Config, t: float) -> tuple[float, float]:
    """eps_d(t) and its time derivative, for every kind of [reference] (codegen/science/reference.py)."""
    return reference.value(cfg.reference, t)


def reference_strains(cfg: Config, t: np.ndarray) -> np.ndarray:
    """eps_d at many times: the same numbers as reference_strain."""
    return reference.values(cfg.reference, t)[0]


class Plant:
    """The 'true' actuator: converged HEM + lumped dynamics, stepped one h at a time; with [plant]
    options (codegen/science/plant.py) an amplifier before it, a resonance and a sensor after it."""

    def __init__(self, cfg: Config, model: HemModel | None = None):
        self.model = model if model is not None else simulated_plant_model(cfg)
        self.extra = PlantConstants.of(cfg)
        self.actuator = Actuator(cfg.a, cfg.b)
        self.h = cfg.simulation.h
        self.state = prepared_state(self.model, cfg)
        self.eps = reference_strain(cfg, 0.0)[0]   # eps(0) = eps_d(0)
        self.field = None                          # the amplifier's field (None: the first command's)
        self.stage, self.stage_rate, self.sensor = self.eps, 0.0, self.eps
        self.noise = Noise(self.extra.noise_seed)

    def peek(self, E: float):
        """(eps, eps_mat, phase fractions) one step ahead with field E, without advancing."""
        new = self.model.step(self.state, E, self.h)
        eps_mat = gained(self.extra, self.model.strain(new, E))
        return self.actuator.step(self.eps, eps_mat, self.h), eps_mat, new

    def advance(self, E: float) -> tuple[float, float]:
        """One step with the DAC at field E; returns (the stage's strain, eps_mat)."""
        c = self.extra
        if c.amplifier:
            E = amplifier_step(c, E if self.field is None else self.field, E)
            self.field = E
        self.eps, eps_mat, self.state = self.peek(E)
        if not c.dynamic:
            return self.eps, eps_mat
        self.stage, self.stage_rate = resonance_step(c, self.stage, self.stage_rate, self.eps) if c.resonance \
            else (self.eps, 0.0)
        self.sensor = sensor_step(c, self.sensor, self.stage)
        return self.stage, eps_mat

    def measure(self) -> float:
        """What the controller reads at an update: the sensor, plus its noise."""
        if not self.extra.dynamic:
            return self.eps
        return self.sensor + self.extra.noise_sigma * self.noise.normal() if self.extra.noise_sigma else self.sensor


@dataclass
class RunStats:
    control_updates: int = 0
    fixed_point_iterations: int = 0
    fixed_point_cap_hits: int = 0
    fixed_point_cycles: int = 0
    fixed_point_max_residual_kept: float = 0.0
    inverse_evaluations: int = 0
    update_cost: list = field(default_factory=list)


def run(cfg: Config, controller: Controller, on_row: Callable[[dict], None],
        scheme: str | None = None, plant: Plant | None = None,
        progress: Callable[[int, int], None] | None = None) -> RunStats:
    """Run the closed loop for cfg.simulation.steps plant steps; `on_row` gets each logged row."""
    scheme = scheme or cfg.simulation.scheme
    if scheme not in ("paper", "sampled"):
        raise ValueError(f"scheme {scheme!r}: must be 'paper' or 'sampled'")
    sim = cfg.simulation
    plant = plant or Plant(cfg)
    if scheme == "paper" and plant.extra.dynamic:
        raise ConfigError(paper_refused(cfg))
    if scheme == "paper" and cfg.dac.shape == "ramp":
        raise ConfigError("simulation.scheme = \"paper\": the implicit scheme holds the field over the period; "
                          "dac.shape = \"ramp\" runs the sampled scheme only (--scheme sampled)")
    stats = RunStats()
    resp: Response | None = None
    codes: list[int] = []              # the code at each plant step of the period (output.period_codes)
    for k in range(sim.steps):
        t_next = (k + 1) * sim.h
        if k % sim.control_period == 0:
            if scheme == "sampled":
                t_k = k * sim.h
                resp = controller.update(Measurement(t_k, plant.measure(), *reference_strain(cfg, t_k)))
            else:
                resp = _implicit_update(cfg, controller, plant, t_next, stats)
            stats.control_updates += 1
            stats.inverse_evaluations += resp.evaluations
            stats.update_cost.append(resp.cost)
            codes = period_codes(cfg, codes[-1] if codes else None, resp.code)
        # the plant gets what the DAC makes of the code, whatever the controller reports as its field
        code = codes[k % sim.control_period]
        E = float(dac_field(cfg, code))
        eps, eps_mat = plant.advance(E)
        on_row(dict(t=t_next, eps_ref=reference_strain(cfg, t_next)[0], eps=eps, E=E,
                    dac_code=code, u=resp.u, inv_err=eps_mat - resp.u, s=resp.s))
        if progress:
            progress(k + 1, sim.steps)
    return stats


def paper_refused(cfg: Config) -> str:
    keys = [k for k, v in to_dict(cfg).get("plant", {}).items() if k not in ("gain", "switching")]
    return (f"plant.{keys[0] if keys else 'noise_sigma'}: the paper scheme iterates on an ideal plant; "
            f"a plant with an amplifier, resonance, sensor lag or noise runs the sampled scheme only "
            f"(--scheme sampled)")


def _implicit_update(cfg: Config, controller: Controller, plant: Plant, t_next: float,
                     stats: RunStats) -> Response:
    """Fixed-point iteration on eps_{k+1} = g(eps_{k+1}) of (23), then commit the kept iterate.

    g depends on eps only through the field the controller picks, so once a field
    repeats the iterates repeat: the iteration has entered a cycle (the sign(s)
    term and the quantised field alternate). It stops there and keeps the cycle
    member with the smallest residual |g(eps_j) - eps_j|; the iterates before the
    cycle are a transient from eps_k and are not kept (keeping them would hold
    the field back). At the cap the smallest residual of all iterates is kept.
    """
    sim = cfg.simulation
    ref = reference_strain(cfg, t_next)
    eps_j = plant.eps
    iterates = []                      # (residual, eps_j) per iterate
    first_seen = {}                    # code -> index of the iterate that picked it
    kept = None
    for j in range(sim.fixed_point_max_iter):
        stats.fixed_point_iterations += 1
        trial = controller.update(Measurement(t_next, eps_j, *ref), commit=False)
        eps_next = plant.peek(float(dac_field(cfg, trial.code)))[0]
        iterates.append((abs(eps_next - eps_j), eps_j))
        if iterates[-1][0] <= sim.fixed_point_tol:
            kept = iterates[-1]
            break
        if trial.code in first_seen:
            stats.fixed_point_cycles += 1
            kept = min(iterates[first_seen[trial.code] + 1:], key=lambda it: it[0])
            break
        first_seen[trial.code] = j
        eps_j = eps_next
    else:
        stats.fixed_point_cap_hits += 1
        kept = min(iterates, key=lambda it: it[0])
    if kept[0] > sim.fixed_point_tol:
        stats.fixed_point_max_residual_kept = max(stats.fixed_point_max_residual_kept, kept[0])
    return controller.update(Measurement(t_next, kept[1], *ref), commit=True)
