"""hemsmc stream over a faulty link (--faults): the target's loop never waits on the link, the host
never hangs; answered requests are retried as the same frame, telemetry rows are kept once and in
order, lost rows are listed, and a lost reference frame is sent again before its period."""
import json
import subprocess
import sys

import numpy as np
import pytest

from hemsmc.host.link import protocol as P
from hemsmc.host.link.faults import FaultInjection, parse_faults
from hemsmc.host.stream.run import lost_periods, run_stream
from hemsmc.host.link.transport import FaultyPort
from helpers import ROOT, load
from tools import require_tool

pytestmark = pytest.mark.alone      # real-time runs (conftest.py)

SAMPLED1 = ROOT / "configs" / "sampled_case1.toml"


def _payload(frame: bytes):
    """The payload of one frame as it was before a fault (None if it is no whole frame)."""
    got = P.FrameDecoder().feed(b"\x00" + frame)
    return got[0] if got else None


class RecordingPort(FaultyPort):
    """A FaultyPort that keeps what it did to each frame and every byte it handed the host."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.faults = []            # (direction, kind, payload before the fault)
        self.delivered = bytearray()

    def _fault(self, unit: bytes, direction: str) -> bytes:
        out = super()._fault(unit, direction)
        kind = ("dropped" if not out else "duplicated" if len(out) == 2 * len(unit)
                else "corrupted" if out != unit else None)
        if kind:
            self.faults.append((direction, kind, _payload(unit)))
        return out

    def read(self, n: int = 1) -> bytes:
        data = super().read(n)
        self.delivered += data
        return data


class Recording(FaultInjection):
    port_type = RecordingPort


class Scripted(FaultyPort):
    """Drops chosen frames: drop_tx(payload) / drop_rx(payload) say which (each at most once)."""

    def __init__(self, port, drop_tx, drop_rx):
        super().__init__(port, unit="frame")
        self.drop_tx, self.drop_rx = drop_tx, drop_rx
        self.dropped = {"tx": [], "rx": []}

    def _fault(self, unit: bytes, direction: str) -> bytes:
        payload = _payload(unit)
        if payload and (self.drop_tx if direction == "tx" else self.drop_rx)(payload):
            self.dropped[direction].append(payload)
            return b""
        return unit


def _run(cfg, out, cache, wrap, **kw):
    require_tool("cc")
    return run_stream(cfg, out, "native-pty", cache=cache, figures=False, progress=False, wrap=wrap, **kw)


def _rows(out):
    return np.genfromtxt(out / "telemetry.csv", delimiter=",", names=True)


def test_random_faults_keep_each_row_once_and_resend_what_the_target_lacks(build_cache, tmp_path):
    spec = parse_faults("corrupt=0.02,drop=0.02,dup=0.02,seed=7", 0.2)
    wrap = Recording(spec)
    m = _run(load(SAMPLED1), tmp_path, build_cache, wrap, periods=1500)
    port = wrap.ports[0]
    assert m["ended_by"] == "done" and m["periods"] == 1500 and m["safe_at_end"] is True
    tel = _rows(tmp_path)
    assert np.all(np.diff(tel["row"]) > 0) and np.all(np.diff(tel["period"]) > 0)   # unique, in order
    assert m["rows_logged"] == tel.size == m["telemetry_rows"] - m["telemetry_lost"]

    # what reached the host, decoded again from the bytes the faulty port handed it
    dec = P.FrameDecoder()
    rows_on_wire = [int.from_bytes(p[2:6], "little") for p in dec.feed(bytes(port.delivered)) if p[0] == P.RT_ROW]
    assert set(tel["row"].astype(int)) == set(rows_on_wire)
    assert m["duplicate_rows"] == len(rows_on_wire) - len(set(rows_on_wire))
    assert m["link"]["crc_errors"] == dec.stats.frames_bad
    # a row is lost exactly when its frame was dropped or corrupted on the way here
    hit = {int.from_bytes(p[2:6], "little") for d, kind, p in port.faults
           if d == "rx" and kind != "duplicated" and p and p[0] == P.RT_ROW}
    dup = [p for d, kind, p in port.faults if d == "rx" and kind == "duplicated" and p and p[0] == P.RT_ROW]
    assert set(m["lost_rows"]) == hit and m["duplicate_rows"] == len(dup)
    assert len(m["lost_periods"]) >= 1 if hit else m["lost_periods"] == []

    # what the wrapper says it injected is what metrics.json says
    faults = m["link"]["faults"]
    for d in ("tx", "rx"):
        for kind in ("dropped", "corrupted", "duplicated"):
            assert faults["injected"][d][kind] == sum(1 for dd, k, _ in port.faults if dd == d and k == kind)
    assert faults["lost"]["telemetry_rows"] == m["telemetry_lost"] == len(hit)
    assert faults["recovered"]["duplicate_rows_dropped"] == m["duplicate_rows"]

    # reference frames lost on the way out were sent again in time: no period went without its sample
    lost_ref = [p for d, kind, p in port.faults if d == "tx" and kind != "duplicated" and p and p[0] == P.RT_REF]
    assert m["reference_underruns"] == 0 and m["late_samples"] == 0 and m["overflow_samples"] == 0
    assert not np.any(tel["flags"].astype(int) & P.RT_FLAGS["underrun"])
    if lost_ref:
        assert m["samples_resent"] > 0 and faults["recovered"]["samples_resent"] == m["samples_resent"]


def test_a_lost_reference_frame_is_sent_again_before_its_period(build_cache, tmp_path):
    """One frame lost in the prefill (the target waits for it: found from a STATUS report) and one
    while running with a buffer (80 ms) shorter than the keep-alive interval (found from the rows'
    level; from the reports alone it would come too late, most of the time)."""
    cfg = load(SAMPLED1, "realtime.buffer=80")
    refs, gone = [], []

    def pick(p):                                  # the second frame, and the first from period 650 on
        if p[0] != P.RT_REF:
            return False
        refs.append(int.from_bytes(p[2:6], "little"))
        if len(refs) == 2 or (refs[-1] >= 650 and not any(g >= 650 for g in gone)):
            gone.append(refs[-1])
            return True
        return False
    ports = []

    def wrap(port):
        ports.append(Scripted(port, pick, lambda p: False))
        return ports[-1]
    m = _run(cfg, tmp_path, build_cache, wrap, periods=1000)
    assert len(gone) == 2 and gone[0] < 80 and gone[1] >= 650
    assert m["ended_by"] == "done" and m["periods"] == 1000
    assert m["reference_underruns"] == 0 and m["late_samples"] == 0
    assert m["samples_resent"] >= 28 and m["reference_frames_resent"] >= 2
    tel = _rows(tmp_path)
    assert not np.any(tel["flags"].astype(int) & P.RT_FLAGS["underrun"])


def test_lost_answers_are_retried_as_the_same_request(build_cache, tmp_path):
    """The RT_START's ack and the RT_STOP's report are lost once each: the same frame again gets the
    same answer (a new sequence number would be refused as a second start)."""
    sent = {}

    def note_tx(p):
        sent.setdefault(p[0], p[1])               # the seq of the first of each type
        return False
    lost = []

    def drop_rx(p):
        if p[0] == P.RT_ACK and not any(q[0] == P.RT_ACK for q in lost):
            lost.append(p)
            return True
        if p[0] == P.RT_REPORT and p[1] == sent.get(P.RT_STOP) and not any(q[0] == P.RT_REPORT for q in lost):
            lost.append(p)
            return True
        return False
    m = _run(load(SAMPLED1), tmp_path, build_cache, lambda port: Scripted(port, note_tx, drop_rx), periods=300)
    assert [q[0] for q in lost] == [P.RT_ACK, P.RT_REPORT]
    assert m["link"]["retries"] == 2 and m["ended_by"] == "done" and m["periods"] == 300
    # one row a period; a period the host OS stalled the native process through is merged into the
    # next tick (counted as skipped, no row of its own): those are not rows lost on the link
    assert m["telemetry_lost"] == 0 and m["safe_at_end"] is True
    assert m["rows_logged"] == m["telemetry_rows"] == 300 - m["skipped_periods"]


def test_lost_periods_name_the_periods_of_the_missing_rows():
    assert lost_periods([(0, 0), (1, 1), (4, 4), (5, 5)], 6, 1, 6) == [[2, 3]]
    assert lost_periods([(1, 2), (2, 4)], 5, 2, 10) == [[0, 0], [6, 9]]
    assert lost_periods([(0, 0), (1, 1)], 2, 1, 2) == []


def test_stream_faults_on_the_command_line(build_cache, tmp_path):
    require_tool("cc")
    env = dict(__import__("os").environ, HEMSMC_CACHE=str(build_cache))
    base = [sys.executable, "-m", "hemsmc", "stream", "--native-pty", "--config", str(SAMPLED1), "--no-figures"]
    bad = subprocess.run([*base, "--out", str(tmp_path / "bad"), "--faults", "drop=2"],
                         capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "drop" in bad.stderr
    assert "Traceback" not in bad.stderr and not (tmp_path / "bad").exists()
    out = tmp_path / "faulty"
    run = subprocess.run([*base, "--periods", "300", "--out", str(out), "--faults",
                          "corrupt=0.01,drop=0.01,dup=0.01,seed=7"], capture_output=True, text=True, env=env)
    assert run.returncode in (0, 1), run.stderr       # 1: rows were lost (the summary says so)
    line = next(x for x in run.stdout.splitlines() if x.startswith("faults injected"))
    faults = json.loads((out / "metrics.json").read_text())["link"]["faults"]
    assert json.dumps(faults["injected"]) in line and json.dumps(faults["lost"]) in line
    assert faults["spec"] == dict(corrupt=0.01, drop=0.01, dup=0.01, delay=0.0, seed=7, unit="frame")
    assert (run.returncode == 1) == bool(faults["lost"]["telemetry_rows"] or faults["lost"]["underrun_periods"])


def test_delay_is_latency_not_a_blocked_host(build_cache, tmp_path):
    """delay=S holds each frame S seconds on its way without blocking the side that sends or reads:
    a stream keeps its reference flowing (no underrun) and its round trips take 2 S."""
    import serial
    import time
    loop = FaultyPort(serial.serial_for_url("loop://", timeout=0.0), delay=0.05, unit="frame")
    frame = P.encode_frame(b"\x01\x02abc")
    t0 = time.perf_counter()
    loop.write(frame)
    assert time.perf_counter() - t0 < 0.01                 # the write does not wait
    loop.timeout = 0.0
    assert loop.read(100) == b""                           # not there yet
    loop.timeout = 1.0
    assert loop.read(100) == frame and 0.09 < time.perf_counter() - t0 < 0.5   # out and back: 2 S
    m = _run(load(SAMPLED1), tmp_path, build_cache, FaultInjection(parse_faults("delay=0.03,seed=1", 0.2)),
             periods=1500)
    assert m["ended_by"] == "done" and m["periods"] == 1500
    assert m["reference_underruns"] == 0 and m["late_samples"] == 0 and m["telemetry_lost"] == 0
    # every frame was held on its way, both ways (how many frames a period's rows took, and how many
    # periods a stalled host build merged, is the scheduler's; that no frame went past the delay is not)
    delayed, link = m["link"]["faults"]["injected"], m["link"]
    assert link["rtt_p50_s"] >= 0.06 and delayed["tx"]["delayed"] == link["frames_sent"] > 0
    assert delayed["rx"]["delayed"] >= link["frames_received"] >= m["rows_logged"] > 0


def test_on_qemu_the_rows_kept_are_those_of_a_clean_run(build_cache, tmp_path):
    """The target's loop never waits on the link: under faults (QEMU's clock is virtual, so both runs
    are the same trajectory) every row kept equals the clean run's row of that period, and no period
    went without its reference, the buffer refilled past the prefill while frames were lost."""
    for tool in ("cc", "arm-none-eabi-gcc", "qemu-system-arm"):
        require_tool(tool)
    cfg = load(SAMPLED1)
    kw = dict(cache=build_cache, figures=False, progress=False, periods=1500)
    clean = run_stream(cfg, tmp_path / "clean", "qemu", **kw)
    wrap = FaultInjection(parse_faults("corrupt=0.02,drop=0.02,dup=0.02,seed=3", 0.2))
    faulty = run_stream(cfg, tmp_path / "faulty", "qemu", wrap=wrap, **kw)
    assert clean["telemetry_lost"] == 0 and faulty["telemetry_lost"] > 0 and faulty["duplicate_rows"] > 0
    assert clean["reference_underruns"] == faulty["reference_underruns"] == 0 and faulty["late_samples"] == 0
    a, b = _rows(tmp_path / "clean"), _rows(tmp_path / "faulty")
    at = {int(p): i for i, p in enumerate(a["period"])}
    j = [at[int(p)] for p in b["period"]]
    assert b.size == 1500 - faulty["telemetry_lost"]
    assert np.array_equal(a["code"][j], b["code"]) and np.array_equal(a["eps"][j], b["eps"])
    assert faulty["max_rel_err_settled"] <= clean["max_rel_err_settled"]


def test_a_target_taking_a_long_prefill_is_not_silent_but_a_drained_queue_is_no_life():
    """A streamed prefill on a slow link (a 9600 bit/s port: 4.7 s for 512 samples; an emulator on a
    loaded host) is a target at work, not a silent one: while the port's output queue, holding more
    than a keepalive's bytes, shrinks, last_taken moves on. A queue of keepalives only (which a real
    UART empties whether a target listens or not) and a port that cannot tell leave it where it was."""
    import time
    from hemsmc.host.link.session import Link
    from hemsmc.host.stream.session import INTAKE_MIN, StreamSession

    class Port:
        def __init__(self, queue):
            self.queue = list(queue)
            self.timeout = 0.0

        @property
        def out_waiting(self):
            return self.queue.pop(0)

    def taken(queue):
        sess = StreamSession(Link(Port(queue), 0.2, 3), load(SAMPLED1), 4, lambda row: None, 1e-3)
        before = sess.state.last_taken = time.perf_counter() - 10.0
        for _ in queue:
            sess.note_intake()
        return sess.state.last_taken > before

    assert taken([4000, 3000, 2000])                            # the prefill being read
    assert not taken([4000, 4000, 4000])                        # nobody reads it
    assert not taken([INTAKE_MIN, INTAKE_MIN - 10, 0])          # keepalives only
    sess = StreamSession(Link(object(), 0.2, 3), load(SAMPLED1), 4, lambda row: None, 1e-3)
    before = sess.state.last_taken
    sess.note_intake()
    assert sess.state.last_taken == before
