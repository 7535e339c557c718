"""The 180-degree plant (codegen/science/hem180.py) against the MATLAB HEM package's 180-degree
polarization model under Octave, for the parameter set that maps onto ours (package_parameters):
a polarization loop E = 2e6 sin(2 pi 10 t) V/m on the package's field grid (257 levels on [-2, 2]
MV/m), h = 1e-4 s, both on 80 x 80 Gauss-Legendre nodes from the virgin state.

    python bench/hem180_vs_hemtool.py HEMTOOL_SRC_DIR

Prints, per variant, max |P_ours - P_package| over the third cycle relative to the loop's span,
and the coercive fields (P = 0) of both.
"""
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from hemsmc.codegen import config
from hemsmc.codegen.science.hem180 import package_parameters, simulated_plant_model

CASE1 = Path(__file__).resolve().parent.parent / "configs" / "paper_case1.toml"
HERE = Path(__file__).resolve().parent / "octave"


def coercive(E, P):
    k = np.where(np.diff(np.sign(P)) != 0)[0]
    return E[k] - P[k] * (E[k + 1] - E[k]) / (P[k + 1] - P[k])


def main(src: str) -> int:
    h, f, steps = 1e-4, 10.0, 3000
    grid = 4e6 / 256
    t = h * np.arange(1, steps + 1)
    E = np.round(2e6 * np.sin(2 * math.pi * f * t) / grid) * grid
    third = slice(2000, 3000)
    for switching in ("180", "180_norelax"):
        cfg = config.load(CASE1, [f"plant.switching={switching}", "quadrature.n_Fc=80", "quadrature.n_EI=80"])
        model = simulated_plant_model(cfg)
        ours = model.forward_outputs(E, h, model.initial_state(), ("P",))[0]["P"]
        d, mat = cfg.densities, cfg.material
        pkg = package_parameters(mat, d.Fc_median)
        params = dict(relax=int(switching == "180"), Nc=80, Ni=80, ec_bar=pkg["ec_bar"], sigma_c=d.sigma_c,
                      sigma_i=d.sigma_I, beta=pkg["beta"], eta=pkg["eta"], tau=pkg["tau"], P_r=pkg["P_r"],
                      delta_t=h, ecal_min=-2e6, ecal_max=2e6, ecal_n=257)
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            (tmp / "params.txt").write_text("".join(f"{k} {v!r}\n" for k, v in params.items()))
            np.savetxt(tmp / "fields.txt", E, fmt="%.17g")
            subprocess.run(["octave", "--no-gui", "-q", "--path", src, "--path", str(HERE), "--eval",
                            f"hemtool_180('{tmp}/params.txt', '{tmp}/fields.txt', '{tmp}/out.txt')"],
                           check=True, capture_output=True)
            theirs = np.loadtxt(tmp / "out.txt")
        span = np.ptp(ours[third])
        print(f"{switching}: max |dP| / span over the third cycle = {np.max(np.abs(ours - theirs)[third]) / span:.2e}"
              f" (span {span:.4f} C/m^2); coercive fields ours {np.round(coercive(E[third], ours[third]))}"
              f" package {np.round(coercive(E[third], theirs[third]))} V/m")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
