"""A raw client of the firmware for its tests: the host build on pipes, frames in and out as bytes.

No session logic of the host (retries, stale frames) stands between a test and what the
firmware does: every frame it sends is returned, reports (SAFE, SAFE_HELD) included.
"""
from __future__ import annotations

import os
import select
import struct
import subprocess
import time

from hemsmc.host.link import protocol as P

ERROR_BODY = "<BBBB"        # error, type of the request, field, expected length


class RawTarget:
    def __init__(self, binary, read: bool = True):
        self.proc = subprocess.Popen([str(binary)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE)
        os.set_blocking(self.proc.stdout.fileno(), False)
        self.decoder = P.FrameDecoder()
        self.frames: list[tuple[float, bytes]] = []      # (arrival time, payload), not yet taken

    def close(self) -> None:
        from hemsmc.host.link.transport import stop_process
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            try:
                f.close()
            except OSError:
                pass
        stop_process(self.proc)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def write(self, data: bytes) -> None:
        self.proc.stdin.write(data)
        self.proc.stdin.flush()

    def send(self, msg_type: int, seq: int, body: bytes = b"") -> bytes:
        payload = bytes([msg_type, seq]) + body
        self.write(P.encode_frame(payload))
        return payload

    def pump(self, seconds: float) -> None:
        """Read what arrives for `seconds` (at least one read)."""
        deadline = time.monotonic() + seconds
        while True:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self.proc.stdout], [], [], max(0.0, min(left, 0.01)))
            if ready:
                chunk = self.proc.stdout.read(65536)
                if chunk:
                    now = time.monotonic()
                    self.frames += [(now, f) for f in self.decoder.feed(chunk)]
            if left <= 0:
                return

    def wait_for(self, pred, timeout: float = 2.0) -> tuple[float, bytes]:
        """The first frame (arrival time, payload) meeting pred, taken out of the received ones."""
        deadline = time.monotonic() + timeout
        while True:
            for i, (t, f) in enumerate(self.frames):
                if pred(f):
                    del self.frames[i]
                    return t, f
            if time.monotonic() > deadline:
                raise AssertionError(f"no such frame within {timeout} s; got "
                                     f"{[f[:4].hex() for _, f in self.frames]}")
            self.pump(0.01)

    def reply(self, seq: int, timeout: float = 2.0) -> bytes:
        """The answer to request `seq` (reports are left for report())."""
        return self.wait_for(lambda f: f[1] == seq and f[0] not in (P.SAFE, P.SAFE_HELD), timeout)[1]

    def report(self, msg_type: int, timeout: float = 2.0) -> tuple[float, bytes]:
        return self.wait_for(lambda f: f[0] == msg_type, timeout)

    def request(self, msg_type: int, seq: int, body: bytes = b"", timeout: float = 2.0) -> bytes:
        self.send(msg_type, seq, body)
        return self.reply(seq, timeout)

    def hello(self, seq: int = 1, session: int = 0x5E55_1011) -> bytes:
        return self.request(P.HELLO, seq, struct.pack("<I", session))


def update_body(eps: float, eps_ref: float, eps_ref_dot: float, commit: bool, real_size: int = 4) -> bytes:
    return P.pack_update(eps, eps_ref, eps_ref_dot, commit, real_size)


def error_of(payload: bytes) -> tuple[int, int, int, int]:
    """(error, request type, field, expected) of an ERROR frame."""
    assert payload[0] == P.ERROR, f"expected an ERROR, got type 0x{payload[0]:02x}"
    assert len(payload) == 2 + struct.calcsize(ERROR_BODY), f"an ERROR of {len(payload) - 2} bytes: {payload.hex()}"
    return struct.unpack(ERROR_BODY, payload[2:])
