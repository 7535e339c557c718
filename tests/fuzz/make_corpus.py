"""Seed corpus of the fuzz targets, from real sessions with the host build of the firmware.

    python3 tests/fuzz/make_corpus.py

records what the host sends in a few periods of a HIL session (HELLO, committed UPDATEs) and of a
native closed-loop run (SIM_START, SIM_PERIOD), for the float and the double core, and writes:
  corpus/stream_REAL/     the bytes as sent, and variants (a retry, garbage between frames)
  corpus/handlers_REAL/   the same frames as harness scripts (fuzz_firmware.c: op, length, bytes),
                          with a silence longer than link.safe_timeout and a retry after it
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from hemsmc.codegen import config
from hemsmc.host import protocol as P
from hemsmc.host.engines import NativeEngine
from hemsmc.host.hil import HilEngine

HERE = Path(__file__).resolve().parent
CONFIG = HERE.parent.parent / "configs" / "sampled_case1.toml"
CLOCK = b"\x80\x00\x00"            # harness clock start: 2^23 ticks before the wrap
OP_FRAME, OP_GARBAGE, OP_IDLE, OP_RETRY, OP_STALL = range(5)


class Recorder:
    """A port that keeps what the host writes; everything else is the port's."""

    def __init__(self, port, sent: bytearray):
        object.__setattr__(self, "port", port)
        object.__setattr__(self, "sent", sent)

    def write(self, data: bytes) -> int:
        self.sent += data
        return self.port.write(data)

    def __getattr__(self, name):
        return getattr(self.port, name)

    def __setattr__(self, name, value) -> None:
        setattr(self.port, name, value)


def record_hil(cfg) -> bytes:
    sent = bytearray()
    rows = []
    HilEngine("native-pty", wrap=lambda port: Recorder(port, sent)).execute(cfg, "sampled", rows.append)
    return bytes(sent)


def record_native(cfg) -> bytes:
    """The SIM messages of a native run: NativeEngine on a recording link."""
    from hemsmc.host import engines
    sent = bytearray()
    real_pty = engines.native_pty

    def recording_pty(*args, **kwargs):
        import contextlib

        @contextlib.contextmanager
        def wrapped():
            with real_pty(*args, **kwargs) as (port, proc):
                yield Recorder(port, sent), proc
        return wrapped()

    engines.native_pty = recording_pty
    try:
        NativeEngine().execute(cfg, "sampled", lambda row: None)
    finally:
        engines.native_pty = real_pty
    return bytes(sent)


def payloads(stream: bytes) -> list[bytes]:
    return P.FrameDecoder().feed(stream)


def script(ops: list[tuple[int, bytes | int]]) -> bytes:
    """Harness script: frames and garbage carry their bytes; idle, retry and stall a number only."""
    out = bytearray(CLOCK)
    for op, arg in ops:
        out += bytes([op, len(arg)]) + arg if isinstance(arg, bytes) else bytes([op, arg])
    return bytes(out)


def write(directory: Path, data: bytes) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / hashlib.sha1(data).hexdigest()[:16]).write_bytes(data)


def main() -> None:
    for real in ("float", "double"):
        cfg = config.load(CONFIG, [f"firmware.real={real}", "simulation.steps=60", "link.safe_timeout=0.05",
                                          "link.timeout=0.02", "link.retries=1"])
        hil = record_hil(cfg)
        frames = payloads(hil)
        stream_dir, handlers_dir = HERE / "corpus" / f"stream_{real}", HERE / "corpus" / f"handlers_{real}"
        write(stream_dir, CLOCK + hil)
        write(stream_dir, CLOCK + hil + P.encode_frame(frames[-1]))                   # a retry
        write(stream_dir, CLOCK + P.encode_frame(frames[0]) + b"\x13\x37garbage\x00\xff"
              + b"".join(P.encode_frame(f) for f in frames[1:]))
        ops = [(OP_FRAME, f) for f in frames]
        write(handlers_dir, script(ops))
        write(handlers_dir, script(ops[:3] + [(OP_IDLE, 80), (OP_RETRY, 0)] + ops[3:]))
        write(handlers_dir, script(ops[:2] + [(OP_STALL, 0), (OP_FRAME, frames[2][:2] + b"\x01"),
                                              (OP_IDLE, 100), (OP_STALL, 0)] + ops[2:]))
        write(handlers_dir, script(ops[:2] + [(OP_GARBAGE, b"\x01\x02\x03\x00\x05")] + ops[2:]))
        flood = bytes(range(1, 256))          # after a commit, garbage for longer than safe_timeout
        write(handlers_dir, script(ops[:2] + [(OP_GARBAGE, flood)] * 4 + ops[2:3]))
        write(stream_dir, CLOCK + b"".join(P.encode_frame(f) for f in frames[:2]) + flood * 4)
        if real == "double":
            sim = payloads(record_native(cfg))[:4]
            write(stream_dir, CLOCK + b"".join(P.encode_frame(f) for f in sim))
            write(handlers_dir, script([(OP_FRAME, f) for f in sim]))


if __name__ == "__main__":
    main()
