"""The firmware's side of the link, against the host build on pipes: retries, the watchdog, sessions,
exact messages, a host that stops reading, and the inverse model across the safe state."""
import math
import struct
import threading
import time

import numpy as np
import pytest

from hemsmc.codegen.config import dac_field
from hemsmc.codegen.science.simulate import Plant, reference_strain
from hemsmc.host.link import protocol as P
from hemsmc.host.link import wire as W
from hemsmc.host.build import build
from fwlink import RawTarget, error_of, update_body
from helpers import ROOT, load
from tools import require_tool

pytestmark = pytest.mark.alone      # real-time runs (conftest.py)

SAMPLED1 = ROOT / "configs" / "sampled_case1.toml"
SAFE_S = 0.1                  # link.safe_timeout of these tests
MARGIN_S = 0.25               # scheduling slack allowed on top of it
ERR_REJECTED, ERR_FIELD, ERR_SAFE_SINCE, ERR_LENGTH, ERR_UNKNOWN = (
    P.ERROR_CODES[name] for name in ("REJECTED", "FIELD", "SAFE_SINCE", "LENGTH", "UNKNOWN_TYPE"))
FIELD_LENGTH, FIELD_NONE = W.FIELD_LENGTH, W.FIELD_NONE
UPDATE_LEN = W.body_length("UPDATE", 4)   # float core


@pytest.fixture(scope="module")
def cfg():
    return load(SAMPLED1, f"link.safe_timeout={SAFE_S}", "link.timeout=0.02", "link.retries=3")


@pytest.fixture(scope="module")
def firmware(cfg, tmp_path_factory):
    require_tool("cc")
    return build(cfg, "host", tmp_path_factory.mktemp("cache")).binary


def safe_code(ack: bytes) -> int:
    return struct.unpack_from("<H", ack, 2 + W.offsets("HELLO_ACK", 4)["safe_code"])[0]


def response(payload: bytes) -> dict:
    assert payload[0] == P.RESPONSE, f"expected a RESPONSE, got {payload.hex()}"
    r = P.parse_response(payload[2:], 4)
    r["committed"] = bool(payload[2] & 1)
    return r


def test_a_retry_after_the_safe_state_is_refused_not_answered_from_the_cache(firmware):
    with RawTarget(firmware) as tg:
        safe = safe_code(tg.hello())
        body = update_body(1e-4, 3e-4, 0.0, True)
        first = tg.request(P.UPDATE, 5, body)
        assert response(first)["code"] != safe
        assert tg.request(P.UPDATE, 5, body) == first          # a retry in time: the same answer
        tg.report(P.SAFE, timeout=SAFE_S + 1.0)
        # the cached answer names a code the DAC no longer holds: refused, nothing redone
        assert error_of(tg.request(P.UPDATE, 5, body))[:2] == (ERR_SAFE_SINCE, P.UPDATE)
        assert error_of(tg.request(P.UPDATE, 5, body))[0] == ERR_SAFE_SINCE
        # the host resynchronises with a new request, which is served and leaves the safe state
        assert response(tg.request(P.UPDATE, 6, body))["committed"]
        tg.report(P.SAFE, timeout=SAFE_S + 1.0)


def test_a_flood_of_garbage_does_not_hold_off_the_watchdog(firmware):
    rng = np.random.default_rng(2)
    junk = bytes(rng.integers(0, 256, 4096, dtype=np.uint8))    # delimiters too: only bad frames
    with RawTarget(firmware) as tg:
        tg.hello()
        assert response(tg.request(P.UPDATE, 2, update_body(1e-4, 3e-4, 0.0, True)))["committed"]
        t0 = time.monotonic()
        stop = threading.Event()

        def flood():
            while not stop.is_set() and time.monotonic() < t0 + 3.0:
                tg.write(junk)

        writer = threading.Thread(target=flood, daemon=True)
        writer.start()
        try:
            t_safe, report = tg.report(P.SAFE, timeout=2.0)
        finally:
            stop.set()
            writer.join(5)
    assert t_safe - t0 < SAFE_S + MARGIN_S
    assert struct.unpack_from("<I", report, 2 + W.offsets("SAFE", 4)["frames_bad"])[0] > 0   # the bad frames it counted


