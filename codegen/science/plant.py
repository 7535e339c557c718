"""The plant beyond the model the controller knows ([plant], every option off by default).

One definition of each element, stepped once per plant step h, used by the numpy plant
(codegen/science/simulate.py Plant) and rendered into the native plant (hemsmc_plant.c): the same
constants, the same operations, the same noise sequence.

* amplifier: the field follows the DAC code's field through a first-order lag of
  `amplifier_bandwidth` (exact for a held command: E += (E_cmd - E)(1 - exp(-2 pi f h))), each
  step's change clamped to `slew_rate` h;
* gain: the plant's small-signal gain: eps_mat's change about the pivot eps_d(0) (-a/b), the
  material strain that holds the reference's start, times `gain` (the operating point stays);
* resonance: the stage y follows the stack's strain eps through y'' = w^2 (eps - y) - 2 zeta w y',
  discretised exactly for eps held over the step (zero-order hold);
* sensor: a first-order lag of `sensor_bandwidth` on y (exact for y held over the step), plus white
  noise of `noise_sigma` at every control update: splitmix64 seeded by `noise_seed`, Box-Muller.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MASK = (1 << 64) - 1


def lag_factor(bandwidth: float, h: float) -> float:
    """1 - exp(-2 pi f h): a first-order lag's share of the gap closed in one step (1: no lag)."""
    return 1.0 if bandwidth == 0 else -math.expm1(-2 * math.pi * bandwidth * h)


def resonance_map(f_n: float, zeta: float, h: float) -> tuple[tuple, tuple]:
    """(Phi, Gamma) of x = (y, y') over one step h with eps held: x' = Phi x + Gamma eps (row-major 2x2, 2)."""
    w = 2 * math.pi * f_n
    A = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    vals, vecs = np.linalg.eig(A)
    Phi = (vecs @ np.diag(np.exp(vals * h)) @ np.linalg.inv(vecs)).real
    B = np.array([0.0, w * w])
    Gamma = np.linalg.solve(A, (Phi - np.eye(2)) @ B)
    return tuple(float(v) for v in Phi.ravel()), tuple(float(v) for v in Gamma)


@dataclass(frozen=True)
class PlantConstants:
    """What the stepping needs, computed once (rendered as literals into the native plant)."""
    gain: float               # small-signal gain on eps_mat about `pivot`
    pivot: float
    amplifier: bool           # the field is not the code's at once
    amp_lag: float
    slew_step: float          # largest field change in one step (inf: unlimited)
    resonance: bool
    phi: tuple
    gamma: tuple
    sensor_lag: float
    noise_sigma: float
    noise_seed: int

    @classmethod
    def of(cls, cfg) -> "PlantConstants":
        p, h = cfg.plant, cfg.simulation.h
        phi, gamma = resonance_map(p.resonance_frequency, p.resonance_damping, h) if p.resonance_frequency \
            else ((1.0, 0.0, 0.0, 1.0), (0.0, 0.0))
        from .reference import value
        return cls(gain=p.gain, pivot=value(cfg.reference, 0.0)[0] * (-cfg.a / cfg.b),
                   amplifier=bool(p.amplifier_bandwidth or p.slew_rate),
                   amp_lag=lag_factor(p.amplifier_bandwidth, h),
                   slew_step=p.slew_rate * h if p.slew_rate else math.inf,
                   resonance=bool(p.resonance_frequency), phi=phi, gamma=gamma,
                   sensor_lag=lag_factor(p.sensor_bandwidth, h), noise_sigma=p.noise_sigma,
                   noise_seed=p.noise_seed)

    @property
    def dynamic(self) -> bool:
        """Anything that the implicit (paper) scheme cannot iterate on: it runs the sampled scheme only."""
        return self.amplifier or self.resonance or self.sensor_lag != 1.0 or self.noise_sigma > 0


def gained(c: PlantConstants, eps_mat: float) -> float:
    """eps_mat with the plant's small-signal gain (as hemsmc_plant.c)."""
    return eps_mat if c.gain == 1.0 else c.pivot + c.gain * (eps_mat - c.pivot)


def amplifier_step(c: PlantConstants, E: float, E_cmd: float) -> float:
    """The amplifier's field after one step towards E_cmd (as hemsmc_plant.c)."""
    d = (E_cmd - E) * c.amp_lag
    d = -c.slew_step if d < -c.slew_step else (c.slew_step if d > c.slew_step else d)
    return E + d


def resonance_step(c: PlantConstants, y: float, ydot: float, eps: float) -> tuple[float, float]:
    p, g = c.phi, c.gamma
    return p[0] * y + p[1] * ydot + g[0] * eps, p[2] * y + p[3] * ydot + g[1] * eps


def sensor_step(c: PlantConstants, m: float, y: float) -> float:
    return m + (y - m) * c.sensor_lag


class Noise:
    """Standard normal draws: splitmix64 from `seed`, Box-Muller (the cosine branch), as hemsmc_plant.c."""

    def __init__(self, seed: int):
        self.state = seed & MASK

    def _next(self) -> int:
        self.state = (self.state + 0x9E3779B97F4A7C15) & MASK
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
        return z ^ (z >> 31)

    def normal(self) -> float:
        u1 = ((self._next() >> 11) + 1) * (1.0 / 9007199254740992.0)     # (0, 1]
        u2 = (self._next() >> 11) * (1.0 / 9007199254740992.0)           # [0, 1)
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(TWO_PI * u2)


TWO_PI = 2 * math.pi
