"""What a sweep sample costs, and a sweep on a LocalCluster of 1 and of 2 workers.

    python3 bench/bench_sweep.py [--samples 16] [--config configs/sampled_case1.toml]
                                 [--spec configs/sweep_case1_densities.toml] [--warm 20]
                                 [--sweep 40] [--against DIR/results.csv] [--keep DIR]

1. Cost of one sample of the spec, in this process: core tables (codegen.tables), render +
   compile (host/build.py), run (the native batch process). First a cold sample (empty build
   cache, no plant kept: what a sample would cost without reuse), then --warm warm ones (the
   plant's template values kept in the process, the objects in the cache): their mean and median,
   and apart those that compiled nothing and those whose study chose a node layout no sample
   before had (its core, plant and batch objects compiled anew).
2. The first --samples samples of the spec on a LocalCluster of 1 worker, then of 2 (each a fresh
   cluster, its start included; the object cache warm for both): wall time, ratio, and every row
   of the two runs equal (the swept values and metrics).
3. A control: the same pure-Python CPU loop in 1 and in 2 processes, right before the sweeps: the
   parallelism this machine gives at the time (2.0x on two idle cores; less when other work
   shares them, and no sweep can beat it).
4. The first --sweep samples of the spec on a LocalCluster of 2 workers (a fresh cluster, its start
   included, no report; the build cache warm from the sections before, as in a second sweep): the
   wall time, and with --against (a results.csv of the same spec and config, e.g. one written
   before a change) whether every row's swept values and metrics equal that file's. --keep DIR
   keeps its results.csv there.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from hemsmc.codegen import config as C
from hemsmc.codegen import render
from hemsmc.host.sweep import spec as S
from hemsmc.host.sweep.run import read_results, run_sweep
from hemsmc.host.sweep.sample import COST_COLUMNS, run_sample

TIMING = set(COST_COLUMNS) | {"wall_s", "worker"}


def _spin(_) -> None:
    s = 0
    for i in range(3_000_000):
        s += i * i


def control_ratio(tasks: int = 4) -> float:
    """Wall time of `tasks` CPU-bound loops in 1 process over the same in 2 processes."""
    import multiprocessing
    walls = []
    for n in (1, 2):
        start = time.perf_counter()
        with multiprocessing.get_context("spawn").Pool(n) as pool:
            pool.map(_spin, range(tasks))
        walls.append(time.perf_counter() - start)
    return walls[0] / walls[1]


def _values(row: dict) -> dict:
    """A results row without its timing and worker: the swept values and the metrics."""
    return {k: v for k, v in row.items() if k not in TIMING}


def cost(base_raw, spec, index, cache):
    """The sample's results row, and whether it compiled (an object the cache did not have: its study
    chose a node layout no sample before it had)."""
    objects = Path(cache) / "obj"
    before = set(objects.glob("*.o"))
    r = run_sample(base_raw, spec, index, str(cache))
    assert r["status"] == "ok", r["error"]
    r["compiled"] = bool(set(objects.glob("*.o")) - before)
    return r


def print_costs(label: str, rows: list) -> None:
    for name, of in (("mean", statistics.mean), ("median", statistics.median)):
        m = {c: of([w[c] for w in rows]) for c in (*COST_COLUMNS, "wall_s")}
        head = f"  {label} ({name} of {len(rows)})"
        print(f"{head:<42}{m['tables_s']:6.3f} | {m['build_s']:6.3f} | {m['run_s']:6.3f} | {m['wall_s']:6.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "sampled_case1.toml"))
    ap.add_argument("--spec", default=str(ROOT / "configs" / "sweep_case1_densities.toml"))
    ap.add_argument("--samples", type=int, default=16, help="samples of the 1 vs 2 worker comparison")
    ap.add_argument("--warm", type=int, default=20, help="warm samples timed in this process")
    ap.add_argument("--sweep", type=int, default=40, help="samples of the 2-worker sweep (0: none)")
    ap.add_argument("--against", help="results.csv whose rows the 2-worker sweep must equal")
    ap.add_argument("--keep", help="directory to keep the 2-worker sweep's results.csv in")
    args = ap.parse_args()
    base_raw = C.to_dict(C.load(args.config))
    spec = S.load(args.spec, base_raw)
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        os.environ["HEMSMC_CACHE"] = str(cache)
        print(f"{'cost of one sample (s):':<42}tables | render + compile | run | whole")
        render._plant_contexts.clear()
        r = cost(base_raw, spec, 1000, cache)
        print(f"{'  cold (nothing reused)':<42}{r['tables_s']:6.3f} | {r['build_s']:6.3f} | {r['run_s']:6.3f} | "
              f"{r['wall_s']:6.3f}")
        warm = [cost(base_raw, spec, 1001 + i, cache) for i in range(args.warm)]
        print_costs("warm", warm)
        for label, part in (("warm, nothing compiled", [w for w in warm if not w["compiled"]]),
                            ("warm, a new node layout", [w for w in warm if w["compiled"]])):
            if part:
                print_costs(label, part)
        print(f"  control: a CPU-bound loop in 2 processes vs 1: {control_ratio():.2f}x")
        spec_path = Path(tmp) / "spec.toml"
        shutil.copy(args.spec, spec_path)
        walls, rows = {}, {}
        for n in (1, 2):
            out = Path(tmp) / f"sweep{n}"
            start = time.perf_counter()
            run_sweep(args.config, [], spec_path, out, workers=n, samples=args.samples, report=False,
                      stream=open(os.devnull, "w"))
            walls[n] = time.perf_counter() - start
            rows[n] = read_results(out / "results.csv")
            print(f"  LocalCluster of {n} worker(s): {args.samples} samples in {walls[n]:6.2f} s "
                  f"({walls[n] / args.samples:5.2f} s per sample, cluster start included)")
        same = sorted(rows[1]) == sorted(rows[2]) == list(range(args.samples)) and all(
            _values(rows[1][i]) == _values(rows[2][i]) for i in rows[1])
        print(f"  2 workers vs 1: {walls[1] / walls[2]:.2f}x faster; every row equal: {same}")
        ok = same
        if args.sweep:
            out = Path(tmp) / "sweep"
            start = time.perf_counter()
            run_sweep(args.config, [], spec_path, out, workers=2, samples=args.sweep, report=False,
                      stream=open(os.devnull, "w"))
            wall = time.perf_counter() - start
            print(f"  {args.sweep} samples on 2 workers: {wall:6.2f} s ({wall / args.sweep:5.3f} s per sample, "
                  f"cluster start included)")
            if args.keep:
                Path(args.keep).mkdir(parents=True, exist_ok=True)
                shutil.copy(out / "results.csv", Path(args.keep) / "results.csv")
            if args.against:
                mine, theirs = read_results(out / "results.csv"), read_results(Path(args.against))
                equal = sorted(mine) == sorted(theirs) and all(_values(mine[i]) == _values(theirs[i]) for i in mine)
                print(f"  every row equal to {args.against}: {equal}")
                ok = ok and equal
        load = os.getloadavg()
        print(f"  load average during the bench: {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} on {os.cpu_count()} cores")
        if not ok:
            sys.exit(1)


if __name__ == "__main__":
    main()
