"""The STM32F405 image: flash/RAM, and cycles per control update on the real part, in one run.

    python3 bench/bench_stm32.py [--config configs/stm32f405_case1.toml ...] [--bits 12]

For each config (and each --bits override), builds the stm32f405 image, runs the config's HIL
session on QEMU netduinoplus2 (-icount: instructions per update, max and mean), and estimates the
cycles of one update at 168 MHz for two placements of the core's tables:

  flash  the tables stay in flash (5 wait states), read through the ART accelerator. Data reads
         go through its D-cache: 8 lines of 128 bits (16 bytes). A read that hits costs nothing
         extra; a miss fetches the line from flash: 5 wait-state cycles more than a zero-wait read.
  RAM    the tables copied to SRAM (or CCM) at start-up: zero wait states, no stall.

Model: cycles = instructions + 5 x (ART D-cache misses of the update's table reads). One cycle per
instruction is the Cortex-M4's best case (loads that do not pipeline, FP multiply-accumulates and
taken branches take more), so both numbers are lower bounds of the compute; the difference between
them is the cost of the placement. The misses are counted by running the address trace of the
table reads (grid_pass in codegen/templates/hemsmc_core.c.j2: per E_I node the six map reals, then
its weight; the node's map row is HEMSMC_ROW_STEP rows after the previous one) through an 8-line LRU
cache of 16-byte lines, with the table addresses from the linked ELF, for every grid point of the
search range; an update costs its period passes times that (mean: the passes measured; max: the
core's bound on passes). Instruction fetches are not charged: the ART's 1 KiB instruction cache and
its prefetch are taken to cover the update's code (its size is printed; where it exceeds 1 KiB the
estimate is low by the fetch misses of the loop's first pass).
"""
from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
from collections import OrderedDict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from hemsmc.codegen import config
from hemsmc.host.build import BuildError, build, export_tree
from hemsmc.host.hil import HilEngine
from hemsmc.host.run import run_to_dir

HCLK = 168e6
WAIT_STATES = 5
LINE = 16            # bytes of a flash line and of an ART D-cache line (128 bits)
DCACHE_LINES = 8
MAP_STRIDE = 4       # reals of a map row in hemsmc_maps (HEMSMC_MAP_STRIDE)
SRAM, FLASH = 128 * 1024, 1024 * 1024


def defines(header: Path) -> dict:
    return {m[1]: int(m[2]) for m in re.finditer(r"#define (HEMSMC_\w+) \(?(-?\d+)", header.read_text())}


def symbols(elf: Path) -> dict:
    """name -> (address, size; 0 for a symbol without one)"""
    out = subprocess.run(["arm-none-eabi-nm", "-S", str(elf)], capture_output=True, text=True, check=True).stdout
    syms = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 4:
            syms[parts[3]] = (int(parts[0], 16), int(parts[1], 16))
        elif len(parts) == 3:
            syms[parts[2]] = (int(parts[0], 16), 0)
    return syms


