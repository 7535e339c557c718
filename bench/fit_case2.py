"""Case 2 closed by identification: fit the inverse model's densities to loops of the case-2 plant, then
run the paper's e_max procedure (`hemsmc calibrate`) with case 1, case 2 and the fitted config.

Loops: the case-2 plant (the config's own 32 x 32 nodes) under major + minor loops at two rates, 3,000
samples, 1 % noise, eps_mat and P. Fit: `hemsmc fit --model inverse` of densities.Fc_median, sigma_c,
sigma_I (16 x 16 nodes), written as inverse.*_error. Every calibration starts from case 1's e_max
(0.56184), so that a good inverse is not credited with case 2's larger starting value.

    python3 bench/fit_case2.py [--out out/fit_case2] [--engine numpy|native]
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from hemsmc.codegen import config
from hemsmc.host import cli
from hemsmc.host.fit.synthetic import synthetic_loops, write_csv

ROOT = Path(__file__).resolve().parent.parent
CASE1, CASE2 = ROOT / "configs" / "paper_case1.toml", ROOT / "configs" / "paper_case2.toml"
KEYS = "densities.Fc_median,densities.sigma_c,densities.sigma_I"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/fit_case2")
    ap.add_argument("--engine", choices=("numpy", "native"), default="numpy")
    ap.add_argument("--samples", type=int, default=3000)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = synthetic_loops(config.load(CASE2), args.samples, noise=0.01, seed=1)
    write_csv(data, out / "loops.csv")
    t0 = time.perf_counter()
    assert cli.main(["fit", "--config", str(CASE2), "--data", str(out / "loops.csv"), "--fit", KEYS,
                     "--model", "inverse", "--out", str(out / "fit")]) == 0
    t_fit = time.perf_counter() - t0
    rep = json.loads((out / "fit" / "fit_report.json").read_text())
    fitted = config.load(out / "fit" / "fitted.toml")
    rows = []
    for name, path in (("case 1", CASE1), ("case 2", CASE2), ("case 2, fitted inverse", out / "fit" / "fitted.toml")):
        run = out / name.replace(" ", "_").replace(",", "")
        code = cli.main(["calibrate", "--config", str(path), "--out", str(run), "--engine", args.engine,
                         "--start", "0.56184"])
        cal = json.loads((run / "calibration.json").read_text())
        m = json.loads((run / "metrics.json").read_text())
        inv = config.load(path).inverse
        rows.append((name, inv, cal, m, code))
    print(f"\nfit of the inverse model's densities: {t_fit:.1f} s, {rep['model_evaluations']} model evaluations; "
          f"load average {os.getloadavg()[0]:.1f}")
    for k in rep["identifiability"]["keys"]:
        print(f"  {k['key']}: {k['value']:.6g} +- {100 * k['relative_standard_error']:.2g} % "
              f"(plant {getattr(fitted.densities, k['key'].split('.')[1]):.6g})")
    print(f"\n| config ({args.engine}) | inverse errors (Fc_median, sigma_c, sigma_I) | e_max calibrated (runs) | "
          f"b max abs(e), last run | max rel err settled | rms rel err | max abs(e) settled |")
    print("|---|---|---|---|---|---|---|")
    for name, inv, cal, m, code in rows:
        errs = ", ".join(f"{100 * v:+.2f} %" for v in (inv.Fc_median_error, inv.sigma_c_error, inv.sigma_I_error))
        print(f"| {name} | {errs} | {cal['e_max']:.5g} ({len(cal['iterations'])}{'' if code == 0 else ', NOT converged'}) "
              f"| {cal['iterations'][-1]['measured_b_max_e']:.4g} | {100 * m['max_rel_err_settled']:.2f} % | {100 * m['rms_rel_err']:.2f} % "
              f"| {m['max_abs_inv_err_settled']:.3g} |")


if __name__ == "__main__":
    main()
