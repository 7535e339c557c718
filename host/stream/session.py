"""A real-time run over a link (after the HELLO handshake of host/session.py).

The target runs on its own clock; the host never waits for it in lockstep. It keeps the target's
reference ring full without overflowing it: sample j (for period j) is sent only when
j < k + 1 + buffer, k the latest period the telemetry has shown, so the ring can never hold more
than its size (k lags the target's own period, which only makes the host more cautious). Every
frame that arrives is dispatched as it comes: telemetry rows to the caller, reports and errors to
the request that waits for them. A STATUS every `keepalive` seconds feeds the target's link
watchdog and brings a fresh report.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from hemsmc.codegen.config import Config
from hemsmc.codegen.simulate import reference_strain

from .. import protocol as P
from ..session import Link, LinkError, TargetLost


class StreamError(LinkError):
    """The target refused the run or answered out of turn."""


@dataclass
class StreamState:
    ack: dict | None = None
    report: dict | None = None        # the latest report (asked or not)
    ended: bool = False               # a report said the run is over
    sent: int = 0                     # reference samples sent: periods 0 .. sent - 1
    last_period: int = -1             # latest period seen in telemetry
    rows_received: int = 0
    rows_seen: set = field(default_factory=set)
    max_row: int = -1
    safe_reports: int = 0
    errors: list = field(default_factory=list)
    last_rx: float = field(default_factory=time.perf_counter)   # when a frame last came
    last_row: float = field(default_factory=time.perf_counter)  # when a telemetry row last came


class StreamSession:
    def __init__(self, link: Link, cfg: Config, real_size: int, on_row, period_s: float):
        self.link = link
        self.cfg = cfg
        self.real_size = real_size
        self.on_row = on_row
        self.period_s = period_s
        self.state = StreamState()
        self._replies: dict[tuple[int, int], bytes] = {}
        self._waiting: int | None = None      # the seq of the request waiting for its answer
        self._seq = 0

    # --- frames in -----------------------------------------------------------
    def pump(self, wait: float) -> None:
        """Read what arrives within `wait` seconds (at least what is already there) and dispatch it."""
        port = self.link.port
        port.timeout = max(wait, 0.0)
        chunk = port.read(max(1, port.in_waiting))
        if not chunk:
            return
        self.state.last_rx = time.perf_counter()
        for payload in self.link.decoder.feed(chunk):
            self._dispatch(payload)
        stats = self.link.stats
        stats.crc_errors = self.link.decoder.stats.frames_bad
        stats.bytes_discarded = self.link.decoder.stats.bytes_discarded

    def _dispatch(self, payload: bytes) -> None:
        self.link.stats.frames_received += 1
        if len(payload) < 2:
            return
        msg_type, seq, body = payload[0], payload[1], payload[2:]
        st = self.state
        if msg_type == P.RT_ROW:
            row = P.parse_rt_row(body, self.real_size)
            st.rows_received += 1
            st.last_row = time.perf_counter()
            st.rows_seen.add(row["row"])
            st.max_row = max(st.max_row, row["row"])
            st.last_period = max(st.last_period, row["period"])
            self.on_row(row)
        elif msg_type == P.RT_REPORT:
            st.report = P.parse_rt_report(body)
            if st.report["state"] == 0 and st.report["reason"] != 0:
                st.ended = True
            self._keep(msg_type, seq, body)
        elif msg_type == P.SAFE:
            st.safe_reports += 1
            self.link.stats.safe_reports += 1
        elif msg_type == P.ERROR:
            code = body[0] if body else 0
            st.errors.append(P.ERRORS.get(code, f"code {code}"))
            self._keep(msg_type, seq, body)
        else:
            self._keep(msg_type, seq, body)

    def _keep(self, msg_type: int, seq: int, body: bytes) -> None:
        """An answer is kept for the request that waits for it only (keep-alives are not waited for)."""
        if seq and seq == self._waiting:
            self._replies[(msg_type, seq)] = body

    # --- frames out ----------------------------------------------------------
    def _send(self, msg_type: int, body: bytes = b"") -> int:
        self._seq = self._seq % 255 + 1          # seq 0 is the target's, for frames sent unasked
        self.link.port.write(P.encode_frame(bytes([msg_type, self._seq]) + body))
        self.link.stats.frames_sent += 1
        return self._seq

    def request(self, msg_type: int, body: bytes = b"", timeout: float | None = None,
                retries: int | None = None) -> bytes:
        """Send and wait for the answer of that sequence number, dispatching everything else."""
        want = P.REPLY_TO[msg_type]
        timeout = self.link.timeout if timeout is None else timeout
        retries = self.link.retries if retries is None else retries
        self.link.stats.requests += 1
        for attempt in range(retries + 1):
            if attempt:
                self.link.stats.retries += 1
            seq = self._waiting = self._send(msg_type, body)
            self._replies.clear()
            deadline = time.perf_counter() + timeout
            while time.perf_counter() < deadline:
                if (want, seq) in self._replies:
                    return self._replies.pop((want, seq))
                if (P.ERROR, seq) in self._replies:
                    code = self._replies.pop((P.ERROR, seq))[0]
                    raise StreamError(f"target error: {P.ERRORS.get(code, f'code {code}')}")
                self.pump(min(0.01, max(0.0, deadline - time.perf_counter())))
        raise TargetLost(f"no answer to message 0x{msg_type:02x} after {retries + 1} tries of {timeout:g} s "
                         f"(link.timeout, link.retries)")

    def start(self, source: str, periods: int, period_us: int = 0, until: int | None = None) -> dict:
        """RT_START; a streamed run starts on the target once the first buffer-full (or the whole run,
        or all that will be sent: `until`) is there."""
        prefill = min(self.cfg.realtime.buffer, periods, periods if until is None else until) \
            if source == "stream" else 0
        ack = P.parse_rt_ack(self.request(P.RT_START, P.pack_rt_start(source, periods, prefill, period_us)))
        if ack["status"] != 0:
            raise StreamError(f"target refused RT_START: {P.RT_STATUS_TEXT.get(ack['status'], ack['status'])}")
        if ack["buffer"] != self.cfg.realtime.buffer:
            raise StreamError(f"target buffers {ack['buffer']} reference samples, the config "
                              f"{self.cfg.realtime.buffer} (realtime.buffer)")
        self.state.ack = ack
        return ack

    def status(self) -> None:
        """A STATUS without waiting: keeps the link alive; the report is dispatched when it comes."""
        self._send(P.RT_STATUS)

    def stop(self, timeout: float | None = None, retries: int | None = None) -> dict:
        report = P.parse_rt_report(self.request(P.RT_STOP, timeout=timeout, retries=retries))
        self.state.report = report
        return report

    def feed(self, periods: int, until: int | None = None) -> int:
        """Send the reference samples the target's ring has room for (none beyond `until`);
        returns how many were sent."""
        st, buffer = self.state, self.cfg.realtime.buffer
        end = min(periods, st.last_period + 1 + buffer, periods if until is None else until)
        batch = st.ack["max_batch"]
        sent = 0
        if end - st.sent < batch and end < periods and st.sent - st.last_period > buffer // 2:
            return 0                      # whole frames while the ring is more than half full
        while st.sent < end:
            n = min(batch, end - st.sent)
            samples = [reference_strain(self.cfg, (st.sent + i) * self.period_s) for i in range(n)]
            self._send(P.RT_REF, P.pack_rt_ref(st.sent, samples, self.real_size))
            st.sent += n
            sent += n
        return sent