def test_only_an_accepted_commit_feeds_the_watchdog(firmware):
    nan = float("nan")
    with RawTarget(firmware) as tg:
        tg.hello()
        assert response(tg.request(P.UPDATE, 2, update_body(1e-4, 3e-4, 0.0, True)))["committed"]
        t0 = time.monotonic()
        seq = 3
        while not any(f[0] == P.SAFE for _, f in tg.frames) and time.monotonic() < t0 + 2.0:
            # valid frames, none an accepted commit: a rejected commit, a trial, an unknown type
            assert error_of(tg.request(P.UPDATE, seq, update_body(nan, 3e-4, 0.0, True)))[0] == ERR_REJECTED
            assert not response(tg.request(P.UPDATE, seq + 1, update_body(1e-4, 3e-4, 0.0, False)))["committed"]
            assert error_of(tg.request(0x42, seq + 2))[0] == ERR_UNKNOWN
            seq = (seq + 3) % 250
            tg.pump(0.01)
        t_safe, _ = tg.report(P.SAFE, timeout=0.1)
    assert t_safe - t0 < SAFE_S + MARGIN_S


def _session(tg: RawTarget, seq0: int) -> list[bytes]:
    """20 committed updates along the reference; the answers without their tick counts."""
    out = []
    for k in range(20):
        ref, ref_dot = 3e-4 + 1e-4 * math.sin(0.3 * k), 1e-4 * 0.3e3 * math.cos(0.3 * k)
        r = tg.request(P.UPDATE, seq0 + k, update_body(3e-4 + 2e-6 * k, ref, ref_dot, True))
        assert response(r)["committed"]
        out.append(r[:-4])
    return out


def test_hello_starts_a_session_as_a_fresh_boot(firmware):
    with RawTarget(firmware) as fresh:
        fresh.hello(1, session=7)
        expected = _session(fresh, 10)
    with RawTarget(firmware) as tg:
        tg.hello(1, session=1)
        assert _session(tg, 10) == expected
        # the same sequence numbers again in a second session: nothing answered from the first
        ack = tg.hello(1, session=2)
        assert struct.unpack_from("<I", ack, 2 + W.offsets("HELLO_ACK", 4)["session"])[0] == 2   # the session id, echoed
        assert _session(tg, 10) == expected


def test_the_retry_cache_knows_a_request_by_its_content(firmware):
    with RawTarget(firmware) as tg:
        tg.hello()
        trial = response(tg.request(P.UPDATE, 9, update_body(1e-4, 3e-4, 0.0, False)))
        assert not trial["committed"]
        # a commit that reuses the trial's seq is a new request: done, and the DAC written
        commit = response(tg.request(P.UPDATE, 9, update_body(1e-4, 3e-4, 0.0, True)))
        assert commit["committed"] and commit["code"] == trial["code"]
        again = response(tg.request(P.UPDATE, 10, update_body(1e-4, 3e-4, 0.0, False)))
        assert (again["s"], again["u"]) != (trial["s"], trial["u"])   # the commit moved the law
        tg.report(P.SAFE, timeout=SAFE_S + 1.0)                         # and armed the watchdog


