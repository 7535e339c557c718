"""One closed-loop run into a directory: log.csv as it goes, then metrics.json and figures.

The same function serves every engine (numpy reference, native build, target
over a serial link): only the controller object differs.
"""
from __future__ import annotations

import time
from pathlib import Path

from codegen.config import Config
from codegen.simulate import Controller, run

from .log import LogWriter, compute_metrics, read_log, write_metrics
from .plots import plot_run
from .progress import Progress


def run_to_dir(cfg: Config, controller: Controller, out_dir: Path, scheme: str | None = None,
               figures: bool = True, extra_metrics: dict | None = None) -> dict:
    """Run, log and report; returns the metrics. A failing run leaves its partial log.csv."""
    scheme = scheme or cfg.simulation.scheme
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with LogWriter(out_dir / "log.csv") as log:
        stats = run(cfg, controller, log.write, scheme=scheme,
                    progress=Progress(f"{controller.engine} {scheme}"))
    wall = time.perf_counter() - start
    metrics = compute_metrics(cfg, read_log(out_dir / "log.csv"), stats, wall, controller.engine, scheme)
    metrics.update(extra_metrics or {})
    write_metrics(out_dir / "metrics.json", metrics)
    if figures:
        plot_run(out_dir)
    return metrics
