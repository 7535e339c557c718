"""Native C against the numpy reference, in one run.

    python3 bench/bench_native.py [--config configs/paper_case1.toml] [--repeat 5]

0. The commands: `hemsmc simulate` and `hemsmc run` on the config (each its own process, log.csv and
   metrics.json into a temporary directory, no figures), their own `wall_s` (metrics.json: the closed
   loop and its log, build excluded) and the ratio. `run` is run --repeat times (its build cached
   after the first): its best and median wall_s, each against the one `simulate`.
1. The paper's run (5000 steps), both schemes, side by side: the numpy reference engine (rows
   discarded) vs the native engine (generated C, double and float, own plant and core in one batch
   process; build time excluded) returning every row as columns (NativeEngine.columns), and the
   same with a Python dict per row (NativeEngine.execute: the engine interface of a row at a time;
   log.csv is written from NativeEngine.execute_blocks, blocks of columns as they arrive). The native
   wall time includes the process start and the Python side; the C side is the sum of the
   microseconds the process reports per period. Each native time is the best of --repeat runs.
   CPU time (user + system, this process and its children) is printed beside: on a loaded machine
   wall times say more about the load than about the code.
2. One control update: the numpy reference controller (the config's quadrature), its numpy twin
   on the core's reduced tables, and the C core (bench/c/core_bench.c, -O2), in microseconds.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from hemsmc.codegen import config, render
from hemsmc.codegen.science.control import Measurement, ReferenceController
from hemsmc.codegen.science.simulate import reference_strain
from hemsmc.codegen.tables import TableModel, choose_core_tables
from hemsmc.firmware import FIRMWARE_DIR
from hemsmc.host.build import warning_flags
from hemsmc.host.engines import NativeEngine, ReferenceEngine


def cpu_seconds() -> float:
    """CPU time of this process and of its finished children (user + system)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def timed_run(engine, cfg, scheme):
    engine.prepare(cfg)
    start, cpu = time.perf_counter(), cpu_seconds()
    stats = engine.execute(cfg, scheme, lambda row: None)
    return time.perf_counter() - start, stats, cpu_seconds() - cpu


def timed_columns(engine, cfg, scheme, repeat):
    engine.prepare(cfg)
    best = None
    for _ in range(repeat):
        start, cpu = time.perf_counter(), cpu_seconds()
        stats, cols = engine.columns(cfg, scheme)
        wall, cpu = time.perf_counter() - start, cpu_seconds() - cpu
        assert cols["t"].size == cfg.simulation.steps
        if best is None or wall < best[0]:
            best = (wall, stats, cpu)
    return best


def command_wall(command: str, config: str, out: Path) -> float:
    """`hemsmc COMMAND --config CONFIG` in its own process; its metrics.json wall_s."""
    shutil.rmtree(out, ignore_errors=True)
    subprocess.run([sys.executable, "-m", "hemsmc", command, "--config", config, "--out", str(out), "--no-figures"],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return json.loads((out / "metrics.json").read_text())["wall_s"]


def commands(config: str, repeat: int) -> None:
    name = Path(config).stem
    print(f"the commands on {name} (each its own wall_s from metrics.json; build excluded)")
    with tempfile.TemporaryDirectory() as tmp:
        sim = command_wall("simulate", config, Path(tmp) / "simulate")
        runs = sorted(command_wall("run", config, Path(tmp) / "run") for _ in range(repeat))
    best, median = runs[0], statistics.median(runs)
    print(f"  hemsmc simulate --config {name}: wall_s {sim:7.4f} s")
    print(f"  hemsmc run --config {name}:      wall_s {best:7.4f} s best, {median:7.4f} s median of {repeat}")
    print(f"  ratio simulate / run: {sim / best:6.1f}x (best), {sim / median:6.1f}x (median)")


def per_update_numpy(controller, cfg, n=300):
    T = cfg.simulation.h * cfg.simulation.control_period
    start = time.perf_counter()
    for k in range(n):
        ref, ref_dot = reference_strain(cfg, k * T)
        controller.update(Measurement(k * T, ref, ref, ref_dot))
    return (time.perf_counter() - start) / n


def per_update_c(cfg, workdir: Path, n=20000) -> float:
    gen = render.generate(cfg, plant=False)
    render.write(gen, workdir)
    exe = workdir / "core_bench"
    subprocess.run(["cc", *warning_flags(cfg.firmware.real), "-O2", f"-I{workdir}", f"-I{FIRMWARE_DIR}",
                    str(workdir / "hemsmc_core.c"), str(ROOT / "bench" / "c" / "core_bench.c"), "-lm",
                    "-o", str(exe)], check=True)
    out = subprocess.run([str(exe), str(n)], capture_output=True, text=True, check=True).stdout
    return float(out.split()[0]) * 1e-9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "paper_case1.toml"))
    ap.add_argument("--repeat", type=int, default=5, help="native runs per case, the best is kept")
    args = ap.parse_args()
    commands(args.config, args.repeat)
    print("paper's run, 5000 steps (build excluded)")
    for scheme, law in (("paper", "paper"), ("sampled", "discrete")):
        cfg = config.load(args.config, [f"controller.law={law}"])
        t_np, _, cpu_np = timed_run(ReferenceEngine(), cfg, scheme)
        for real in ("double", "float"):
            c = config.load(args.config, [f"controller.law={law}", f"firmware.real={real}"])
            t_c, stats, cpu_c = timed_columns(NativeEngine(), c, scheme, args.repeat)
            t_rows, _, _ = timed_run(NativeEngine(), c, scheme)
            c_side = sum(stats.update_cost) * 1e-6
            print(f"  scheme {scheme:7s} law {law:8s} numpy {t_np:6.3f} s | native {real:6s} {t_c:6.4f} s "
                  f"(C side {c_side:6.4f} s; dict per row {t_rows:6.4f} s) | ratio {t_np / t_c:6.1f}x wall, "
                  f"{t_np / c_side:6.1f}x C side, {t_np / t_rows:5.1f}x with dict rows | CPU time numpy "
                  f"{cpu_np:6.3f} s, native {cpu_c:6.4f} s: {cpu_np / cpu_c:6.1f}x")
    load = os.getloadavg()
    print(f"  load average: {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} on {os.cpu_count()} cores")
    print("one control update (sampled loop, 8 bisection trials)")
    cfg = config.load(args.config)
    ref = per_update_numpy(ReferenceController(cfg), cfg)
    with tempfile.TemporaryDirectory() as tmp:
        for real in ("double", "float"):
            c = config.load(args.config, [f"firmware.real={real}"])
            tables = choose_core_tables(c)
            twin = per_update_numpy(ReferenceController(c, TableModel(tables)), c)
            t_c = per_update_c(c, Path(tmp) / real)
            print(f"  {real:6s}: numpy reference ({cfg.quadrature.n_Fc * cfg.quadrature.n_EI} nodes) "
                  f"{ref * 1e6:8.1f} us | numpy twin ({tables.n_nodes} nodes) {twin * 1e6:7.1f} us | "
                  f"C core {t_c * 1e6:6.2f} us | ratio {ref / t_c:6.0f}x vs reference, {twin / t_c:5.0f}x vs twin")


if __name__ == "__main__":
    main()
