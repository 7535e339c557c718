"""The output between two control updates ([dac] shape, substeps): one definition of the codes the
converter walks, used by the numpy loop, rendered into the native plant and the firmware's output
stage (firmware/dac.c), and read back by the host when it logs a run.

* ``hold``: the update's code for the whole period (a zero-order hold).
* ``ramp``: `substeps` codes a period, from the code the converter holds (the last update's) to the
  new one, linear in the field, each rounded to the nearest code (halves away from the start):
  substep j of n is start + round(j (end - start) / n), j = 1 .. n, so the last is the update's code.
  Integer arithmetic only, the same in C.

Each substep holds for control_period / substeps plant steps. The first update of a run (or one after
the converter was held elsewhere) has no ramp to start from that the law drove: it is held.
"""
from __future__ import annotations

import numpy as np


def ramp_code(start: int, end: int, j: int, n: int) -> int:
    """The code of substep j (1 .. n) of a ramp from `start` to `end` (as hemsmc_ramp_code in C)."""
    d = end - start
    q = (2 * j * abs(d) + n) // (2 * n)
    return start + q if d >= 0 else start - q


def period_codes(cfg, start: int | None, end: int) -> list[int]:
    """The code at every plant step of one control period ending at `end`: held, or the ramp from
    `start` (None: held)."""
    n, per = cfg.dac.substeps, cfg.simulation.control_period
    if cfg.dac.shape == "hold" or start is None or start == end:
        return [end] * per
    steps = per // n
    return [ramp_code(start, end, j, n) for j in range(1, n + 1) for _ in range(steps)]


def step_codes(cfg, codes: np.ndarray, before: int | None = None) -> np.ndarray:
    """The code at every plant step of consecutive periods from their update codes: period_codes of
    each, the first ramped from `before` (None: held)."""
    codes = np.asarray(codes, dtype=np.int64)
    per = cfg.simulation.control_period
    if cfg.dac.shape == "hold" or codes.size == 0:
        return np.repeat(codes, per)
    n = cfg.dac.substeps
    start = np.concatenate([codes[:1] if before is None else [before], codes[:-1]])
    d = codes - start
    j = np.arange(1, n + 1)
    q = (2 * j[None, :] * np.abs(d)[:, None] + n) // (2 * n)
    sub = start[:, None] + np.where(d[:, None] >= 0, q, -q)
    return np.repeat(sub, per // n, axis=1).ravel()


def ramps(cfg) -> bool:
    """The converter moves between updates: shape ramp with more than one substep."""
    return cfg.dac.shape == "ramp" and cfg.dac.substeps > 1
