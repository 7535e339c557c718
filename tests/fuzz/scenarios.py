"""Harness scripts of the firmware's safety findings, and the firmware mutants that bring each back.

Each scenario is a script of fuzz_firmware.c (FUZZ_HANDLERS = 1) that reaches one state where an
earlier firmware left the actuator driven, ended a run twice, lost an answer or reported falsely;
the harness's invariants pass on the firmware and fail on the mutant that restores the old lines.
The scenarios are also seeds of the corpus (make_corpus.py), so the fuzzer starts from them.

Timing (targets.py FUZZ_OVERRIDES): a control period T = 10 ms, link.safe_timeout = 50 ms = 5 T.
The float target ends runs on link loss and underruns to the safe code; the double target
(link_loss = "finish", underrun = "hold") is where a run may go on without its host.
"""
from __future__ import annotations

from dataclasses import dataclass

from hemsmc.host.link import protocol as P

CLOCK = b"\x80\x00\x00"            # harness clock start: 2^23 ticks before the wrap
OP_FRAME, OP_GARBAGE, OP_IDLE, OP_RETRY, OP_STALL, OP_COST, OP_LATE, OP_PREEMPT = range(8)
SAFE = 64                           # OP_IDLE's unit is 1/64 of safe_timeout


def script(ops: list[tuple[int, bytes | int]]) -> bytes:
    """Harness script: frames and garbage carry their bytes; the other ops a number only."""
    out = bytearray(CLOCK)
    for op, arg in ops:
        out += bytes([op, len(arg)]) + arg if isinstance(arg, bytes) else bytes([op, arg])
    return bytes(out)


@dataclass(frozen=True)
class Scenario:
    name: str
    target: str                     # a name of targets.TARGETS
    finding: str
    scripts: tuple[bytes, ...]      # variants (each passes on the firmware)


def _session(real_size: int):
    seq = iter(range(1, 256))

    def frame(kind: int, body: bytes = b"") -> tuple[int, bytes]:
        return OP_FRAME, bytes([kind, next(seq)]) + body

    hello = frame(P.HELLO, b"\x11\x10\x55\x5e")
    commit = frame(P.UPDATE, P.pack_update(1e-4, 3e-4, 0.0, True, real_size))
    return frame, hello, commit