@pytest.mark.parametrize("msg_type, body, expected", [
    (P.HELLO, b"", (ERR_LENGTH, P.HELLO, FIELD_LENGTH, 4)),
    (P.HELLO, b"\x00" * 5, (ERR_LENGTH, P.HELLO, FIELD_LENGTH, 4)),
    (P.UPDATE, b"\x01" * 12, (ERR_LENGTH, P.UPDATE, FIELD_LENGTH, UPDATE_LEN)),
    (P.UPDATE, update_body(1e-4, 3e-4, 0.0, True)[:-1] + b"\x00\x00", (ERR_LENGTH, P.UPDATE, FIELD_LENGTH,
                                                                        UPDATE_LEN)),
    (P.UPDATE, b"\x03" + update_body(1e-4, 3e-4, 0.0, True)[1:], (ERR_FIELD, P.UPDATE, 0, FIELD_NONE)),
    (P.UPDATE, update_body(0.5, 3e-4, 0.0, True), (ERR_REJECTED, P.UPDATE, FIELD_NONE, FIELD_NONE)),
    (0x42, b"", (ERR_UNKNOWN, 0x42, FIELD_NONE, FIELD_NONE)),
    (0x03, struct.pack("<Bd", 1, 3e-4), (ERR_UNKNOWN, 0x03, FIELD_NONE, FIELD_NONE)),   # protocol 3's SIM_START
    (P.RT_START, P.pack_rt_start("target", 10, 0)[:-1], (ERR_LENGTH, P.RT_START, FIELD_LENGTH, 15)),
    (P.RT_TABLE, b"\x00\x00", (ERR_LENGTH, P.RT_TABLE, FIELD_LENGTH, 3)),
    (P.RT_TABLE, struct.pack("<HB", 0, 2) + b"\x00" * 8, (ERR_LENGTH, P.RT_TABLE, FIELD_LENGTH, 3 + 2 * 2 * 4)),
    (P.RT_REF, b"\x00" * 4, (ERR_LENGTH, P.RT_REF, FIELD_LENGTH, 5)),
    (P.RT_REF, struct.pack("<IB", 0, 2) + b"\x00" * 8, (ERR_LENGTH, P.RT_REF, FIELD_LENGTH, 5 + 2 * 2 * 4)),
    (P.RT_STOP, b"\x00", (ERR_LENGTH, P.RT_STOP, FIELD_LENGTH, 0)),
    (P.RT_STATUS, b"\x00\x00", (ERR_LENGTH, P.RT_STATUS, FIELD_LENGTH, 0)),
], ids=["hello-empty", "hello-long", "update-short", "update-long", "update-flags", "update-range",
        "unknown", "former-sim-start", "rt-start-short",
        "rt-table-short", "rt-table-count", "rt-ref-short", "rt-ref-count", "rt-stop-body", "rt-status-body"])
def test_every_message_has_an_exact_length_and_checked_fields(firmware, msg_type, body, expected):
    with RawTarget(firmware) as tg:
        assert error_of(tg.request(msg_type, 3, body)) == expected
        # and the valid forms are served
        assert tg.hello(4)[0] == P.HELLO_ACK
        assert tg.request(P.UPDATE, 5, update_body(1e-4, 3e-4, 0.0, False))[0] == P.RESPONSE


def test_a_real_time_run_takes_the_dac_from_the_lockstep_session(firmware):
    """A committed lockstep update, then a real-time run longer than safe_timeout: after the run the
    lockstep watchdog does not fire (nothing is armed: the run left the safe code), and a retry of
    the update answered before the run is refused, as after the safe state."""
    with RawTarget(firmware) as tg:
        tg.hello()
        body = update_body(1e-4, 3e-4, 0.0, True)
        first = tg.request(P.UPDATE, 5, body)
        assert response(first)["committed"]
        periods = int(2 * SAFE_S * 1000)                 # 1 ms periods: twice safe_timeout
        ack = P.parse_rt_ack(tg.request(P.RT_START, 6, P.pack_rt_start("target", periods, 0))[2:])
        assert ack["status"] == 0
        # the run's own end report, unasked, and its state: idle, safe, on the safe code
        _, end = tg.wait_for(lambda f: f[0] == P.RT_REPORT and f[1] == 0, timeout=periods / 1000 + 5.0)
        report = P.parse_rt_report(end[2:])
        assert (report["state"], report["reason"], report["safe"]) == (0, 1, True)
        tg.pump(SAFE_S + MARGIN_S)
        assert not [f for _, f in tg.frames if f[0] in (P.SAFE, P.SAFE_HELD)]
        assert error_of(tg.request(P.UPDATE, 5, body))[:2] == (ERR_SAFE_SINCE, P.UPDATE)
        assert response(tg.request(P.UPDATE, 7, body))["committed"]    # a new request is served
        tg.report(P.SAFE, timeout=SAFE_S + 1.0)                         # and arms the watchdog again


