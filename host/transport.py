"""Transports: everything is opened through serial.serial_for_url.

A real port (/dev/ttyUSB0), socket://host:port (QEMU's UART), rfc2217://…, loop://
in tests, and the native build on a pseudo-terminal: the firmware process gets
the pty's master end as stdin/stdout and the host opens the slave device as an
ordinary serial port. Processes started here are always ended on exit.
"""
from __future__ import annotations

import os
import subprocess
from contextlib import contextmanager
from pathlib import Path

import serial


def open_url(url: str, baud: int = 115200, timeout: float = 1.0):
    try:
        return serial.serial_for_url(url, baudrate=baud, timeout=timeout, write_timeout=timeout)
    except (serial.SerialException, ValueError) as exc:
        raise ConnectionError(f"--port {url}: cannot open ({exc})") from None


def stop_process(proc: subprocess.Popen, grace: float = 2.0) -> None:
    """Terminate, then kill: nothing is left running, even when a second Ctrl-C cuts the wait short."""
    try:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        pass
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@contextmanager
def native_pty(binary: Path, baud: int = 115200, timeout: float = 1.0):
    """Run the host build on a pseudo-terminal; yields (port, process)."""
    master, slave = os.openpty()
    proc = None
    try:
        proc = subprocess.Popen([str(binary)], stdin=master, stdout=master, stderr=subprocess.PIPE,
                                close_fds=True, start_new_session=True)
        port = open_url(os.ttyname(slave), baud, timeout)
        try:
            yield port, proc
        finally:
            port.close()
    finally:
        os.close(slave)
        os.close(master)
        if proc is not None:
            stop_process(proc)


class FaultyPort:
    """Fault injection around a port: bytes dropped, corrupted (one bit flipped) or duplicated, each
    with probability rate/3, in both directions, from a seeded generator. Counts what it did."""

    def __init__(self, port, rate: float, seed: int = 0):
        import random
        self.port = port
        self.rate = rate
        self.rng = random.Random(seed)
        self.injected = {"dropped": 0, "corrupted": 0, "duplicated": 0}

    def _mangle(self, data: bytes) -> bytes:
        out = bytearray()
        for byte in data:
            r = self.rng.random()
            if r < self.rate / 3:
                self.injected["dropped"] += 1
            elif r < 2 * self.rate / 3:
                self.injected["corrupted"] += 1
                out.append(byte ^ (1 << self.rng.randrange(8)))
            elif r < self.rate:
                self.injected["duplicated"] += 1
                out += bytes([byte, byte])
            else:
                out.append(byte)
        return bytes(out)

    def write(self, data: bytes) -> int:
        self.port.write(self._mangle(data))
        return len(data)

    def read(self, n: int = 1) -> bytes:
        return self._mangle(self.port.read(n))

    @property
    def in_waiting(self) -> int:
        return self.port.in_waiting

    @property
    def timeout(self):
        return self.port.timeout

    @timeout.setter
    def timeout(self, value) -> None:
        self.port.timeout = value
