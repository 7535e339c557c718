"""How many quadrature nodes a given accuracy needs.

The forward model is run on a test excitation (three cycles of
E = 1e6 (1 - cos 2 pi 10 t) V/m from the configured initial state, the known
answer of the specification) for candidate node counts, and compared with a
reference count. Each axis is studied with the other held at the reference;
the chosen pair is then checked together. The generator reuses this to choose
the firmware's reduced quadrature.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Config
from .model import plant_model

DEFAULT_COUNTS = (4, 8, 12, 16, 20, 24, 32, 40, 48, 64)


def test_excitation(h: float, cycles: int = 3, peak: float = 2e6, frequency: float = 10.0) -> np.ndarray:
    t = h * np.arange(int(round(cycles / frequency / h)))
    return 0.5 * peak * (1.0 - np.cos(2 * np.pi * frequency * t))


def forward_error(cfg: Config, n_Fc: int, n_EI: int, reference: np.ndarray, fields: np.ndarray) -> float:
    """max |eps_mat(n) - eps_mat(reference)| / max |eps_mat(reference)|."""
    model = plant_model(cfg, n_Fc, n_EI)
    eps, _ = model.forward(fields, cfg.simulation.h, model.initial_state(cfg.initial.state))
    return float(np.max(np.abs(eps - reference)) / np.max(np.abs(reference)))


def first_meeting(candidates, error_of, accuracy: float):
    """Walk `candidates` in order and stop at the first whose error_of(n) <= accuracy.
    Returns (that candidate or None, [(n, error), ...] of every one tried)."""
    study = []
    for n in candidates:
        err = error_of(n)
        study.append((n, err))
        if err <= accuracy:
            return n, study
    return None, study


@dataclass(frozen=True)
class Choice:
    n_Fc: int
    n_EI: int
    error: float                 # combined error of the chosen pair
    study: dict                  # {"Fc": [(n, err)], "EI": [(n, err)]}


def choose_node_counts(cfg: Config, accuracy: float, counts=DEFAULT_COUNTS, reference_count: int = 80,
                       cycles: int = 3) -> Choice:
    """Smallest (n_Fc, n_EI) from `counts` (multiples of points_per_panel) meeting `accuracy`."""
    ppp = cfg.quadrature.points_per_panel
    counts = [n for n in counts if n % ppp == 0]
    fields = test_excitation(cfg.simulation.h, cycles)
    ref_model = plant_model(cfg, reference_count, reference_count)
    reference, _ = ref_model.forward(fields, cfg.simulation.h, ref_model.initial_state(cfg.initial.state))
    study, picked = {}, {}
    for axis in ("Fc", "EI"):
        def error_of(n, axis=axis):
            pair = (n, reference_count) if axis == "Fc" else (reference_count, n)
            return forward_error(cfg, *pair, reference, fields)
        n, study[axis] = first_meeting(counts, error_of, accuracy / 2)
        picked[axis] = counts[-1] if n is None else n
    n_Fc, n_EI = picked["Fc"], picked["EI"]
    err = forward_error(cfg, n_Fc, n_EI, reference, fields)
    while err > accuracy and (n_Fc < counts[-1] or n_EI < counts[-1]):
        n_Fc = min(n_Fc + ppp, counts[-1])
        n_EI = min(n_EI + ppp, counts[-1])
        err = forward_error(cfg, n_Fc, n_EI, reference, fields)
    return Choice(n_Fc, n_EI, err, study)
