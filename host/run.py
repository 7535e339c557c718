"""One closed-loop run into a directory: log.csv as it goes, then metrics.json and figures.

The same function serves every engine (numpy reference, native build, target
over a serial link): only the engine differs.
"""
from __future__ import annotations

import time
from pathlib import Path

from hemsmc.codegen.config import Config

from .inputs import check_out_dir, output_dir
from .log import LogWriter, compute_metrics, read_log, write_metrics
from .logfmt import formatter
from .plots import plot_run
from .progress import Progress, phase


def run_to_dir(cfg: Config, engine, out_dir: Path, scheme: str | None = None,
               figures: bool = True, case: str = "") -> dict:
    """Run `engine` (host/engines.py), log and report; returns the metrics.
    `case` names the run in its metrics and figure titles. A failing run leaves its partial log.csv
    (the exception carries a note saying so); a run that fails before its first row leaves no
    directory it created."""
    scheme = scheme or cfg.simulation.scheme
    out_dir = Path(out_dir)
    check_out_dir(out_dir)
    engine.prepare(cfg)
    blocks = hasattr(engine, "execute_blocks")      # rows in bulk (the native engine)
    if blocks:
        formatter()                                 # the log's C formatter compiled or loaded, before the clock
    progress = Progress(f"{engine.name} {scheme}: closed loop", unit="step")
    with output_dir(out_dir) as wrote, LogWriter(out_dir / "log.csv") as log:
        start = time.perf_counter()
        try:
            if blocks:
                stats = engine.execute_blocks(cfg, scheme, log.write_block, progress)
            else:
                stats = engine.execute(cfg, scheme, log.write, progress)
        except BaseException as exc:
            if log.rows:
                wrote()
                exc.add_note(f"partial log: {log.path} ({log.rows_on_disk()} of {cfg.simulation.steps} rows)")
            raise
        finally:
            progress.close()
        wrote()
    wall = time.perf_counter() - start
    metrics = compute_metrics(cfg, read_log(out_dir / "log.csv"), stats, wall, engine.name, scheme, case)
    if hasattr(engine, "core_info"):
        metrics.update(engine.core_info(cfg))
    if getattr(engine, "plant", None) is not None:          # --plant: the plant's config, not cfg
        metrics.update(engine.plant.metrics(cfg))
    link = getattr(engine, "link_stats", None)
    if link:
        metrics["link"] = link
    if hasattr(engine, "report"):
        metrics.update(engine.report(stats))
    write_metrics(out_dir / "metrics.json", metrics)
    if figures:
        with phase(f"figures of {out_dir.name}"):
            plot_run(out_dir)
    return metrics
