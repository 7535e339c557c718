"""The STM32F405 board: its generated tree builds warning-free and fits the part, its self-test
answers on QEMU's netduinoplus2 (UART, FPU, SysTick rate, ADC, DAC writes), and a HIL session on it
gives the same codes as on mps2-an386. The configs are the board's (12-bit ADC, the search range
within a buffered DAC's reach): sampled_case1's 16-bit sensor is refused (test_boards.py)."""
import json
import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import serial

from hemsmc.codegen.science.control import Measurement
from hemsmc.host import boards
from hemsmc.host.link import qemu
from hemsmc.host.build import export_tree
from hemsmc.host.hil import HilEngine
from hemsmc.host.log import read_log
from hemsmc.host.run import run_to_dir
from hemsmc.host.link.session import Link, RemoteController
from hemsmc.host.link.transport import open_url
from helpers import ROOT, load
from tools import require_tool

BOARD = ROOT / "firmware" / "boards" / "stm32f405"
STM32_CFG = ROOT / "configs" / "stm32f405_case1.toml"
FLASH, SRAM = 1024 * 1024, 128 * 1024


def _tools():
    for tool in ("make", "arm-none-eabi-gcc", qemu.QEMU):
        require_tool(tool)


def test_generated_tree_builds_warning_free_and_fits_with_tables_in_flash_or_ram(tmp_path):
    _tools()
    cfg = load(STM32_CFG)
    # export_tree runs make, which compiles with -std=c99 -pedantic -Wall -Wextra -Werror and the
    # float warnings: a warning fails it
    report = export_tree(cfg, tmp_path / "fw", "stm32f405")
    assert "-Wdouble-promotion" in (tmp_path / "fw" / "Makefile").read_text()
    size = report["size"]
    assert size["text"] > report["flash_bytes"] and size["bss"] >= report["ram_bytes"]
    assert size["flash"] <= FLASH and size["ram"] + 16 * 1024 <= SRAM     # with the 16 KiB stack
    image = (tmp_path / "fw" / "build" / "hemsmc.bin").read_bytes()
    assert len(image) == size["flash"]           # .bin = vector table, code, tables, .data image
    sp, reset = struct.unpack("<II", image[:8])
    assert sp == 0x20000000 + SRAM               # the stack from the top of SRAM
    assert 0x08000000 < reset < 0x08000000 + len(image) and reset & 1   # a Thumb address in flash
    # make TABLES=ram links the hot tables into SRAM (Reset_Handler copies them): same answers
    flash_elf = tmp_path / "flash.elf"
    (tmp_path / "fw" / "build" / "hemsmc.elf").rename(flash_elf)
    subprocess.run(["make", "-s", "-C", str(tmp_path / "fw"), "TABLES=ram"], check=True, capture_output=True)
    ram_elf = tmp_path / "fw" / "build" / "hemsmc.elf"
    nm = subprocess.run(["arm-none-eabi-nm", str(ram_elf)], capture_output=True, text=True, check=True).stdout
    where = {line.split()[2]: int(line.split()[0], 16) for line in nm.splitlines() if len(line.split()) == 3}
    assert all(0x20000000 <= where[t] < 0x20000000 + SRAM for t in ("hemsmc_maps", "hemsmc_consts"))
    answers = []
    for elf in (flash_elf, ram_elf):
        with qemu.launch(elf, target="stm32f405") as q:
            port = open_url(q.url, timeout=1.0)
            try:
                ctrl = RemoteController(Link(port, 2.0, 2), cfg, "stm32")
                rs = [ctrl.update(Measurement(0.0, eps, 3e-4, 0.0)) for eps in (3.0e-4, 3.2e-4, 2.9e-4, 3.1e-4)]
                answers.append([(r.code, r.field, r.u, r.s, r.eps_mat_est) for r in rs])
            finally:
                port.close()
    assert answers[0] == answers[1]
    assert len({a[0] for a in answers[0]}) > 1     # the codes move: the tables are really read


def _u32(link, n=1):
    data = link.read(4 * n)
    assert len(data) == 4 * n, f"expected {4 * n} bytes from the board, got {data!r}"
    return struct.unpack(f"<{n}I", data)


