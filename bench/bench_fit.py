"""Speed of `hemsmc fit`: 4 keys on 3,000 samples of model loops (major + minor loops, two rates, 1 % noise).

The data come from the paper's case-1 config at non-default densities and remanent strain, on the
config's own 32 x 32 nodes; the fit starts from the defaults on --nodes (default 16 x 16) and reports
the final residual at 32 x 32. Prints where the time goes and how far each key lands from the truth.

    python3 bench/bench_fit.py [--samples 3000] [--nodes 16x16] [--starts 1] [--seed 1] [--polish 3]
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from hemsmc.codegen import config
from hemsmc.host.fit.driver import parse_nodes, run_fit
from hemsmc.host.fit.synthetic import synthetic_loops

CASE1 = Path(__file__).resolve().parent.parent / "configs" / "paper_case1.toml"
KEYS = "densities.Fc_median,densities.sigma_c,densities.sigma_I,material.eps_R"
TRUTH = ["densities.Fc_median=1.35e5", "densities.sigma_c=0.22", "densities.sigma_I=2.9e5",
         "material.eps_R=[5.1018e-4, 5.1018e-4, -2.2e-4]"]
TRUE_VALUES = {"densities.Fc_median": 1.35e5, "densities.sigma_c": 0.22, "densities.sigma_I": 2.9e5,
               "material.eps_R": 1.1}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--nodes", default="16x16")
    ap.add_argument("--starts", type=int, default=1)
    ap.add_argument("--seed", type=int, default=1, help="seed of the noise")
    ap.add_argument("--polish", type=int, default=3, help="evaluations on the config's 32 x 32 nodes afterwards")
    args = ap.parse_args()
    start_cfg = config.load(CASE1)
    t0 = time.perf_counter()
    data = synthetic_loops(config.load(CASE1, TRUTH), args.samples, noise=0.01, seed=args.seed)
    t_data = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        rep = run_fit(start_cfg, data, KEYS, Path(out), parse_nodes(args.nodes, start_cfg), starts=args.starts,
                      report=lambda line: None, polish_nfev=args.polish)
        wall = time.perf_counter() - t0
    ts = rep["time_s"]
    print(f"data: {data.count} samples made in {t_data:.2f} s (32 x 32 nodes); load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"fit of 4 keys, nodes {args.nodes}, {args.starts} start(s): {wall:.1f} s wall "
          f"(fit {ts['fit']:.1f} s, of which model passes {ts['fit_model']:.1f} s; final/start evaluation at 32 x 32 "
          f"{ts['final_and_start_evaluation']:.1f} s; figures {ts.get('figures', 0):.1f} s)")
    if rep["polish"]:
        print(f"polish at 32 x 32: {rep['polish']['nfev']} evaluations, model {rep['polish']['model_s']:.1f} s")
    print(f"{rep['model_evaluations']} parameter sets evaluated in {rep['passes_over_data']} passes over the data; "
          f"starts: " + ", ".join(f"{r['nfev']} evaluations / {r['njev']} Jacobians" for r in rep["starts"]))
    for k in rep["identifiability"]["keys"]:
        err = k["value"] / TRUE_VALUES[k["key"]] - 1
        print(f"{k['key']}: {k['value']:.6g} (truth {TRUE_VALUES[k['key']]:.6g}, error {100 * err:+.2f} %, "
              f"standard error {100 * k['relative_standard_error']:.2f} %"
              f"{', flagged poorly determined' if k['poorly_determined'] else ''})")
    fr = rep["residual_final_nodes"]
    print("rms residual at 32 x 32: " + ", ".join(f"{c} {v['rms']:.3g}" for c, v in fr.items()))


if __name__ == "__main__":
    main()
