"""Run logs: log.csv written row by row as the run goes, metrics.json at the end.

log.csv has one row per plant step, columns ``t,eps_ref,eps,E,dac_code,u,inv_err,s``
(the control columns E, dac_code, u, s hold their last value between updates;
inv_err = eps_mat of the plant at that step minus u). Rows are flushed as they are
written, so a crash leaves every step so far on disk: one at a time (``write``, an
engine that computes a row at a time) or a block of them at once (``write_block``,
an engine whose rows arrive in bulk: numpy columns formatted together, the same text).
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from hemsmc.codegen.config import Config, dac_code_range, dac_step
from hemsmc.codegen.science.simulate import LOG_COLUMNS, RunStats


class LogWriter:
    """The file is created with the first row: a run refused before it starts leaves no log."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._file = None
        self.rows = 0

    def write(self, row: dict) -> None:
        self._put(",".join(_fmt(row[c]) for c in LOG_COLUMNS) + "\n", 1)

    def write_block(self, block: dict) -> None:
        """Many rows at once: LOG_COLUMNS as numpy arrays (or Held), formatted as `write` formats
        them (integers as integers, floats by repr) and flushed together."""
        text, rows = format_block(block)
        if rows:
            self._put(text, rows)

    def _put(self, text: str, rows: int) -> None:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "w", newline="", buffering=1)  # line-buffered: flushed per write
            self._file.write(",".join(LOG_COLUMNS) + "\n")
        self._file.write(text)
        self.rows += rows

    def rows_on_disk(self) -> int:
        """The rows the file holds (an interrupt may come between a row's write and its count)."""
        if self._file is None:
            return 0
        self._file.flush()
        with open(self.path, "rb") as f:
            return sum(1 for _ in f) - 1

    def close(self) -> None:
        if self._file is not None:
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return repr(float(v))


class Held:
    """A log column that holds each of `values` for `n` rows (a control column between updates):
    formatted once per value, not once per row."""

    def __init__(self, values: np.ndarray, n: int):
        self.values, self.n = np.asarray(values), int(n)

    def expand(self) -> np.ndarray:
        return np.repeat(self.values, self.n)

    def __len__(self) -> int:
        return self.values.size * self.n


def _strings(col) -> list[str]:
    """The cells of a column, as _fmt writes them."""
    if isinstance(col, Held):
        cells = _strings(col.values)
        return [c for c in cells for _ in range(col.n)]
    a = np.asarray(col).ravel()
    if a.dtype.kind in "iu":
        return list(map(str, a.tolist()))
    return list(map(float.__repr__, a.astype(float).tolist()))


def _is_int(col) -> bool:
    return np.asarray(col.values if isinstance(col, Held) else col).dtype.kind in "iu"


def format_block(block: dict) -> tuple[str, int]:
    """(the log.csv lines of a block of rows, their count): LOG_COLUMNS of `block`, equal lengths;
    the text `write` gives row by row (in C, host/logfmt.py, where a compiler is at hand)."""
    from .logfmt import formatter
    rows = {len(block[c]) for c in LOG_COLUMNS}
    if len(rows) != 1:
        raise ValueError(f"log block: columns of unequal length {[len(block[c]) for c in LOG_COLUMNS]}")
    rows = rows.pop()
    if not rows:
        return "", 0
    fast = formatter()
    if fast is not None:
        cols = [block[c].expand() if isinstance(block[c], Held) else block[c] for c in LOG_COLUMNS]
        return fast.lines(cols, [_is_int(block[c]) for c in LOG_COLUMNS]), rows
    cols = [_strings(block[c]) for c in LOG_COLUMNS]
    return "\n".join(map(",".join, zip(*cols))) + "\n", rows