def test_board_self_test_on_netduinoplus2(tmp_path):
    _tools()
    subprocess.run(["make", "-s", "-C", str(BOARD), f"OUT={tmp_path}",
                    *boards.make_vars(boards.load_board(boards.QEMU_BOARD))], check=True, capture_output=True)
    log = tmp_path / "qemu.log"
    with qemu.launch(tmp_path / "hemsmc.elf", target="stm32f405", extra_args=["-d", "unimp", "-D", str(log)]) as q, \
            serial.serial_for_url(q.url, timeout=5) as link:
        payload = bytes(range(0x80, 0x100)) * 2          # no command bytes: all echoed
        link.write(payload)
        assert link.read(len(payload)) == payload
        link.write(b"M")
        (ticks,) = _u32(link)
        # SysTick counts QEMU's 168 MHz CPU clock, so ticks convert to instructions at that rate:
        # 1000 iterations of 6 instructions (as on mps2-an386). At another rate the count is off
        # by far more than this window (25 MHz would give 7x fewer).
        assert 5_000 < qemu.instructions_from_ticks(ticks, 0, qemu.MACHINES["stm32f405"].cpu_hz) < 8_000
        link.write(b"A")
        assert all(v <= 0xFFF for v in _u32(link, 2))    # 12-bit counts; the bounded EOC wait returns
        codes = []
        for code in (0, 1, 2048, 4095, 5000):
            link.write(b"D" + struct.pack("<I", code))
            codes.append(_u32(link)[0])
        assert codes == [0, 1, 2048, 4095, 4095]         # clamped to the 12-bit DAC
    # the DAC is QEMU's unimplemented device: its register writes are logged. The safe code (2048 in
    # the self-test) is in DHR12L1 (offset 0xc) before DAC_CR (offset 0) enables the channel, with
    # the output buffer as the board profile says (BOFF1, bit 1, set: buffer off); then each code
    # left-aligned
    writes = [(int(off, 16), int(v, 16)) for off, v in re.findall(
        r"DAC: unimplemented device write \(size 4, offset (0x[0-9a-f]+), value (0x[0-9a-f]+)\)", log.read_text())]
    buffered = boards.load_board(boards.QEMU_BOARD).dac_buffer
    assert writes[:2] == [(0xC, 2048 << 4), (0x0, 0b01 if buffered else 0b11)]
    assert writes[2:] == [(0xC, c << 4) for c in codes]


def test_hil_session_on_stm32f405_gives_the_codes_of_mps2(tmp_path):
    _tools()
    cfg = load(STM32_CFG, "simulation.steps=600")      # 60 updates
    mps2 = run_to_dir(cfg, HilEngine("qemu", cache=tmp_path / "cache"), tmp_path / "mps2-an386", "sampled",
                      figures=False)
    # the same session on the STM32F405 image, through the command line
    r = subprocess.run([sys.executable, "-m", "hemsmc", "hil", "--qemu", "--target", "stm32f405", "--config",
                        str(STM32_CFG), "--set", "simulation.steps=600", "--out", str(tmp_path / "stm32f405"),
                        "--no-figures"], capture_output=True, text=True,
                       env=dict(os.environ, HEMSMC_CACHE=str(tmp_path / "cache")))
    assert r.returncode == 0, r.stderr
    stm32 = json.loads((tmp_path / "stm32f405" / "metrics.json").read_text())
    runs = {}
    for target, metrics in (("mps2-an386", mps2), ("stm32f405", stm32)):
        assert metrics["control_updates"] == 60 and metrics["link"]["crc_errors"] == 0
        runs[target] = (metrics, read_log(tmp_path / target / "log.csv"))
    (m_mps2, mps2), (m_stm, stm) = runs["mps2-an386"], runs["stm32f405"]
    for key in ("dac_code", "eps", "E", "u"):
        np.testing.assert_array_equal(stm[key], mps2[key])
    assert m_stm["qemu_target"] == "stm32f405"
    # HELLO_ACK says where the clock comes from: QEMU's fixed clock on both (no RCC on netduinoplus2)
    assert m_stm["target_clock"] == m_mps2["target_clock"] == "emulated"
    # the same code on the same core: the same instruction count, measured with each board's clock
    # (mps2 ticks are 40 instructions, stm32f405 ticks 5.95)
    assert abs(m_stm["update_instructions_mean"] / m_mps2["update_instructions_mean"] - 1) < 0.002