def misses_of_pass(k: int, d: dict, maps: int, consts: int, real: int) -> int:
    """ART D-cache misses of one period pass of the core (grid_pass in hemsmc_core.c) at grid point
    k, from a cold cache: per Fc node i the map rows of its E_I nodes, HEMSMC_ROW_STEP rows apart
    from row (i, k), and each node's two weighted affine terms of grid point k."""
    cache: OrderedDict = OrderedDict()
    misses = 0

    def read(addr: int, size: int) -> None:
        nonlocal misses
        for line in range(addr // LINE, (addr + size - 1) // LINE + 1):
            if line in cache:
                cache.move_to_end(line)
            else:
                misses += 1
                cache[line] = None
                if len(cache) > DCACHE_LINES:
                    cache.popitem(last=False)

    n_fc, n_ei, row_step = d["HEMSMC_N_FC"], d["HEMSMC_N_EI"], d["HEMSMC_ROW_STEP"]
    for i in range(n_fc):
        m = maps + (i * d["HEMSMC_N_GRID"] + k) * MAP_STRIDE * real
        for j in range(n_ei):
            read(m + j * row_step * MAP_STRIDE * real, MAP_STRIDE * real)
            read(consts + ((k * n_fc + i) * n_ei + j) * 2 * real, 2 * real)
    return misses


def estimate(image, metrics: dict) -> dict:
    """Cycles = instructions (QEMU, one cycle each: a lower bound) + 5 wait states per ART D-cache
    miss of the table reads. The mean takes the measured passes per update; the max takes the
    core's proved bound on passes (HEMSMC_MAX_TRIALS), an upper bound far above the passes seen."""
    gen = image.directory / "gen"
    d = defines(gen / "hemsmc_config.h")
    syms = symbols(image.binary)
    needed = ("hemsmc_maps", "hemsmc_consts", "hemsmc_update")
    missing = [s for s in needed if s not in syms]
    if missing:
        raise RuntimeError(f"symbols {missing} not in the image: the core changed, update this model")
    real = d["HEMSMC_REAL_SIZE"]
    per_pass = [misses_of_pass(k, d, syms["hemsmc_maps"][0], syms["hemsmc_consts"][0], real)
                for k in range(d["HEMSMC_N_CELLS"] + 1)]
    updates = metrics["control_updates"]
    trials_mean = metrics["inverse_evaluations"] / updates
    trials_max = d["HEMSMC_MAX_TRIALS"]
    ins_max, ins_mean = metrics["update_instructions_max"], metrics["update_instructions_mean"]
    stall_max = WAIT_STATES * trials_max * max(per_pass)
    stall_mean = WAIT_STATES * trials_mean * sum(per_pass) / len(per_pass)
    code_bytes = sum(syms[s][1] for s in ("grid_pass", "invert", "hemsmc_update") if s in syms)
    return dict(ins_max=ins_max, ins_mean=ins_mean, trials_max=trials_max, trials_mean=trials_mean,
                misses_step_max=max(per_pass), misses_step_mean=sum(per_pass) / len(per_pass),
                flash_max=ins_max + stall_max, flash_mean=ins_mean + stall_mean,
                ram_max=ins_max, ram_mean=ins_mean, code_bytes=code_bytes,
                tables=image.report["flash_bytes"])


def bench(cfg, label: str, cache: Path) -> None:
    try:
        image = build(cfg, "stm32f405", cache)
    except (BuildError, config.ConfigError) as exc:
        print(f"{label}: not buildable for stm32f405: {str(exc).splitlines()[0]}")
        return
    z = image.report["size"]
    print(f"{label}: m = {image.report['dac_bits']}, {image.report['n_nodes']} nodes; image text {z['text']}, "
          f"data {z['data']}, bss {z['bss']} bytes: flash {z['flash']} of {FLASH} ({100 * z['flash'] / FLASH:.1f} %), "
          f"RAM {z['ram']} + 16384 stack of {SRAM} ({100 * (z['ram'] + 16384) / SRAM:.1f} %); "
          f"tables {image.report['flash_bytes']} bytes")
    with tempfile.TemporaryDirectory() as tmp:
        metrics = run_to_dir(cfg, HilEngine("qemu", cache=cache, target="stm32f405"), Path(tmp) / "run",
                             "sampled", figures=False)
    e = estimate(image, metrics)
    print(f"  QEMU netduinoplus2: {metrics['control_updates']} updates, instructions per update max "
          f"{e['ins_max']:.0f}, mean {e['ins_mean']:.0f}; period passes: bound {e['trials_max']}, mean "
          f"{e['trials_mean']:.2f}; max_rel_err_settled {metrics['max_rel_err_settled']:.4g}")
    print(f"  ART D-cache misses per period pass: max {e['misses_step_max']}, mean {e['misses_step_mean']:.1f} "
          f"(update code {e['code_bytes']} bytes: {'fits' if e['code_bytes'] <= 1024 else 'exceeds'} the 1 KiB I-cache)")
    for where in ("flash", "ram"):
        name = "tables in flash, ART on, 5 WS" if where == "flash" else "tables in SRAM/CCM, 0 WS   "
        mx, mean = e[f"{where}_max"], e[f"{where}_mean"]
        rate = 1.0 / (cfg.simulation.h * cfg.simulation.control_period)
        print(f"  {name}: cycles per update max {mx:.0f}, mean {mean:.0f} = {mx / HCLK * 1e6:.1f} us max at "
              f"168 MHz ({100 * mx * rate / HCLK:.1f} % of the config's {rate / 1e3:g} kHz period, "
              f"{100 * mx * 2.5e4 / HCLK:.1f} % of 25 kHz; at most {HCLK / mx / 1e3:.1f} kHz)")
    print(f"  make TABLES=ram: {ram_link(cfg)}; tables in flash cost "
          f"{100 * (e['flash_max'] / e['ram_max'] - 1):.0f} % more cycles (worst case)")


def ram_link(cfg) -> str:
    """Link the image with the hot tables in SRAM (make TABLES=ram): the SRAM it takes, or why not."""
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "fw"
        export_tree(cfg, tree, "stm32f405")
        proc = subprocess.run(["make", "-s", "-C", str(tree), "TABLES=ram"], capture_output=True, text=True)
        if proc.returncode != 0:
            why = [l for l in (proc.stdout + proc.stderr).splitlines() if "overflow" in l or "STACK" in l]
            return f"does not link ({why[0].split('ld: ')[-1].strip() if why else 'see make output'})"
        syms = symbols(tree / "build" / "hemsmc.elf")
        used = syms["_ebss"][0] - 0x20000000 + 16384
        return (f"links, the tables ({syms['_etables'][0] - syms['_stables'][0]} bytes) in SRAM: "
                f"{used} of {SRAM} bytes with the stack ({100 * used / SRAM:.1f} %)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", action="append", default=None, help="config(s); default: stm32f405_case1 (the board's 12-bit ADC)")
    ap.add_argument("--bits", type=int, action="append", default=[],
                    help="also run each config with dac.bits = BITS (e.g. 12)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a value of every config (repeatable), e.g. the sensor of a config made for "
                         "another board: --set sensor.adc_bits=12 --set sensor.gain=2.56e-7")
    args = ap.parse_args()
    paths = args.config or [str(ROOT / "configs" / "stm32f405_case1.toml")]
    with tempfile.TemporaryDirectory() as cache:
        for path in paths:
            name = Path(path).name + "".join(f" {s}" for s in args.set)
            bench(config.load(path, args.set), name, Path(cache))
            for bits in args.bits:
                try:
                    cfg = config.load(path, [*args.set, f"dac.bits={bits}"])
                except (config.ConfigError, ValueError) as exc:
                    print(f"{Path(path).name} with dac.bits={bits}: refused: {exc}")
                    continue
                bench(cfg, f"{name} dac.bits={bits}", Path(cache))


if __name__ == "__main__":
    sys.exit(main())
