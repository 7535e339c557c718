"""Build the firmware: generate the core for a config, compile it, cache the result by hash.

Targets: ``host`` (the system cc; a POSIX process that speaks the protocol on
stdin/stdout and carries the simulated plant), ``sim`` (the system cc; the same
core and plant as a batch process for native closed-loop runs,
firmware/boards/host/sim_batch.c), ``mps2-an386`` (arm-none-eabi-gcc, a Cortex-M4F image for QEMU)
and ``stm32f405`` (arm-none-eabi-gcc, an image for the STM32F405, which QEMU runs as
netduinoplus2). The cache key covers the config hash, the real type, the target, the compiler, every
template, the generator's Python modules and every firmware source, so a change to any of them (a
change in how the tables are computed too) rebuilds. Host objects are cached apart, by the compiler,
their flags and the comment-free text of their source and the headers it can include: configs that
differ only in the core (a sweep over the inverse model) recompile the core and reuse the plant and
firmware objects, and the batch build (tables loaded at start, no config hash compiled in) reuses
the core too where only its tables differ.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from hemsmc.codegen import render
from hemsmc.codegen.config import Config, ConfigError, to_toml
from hemsmc.codegen.science.output import ramps
from hemsmc.firmware import FIRMWARE_DIR

WARNINGS = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror"]
FLOAT_WARNINGS = ["-Wdouble-promotion", "-Wfloat-conversion"]
FIRMWARE_SOURCES = ("main.c", "protocol.c", "realtime.c", "link.c", "dac.c")
FIRMWARE_HEADERS = ("protocol.h", "protocol_wire.h", "hal.h", "realtime.h", "link.h", "dac.h", "virtual_actuator.h")
BOARD_COMMON = ("txq.c",)   # shared by the boards (their Makefiles add it themselves)
MCU_TARGETS = ("mps2-an386", "stm32f405")   # boards under firmware/boards/ built with arm-none-eabi-gcc
VIRTUAL_ACTUATOR_TARGETS = ("mps2-an386",)  # boards whose image carries a simulated plant (no hardware)
HOST_TARGETS = ("host", "sim")              # built with the system cc, with the simulated plant
BINARIES = {"host": "hemsmc_native", "sim": "hemsmc_sim", **{t: "hemsmc.elf" for t in MCU_TARGETS}}


class BuildError(RuntimeError):
    """A compiler is missing or a compile failed; the message carries the command and its output."""


@dataclass(frozen=True)
class Build:
    target: str
    directory: Path      # build directory (generated sources in gen/)
    binary: Path
    report: dict

    def command(self) -> list[str]:
        """How to start the binary: the batch process with the tables file it loads."""
        if self.target == "sim":
            return [str(self.binary), str(self.directory / "gen" / render.TABLES_BLOB)]
        return [str(self.binary)]


def cache_root() -> Path:
    return Path(os.environ.get("HEMSMC_CACHE", Path.home() / ".cache" / "hemsmc"))


def sanitize_flags() -> list[str]:
    """HEMSMC_SANITIZE=1: host builds with AddressSanitizer and UndefinedBehaviorSanitizer, every
    finding fatal (the process aborts, the session fails naming it)."""
    if os.environ.get("HEMSMC_SANITIZE", "0") in ("", "0"):
        return []
    return ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g"]


def warning_flags(real: str) -> list[str]:
    return WARNINGS + (FLOAT_WARNINGS if real == "float" else [])


def find_compiler(target: str) -> str:
    name = "arm-none-eabi-gcc" if target in MCU_TARGETS else os.environ.get("CC", "cc")
    path = shutil.which(name)
    if path is None:
        hint = ("install a C compiler (e.g. apt-get install gcc)" if target not in MCU_TARGETS else
                "apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi")
        raise BuildError(f"no compiler '{name}' for target {target}: {hint}")
    return path


def mcu_extra_flags(cfg: Config) -> str:
    """Warnings the board Makefile adds for this config (the float-only ones)."""
    return " ".join(FLOAT_WARNINGS if cfg.firmware.real == "float" else [])


def build_inputs() -> list[Path]:
    """Everything a build is made of besides the config: the templates, the generator's Python (how
    the tables are computed), the firmware sources and the board profiles (with host/boards.py,
    which turns them into make variables)."""
    codegen = render.TEMPLATES.parent
    return sorted(list(render.TEMPLATES.glob("*.j2")) + list(codegen.rglob("*.py"))
                  + list(FIRMWARE_DIR.rglob("*.[ch]")) + list(FIRMWARE_DIR.rglob("profiles/*.toml"))
                  + [Path(__file__).with_name("boards.py")]
                  + list(FIRMWARE_DIR.rglob("Makefile")) + list(FIRMWARE_DIR.rglob("*.ld")))


def _sources_digest() -> str:
    h = hashlib.sha256()
    root = render.TEMPLATES.parent.parent
    for path in build_inputs():
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def board_profile(cfg: Config, target: str, profile=None):
    """The board profile of an stm32f405 build (the given one, else the board QEMU models), cfg
    checked against it (ConfigError: it does not run there); None for the other targets. A ramped
    output (dac.shape = "ramp") builds for the native batch process only: the firmware's output stage
    writes one code a period."""
    if ramps(cfg) and target != "sim":
        raise ConfigError(f"dac.shape = \"ramp\": the firmware (target {target}) writes one DAC code a period; "
                          f"a ramped output runs on the numpy and native engines (run, compare, tune, sweep); "
                          f"allowed here: dac.shape = \"hold\"")
    if target != "stm32f405":
        return None
    from . import boards
    profile = profile if profile is not None else boards.load_board(boards.QEMU_BOARD)
    boards.check_config(cfg, profile)
    return profile


def build(cfg: Config, target: str = "host", cache: Path | None = None, tables=None,
          plant: Config | None = None) -> Build:
    """Generate and compile (or reuse the cached build of) cfg for `target`; `tables`: the core's
    tables (codegen.tables.choose_core_tables of cfg) when the caller has them; `plant`: the config of
    the simulated plant (the native plant, the virtual actuator) when it is not cfg (Config.with_plant). An stm32f405 image
    is for the board QEMU models (netduinoplus2); generate --board builds for another."""
    if target not in BINARIES:
        raise BuildError(f"target {target!r}: must be one of {', '.join(map(repr, BINARIES))}")
    profile = board_profile(cfg, target)
    cc = find_compiler(target)
    extra = sanitize_flags() if target in HOST_TARGETS else []
    plant_key = f"|plant {plant.hash()}" if plant is not None else ""
    if cfg.firmware.vplant_accuracy and _virtual(cfg, target, plant):    # out of the hash, in the image
        plant_key += f"|vplant_accuracy {cfg.firmware.vplant_accuracy!r}"
    key = hashlib.sha256(f"{cfg.hash()}{plant_key}|{target}|{cc}|{extra}|{_sources_digest()}".encode()).hexdigest()[:20]
    directory = Path(cache or cache_root()) / f"{target}-{key}"
    binary = directory / BINARIES[target]
    cached = _cached(target, directory, binary)
    if cached is not None:
        return cached
    # the QEMU image carries the virtual actuator (codegen/vplant.py) that serves its strain read, when
    # it can hold its tables (stream --qemu refuses a config it cannot: vplant.require_fits)
    gen = render.generate(cfg, plant=(target in HOST_TARGETS), vplant=_virtual(cfg, target, plant),
                          tables=tables, plant_cfg=plant, tables_loaded=(target == "sim"))
    tmp = directory.with_name(directory.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    render.write(gen, tmp / "gen")
    if target == "sim":
        (tmp / "gen" / render.TABLES_BLOB).write_bytes(render.tables_blob(gen.tables, cfg.firmware.real))
    try:
        if target in HOST_TARGETS:
            _compile_host(cfg, cc, tmp, target, Path(cache or cache_root()) / "obj")
        else:
            _compile_mcu(cfg, tmp, target, profile, _virtual(cfg, target, plant))
            gen.report["size"] = elf_size(tmp / "hemsmc.elf")
            (tmp / "gen" / "hemsmc_report.json").write_text(json.dumps(gen.report, indent=2) + "\n")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return _publish(tmp, Build(target, directory, binary, gen.report))


def _cached(target: str, directory: Path, binary: Path) -> Build | None:
    """The build in `directory` if it is whole: its binary and its report (written last)."""
    report = directory / "gen" / "hemsmc_report.json"
    if binary.exists() and report.exists():
        return Build(target, directory, binary, json.loads(report.read_text()))
    return None


def _publish(tmp: Path, fresh: Build) -> Build:
    """Move a finished build from `tmp` to its place in the cache. Another process (a parallel run
    on the same cache) may have put the same build there meanwhile: that one is kept, since it may
    be running, and this one dropped; an incomplete one (a crash) is replaced."""
    kept = _cached(fresh.target, fresh.directory, fresh.binary)
    if kept is None:
        shutil.rmtree(fresh.directory, ignore_errors=True)
        try:
            tmp.rename(fresh.directory)
            return fresh
        except OSError:         # one appeared between the check and the rename
            kept = _cached(fresh.target, fresh.directory, fresh.binary)
            if kept is None:
                raise
    shutil.rmtree(tmp, ignore_errors=True)
    return kept


def _run(cmd: list[str], cwd: Path) -> None:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"compile failed ({' '.join(cmd)}):\n{proc.stdout}{proc.stderr}")


def _compile_host(cfg: Config, cc: str, directory: Path, target: str, objects: Path) -> None:
    fw = FIRMWARE_DIR
    flags = [*warning_flags(cfg.firmware.real), *sanitize_flags(), "-O2", "-Igen", f"-I{fw}"]
    if target == "host":
        flags += ["-DHEMSMC_VIRTUAL_ACTUATOR",
                  "-DHEMSMC_RT_TELEMETRY_ROWS=1024"]   # a host process can afford a second of rows
        sources = [*(fw / s for s in FIRMWARE_SOURCES + BOARD_COMMON), fw / "boards" / "host" / "board.c"]
    else:       # the batch process loads the core's tables at start: the core compiles once for a sweep
        flags += ["-DHEMSMC_TABLES_LOADED"]
        sources = [fw / "boards" / "host" / "sim_batch.c"]
    objs = [_object(cc, flags, src, directory, objects)
            for src in [directory / "gen" / "hemsmc_core.c", directory / "gen" / "hemsmc_plant.c", *sources]]
    link = [cc, *sanitize_flags(), *map(str, objs), "-lm", "-o"]
    exe = objects / f"{BINARIES[target]}-{hashlib.sha256(chr(0).join(link).encode()).hexdigest()[:24]}"
    if not exe.exists():        # the same objects linked once
        tmp = exe.with_name(exe.name + f".tmp{os.getpid()}")
        _run([*link, str(tmp)], directory)
        os.replace(tmp, exe)
    shutil.copy2(exe, directory / BINARIES[target])


def _object(cc: str, flags: list[str], source: Path, directory: Path, objects: Path) -> Path:
    """One translation unit compiled, or the cached object of the same code: keyed by the compiler, the
    flags and the text of the source and of every header it can include (its own directory's and those
    of the -I flags), their comments emptied (what is generated from a config's numbers and names but
    not compiled, as a sweep's samples differ in; the preprocessor would see the same)."""
    h = hashlib.sha256("|".join([cc, _compiler_identity(cc), *flags]).encode())
    dirs = [source.parent] + [directory / f[2:] for f in flags if f.startswith("-I")]
    for path in [source, *sorted({p for d in dirs for p in Path(d).glob("*.h")})]:
        h.update(b"\0" + str(path.name).encode() + b"\0" + _code_text(path.read_text()).encode())
    obj = objects / f"{source.stem}-{h.hexdigest()[:24]}.o"
    if not obj.exists():
        objects.mkdir(parents=True, exist_ok=True)
        tmp = obj.with_name(obj.name + f".tmp{os.getpid()}")
        _run([cc, *flags, "-c", str(source), "-o", str(tmp)], directory)
        os.replace(tmp, obj)
    return obj


# a C string or character literal (kept as it is), or a comment (emptied: one space, or its newlines)
_C_LITERAL_OR_COMMENT = re.compile(r'"(?:\\.|[^"\\\n])*"|\'(?:\\.|[^\'\\\n])*\'|/\*.*?\*/|//[^\n]*', re.S)


def _code_text(text: str) -> str:
    """C text with every comment replaced by a space, or by its newlines (so that __LINE__ stays)."""
    def empty(m: re.Match) -> str:
        s = m.group(0)
        return s if s[0] in "\"'" else ("\n" * s.count("\n") or " ")
    return _C_LITERAL_OR_COMMENT.sub(empty, text)


@functools.cache
def _compiler_identity(cc: str) -> str:
    """`cc --version`, once a process: a compiler (and its headers) updated in place keys new objects."""
    return subprocess.run([cc, "--version"], capture_output=True, text=True).stdout


def board_make_vars(cfg: Config, profile) -> list[str]:
    """The board Makefile's variables of a profile (none for a board without profiles)."""
    if profile is None:
        return []
    from .boards import make_vars
    return make_vars(profile, cfg)


def _virtual(cfg: Config, target: str, plant: Config | None) -> bool:
    """Whether the image of `target` carries a virtual actuator (of the plant's config)."""
    from hemsmc.codegen.vplant import fits
    return target in VIRTUAL_ACTUATOR_TARGETS and fits(plant if plant is not None else cfg)


def _compile_mcu(cfg: Config, directory: Path, target: str, profile=None, virtual: bool = False) -> None:
    board = FIRMWARE_DIR / "boards" / target
    gen_srcs = ["hemsmc_core.c"] + (["hemsmc_vplant.c"] if virtual else [])
    srcs = " ".join(str(p) for p in [*(directory / "gen" / g for g in gen_srcs),
                                    *[FIRMWARE_DIR / s for s in FIRMWARE_SOURCES]])
    cmd = ["make", "-s", "-C", str(board), f"OUT={directory}", "NAME=hemsmc", f"SRCS={srcs}",
           f"INC={directory / 'gen'} {FIRMWARE_DIR}",
           f"EXTRA_CFLAGS={mcu_extra_flags(cfg)}{' -DHEMSMC_VIRTUAL_ACTUATOR' if virtual else ''}",
           *board_make_vars(cfg, profile)]
    _run(cmd, directory)


def elf_size(elf: Path) -> dict:
    """arm-none-eabi-size of an image: text, data, bss in bytes (flash = text + data, RAM = data + bss)."""
    out = subprocess.run(["arm-none-eabi-size", str(elf)], capture_output=True, text=True, check=True).stdout
    text, data, bss = (int(v) for v in out.splitlines()[1].split()[:3])
    return dict(text=text, data=data, bss=bss, flash=text + data, ram=data + bss)


TREE_MAKEFILE = """\
# hemsmc firmware for {board}{profile}, config {hash}. Generated.
# Needs arm-none-eabi-gcc and newlib (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi);
# the QEMU recipes also qemu-system-arm and hemsmc (HEMSMC=... to call it otherwise).
#
#   make               build build/hemsmc.elf (and print its size)
#   make session       QEMU {machine} with the image, a HIL session against it with this tree's
#                      config (hemsmc_config.toml) into $(OUT)/, QEMU ended afterwards
#   make qemu          QEMU alone, UART0 on 127.0.0.1:$(PORT) (ends with the make: Ctrl-C); then
#   make hil           in another terminal: the HIL session against it
#   make clean
# Variables: PORT (default 4321), OUT (default hil-out), HEMSMC (default hemsmc), HIL_FLAGS (more
# options of hemsmc hil, e.g. --no-figures).
SHELL := /bin/bash
HEMSMC ?= hemsmc
PORT ?= 4321
OUT ?= hil-out
QEMU_FLAGS = -M {machine} -nographic -monitor none -icount shift={shift},sleep=off \\
\t{serials}-serial tcp:127.0.0.1:$(PORT),server=on,wait=off,nodelay=on -kernel build/hemsmc.elf
HIL_FLAGS ?=
HIL = $(HEMSMC) hil --port socket://127.0.0.1:$(PORT) --config hemsmc_config.toml --out $(OUT) $(HIL_FLAGS)

.PHONY: all qemu hil session clean
all:
\t$(MAKE) -C boards/{board} OUT=$(CURDIR)/build NAME=hemsmc \\
\t\tSRCS="$(CURDIR)/hemsmc_core.c {sources}" INC="$(CURDIR)" \\
\t\tEXTRA_CFLAGS="{extra}"{board_vars}

qemu: all
\tqemu-system-arm $(QEMU_FLAGS) </dev/null

hil:
\t$(HIL)

# QEMU in the background (its output in build/qemu.log) until the session ends, however it ends
session: all
\tqemu-system-arm $(QEMU_FLAGS) </dev/null >build/qemu.log 2>&1 & pid=$$!; \\
\ttrap 'kill $$pid 2>/dev/null' EXIT; \\
\tfor i in $$(seq 100); do (exec 3<>/dev/tcp/127.0.0.1/$(PORT)) 2>/dev/null && break; \\
\t\tkill -0 $$pid 2>/dev/null || {{ cat build/qemu.log; exit 1; }}; sleep 0.1; done; \\
\t$(HIL)

clean:
\trm -rf build
"""


def export_tree(cfg: Config, out_dir: Path, board: str = "mps2-an386", profile=None) -> dict:
    """A self-contained, buildable firmware tree: the generated core, the hand-written firmware,
    the board files and a Makefile. Builds it when the cross compiler is present and adds
    arm-none-eabi-size to the report. `profile`: the stm32f405 board (host/boards.py; default the
    board QEMU models); cfg is checked against it before anything is written."""
    out_dir = Path(out_dir)
    profile = board_profile(cfg, board, profile)
    board_vars = board_make_vars(cfg, profile)
    gen = render.generate(cfg, plant=False)
    render.write(gen, out_dir)
    for name in (*FIRMWARE_SOURCES, *FIRMWARE_HEADERS, *BOARD_COMMON, "txq.h"):
        shutil.copy2(FIRMWARE_DIR / name, out_dir / name)
    shutil.copytree(FIRMWARE_DIR / "boards" / board, out_dir / "boards" / board, dirs_exist_ok=True,
                    ignore=shutil.ignore_patterns("echo_test.c", "board_test.c"))
    shutil.copy2(FIRMWARE_DIR / "boards" / "cortex_m.h", out_dir / "boards" / "cortex_m.h")
    from .link import qemu
    makefile = TREE_MAKEFILE.format(board=board, hash=cfg.hash(), extra=mcu_extra_flags(cfg),
                                    sources=" ".join(f"$(CURDIR)/{s}" for s in FIRMWARE_SOURCES),
                                    machine=qemu.MACHINES[board].name, shift=qemu.DEFAULT_SHIFT,
                                    profile=f" (board {profile.name})" if profile else "",
                                    serials="-serial null " * (profile.usart.qemu_serial if profile else 0),
                                    board_vars="".join(f" \\\n\t\t{v}" for v in board_vars))
    (out_dir / "Makefile").write_text(makefile)
    (out_dir / "hemsmc_config.toml").write_text(to_toml(cfg, f"The config this firmware was generated from "
                                                             f"(hash {cfg.hash()}); hemsmc hil --config it."))
    report = dict(gen.report)
    if profile is not None:
        report["board"] = profile.name
    if shutil.which("arm-none-eabi-gcc") and shutil.which("make"):
        _run(["make", "-s"], out_dir)
        report["size"] = elf_size(out_dir / "build" / "hemsmc.elf")
    else:
        report["size"] = None
    (out_dir / "hemsmc_report.json").write_text(json.dumps(report, indent=2) + "\n")
    return report
