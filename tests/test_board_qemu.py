"""The mps2-an386 board port end to end: the echo self-test built with its Makefile
and run under QEMU, talked to over the emulated UART."""
import random
import struct
import subprocess
from pathlib import Path

import pytest
import serial

from hemsmc.host.link import qemu
from tools import require_tool

BOARD = Path(__file__).resolve().parent.parent / "firmware" / "boards" / "mps2-an386"
MEASURE_CMD = 0x7E
LOOP_ITERATIONS = 1000  # as in echo_test.c


def build_echo(out: Path) -> Path:
    for tool in ("make", "arm-none-eabi-gcc", qemu.QEMU):
        require_tool(tool)
    subprocess.run(["make", "-C", str(BOARD), f"OUT={out}"], check=True,
                   capture_output=True, text=True)
    return out / "hemsmc.elf"


def read_exactly(link, n: int) -> bytes:
    data = link.read(n)
    assert len(data) == n, f"expected {n} bytes from the firmware, got {len(data)}"
    return data


def test_uart_echoes_bytes(tmp_path):
    rng = random.Random(1)
    payload = bytes(rng.choice([b for b in range(256) if b != MEASURE_CMD]) for _ in range(256))
    with qemu.launch(build_echo(tmp_path)) as q, serial.serial_for_url(q.url, timeout=5) as link:
        link.write(payload)
        assert read_exactly(link, len(payload)) == payload


@pytest.mark.parametrize("shift", [0, 3])
def test_tick_counter_times_a_loop(tmp_path, shift):
    with qemu.launch(build_echo(tmp_path), icount_shift=shift) as q, \
            serial.serial_for_url(q.url, timeout=5) as link:
        counts = []
        for _ in range(2):
            link.write(bytes([MEASURE_CMD]))
            counts.append(struct.unpack("<I", read_exactly(link, 4))[0])
    # Under -icount the guest's time is its instruction count: the same code takes
    # the same number of ticks (echo_test.c starts both on a timer interrupt).
    assert counts[0] == counts[1], counts
    instructions = qemu.instructions_from_ticks(counts[0], shift)
    # An iteration is a float load, multiply, add, store and the loop's count and
    # branch: 6 instructions at -O2. Fewer than 3 cannot do that work; more than 20
    # would be unoptimised code. Off by far more, the tick rate or the conversion
    # is wrong (e.g. SysTick on its 1 MHz reference clock: 25 times too few ticks).
    assert 3 * LOOP_ITERATIONS < instructions < 20 * LOOP_ITERATIONS, (counts, instructions)
