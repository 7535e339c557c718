"""Speed of the numpy reference: per forward step and per control update.

    python3 bench/bench_reference.py [--config configs/paper_case1.toml]

Prints microseconds per plant forward step (the plant's quadrature), per
control update of the sampled loop (law + bisection inverse over a control
period), and the wall time of the paper's run in both schemes. This is the
baseline the generated C is compared with (bench/bench_native.py).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


from hemsmc.codegen import config
from hemsmc.codegen.science.control import Measurement, ReferenceController
from hemsmc.codegen.science.model import plant_model, prepared_state
from hemsmc.codegen.science.simulate import reference_strain, run


def per_call(fn, n: int) -> float:
    start = time.perf_counter()
    for i in range(n):
        fn(i)
    return (time.perf_counter() - start) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/paper_case1.toml")
    args = ap.parse_args()
    cfg = config.load(args.config)
    h = cfg.simulation.h

    model = plant_model(cfg)
    state = [prepared_state(model, cfg)]

    def forward_step(i):
        E = 1e6 * (1 + (i % 100) / 100)
        state[0] = model.step(state[0], E, h)
        model.strain(state[0], E)

    t_fwd = per_call(forward_step, 2000)
    print(f"forward step, {cfg.quadrature.n_Fc}x{cfg.quadrature.n_EI} nodes: {t_fwd * 1e6:.1f} us")

    ctrl = ReferenceController(cfg)

    def update(i):
        t = i * h * cfg.simulation.control_period
        ref, ref_dot = reference_strain(cfg, t)
        ctrl.update(Measurement(t, ref, ref, ref_dot))

    t_upd = per_call(update, 300)
    print(f"control update (law + bisection inverse, {ctrl.inverse.max_evaluations} trials max, "
          f"{cfg.quadrature.n_Fc * cfg.quadrature.n_EI} nodes): {t_upd * 1e6:.1f} us")

    for scheme in ("paper", "sampled"):
        start = time.perf_counter()
        run(cfg, ReferenceController(cfg), lambda row: None, scheme=scheme)
        print(f"paper's run ({cfg.simulation.steps} steps), scheme {scheme}: {time.perf_counter() - start:.2f} s")


if __name__ == "__main__":
    main()