def read_log(path: Path) -> dict[str, np.ndarray]:
    """Columns of a log.csv as float arrays (a partial log reads as far as it goes)."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header != list(LOG_COLUMNS):
                raise ValueError(f"{path}: not a hemsmc log (header {header!r})")
            rows = [r for r in reader if len(r) == len(LOG_COLUMNS)]
        data = np.array(rows, dtype=float).reshape(-1, len(LOG_COLUMNS))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a hemsmc log (not UTF-8 text at offset {exc.start})") from None
    except ValueError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: not a hemsmc log ({exc})") from None
    return {c: data[:, i] for i, c in enumerate(LOG_COLUMNS)}


def dac_half_level_strain(cfg: Config) -> float:
    """Strain of half a DAC level on the poled material, d+ dE / 2 * (-b/a): the tracking floor."""
    return 0.5 * abs(cfg.material.d[0]) * dac_step(cfg) * (-cfg.b / cfg.a)


def compute_metrics(cfg: Config, log: dict[str, np.ndarray], stats: RunStats | None,
                    wall_s: float, engine: str, scheme: str, case: str = "") -> dict:
    t, eps, ref, inv = log["t"], log["eps"], log["eps_ref"], log["inv_err"]
    rel = np.abs(eps - ref) / np.abs(ref)
    settled = t >= cfg.simulation.settle_time - 1e-12

    def _max(x):
        return float(np.max(x)) if x.size else math.nan

    m = dict(
        a=cfg.a, b=cfg.b, e_max=cfg.controller.e_max, dac_bits=cfg.dac.bits,
        steps=int(t.size), control_updates=stats.control_updates if stats else None,
        max_rel_err=_max(rel), max_rel_err_settled=_max(rel[settled]),
        rms_rel_err=float(np.sqrt(np.mean(rel ** 2))) if rel.size else math.nan,
        max_abs_inv_err=_max(np.abs(inv)), max_abs_inv_err_settled=_max(np.abs(inv[settled])),
        wall_s=wall_s, engine=engine, scheme=scheme, law=cfg.controller.law, case=case,
        config_hash=cfg.hash(),
        control_rate_hz=1.0 / (cfg.simulation.h * cfg.simulation.control_period),
        settle_time=cfg.simulation.settle_time,
        max_abs_err_settled=_max(np.abs(eps - ref)[settled]),
        dac_half_level_strain=dac_half_level_strain(cfg),
    )
    m.update(tracking_metrics(cfg, log, settled))
    m["loop_status"] = loop_status(m)
    m["e_max_bound_held"] = bool(cfg.b * m["max_abs_inv_err_settled"] <= cfg.controller.e_max)
    # b max|e| (settled) in units of e_max: above 1 the inversion error leaves the bound the law assumes
    m["inv_err_bound_ratio"] = (cfg.b * m["max_abs_inv_err_settled"] / cfg.controller.e_max
                                if cfg.controller.e_max > 0 else None)
    if stats is not None:
        m.update(inverse_evaluations=stats.inverse_evaluations,
                 fixed_point_iterations=stats.fixed_point_iterations,
                 fixed_point_cycles=stats.fixed_point_cycles,
                 fixed_point_cap_hits=stats.fixed_point_cap_hits,
                 fixed_point_max_residual_kept=stats.fixed_point_max_residual_kept)
        costs = [c for c in stats.update_cost if c]
        if costs:
            m.update(update_cost_ticks_max=max(costs), update_cost_ticks_mean=sum(costs) / len(costs))
    return m


def reference_range(cfg: Config) -> float:
    """Peak-to-peak range of the reference over the run (strain): what the field's error is a fraction of."""
    from hemsmc.codegen.science.reference import span
    lo, hi = span(cfg.reference, cfg.simulation.h * cfg.simulation.steps)
    return hi - lo


def tracking_metrics(cfg: Config, log: dict[str, np.ndarray], settled: np.ndarray) -> dict:
    """The error in the field's units and what the output did, over the settled rows:
    rms and max |eps - eps_d| as a fraction of the reference's range (peak to peak), the rms field
    (control effort, V/m) and the code activity (mean |change of DAC code| per control period)."""
    t, err = log["t"][settled], (log["eps"] - log["eps_ref"])[settled]
    span = reference_range(cfg)
    out = dict(reference_kind=cfg.reference.kind, reference_range=span, rms_range_err_settled=math.nan,
               max_range_err_settled=math.nan, field_rms=math.nan, code_activity=math.nan,
               saturated_fraction=math.nan)
    if not t.size:
        return out
    if span > 0:
        out.update(rms_range_err_settled=float(np.sqrt(np.mean(err ** 2)) / span),
                   max_range_err_settled=float(np.max(np.abs(err)) / span))
    out["field_rms"] = float(np.sqrt(np.mean(log["E"][settled] ** 2)))
    lo, hi = dac_code_range(cfg)
    edge = max(1, int(SATURATION_EDGE * (hi - lo)))
    codes = log["dac_code"][settled]
    out["saturated_fraction"] = float(np.mean((codes <= lo + edge) | (codes >= hi - edge)))
    period = cfg.simulation.h * cfg.simulation.control_period
    spacing = float(np.median(np.diff(t))) if t.size > 1 else cfg.simulation.h
    periods = (t[-1] - t[0] + spacing) / period
    out["code_activity"] = float(np.sum(np.abs(np.diff(log["dac_code"][settled]))) / periods)
    return out


SATURATION_EDGE = 0.005       # the outer 0.5 % of the search range's codes count as its ends
SATURATED_SHARE = 0.01        # a loop at an end of its range for more of the settled run is saturated


UNSTABLE_RMS = 0.5            # settled rms error above half the reference's range: no loop tracks so
UNSTABLE_MAX = 2.0            # an error of twice the range: more than even a jump of the reference makes


def loop_status(m: dict) -> str:
    """'unstable' (no finite error, a settled rms error above half the reference's range, or an error of
    twice the range), 'saturated' (the output at an end of its range for more than 1 % of the settled
    run), else 'ok'. A jump of the reference (steps without rate_limit) alone makes an error of up to the
    range for a period: not a sign of instability."""
    rms, mx = m.get("rms_range_err_settled"), m.get("max_range_err_settled")
    if rms is None or not (math.isfinite(rms) and math.isfinite(mx)) or rms > UNSTABLE_RMS or mx > UNSTABLE_MAX:
        return "unstable"
    if (m.get("saturated_fraction") or 0.0) > SATURATED_SHARE:
        return "saturated"
    return "ok"


def write_metrics(path: Path, metrics: dict) -> None:
    Path(path).write_text(json.dumps(metrics, indent=2, sort_keys=False) + "\n")


def read_metrics(path: Path) -> dict:
    return json.loads(Path(path).read_text())
