"""Real-time mode: footprint, cost and the paper's run on both targets.

    python3 bench/bench_realtime.py [--config configs/sampled_case1.toml] [--runs 3]

1. The MCU image: text/data/bss of the exported firmware tree (``hemsmc generate --target
   mps2-an386``: no virtual actuator, what a real board carries) and of the QEMU image (with it).
2. The virtual actuator of the M4 against the converged plant: forward error (one code a period over
   the convergence study's excitation), node counts, flash.
3. ``hemsmc stream`` of the paper's run on QEMU and on the host build, reference streamed and generated
   on the target, `--runs` times each: periods, overruns, underruns, lost rows, late ticks (the host
   not running the process), settled max relative error, update cost, tick interval min/max.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from hemsmc.codegen import config, vplant
from hemsmc.codegen.tables import study_codes
from hemsmc.host.build import build, export_tree
from hemsmc.host.stream.run import run_stream

ROOT = Path(__file__).resolve().parent.parent
KEYS = ("periods", "overruns", "reference_underruns", "telemetry_lost", "late_ticks", "max_rel_err_settled",
        "update_ticks_max", "update_instructions_max", "plant_instructions_max", "update_us_max",
        "tick_interval_min", "tick_interval_max", "wall_s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(ROOT / "configs" / "sampled_case1.toml"))
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    cfg = config.load(args.config)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tree = export_tree(cfg, tmp / "tree")["size"]
        qemu_image = build(cfg, "mps2-an386").report["size"]
        print(f"exported tree (real board): text {tree['text']}, data {tree['data']}, bss {tree['bss']}")
        print(f"QEMU image (with the virtual actuator): text {qemu_image['text']}, data {qemu_image['data']}, "
              f"bss {qemu_image['bss']}")
        t = vplant.build_vplant_tables(cfg)
        err = vplant.forward_error(cfg, t, study_codes(cfg))
        print(f"M4 virtual actuator: {t.core.n_Fc} x {t.core.n_EI} nodes, {t.flash_bytes(4)} bytes of tables; "
              f"vs the converged plant: eps_mat {err['eps_mat']:.3g}, eps {err['eps']:.3g} (relative)")
        for mode in ("qemu", "native-pty"):
            for reference in ("stream", "target"):
                for run in range(args.runs):
                    m = run_stream(cfg, tmp / f"{mode}-{reference}-{run}", mode, reference=reference,
                                   figures=False, progress=False)
                    print(f"{mode:10s} {reference:6s} " + " ".join(
                        f"{k}={m[k]:.4g}" if isinstance(m[k], float) else f"{k}={m[k]}" for k in KEYS if k in m))


if __name__ == "__main__":
    main()