def test_an_rt_start_retry_is_known_by_its_content(firmware):
    """While a run is on, the RT_START that began it (same seq, same body) is acknowledged again;
    another start with that seq is refused (busy), and nothing about the run changes."""
    with RawTarget(firmware) as tg:
        start = P.pack_rt_start("target", 0, 0)
        assert P.parse_rt_ack(tg.request(P.RT_START, 9, start)[2:])["status"] == 0
        assert P.parse_rt_ack(tg.request(P.RT_START, 9, start)[2:])["status"] == 0
        other = P.pack_rt_start("target", 50, 0)
        assert P.parse_rt_ack(tg.request(P.RT_START, 9, other)[2:])["status"] == 1
        stopped = P.parse_rt_report(tg.request(P.RT_STOP, 10)[2:])
        assert stopped["periods_wanted"] == 0 and stopped["reason"] == 2 and stopped["safe"]


def test_a_host_that_stops_reading_neither_stalls_nor_silences_the_firmware(firmware, cfg):
    """Requests pile up while their answers go unread (pipe and transmit queue full): the firmware
    keeps reading, takes no request while an answer waits (each is dropped unread and counted) and
    loses no answer it owes; the watchdog fires after the last commit all the same (the flood commits
    nothing), its SAFE report goes out once there is room, and the firmware keeps serving."""
    n_flood = 12000
    with RawTarget(firmware) as tg:
        safe = safe_code(tg.hello())
        assert response(tg.request(P.UPDATE, 2, update_body(1e-4, 3e-4, 0.0, True)))["committed"]
        flood = b"".join(P.encode_frame(bytes([P.UPDATE, k % 200 + 30]) + update_body(1e-4, 3e-4, 0.0, False))
                         for k in range(n_flood))         # 12000 replies of 31 bytes: ~370 kB unread
        writer = threading.Thread(target=tg.write, args=(flood,), daemon=True)
        writer.start()
        writer.join(10)
        assert not writer.is_alive(), "the firmware stopped reading its input"
        time.sleep(1.0)                                   # everything read; the watchdog fired meanwhile
        tg.pump(1.0)                                      # the host reads again: what waited comes out
        report = P.parse_rt_report(tg.request(P.RT_STATUS, 9)[2:])
        frames = [f for _, f in tg.frames]
        assert tg.hello(10)[0] == P.HELLO_ACK
    answers = [f for f in frames if f[0] == P.RESPONSE]
    # every request of the flood was answered, in order, or dropped unread and counted: none lost
    assert [f[1] for f in answers] == [k % 200 + 30 for k in range(len(answers))]
    assert len(answers) + report["refused"] == n_flood and report["refused"] > 0
    # the watchdog fired once, and its report came out (the hold it began ended at the next request)
    assert [f[0] for f in frames].count(P.SAFE) == 1
    assert report["safe"] and report["code"] == safe      # what the DAC holds (a lockstep session's)


def _closed_loop(cfg, firmware, periods: int, pause_at: int | None, hold_s: float = 0.15):
    """A lockstep session with the numpy plant over `periods` control periods of reference time;
    optionally the host falls silent at period `pause_at` until the firmware goes safe and `hold_s`
    more, learns from SAFE_HELD how many periods the DAC held the safe code, steps its plant through
    them and resumes where the reference is then. Returns max |eps - eps_ref| / amplitude of each
    period of reference time (NaN while held), the periods held, and the longest the hold can have
    lasted as the host's clock bounds it (from its last commit sent + safe_timeout to the answer of
    the frame that ended the hold)."""
    h, n = cfg.simulation.h, cfg.simulation.control_period
    T = h * n
    plant = Plant(cfg)
    err = np.full(periods, np.nan)
    held_periods, hold_bound_s, t_sent = 0, None, 0.0
    with RawTarget(firmware) as tg:
        tg.hello()
        seq, p = 1, 0
        while p < periods:
            seq = seq % 250 + 1
            if p == pause_at:
                tg.report(P.SAFE, timeout=SAFE_S + 1.0)
                time.sleep(hold_s)
                tg.request(P.UPDATE, seq, update_body(plant.eps, 3e-4, 0.0, False))   # the host is back
                hold_bound_s = time.monotonic() - t_sent - SAFE_S
                _, held = tg.report(P.SAFE_HELD)
                code, held_periods = struct.unpack_from("<HI", held, 2)
                E = float(dac_field(cfg, np.array([code]))[0])
                for _ in range(held_periods * n):
                    plant.advance(E)
                p += held_periods
                seq = seq % 250 + 1
                continue
            t_k = p * T
            t_sent = time.monotonic()
            r = response(tg.request(P.UPDATE, seq, update_body(plant.eps, *reference_strain(cfg, t_k), True)))
            e = 0.0
            for i in range(n):
                eps, _ = plant.advance(r["field"])
                e = max(e, abs(eps - reference_strain(cfg, t_k + (i + 1) * h)[0]))
            err[p] = e / cfg.reference.amplitude
            p += 1
    return err, held_periods, hold_bound_s


