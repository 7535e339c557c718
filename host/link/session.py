"""Lockstep sessions with a target: requests, answers, retries, link statistics.

Neither side advances until the other has answered. A request is sent with a
sequence number; the host waits `link.timeout` for the answer of that number and
sends the same request again up to `link.retries` times (the firmware answers a
repeated sequence number from its cache, so a retried update is never applied
twice). Frames that fail their CRC, stray bytes and unasked SAFE reports are
counted, never lost silently.
"""
from __future__ import annotations

import random
import struct
import time
from dataclasses import asdict, dataclass, field

import serial

from hemsmc.codegen.config import Config, real_size
from hemsmc.codegen.science.control import Measurement, Response

from . import protocol as P


class LinkError(RuntimeError):
    """The target answered with an error, or something that does not belong to the session."""


class TargetLost(LinkError):
    """No answer after all retries."""


class ConfigMismatch(LinkError):
    """The firmware was built from another config, or is otherwise not what the host expects."""


def explain_failure(exc: Exception, proc) -> Exception:
    """A link failure, or TargetLost naming the exit status (and stderr) when the target process died."""
    if proc is None or proc.poll() is None:
        return exc
    err = proc.stderr.read().decode(errors="replace").strip() if proc.stderr else ""
    lost = TargetLost(f"target process exited with status {proc.returncode}{': ' + err if err else ''}")
    lost.__cause__ = exc
    return lost