def scenarios() -> list[Scenario]:
    out = []
    for real, target, size in (("float", "handlers_m4_float", 4), ("double", "handlers_host_double", 8)):
        frame, hello, commit = _session(size)
        if real == "double":
            out.append(Scenario(
                "armed_run_never_started", target,
                "a: a committed UPDATE, then RT_START (streamed, prefill 1) and no reference: the lockstep "
                "code stayed on the DAC for good",
                (script([hello, commit, frame(P.RT_START, P.pack_rt_start("stream", 50, 1)),
                         (OP_IDLE, SAFE), (OP_IDLE, SAFE), (OP_IDLE, SAFE)]),)))
            frame, hello, commit = _session(size)
            out.append(Scenario(
                "unbounded_run_without_host", target,
                "b: periods 0, the reference on the target, link_loss = finish: the run never ended after "
                "the host fell silent",
                (script([hello, frame(P.RT_START, P.pack_rt_start("target", 0, 0)),
                         (OP_IDLE, SAFE), (OP_IDLE, SAFE), (OP_IDLE, SAFE)]),)))
            frame, hello, commit = _session(size)
            out.append(Scenario(
                "safe_report_before_the_run", target,
                "f: a SAFE report queued while the host did not read went out after a run took the DAC",
                (script([hello, commit, (OP_STALL, 0), (OP_IDLE, 80),
                         frame(P.RT_START, P.pack_rt_start("target", 3, 0)), (OP_STALL, 0), (OP_RETRY, 0),
                         (OP_IDLE, SAFE), (OP_IDLE, SAFE)]),)))
            continue
        # float target: link_loss = "safe"
        variants = []
        for call in range(16):       # the last period's tick preempts the main loop at each of its calls
            frame, hello, commit = _session(size)
            variants.append(script([hello, frame(P.RT_START, P.pack_rt_start("target", 4, 0)),
                                    (OP_IDLE, SAFE - 1), (OP_PREEMPT, call), (OP_IDLE, 2), (OP_IDLE, SAFE)]))
        out.append(Scenario(
            "run_finished_twice", target,
            "c: the tick of the last period preempted the main loop while silence had reached "
            "safe_timeout: the run was ended again (LINK) after it had ended (DONE)", tuple(variants)))
        frame, hello, commit = _session(size)
        out.append(Scenario(
            "end_report_lost_to_a_new_start", target,
            "d: a run ended while its rows waited for a host that did not read; a new RT_START reset "
            "the run and its end report was lost",
            (script([hello, frame(P.RT_START, P.pack_rt_start("target", 3, 0)), (OP_STALL, 0), (OP_IDLE, SAFE),
                     frame(P.RT_START, P.pack_rt_start("target", 5, 0)), (OP_STALL, 0), (OP_IDLE, SAFE),
                     (OP_IDLE, SAFE)]),)))
        frame, hello, commit = _session(size)
        out.append(Scenario(
            "answers_lost_to_a_slow_host", target,
            "e: RT_STATUS and RT_STOP while the host did not read: the answers were dropped",
            (script([hello, frame(P.RT_START, P.pack_rt_start("target", 0, 0)), (OP_IDLE, 16), (OP_STALL, 0),
                     frame(P.RT_STATUS), frame(P.RT_STOP), (OP_IDLE, 8), (OP_STALL, 0), (OP_RETRY, 0),
                     (OP_IDLE, SAFE), (OP_IDLE, SAFE)]),)))
        frame, hello, commit = _session(size)
        out.append(Scenario(
            "idle_report_after_a_commit", target,
            "f: RT_STATUS and RT_STOP after a committed UPDATE said safe = 1 and the safe code while the DAC "
            "held the lockstep code",
            (script([hello, commit, frame(P.RT_STATUS), frame(P.RT_STOP), (OP_IDLE, SAFE), (OP_IDLE, SAFE)]),)))
        frame, hello, commit = _session(size)
        out.append(Scenario(
            "late_duplicate_start", target,
            "g: the RT_START of a run shorter than link.timeout again after the run ended: a second run",
            (script([hello, frame(P.RT_START, P.pack_rt_start("target", 2, 0)), (OP_IDLE, SAFE), (OP_RETRY, 0),
                     (OP_IDLE, SAFE), (OP_IDLE, SAFE)]),)))
    return out


# The firmware as it was, one finding at a time: (file, [(new text, old text)], scenario)
MUTANTS = {
    "RT_START leaves the lockstep code on the DAC": (
        "realtime.c", [("    hemsmc_dac_write(HEMSMC_SAFE_CODE);\n    last_rx = hemsmc_hal_ticks();",
                        "    last_rx = hemsmc_hal_ticks();")], "armed_run_never_started"),
    "an armed run waits for its prefill without end": (
        "realtime.c", [("|| st == HEMSMC_RT_ARMED ||", "|| st != st ||")],
        "armed_run_never_started"),
    "a run with no end outlives its host under link_loss = finish": (
        "realtime.c", [(" || periods_wanted == 0;", ";")], "unbounded_run_without_host"),
    "the main loop ends a run on a stale state": (
        "realtime.c", [("    st = state;                       /* read again: a tick may have ended the run meanwhile */\n", ""),
                       ("        end_run(HEMSMC_RT_END_LINK);", "        finish(HEMSMC_RT_END_LINK);")],
        "run_finished_twice"),
    "a new RT_START resets a run whose report is still due": (
        "realtime.c", [("    if (draining()) {", "    if (0 && draining()) {")], "end_report_lost_to_a_new_start"),
    "an answer that finds no room is dropped": (
        "link.c", [("    if (wait_count == HEMSMC_LINK_WAITING || n > sizeof w->wire)", "    if (1)")],
        "answers_lost_to_a_slow_host"),
    "an idle report names the run's code, not the DAC's": (
        "realtime.c", [("st == HEMSMC_RT_IDLE ? hemsmc_dac_code() : code;", "code;")], "idle_report_after_a_commit"),
    "a retry of RT_START is known only during its run": (
        "realtime.c", [("    if (have_last_start && seq == last_start[0]",
                        "    if (state != HEMSMC_RT_IDLE && have_last_start && seq == last_start[0]")],
        "late_duplicate_start"),
}
