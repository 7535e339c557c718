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
    """Terminate, then kill: nothing is left running."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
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
