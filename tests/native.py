"""Helpers of the generated-C tests: generation, compilation of the core driver, and tool checks."""
from __future__ import annotations

import shutil
import subprocess
from functools import lru_cache
from pathlib import Path

from hemsmc.codegen import render
from hemsmc.codegen.config import Config
from hemsmc.firmware import FIRMWARE_DIR
from hemsmc.host.build import warning_flags
from tools import require_tool

HERE = Path(__file__).resolve().parent


def generate_to(cfg: Config, out: Path, plant: bool = True) -> render.Generated:
    gen = render.generate(cfg, plant=plant)
    render.write(gen, out)
    return gen


def compile_driver(cfg: Config, out: Path, cc: str = "cc") -> Path:
    """Generate cfg into out/ and build tests/c/core_driver.c against it."""
    require_tool(cc)
    generate_to(cfg, out)
    exe = out / "core_driver"
    cmd = [cc, *warning_flags(cfg.firmware.real), "-O2", f"-I{out}", f"-I{FIRMWARE_DIR}",
           str(out / "hemsmc_core.c"), str(out / "hemsmc_plant.c"), str(HERE / "c" / "core_driver.c"),
           "-lm", "-o", str(exe)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return exe


def drive(exe: Path, lines: list[str]) -> list[str]:
    proc = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.splitlines()


@lru_cache(maxsize=None)
def have(tool: str) -> bool:
    return shutil.which(tool) is not None
