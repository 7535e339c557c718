"""Transports: everything is opened through serial.serial_for_url.

A real port (/dev/ttyUSB0), socket://host:port (QEMU's UART), rfc2217://…, loop://
in tests, and the native build on a pseudo-terminal: the firmware process gets
the pty's master end as stdin/stdout and the host opens the slave device as an
ordinary serial port. Processes started here are always ended on exit.
"""
from __future__ import annotations

import os
import subprocess
import time
from collections import deque
from contextlib import contextmanager
from pathlib import Path

import serial

from ..signals import die_with_parent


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
                                close_fds=True, start_new_session=True, preexec_fn=die_with_parent)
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
    """Fault injection around a port, in both directions, from a seeded generator; counts what it did.

    unit="byte": each byte is dropped, corrupted (one bit flipped) or duplicated with probability
    drop, corrupt, dup. unit="frame": the same per frame (a run of bytes up to its 0x00 delimiter,
    held until the delimiter arrives; one bit of one byte flipped), and each frame is `delay`
    seconds late: a line of latency each way, which holds what passes it without blocking the
    caller (a write returns at once; a read waits no longer than its timeout, and meanwhile writes
    out what is due). FaultyPort(port, rate, seed) spreads `rate` evenly over the three byte faults."""

    def __init__(self, port, rate: float = 0.0, seed: int = 0, *, drop: float | None = None,
                 corrupt: float | None = None, dup: float | None = None, delay: float = 0.0,
                 unit: str = "byte"):
        import random
        if unit not in ("byte", "frame"):
            raise ValueError(f"unit {unit!r}: must be 'byte' or 'frame'")
        self.port = port
        self.p_drop = rate / 3 if drop is None else drop
        self.p_corrupt = rate / 3 if corrupt is None else corrupt
        self.p_dup = rate / 3 if dup is None else dup
        self.delay, self.unit = delay, unit
        self.rng = random.Random(seed)
        self._counts = {d: {"dropped": 0, "corrupted": 0, "duplicated": 0, "delayed": 0} for d in ("tx", "rx")}
        self._held = {"tx": bytearray(), "rx": bytearray()}
        self._line = {"tx": deque(), "rx": deque()}     # (when due, bytes): the delay's latency

    @property
    def injected(self) -> dict:
        """Counts of both directions together."""
        return {k: self._counts["tx"][k] + self._counts["rx"][k] for k in ("dropped", "corrupted", "duplicated")}

    def injected_by_direction(self) -> dict:
        """tx: host to target, rx: target to host."""
        return {d: dict(c) for d, c in self._counts.items()}

    def _fault(self, unit: bytes, direction: str) -> bytes:
        r, count = self.rng.random(), self._counts[direction]
        if r < self.p_drop:
            count["dropped"] += 1
            return b""
        if r < self.p_drop + self.p_corrupt:
            count["corrupted"] += 1
            out = bytearray(unit)
            out[self.rng.randrange(len(out)) if len(out) > 1 else 0] ^= 1 << self.rng.randrange(8)
            return bytes(out)
        if r < self.p_drop + self.p_corrupt + self.p_dup:
            count["duplicated"] += 1
            return unit + unit
        return unit

    def _mangle(self, data: bytes, direction: str) -> bytes:
        if self.unit == "byte":
            return b"".join(self._fault(bytes([b]), direction) for b in data)
        held = self._held[direction]
        held += data
        end = held.rfind(0) + 1
        if not end:
            return b""
        out = bytearray()
        for frame in bytes(held[:end]).split(b"\x00")[:-1]:
            # a bare delimiter passes as it is; a frame with its delimiter may meet a fault
            out += self._fault(frame + b"\x00", direction) if frame else b"\x00"
            if frame and self.delay:
                self._counts[direction]["delayed"] += 1
        del held[:end]
        return bytes(out)

    def write(self, data: bytes) -> int:
        out = self._mangle(data, "tx")
        if not self.delay:
            self.port.write(out)
            return len(data)
        if out:
            self._line["tx"].append((time.perf_counter() + self.delay, out))
        self._release_tx()
        return len(data)

    def _release_tx(self) -> None:
        line, now = self._line["tx"], time.perf_counter()
        while line and line[0][0] <= now:
            self.port.write(line.popleft()[1])

    def read(self, n: int = 1) -> bytes:
        if not self.delay:
            return self._mangle(self.port.read(n), "rx")
        total = self.port.timeout                  # the caller's
        end = None if total is None else time.perf_counter() + total
        line = self._line["rx"]
        looked = False
        try:
            while True:
                self._release_tx()
                now = time.perf_counter()
                if line and line[0][0] <= now:
                    out = bytearray()
                    while line and line[0][0] <= now:
                        out += line.popleft()[1]
                    return bytes(out)
                if end is not None and now >= end:
                    if looked:
                        return b""                 # waited as long as asked, and looked once more
                    looked = True
                due = [q[0][0] for q in self._line.values() if q]
                limits = [t for t in (end, min(due) if due else None) if t is not None]
                self.port.timeout = max(0.0, min(limits) - now) if limits else None
                got = self._mangle(self.port.read(max(1, self.port.in_waiting)), "rx")
                if got:
                    line.append((time.perf_counter() + self.delay, got))
        finally:
            self.port.timeout = total

    @property
    def in_waiting(self) -> int:
        return self.port.in_waiting

    @property
    def timeout(self):
        return self.port.timeout

    @timeout.setter
    def timeout(self, value) -> None:
        self.port.timeout = value