def test_a_session_that_went_safe_and_resumed_tracks_as_well_as_one_that_never_did(firmware, cfg):
    """While safe, the firmware advances its inverse model at the safe code for every control period
    the DAC holds it (and restarts the law's one-period memory), so control resumes from the
    actuator's real state. Compared over the same stretch of reference after the resume; without
    the advance the error there was 17 % to 95 % larger, without the law's restart 80 % to 96 %."""
    periods, pause = 400, 100
    never, _, _ = _closed_loop(cfg, firmware, periods, None)
    resumed, held, bound_s = _closed_loop(cfg, firmware, periods, pause, hold_s=0.15)
    np.testing.assert_array_equal(never[:pause], resumed[:pause])
    T = cfg.simulation.h * cfg.simulation.control_period
    assert 100 < held <= bound_s / T + 1       # at least most of the 150 ms slept; at most what the host saw
    after = slice(pause + held + 5, periods)   # from 5 periods (5 ms) after the resume
    assert resumed[after].max() <= 1.10 * never[after].max()


def test_a_wave_table_beyond_the_target_s_is_refused_by_the_target(firmware, cfg):
    """The target holds realtime.table entries: an upload past them is refused (bad) and changes
    nothing; a table run may play only entries that are there; HELLO drops the table."""
    cap = cfg.realtime.table
    with RawTarget(firmware) as tg:
        tg.hello()
        seq = 10
        for first in range(0, cap - 4, 15):                    # 15 entries: a 128-byte frame
            n = min(15, cap - 4 - first)
            ack = P.parse_rt_table_ack(tg.request(P.RT_TABLE, seq, P.pack_rt_table(first, [(3e-4, 0.0)] * n, 4))[2:])
            assert (ack["status"], ack["loaded"], ack["capacity"]) == (0, first + n, cap)
            seq = seq % 200 + 10
        over = P.parse_rt_table_ack(tg.request(P.RT_TABLE, seq, P.pack_rt_table(cap - 4, [(3e-4, 0.0)] * 5, 4))[2:])
        assert (over["status"], over["loaded"]) == (2, cap - 4)
        gap = P.parse_rt_table_ack(tg.request(P.RT_TABLE, seq + 1, P.pack_rt_table(cap - 2, [(3e-4, 0.0)], 4))[2:])
        assert gap["status"] == 2                                      # a gap before it
        start = P.parse_rt_ack(tg.request(P.RT_START, seq + 2, P.pack_rt_start("table", 10, 0, 0, 1, cap - 3))[2:])
        assert start["status"] == 2                                    # entries that are not there
        start = P.parse_rt_ack(tg.request(P.RT_START, seq + 3, P.pack_rt_start("table", 10, 0, 0, 1, cap - 4))[2:])
        assert start["status"] == 0
        tg.wait_for(lambda f: f[0] == P.RT_REPORT and f[1] == 0, timeout=5.0)   # the run's end
        tg.hello(seq + 4)
        start = P.parse_rt_ack(tg.request(P.RT_START, seq + 5, P.pack_rt_start("table", 10, 0, 0, 1, 2))[2:])
        assert start["status"] == 2                                    # a new session has no table
