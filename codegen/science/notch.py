"""Notch filters on the measured strain (controller.notch_frequency, notch_depth, notch_width): one
definition of the coefficients and of a step, used by the numpy laws and rendered into the C core.

Each notch is the analog second-order section H(s) = (s^2 + 2 d zeta w s + w^2) / (s^2 + 2 zeta w s + w^2),
w = 2 pi f, gain d at f and 1 at DC and far from it, made discrete by the bilinear transform
pre-warped at f (the discrete notch is at f exactly): s = w c (1 - 1/z) / (1 + 1/z),
c = 1 / tan(pi f T); its width pre-warped too, 2 zeta = (tan(pi f2 T) - tan(pi f1 T)) / tan(pi f T)
at the edges f1, f2 = f -+ width / 2 (the -3 dB width of a deep notch: a wide one at a high share of
the rate comes out within a few per cent of it). Each step is the direct form I,
y = b0 x + b1 x1 + b2 x2 - a1 y1 - a2 y2, in that order (the C core's); the notches run in series.
The filter starts at rest on the first strain it is given (its DC gain is 1: no transient).
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Notch:
    b0: float
    b1: float
    b2: float
    a1: float
    a2: float

    @classmethod
    def design(cls, frequency: float, depth: float, width: float, period: float) -> "Notch":
        t0 = math.tan(math.pi * frequency * period)
        c = 1.0 / t0
        zeta = 0.5 * (math.tan(math.pi * (frequency + 0.5 * width) * period)
                      - math.tan(math.pi * (frequency - 0.5 * width) * period)) / t0
        a0 = c * c + 2.0 * zeta * c + 1.0
        return cls((c * c + 2.0 * depth * zeta * c + 1.0) / a0, 2.0 * (1.0 - c * c) / a0,
                   (c * c - 2.0 * depth * zeta * c + 1.0) / a0, 2.0 * (1.0 - c * c) / a0,
                   (c * c - 2.0 * zeta * c + 1.0) / a0)

    def gain(self, frequency: float, period: float) -> float:
        """|H(e^{j w T})| at `frequency` (Hz)."""
        import cmath
        z1 = cmath.exp(-2j * math.pi * frequency * period)
        return abs((self.b0 + self.b1 * z1 + self.b2 * z1 * z1) / (1.0 + self.a1 * z1 + self.a2 * z1 * z1))


def notches(cfg) -> tuple[Notch, ...]:
    """The config's notches at its control period (none when controller.notch_frequency is not given)."""
    c = cfg.controller
    if c.notch_frequency is None:
        return ()
    period = cfg.simulation.h * cfg.simulation.control_period
    return tuple(Notch.design(f, d, w, period) for f, d, w in zip(c.notch_frequency, c.notch_depth, c.notch_width))


def filtered(filters: tuple[Notch, ...], state: tuple | None, x: float) -> tuple[float, tuple]:
    """x through the notches in series: (output, next state); state None: at rest on x. A state is
    (x1, x2, y1, y2) per notch."""
    out = []
    for i, f in enumerate(filters):
        x1, x2, y1, y2 = (x, x, x, x) if state is None else state[i]
        y = f.b0 * x + f.b1 * x1 + f.b2 * x2 - f.a1 * y1 - f.a2 * y2
        out.append((x, x1, y, y1))
        x = y
    return x, tuple(out)
