"""One sample of a sweep, as a worker runs it: config -> tables -> build -> run -> one results row.

A sample pays for what differs from its neighbours only: the plant's template values are kept
per process (codegen.render.plant_context), the plant and firmware objects per build cache
(host/build.py compiles only the translation units whose preprocessed text is new, i.e. the
core), and the sample's build directory is removed after its run (configs of a Monte Carlo are
not met twice). Any error of the sample (an invalid combination, a failed build, a run that
ends badly) is its row's `status = failed` and `error`; the sweep goes on.
"""
from __future__ import annotations

import os
import shutil
import socket
import time
from pathlib import Path

import numpy as np

from hemsmc.codegen.science.simulate import LOG_COLUMNS

from .spec import Spec

COST_COLUMNS = ("tables_s", "build_s", "run_s")


def columns(spec: Spec) -> list[str]:
    """results.csv columns: sample, the swept values, the metrics, the cost, wall_s, worker, status, error."""
    return ["sample", *spec.keys, *spec.metrics, *COST_COLUMNS, "wall_s", "worker", "status", "error"]


def run_sample(base_raw: dict, spec: Spec, index: int, cache: str | None = None, plant_raw: dict | None = None) -> dict:
    """The results row of sample `index` (never raises for a failure of the sample itself). `plant_raw`:
    the plant config (--plant) as a dict; the sample's keys apply to it as to the base."""
    start = time.perf_counter()
    row = dict.fromkeys(columns(spec), "")
    row.update(sample=index, worker=f"{socket.gethostname()}:{os.getpid()}", status="failed")
    try:
        row.update(spec.values(index))
        _, cfg = spec.config(base_raw, index)
        metrics, cost = execute(cfg, spec, Path(cache) if cache else None, sample_plant(plant_raw, spec, index))
        row.update({m: metrics.get(m, "") for m in spec.metrics}, **cost, status="ok")
    except Exception as exc:            # the sample failed, not the sweep: recorded with its error
        row["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
    row["wall_s"] = time.perf_counter() - start
    return row


def sample_plant(plant_raw: dict | None, spec, index: int):
    """The PlantSpec (host/engines.py) of sample `index`: the plant config with the sample's keys; None
    without a plant config."""
    if plant_raw is None:
        return None
    from hemsmc.host.engines import PlantSpec
    return PlantSpec(spec.config(plant_raw, index)[1], "plant")


def execute(cfg, spec: Spec, cache: Path | None, plant=None) -> tuple[dict, dict]:
    """Metrics (host.log.compute_metrics) and cost in seconds of one run of cfg (against `plant`, a
    PlantSpec, when given)."""
    from hemsmc.host.log import compute_metrics
    if spec.engine == "numpy":
        from hemsmc.host.engines import ReferenceEngine
        rows = []
        t0 = time.perf_counter()
        stats = ReferenceEngine(plant).execute(cfg, spec.scheme, rows.append)
        run_s = time.perf_counter() - t0
        log = {c: np.array([r[c] for r in rows], dtype=float) for c in LOG_COLUMNS}
        return compute_metrics(cfg, log, stats, run_s, "numpy", spec.scheme), dict(tables_s=0.0, build_s=0.0,
                                                                                      run_s=run_s)
    return native_metrics(cfg, spec.scheme, cache, plant)


def native_metrics(cfg, scheme: str, cache: Path | None, plant=None) -> tuple[dict, dict]:
    """Metrics and cost of one native run of cfg, its build directory removed afterwards (the objects
    stay cached). Built here, so the engine finds the build in the cache: its build line, once a sample
    (and a tune's run), is not printed."""
    from hemsmc.codegen.tables import choose_core_tables
    from hemsmc.host.build import build
    from hemsmc.host.engines import NativeEngine, plant_of
    from hemsmc.host.log import compute_metrics
    from hemsmc.host.progress import quiet
    t0 = time.perf_counter()
    tables = choose_core_tables(cfg)
    t1 = time.perf_counter()
    b = build(cfg, "sim", cache, tables=tables, plant=plant_of(cfg, plant) if plant else None)
    t2 = time.perf_counter()
    try:
        with quiet():
            stats, log = NativeEngine(cache, plant).columns(cfg, scheme)
    finally:
        shutil.rmtree(b.directory, ignore_errors=True)
    t3 = time.perf_counter()
    metrics = compute_metrics(cfg, log, stats, t3 - t2, "native", scheme)
    metrics["core_n_Fc"] = tables.n_Fc
    return metrics, dict(tables_s=t1 - t0, build_s=t2 - t1, run_s=t3 - t2)
