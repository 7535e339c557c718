"""Measured loops: a CSV with a header row -> samples in SI units (s, V/m, strain, C/m^2).

The baseline columns are t, E, eps (or eps_mat) and/or P in SI units. Other column names are given
per quantity (`--column E=U_V`), other units by name or as a factor to SI (`--unit E=V` with
`--thickness`, `--unit eps=ppm`, `--unit eps=um` with `--length`, `--unit P=uC/cm2`, `--unit t=1e-3`).
Sampling need not be uniform; time is counted from the end of the poling run (t >= 0).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import FitInputError

QUANTITIES = ("t", "E", "eps", "P")
DEFAULT_COLUMNS = {"t": ("t",), "E": ("E",), "eps": ("eps", "eps_mat"), "P": ("P",)}
MAX_FIELD = 100e6   # V/m; beyond this no ferroelectric sample survives: the units are wrong
MIN_SAMPLES_PER_KEY = 10

# factor to SI per unit name; None: needs a length (thickness for E, length for eps)
UNITS = {
    "t": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
    "E": {"V/m": 1.0, "kV/m": 1e3, "MV/m": 1e6, "kV/mm": 1e6, "kV/cm": 1e5, "V/mm": 1e3, "V": None,
          "kV": None},
    "eps": {"1": 1.0, "strain": 1.0, "ppm": 1e-6, "ue": 1e-6, "%": 1e-2, "m": None, "mm": None, "um": None,
            "nm": None},
    "P": {"C/m2": 1.0, "C/m^2": 1.0, "mC/m2": 1e-3, "uC/cm2": 1e-2, "uC/cm^2": 1e-2},
}
_LENGTH_UNITS = {"V": 1.0, "kV": 1e3, "m": 1.0, "mm": 1e-3, "um": 1e-6, "nm": 1e-9}


@dataclass
class LoopData:
    """Samples in SI units; eps and/or P (None when not measured)."""
    t: np.ndarray
    E: np.ndarray
    eps: np.ndarray | None
    P: np.ndarray | None
    source: dict = field(default_factory=dict)

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(c for c in ("eps", "P") if getattr(self, c) is not None)

    @property
    def count(self) -> int:
        return self.t.size


def parse_pairs(option: str, texts: list[str]) -> dict:
    """['E=U_V', 'eps=ppm'] -> {'E': 'U_V', 'eps': 'ppm'}; the quantity must be one of QUANTITIES."""
    out = {}
    for text in texts or []:
        qty, sep, value = text.partition("=")
        qty, value = qty.strip(), value.strip()
        if not sep or not value or qty not in QUANTITIES:
            raise FitInputError(f"{option} {text!r}: must be QUANTITY=VALUE with QUANTITY one of "
                                f"{', '.join(QUANTITIES)}")
        out[qty] = value
    return out


def unit_factor(qty: str, unit: str, thickness: float | None, length: float | None) -> float:
    """Factor from the data's unit to SI."""
    try:
        factor = float(unit)
    except ValueError:
        factor = None
    else:
        if not (math.isfinite(factor) and factor > 0):
            raise FitInputError(f"--unit {qty}={unit}: a factor to SI must be a finite number > 0")
        return factor
    table = UNITS[qty]
    if unit not in table:
        raise FitInputError(f"--unit {qty}={unit}: unknown unit; allowed: {', '.join(table)} or a factor to SI")
    factor = table[unit]
    if factor is None:
        need, value = ("--thickness", thickness) if qty == "E" else ("--length", length)
        if value is None:
            raise FitInputError(f"--unit {qty}={unit}: needs {need} (m) to convert to "
                                f"{'V/m' if qty == 'E' else 'strain'}")
        if not (math.isfinite(value) and value > 0):
            raise FitInputError(f"{need} {value!r}: must be > 0 (m)")
        factor = _LENGTH_UNITS[unit] / value
    return factor


def load_loops(path: Path, columns: dict | None = None, units: dict | None = None,
               thickness: float | None = None, length: float | None = None) -> LoopData:
    """Read and check the data: every problem is one FitInputError line naming the file, line and column."""
    path = Path(path)
    columns, units = dict(columns or {}), dict(units or {})
    factors = {q: unit_factor(q, units[q], thickness, length) if q in units else 1.0 for q in QUANTITIES}
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FitInputError(f"--data {path}: no such file") from None
    rows = [(n, row) for n, row in enumerate(csv.reader(text.splitlines()), 1)
            if row and any(c.strip() for c in row) and not row[0].lstrip().startswith("#")]
    if not rows:
        raise FitInputError(f"--data {path}: empty (a header row and one row per sample are needed)")
    header_line, header = rows[0]
    header = [h.strip() for h in header]
    index = {}
    for qty in QUANTITIES:
        names = (columns[qty],) if qty in columns else DEFAULT_COLUMNS[qty]
        found = [nm for nm in names if nm in header]
        if found:
            index[qty] = header.index(found[0])
        elif qty in columns or qty in ("t", "E"):
            raise FitInputError(f"--data {path}: no column {names[0]!r} for {qty} (columns: {', '.join(header)}); "
                                f"name it with --column {qty}=NAME")
    if "eps" not in index and "P" not in index:
        raise FitInputError(f"--data {path}: no column 'eps' or 'P' (columns: {', '.join(header)}); "
                            f"name the strain or polarization with --column eps=NAME or --column P=NAME")
    values = {q: [] for q in index}
    for n, row in rows[1:]:
        for qty, i in index.items():
            cell = row[i].strip() if i < len(row) else ""
            try:
                v = float(cell)
            except ValueError:
                v = math.nan if cell == "" else None
            if v is None:
                raise FitInputError(f"--data {path}:{n}: column {header[i]!r} ({qty}) = {cell!r} is not a number")
            if not math.isfinite(v):
                raise FitInputError(f"--data {path}:{n}: column {header[i]!r} ({qty}) = {cell or 'empty'!r}: "
                                    f"every sample must be finite (remove or fill NaN rows)")
            values[qty].append(v * factors[qty])
    si = {q: np.array(v) for q, v in values.items()}
    t, E = si["t"], si["E"]
    if t.size == 0:
        raise FitInputError(f"--data {path}: holds no samples after the header")
    if t[0] < 0:
        raise FitInputError(f"--data {path}:{rows[1][0]}: t = {t[0]!r} s: must be >= 0 "
                            f"(time since the end of the poling run)")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise FitInputError(f"--data {path}:{rows[k + 1][0]}: t = {t[k]!r} s after {t[k - 1]!r} s: "
                            f"time must increase strictly")
    k = int(np.argmax(np.abs(E)))
    if abs(E[k]) > MAX_FIELD:
        raise FitInputError(f"--data {path}:{rows[k + 1][0]}: |E| = {abs(E[k]):.3g} V/m exceeds 100 MV/m: "
                            f"check --unit E (factor {factors['E']:g} to V/m) and --thickness")
    source = dict(file=str(path), header_line=header_line,
                  columns={q: header[i] for q, i in index.items()},
                  factors_to_SI={q: factors[q] for q in index})
    return LoopData(t=t, E=E, eps=si.get("eps"), P=si.get("P"), source=source)


def check_enough(data: LoopData, n_keys: int, path) -> None:
    need = MIN_SAMPLES_PER_KEY * n_keys
    if data.count < need:
        raise FitInputError(f"--data {path}: {data.count} samples for {n_keys} key(s): at least "
                            f"{MIN_SAMPLES_PER_KEY} per fitted key are needed ({need})")