@dataclass
class LinkStats:
    requests: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    retries: int = 0
    crc_errors: int = 0          # frames dropped by the decoder (CRC, COBS or length)
    bytes_discarded: int = 0
    stale_frames: int = 0        # valid frames answering an older request
    safe_reports: int = 0        # SAFE frames: the firmware drove its safe code
    write_timeouts: int = 0      # writes the port did not finish within link.timeout
    rtt_s: list = field(default_factory=list)

    def summary(self) -> dict:
        d = asdict(self)
        rtt = sorted(d.pop("rtt_s"))
        if rtt:
            d.update(rtt_mean_s=sum(rtt) / len(rtt), rtt_p50_s=rtt[len(rtt) // 2],
                     rtt_p99_s=rtt[min(len(rtt) - 1, int(0.99 * len(rtt)))], rtt_max_s=rtt[-1])
        return d


class Link:
    def __init__(self, port, timeout: float, retries: int, max_payload: int = P.MAX_PAYLOAD):
        self.port = port
        self.timeout = timeout
        self.retries = retries
        self.decoder = P.FrameDecoder(max_payload)
        self.stats = LinkStats()
        self.seq = random.randrange(256)
        self.pending: list[bytes] = []
        self.last_safe: bytes | None = None

    def request(self, msg_type: int, body: bytes = b"") -> bytes:
        """Send a request and return the body of its answer."""
        self.seq = (self.seq + 1) % 256
        frame = P.encode_frame(bytes([msg_type, self.seq]) + body)
        want = P.REPLY_TO[msg_type]
        self.stats.requests += 1
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
            start = time.perf_counter()
            try:
                self.port.write(frame)
            except serial.SerialTimeoutException:
                self.stats.write_timeouts += 1     # maybe sent in part: its answer is awaited as usual
            except (serial.SerialException, OSError) as exc:
                raise LinkError(f"port write failed: {exc}") from None
            self.stats.frames_sent += 1
            reply = self._await(want, start + self.timeout)
            if reply is not None:
                self.stats.rtt_s.append(time.perf_counter() - start)
                return reply
        raise TargetLost(f"no answer to message 0x{msg_type:02x} after {self.retries + 1} tries of "
                         f"{self.timeout:g} s (link.timeout, link.retries)")

    def listen(self, seconds: float) -> int:
        """Read unasked frames for `seconds`; returns the SAFE reports among them (also in stats),
        including any that arrived with the answer to the last request."""
        before = self.stats.safe_reports
        self._await(None, time.perf_counter() + seconds)
        return self.stats.safe_reports - before

    def _await(self, want: int | None, deadline: float) -> bytes | None:
        while True:
            while self.pending:
                payload = self.pending.pop(0)
                body = self._classify(payload, want)
                if body is not None:
                    return body
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                return None
            try:
                self.port.timeout = remaining
                chunk = self.port.read(max(1, self.port.in_waiting))
            except (serial.SerialException, OSError) as exc:
                raise LinkError(f"port read failed: {exc}") from None
            if chunk:
                self.pending += self.decoder.feed(chunk)
                self.stats.crc_errors = self.decoder.stats.frames_bad
                self.stats.bytes_discarded = self.decoder.stats.bytes_discarded

    def _classify(self, payload: bytes, want: int | None) -> bytes | None:
        self.stats.frames_received += 1
        msg_type, seq, body = payload[0], payload[1], payload[2:]
        if msg_type == P.SAFE:
            self.stats.safe_reports += 1
            self.last_safe = body            # reason u8, bad frames seen by the target u32
            return None
        if seq != self.seq:
            self.stats.stale_frames += 1
            return None
        if msg_type == P.ERROR:
            code = body[0] if body else 0
            where = ""
            if len(body) >= 4 and body[2] == 0xFE:
                where = f" (body of message 0x{body[1]:02x} must be {body[3]} bytes)"
            elif len(body) >= 4 and body[2] != 0xFF:
                where = f" (message 0x{body[1]:02x}, field at body byte {body[2]})"
            raise LinkError(f"target error: {P.ERRORS.get(code, f'code {code}')}{where}")
        if msg_type != want:
            self.stats.stale_frames += 1
            return None
        return body


def config_id(cfg: Config) -> bytes:
    return bytes.fromhex(cfg.hash()[:16])


def real_name(real_size: int) -> str:
    """The real type a HELLO's real size stands for."""
    return {4: "float", 8: "double"}.get(real_size, f"{real_size}-byte")


def hello_differences(hello: P.Hello, cfg: Config) -> str:
    """What HELLO tells apart between the firmware and cfg, in words (firmware vs config): m, real type,
    law, control period, and, when those agree, the core's node counts."""
    real = real_name(hello.real_size)
    diffs = []
    if hello.dac_bits != cfg.dac.bits:
        diffs.append(f"m (dac.bits) {hello.dac_bits} vs {cfg.dac.bits}")
    if real != cfg.firmware.real:
        diffs.append(f"real type (firmware.real) {real} vs {cfg.firmware.real}")
    law = {0: "paper", 1: "discrete", 2: "pi", 3: "feedforward", 4: "pi_feedforward"}.get(hello.law, f"code {hello.law}")
    if law != cfg.controller.law:
        diffs.append(f"law (controller.law) {law} vs {cfg.controller.law}")
    if hello.control_period != cfg.simulation.control_period:
        diffs.append(f"control period (simulation.control_period) {hello.control_period} vs "
                     f"{cfg.simulation.control_period} steps")
    if not diffs:                      # the node counts of the config's core take a moment to find
        from hemsmc.codegen.config import ConfigError
        from hemsmc.codegen.tables import choose_core_tables
        try:
            t = choose_core_tables(cfg)
        except ConfigError:            # the config's own core is refused: no node counts to compare
            t = None
        if t is not None and (hello.n_Fc, hello.n_EI) != (t.n_Fc, t.n_EI):
            diffs.append(f"core nodes (Fc x E_I) {hello.n_Fc} x {hello.n_EI} vs {t.n_Fc} x {t.n_EI}")
    if not diffs:
        return "m, real type, law, node counts and control period agree, so another value differs"
    return "firmware vs config: " + ", ".join(diffs)


def handshake(link: Link, cfg: Config) -> P.Hello:
    """HELLO: a new session (the firmware resets its core); refuse firmware of another protocol,
    config or real type."""
    session = random.getrandbits(32)
    body = link.request(P.HELLO, struct.pack("<I", session))
    try:
        hello = P.parse_hello(body)
    except P.ProtocolError as exc:
        version = struct.unpack_from("<H", body)[0] if len(body) >= 2 else None
        if version is not None and version != P.PROTOCOL_VERSION:
            raise ConfigMismatch(f"{exc}: the firmware speaks protocol {version}, the host "
                                 f"{P.PROTOCOL_VERSION} (rebuild it)") from None
        raise
    if hello.session != session:
        raise LinkError(f"HELLO_ACK of session {hello.session:08x}, this session is {session:08x}")
    if hello.protocol != P.PROTOCOL_VERSION:
        raise ConfigMismatch(f"firmware speaks protocol {hello.protocol}, the host {P.PROTOCOL_VERSION}")
    if hello.config_id != config_id(cfg):
        raise ConfigMismatch(f"firmware built from config {hello.config_id.hex()}…, this config is "
                             f"{cfg.hash()[:16]}…: {hello_differences(hello, cfg)}; rebuild it "
                             f"(hemsmc generate / hil builds it)")
    want_real = real_size(cfg)
    if hello.real_size != want_real or hello.dac_bits != cfg.dac.bits:
        raise ConfigMismatch(f"firmware has {hello.real_size}-byte reals and {hello.dac_bits} DAC bits, "
                             f"the config {want_real} and {cfg.dac.bits}")
    return hello


class RemoteController:
    """The firmware's controller reached over a link: a Controller for codegen.science.simulate.run."""

    def __init__(self, link: Link, cfg: Config, engine: str):
        self.link = link
        self.engine = engine
        self.hello = handshake(link, cfg)
        self.real_size = self.hello.real_size

    def update(self, m: Measurement, commit: bool = True) -> Response:
        body = self.link.request(P.UPDATE, P.pack_update(m.eps, m.eps_ref, m.eps_ref_dot, commit,
                                                         self.real_size))
        r = P.parse_response(body, self.real_size)
        return Response(r["code"], r["field"], r["u"], r["s"], r["eps_mat_est"], r["evaluations"], r["ticks"])
