"""Real-time runs (hemsmc stream): the firmware closes the loop on its own timer, on QEMU's Cortex-M4F
and on the host build; the reference streamed under flow control or generated on the target."""
import os
import re
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

from hemsmc.codegen import vplant
from hemsmc.codegen.config import ConfigError
from hemsmc.host.link import protocol as P
from hemsmc.host.engines import NativeEngine
from hemsmc.host.log import read_log
from hemsmc.host.run import run_to_dir
from hemsmc.host.stream.run import StreamUsageError, run_stream
from hemsmc.host.link.transport import FaultyPort
from helpers import ROOT, load, stderr_on_a_terminal
from tools import require_tool

pytestmark = pytest.mark.alone      # real-time runs (conftest.py)

SAMPLED1 = ROOT / "configs" / "sampled_case1.toml"
# a variant: a 24-bit sensor (quantisation 6e-11, far below anything the loop resolves), and a run
# that ends itself when the host falls silent for 0.5 s
VARIANT = ("sensor.adc_bits=24", "sensor.gain=6.25e-11", 'realtime.link_loss="safe"', "link.safe_timeout=0.5",
           "link.timeout=0.1", "link.retries=2")
FLAG = P.RT_FLAGS


def _tools(mode):
    require_tool("cc")
    if mode == "qemu":
        require_tool("arm-none-eabi-gcc")
        require_tool("qemu-system-arm")


def _stream(mode, cfg, out, cache, **kw):
    """One run. On the host build the OS may not run the process for a while (the firmware counts a
    tick over a period late with no update before it, late_ticks, and the periods it merged, skipped):
    what that changes is reported as a warning, and the tests of the host build assert only what it
    cannot change. QEMU's clock is virtual: no stalls, and the exact checks are made there."""
    m = run_stream(cfg, out, mode, cache=cache, figures=False, progress=False, **kw)
    if mode != "qemu" and m["late_ticks"]:
        warnings.warn(f"the host stalled the native build: {m['late_ticks']} late ticks, "
                      f"{m['skipped_periods']} periods skipped of {m['periods']}")
    return m


@pytest.fixture(scope="module")
def m4_plant():
    """The tables of the M4's virtual actuator (codegen/vplant.py) for case 1."""
    return vplant.build_vplant_tables(load(SAMPLED1))


@pytest.fixture(scope="module")
def m4_lockstep(m4_plant, build_cache):
    require_tool("cc")
    return _lockstep_on(m4_plant, load(SAMPLED1), build_cache)


def _lockstep_on(tables, cfg, cache) -> float:
    """Lockstep (hil's session, the firmware's float core on the host build) with the M4's plant, read
    through the same sensor: the settled max relative error at the sampling instants."""
    from hemsmc.codegen.science.control import Measurement
    from hemsmc.codegen.science.simulate import reference_strain
    from hemsmc.host.build import build
    from hemsmc.host.link.session import Link, RemoteController
    from hemsmc.host.link.transport import native_pty
    plant, s, T = vplant.VirtualPlant(tables), cfg.sensor, 1e-3
    f = np.float32
    errs = []
    with native_pty(build(cfg, "host", cache).binary) as (port, _):
        ctrl = RemoteController(Link(port, 1.0, 2), cfg, "lockstep")
        for k in range(500):
            counts = int(f(f(plant.eps) - f(s.offset)) / f(s.gain) + f(0.5))   # as the board reads it
            eps = float(f(s.offset) + f(s.gain) * f(counts))
            ref, ref_dot = reference_strain(cfg, k * T)
            r = ctrl.update(Measurement(k * T, eps, ref, ref_dot))
            plant.period(r.code)
            if k * T >= cfg.simulation.settle_time - 1e-12:
                errs.append(abs(eps - ref) / ref)
    return max(errs)


def _check_paper_run(m, expected_max_rel_err=None):
    """The paper's run; its accuracy against `expected_max_rel_err` where time is exact (QEMU)."""
    assert m["periods"] == 500 and m["ended_by"] == "done"
    assert m["overruns"] == 0 and m["reference_underruns"] == 0
    assert m["telemetry_lost"] == 0 and m["lost_rows"] == [] and m["lost_periods"] == []
    assert m["safe_at_end"] is True
    # a clean link: nothing repeated or corrupted, every sample there before its period, no fault
    # report. The host's own clock decides when it asks again (link.timeout) or sends a sample again
    # that a row showed missing (resend_after): a host that was late itself (QEMU's input not delivered
    # for 50 ms) does so on a clean link too, harmlessly; that is warned, not failed
    assert m["duplicate_rows"] == 0 and m["link"]["crc_errors"] == 0 and m["link"]["bytes_discarded"] == 0
    assert m["late_samples"] == 0 and "faults" not in m["link"]
    if m["samples_resent"] or m["link"]["retries"]:
        warnings.warn(f"the host was late on a clean link: {m['samples_resent']} samples sent again, "
                      f"{m['link']['retries']} requests asked again")
    # periods without a tick are only those of host stalls (native build), never of the controller
    assert m["rows_logged"] + m["skipped_periods"] == 500 and (m["skipped_periods"] == 0) == (m["late_ticks"] == 0)
    if expected_max_rel_err is not None:
        assert m["late_ticks"] == 0
        assert m["max_rel_err_settled"] == pytest.approx(expected_max_rel_err, rel=0.15)


@pytest.mark.parametrize("reference", ["stream", "target"])
def test_qemu_paper_run_in_real_time(reference, m4_lockstep, m4_plant, build_cache, tmp_path):
    """The M4's plant is the tabulated one (for case 1 the core's own quadrature, so a closer match to
    the inverse model than the converged plant of hil): compared with a lockstep run on that plant."""
    _tools("qemu")
    cfg = load(SAMPLED1)
    m = _stream("qemu", cfg, tmp_path, build_cache, reference=reference)
    _check_paper_run(m, m4_lockstep)
    # the timer keeps the period: 25,000 SysTick ticks (1 ms at 25 MHz of virtual time), no jitter
    # beyond the interrupt entry
    assert m["period_ticks"] == 25_000 and 24_000 < m["tick_interval_min"] <= m["tick_interval_max"] < 26_000
    # the update within the 10 kHz budget of a 168 MHz M4 (16,800), far inside the 1 ms period
    assert 5_000 < m["update_instructions_max"] <= 16_800 < m["period_instructions"] == 125_000
    log = read_log(tmp_path / "log.csv")
    np.testing.assert_allclose(log["t"], np.arange(500) * 1e-3, atol=1e-12)
    if reference == "stream":
        return
    # the virtual actuator on the M4 is the tabulated plant of codegen/vplant.py: replayed in numpy with
    # the codes the firmware wrote, it gives the strains it reported (float vs double, 16-bit sensor)
    twin = vplant.VirtualPlant(m4_plant)
    eps, eps_mat = [twin.eps], []
    for code in log["dac_code"].astype(int):
        e, em = twin.period(code)
        eps.append(e)
        eps_mat.append(em)
    half_count = 0.5 * cfg.sensor.gain
    assert np.max(np.abs(log["eps"] - np.array(eps[:-1]))) < half_count + 2e-8
    assert np.max(np.abs((log["inv_err"] + log["u"]) - np.array(eps_mat))) < 1e-8


@pytest.mark.parametrize("reference", ["stream", "target"])
def test_native_paper_run_in_real_time(reference, build_cache, tmp_path):
    """Everything the host's scheduler cannot change (the accuracy is checked on QEMU, and on the host
    build against the lockstep trajectory up to its first stall, below)."""
    _tools("native-pty")
    m = _stream("native-pty", load(SAMPLED1), tmp_path, build_cache, reference=reference)
    _check_paper_run(m)
    assert m["period_ticks"] == 1000 and m["update_us_max"] < 1000


def test_native_virtual_plant_is_the_lockstep_plant(build_cache, tmp_path):
    """On the host build the virtual actuator is hemsmc_plant.c, the plant of the lockstep runs: with a
    sensor fine enough not to matter, the real-time run is the lockstep trajectory."""
    _tools("native-pty")
    cfg = load(SAMPLED1, *VARIANT)
    m = _stream("native-pty", cfg, tmp_path / "rt", build_cache)
    assert m["ended_by"] == "done" and m["periods"] == 500
    run_to_dir(cfg, NativeEngine(build_cache), tmp_path / "lock", "sampled", figures=False)
    rt, lock = read_log(tmp_path / "rt" / "log.csv"), read_log(tmp_path / "lock" / "log.csv")
    N = cfg.simulation.control_period
    # up to the first period the host stalled the process in (none on a quiet host): a period merged
    # into the next or a telemetry row lost (no row for it), a tick that came over a period late or an
    # update the host preempted past the next tick (its row flagged overrun), a reference sample the
    # host's writer did not deliver in time (flagged underrun)
    from hemsmc.host.link import wire
    tel = np.genfromtxt(tmp_path / "rt" / "telemetry.csv", delimiter=",", names=True)
    stalled = np.flatnonzero(np.diff(tel["period"]) != 1)
    flagged = sum(bit for _, name, bit, _ in wire.RT_FLAGS if name in ("overrun", "underrun"))
    late = np.flatnonzero(tel["flags"].astype(int) & flagged)
    upto = min([500] + [int(tel["period"][i]) + 1 for i in stalled[:1]] + [int(tel["period"][i]) for i in late[:1]])
    if upto < 500:                         # what the host's scheduler changes is reported, not asserted
        warnings.warn(f"the host stalled the native build at period {upto}: compared up to it")
    k = np.arange(1, upto)                 # lockstep row k N - 1 is the plant at t = k T
    np.testing.assert_array_equal(rt["dac_code"][k], lock["dac_code"][k * N])
    assert np.all(np.abs(rt["eps"][k] - lock["eps"][k * N - 1]) < 1e-9)    # none when it stalled at once


# A period shorter than every update: on QEMU in virtual time, 20 us = 2,500 instructions against
# updates of 5,000 .. 11,500. (The host build's update, about 5 us, is below the shortest period the
# firmware accepts, 10 us, so it cannot be made to overrun on purpose.)
@pytest.mark.parametrize("mode, period_us", [("qemu", 20)])
def test_overruns_are_counted_and_the_period_kept(mode, period_us, build_cache, tmp_path):
    """A period shorter than the update: every update overruns, the tick that came meanwhile is skipped,
    nothing catches up late, and the run still takes its periods on the timer's grid."""
    _tools(mode)
    m = _stream(mode, load(SAMPLED1), tmp_path, build_cache, reference="target", periods=200,
                period_us=period_us)
    assert m["periods"] == 200 and m["ended_by"] == "done"
    assert m["overruns"] > 0 and m["skipped_periods"] > 0
    assert m["updates"] + m["skipped_periods"] + m["rejected"] == 200     # no period unaccounted for
    tel = np.genfromtxt(tmp_path / "telemetry.csv", delimiter=",", names=True)
    flagged = (tel["flags"].astype(int) & FLAG["overrun"]) != 0
    skipped = (tel["flags"].astype(int) & FLAG["skipped"]) != 0
    assert flagged.sum() >= m["overruns"] - m["telemetry_lost"] and flagged.sum() > 0
    assert np.all(flagged[skipped])                 # a skipped period is flagged as overrun ...
    after = np.flatnonzero(skipped[1:] & (np.diff(tel["row"]) == 1)) + 1    # the row before it arrived
    assert after.size and np.all(tel["code"][after] == tel["code"][after - 1])   # ... and holds the code
    if mode == "qemu":
        # virtual time: every update overruns, the ticks pending meanwhile are skipped (the model
        # stepped at the held code), the next update is on the grid, and no tick is late on its own
        assert m["late_ticks"] == 0 and m["overruns"] >= m["updates"] - 1


def test_starved_reference_underruns_to_the_safe_code(build_cache, tmp_path):
    _tools("native-pty")
    cfg = load(SAMPLED1)
    m = _stream("native-pty", cfg, tmp_path, build_cache, periods=150, starve_after=100)
    assert m["ended_by"] == "done" and m["periods"] == 150
    # every starved period is an underrun, or was skipped because the host stalled the process
    assert 50 - m["skipped_periods"] <= m["reference_underruns"] <= 50 and m["samples_sent"] == 100
    tel = np.genfromtxt(tmp_path / "telemetry.csv", delimiter=",", names=True)
    flags = tel["flags"].astype(int)
    starved = tel["period"] >= 100
    assert np.all(flags[starved] & FLAG["underrun"]) and np.all(flags[starved] & FLAG["safe"])
    assert not np.any(flags[~starved] & FLAG["underrun"])
    safe_code = round((cfg.link.safe_field - cfg.dac.field_min) / (cfg.dac.field_max - cfg.dac.field_min)
                      * 2 ** cfg.dac.bits)
    assert np.all(tel["code"][starved] == safe_code) and m["dac_code_at_end"] == safe_code
    assert np.all(np.isnan(tel["eps_ref"][starved]))       # no reference: none is invented


class CutPort(FaultyPort):
    """A link that goes dead both ways once `after` bytes came from the target, for `seconds`."""

    def __init__(self, port, after: int, seconds: float):
        super().__init__(port, rate=0.0)
        self.after, self.seconds = after, seconds
        self.received = 0
        self.cut_at = None

    def _dead(self) -> bool:
        if self.cut_at is None and self.received >= self.after:
            self.cut_at = time.perf_counter()
        return self.cut_at is not None and time.perf_counter() - self.cut_at < self.seconds

    def write(self, data: bytes) -> int:
        if not self._dead():
            self.port.write(data)
        return len(data)

    def read(self, n: int = 1) -> bytes:
        data = self.port.read(n)
        dead = self._dead()
        self.received += len(data)
        return b"" if dead else data


@pytest.mark.parametrize("case", ["finish", "safe"])
def test_a_cut_link_is_survived_as_configured(case, build_cache, tmp_path):
    """The link dies after ~100 rows for 1 s. realtime.link_loss = "finish" with the target's own
    reference: the run ends by itself, all periods, DAC safe. "safe" with a streamed reference: the
    buffer runs dry (underruns, safe code) and after link.safe_timeout of silence the firmware ends the
    run. Either way the host finds the report when the link is back, and lists the rows it lost."""
    _tools("native-pty")
    cfg = load(SAMPLED1) if case == "finish" else load(SAMPLED1, *VARIANT, "realtime.buffer=32")
    cuts = []

    def cut(port):
        cuts.append(CutPort(port, after=100 * 60, seconds=1.0))
        return cuts[-1]

    m = _stream("native-pty", cfg, tmp_path, build_cache, reference="target" if case == "finish" else "stream",
                wrap=cut, periods=500 if case == "finish" else 3000)
    assert cuts[0].cut_at is not None
    assert m["safe_at_end"] is True and m["telemetry_lost"] > 0 and len(m["lost_rows"]) == m["telemetry_lost"]
    assert m["rows_logged"] + m["telemetry_lost"] == m["telemetry_rows"]
    if case == "finish":
        assert m["ended_by"] == "done" and m["periods"] == 500
    else:
        assert m["ended_by"] == "link lost" and m["periods"] < 3000 and m["reference_underruns"] > 0


def test_sigterm_stops_the_target_and_keeps_the_log(build_cache, tmp_path):
    _tools("native-pty")
    out = tmp_path / "run"
    env = dict(os.environ, HEMSMC_CACHE=str(build_cache))
    cmd = [sys.executable, "-m", "hemsmc", "stream", "--native-pty", "--config", str(SAMPLED1),
           "--periods", "100000", "--out", str(out), "--no-figures"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            log = out / "log.csv"
            if log.exists() and log.read_text().count("\n") > 200:
                break
            time.sleep(0.02)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and "interrupted" in err
    rows = read_log(out / "log.csv")["t"].size
    assert err.strip().splitlines()[-1] == f"hemsmc: interrupted; partial log: {out / 'log.csv'} ({rows} of 100000 rows)"
    metrics = __import__("json").loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True and metrics["ended_by"] == "interrupted"
    assert metrics["safe_at_end"] is True                  # STOP answered: the DAC holds the safe code
    rows = read_log(out / "log.csv")["t"].size
    assert 200 < rows < 10_000 and metrics["rows_logged"] == rows
    # the firmware process (its binary lives in the build cache) is gone
    assert subprocess.run(["pgrep", "-f", str(build_cache)], capture_output=True).returncode == 1


def test_bad_realtime_input_is_refused_before_any_output(tmp_path):
    with pytest.raises(ConfigError, match="sensor.gain"):
        load(SAMPLED1, "sensor.gain=1e-9")                 # 16 bits of 1e-9: the reference does not fit
    with pytest.raises(ConfigError, match="realtime.buffer"):
        load(SAMPLED1, "realtime.buffer=3", "realtime.decimation=2")
    with pytest.raises(ConfigError, match="realtime.underrun"):
        load(SAMPLED1, 'realtime.underrun="maybe"')
    with pytest.raises(StreamUsageError, match="realtime.decimation"):
        run_stream(load(SAMPLED1), tmp_path / "x", "port", "loop://")   # 1 kHz of rows at 115200 bit/s
    assert not (tmp_path / "x").exists()
    proc = subprocess.run([sys.executable, "-m", "hemsmc", "stream", "--port", "loop://", "--config",
                           str(SAMPLED1), "--out", str(tmp_path / "y")], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "realtime.decimation" in proc.stderr
    assert not (tmp_path / "y").exists()


def test_a_reference_streamed_every_few_periods_is_interpolated_on_the_target(build_cache, tmp_path):
    """realtime.reference_step = 10: one sample every 10 periods goes over the link; every period's
    reference on the target is the cubic Hermite interpolant of the two samples around it (values and
    rates), within the float core's rounding, and within the interpolant's error bound of the true one."""
    _tools("native-pty")
    from hemsmc.codegen.science.simulate import reference_strain
    step = 10
    cfg = load(SAMPLED1, f"realtime.reference_step={step}")
    m = _stream("native-pty", cfg, tmp_path, build_cache)
    assert m["ended_by"] == "done" and m["reference_underruns"] == 0 and m["late_samples"] == 0
    assert m["samples_sent"] == (m["periods"] - 1) // step + 1 + (1 if (m["periods"] - 1) % step else 0)
    tel = np.genfromtxt(tmp_path / "telemetry.csv", delimiter=",", names=True)
    k = tel["period"].astype(int)
    T = cfg.simulation.h * cfg.simulation.control_period
    H = step * T
    f = np.float32
    j = k // step
    r0, d0 = (np.array([reference_strain(cfg, i * H)[c] for i in j], dtype=f) for c in (0, 1))
    r1, d1 = (np.array([reference_strain(cfg, (i + 1) * H)[c] for i in j], dtype=f) for c in (0, 1))
    u = (k % step) / step
    hermite = ((2 * u**3 - 3 * u**2 + 1) * r0 + (u**3 - 2 * u**2 + u) * H * d0 + (3 * u**2 - 2 * u**3) * r1
               + (u**3 - u**2) * H * d1)
    np.testing.assert_allclose(tel["eps_ref"], hermite, rtol=0, atol=4 * np.finfo(f).eps * 4e-4)
    # the interpolant's error: at most H^4 / 384 times the largest fourth derivative of the sine
    # (A w^4), plus float rounding
    w = 2 * np.pi * cfg.reference.frequency
    true = np.array([reference_strain(cfg, i * T)[0] for i in k])
    bound = H**4 / 384 * cfg.reference.amplitude * w**4 + 8 * np.finfo(f).eps * 4e-4
    assert np.max(np.abs(tel["eps_ref"] - true)) <= bound
    assert np.max(np.abs(tel["eps_ref"] - true)) > 0.05 * bound        # between samples it does interpolate


@pytest.mark.parametrize("mode,table", [("native-pty", 1024), ("native-pty", 30), ("qemu", 1024)])
def test_a_wave_table_is_played_looped_on_the_target(mode, table, build_cache, tmp_path):
    """--reference table: one period of the reference (100 control periods of the 10 Hz sine) goes to
    the target before the run, which plays it looped for all 500 periods: with room for every period
    the reference each period is the sample itself (the float core's rounding); with 30 entries one
    every 4 periods, interpolated, within the interpolant's error bound."""
    _tools(mode)
    from hemsmc.codegen.science.simulate import reference_strain
    cfg = load(SAMPLED1, f"realtime.table={table}")
    m = _stream(mode, cfg, tmp_path, build_cache, reference="table")
    assert m["ended_by"] == "done" and m["periods"] == 500 and m["reference_underruns"] == 0
    assert m["samples_sent"] == 0                                # nothing streamed during the run
    tel = np.genfromtxt(tmp_path / "telemetry.csv", delimiter=",", names=True)
    T = cfg.simulation.h * cfg.simulation.control_period
    true = np.array([reference_strain(cfg, k * T)[0] for k in tel["period"].astype(int)])
    ulp = np.finfo(np.float32).eps * 4e-4
    if table >= 100:
        np.testing.assert_allclose(tel["eps_ref"], true, rtol=0, atol=2 * ulp)
    else:
        H = 4 * T
        w = 2 * np.pi * cfg.reference.frequency
        err = np.max(np.abs(tel["eps_ref"] - true))
        assert 0.05 * H**4 / 384 * cfg.reference.amplitude * w**4 < err <= H**4 / 384 * cfg.reference.amplitude * w**4 + 8 * ulp
    if mode == "qemu":
        assert m["overruns"] == 0


def test_a_wave_table_the_target_cannot_hold_or_loop_is_refused_before_any_output(tmp_path):
    with pytest.raises(StreamUsageError, match=r"realtime.table = 0: .* >= 2 entries"):
        run_stream(load(SAMPLED1, "realtime.table=0"), tmp_path / "x", "native-pty", reference="table")
    with pytest.raises(StreamUsageError, match=r"\[reference\]: its period"):
        run_stream(load(SAMPLED1, "reference.frequency=7"), tmp_path / "y", "native-pty", reference="table")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_qemu_runs_the_fast_config_in_real_time_with_nothing_lost(build_cache, tmp_path):
    """fast12_case1 (m = 12 at 10 kHz, the search within one map spacing), the reference generated on
    the target, 5,000 periods: no overrun, no underrun, no row or period lost. A period of a 168 MHz
    M4 (REALTIME_SHIFT) does not hold the core's proved worst case and the virtual actuator, which
    shares the emulated CPU: the run takes the next faster virtual clock (4 ns an instruction, 25,000 a
    period; the whole range's 13-pass bound would take 2 ns), and says so."""
    _tools("qemu")
    from hemsmc.host.link import qemu
    cfg = load(ROOT / "configs" / "fast12_case1.toml", "realtime.decimation=10")
    m = _stream("qemu", cfg, tmp_path, build_cache, reference="target", periods=5000)
    assert m["periods"] == 5000 and m["ended_by"] == "done" and m["late_ticks"] == 0
    assert m["overruns"] == 0 and m["reference_underruns"] == 0 and m["telemetry_lost"] == 0
    assert m["lost_rows"] == [] and m["lost_periods"] == [] and m["rows_logged"] == 500
    assert m["icount_shift"] == 2 == qemu.REALTIME_SHIFT - 1 and m["period_instructions"] == 25_000
    assert m["update_instructions_max"] + m["plant_instructions_max"] < 25_000
    assert qemu.realtime_shift(1e-4, 32_160, 136) == 1                       # the whole range's bound
    assert qemu.realtime_shift(1e-3, 32_160, 136) == qemu.REALTIME_SHIFT     # a 1 kHz run keeps the M4's clock


def test_the_link_budget_names_the_reference_step_a_port_needs():
    from hemsmc.host.stream.run import check_link_budget
    cfg = load(ROOT / "configs" / "fast12_case1.toml", "realtime.decimation=60")
    with pytest.raises(StreamUsageError, match=r"realtime.reference_step = 1: .* allowed: >= 8 "):
        check_link_budget(cfg, 10_000)
    check_link_budget(load(ROOT / "configs" / "fast12_case1.toml", "realtime.decimation=60",
                           "realtime.reference_step=8"), 10_000)
    check_link_budget(cfg, 10_000, reference="target")       # nothing to stream


def test_stream_is_a_run_like_the_others(build_cache, tmp_path, monkeypatch, capsys):
    """The law (21) warning of hil, the metrics, summary line and figure titles of every run, progress."""
    _tools("native-pty")
    from hemsmc.host import cli
    from hemsmc.host.hil import HilEngine
    from hemsmc.host.log import read_metrics
    from hemsmc.host.plots import figures
    from hemsmc.host.report.text import core_label, run_line
    monkeypatch.setenv("HEMSMC_CACHE", str(build_cache))
    out = tmp_path / "run"
    status = cli.main(["stream", "--native-pty", "--config", "paper_case1", "--periods", "200", "--out", str(out)])
    stdout, err = capsys.readouterr()
    assert status in (0, 1), err                            # 1: a host stall made an overrun (the line says)
    assert err.startswith("hemsmc: warning: paper_case1") and "law (21)" in err.splitlines()[0]
    lines = err.splitlines()
    start = lines.index("stream-native-pty: real time: 200 periods ...")
    assert lines[start + 1].startswith("stream-native-pty: real time: done in")
    m = read_metrics(out / "metrics.json")
    engine = HilEngine("native-pty", cache=build_cache)
    engine.prepare(load(ROOT / "configs" / "paper_case1.toml"))
    assert m["case"] == "paper_case1" and m["real"] == "float"
    assert (m["core_n_Fc"], m["core_n_EI"]) == (engine.image.report["n_Fc"], engine.image.report["n_EI"])
    assert stdout.splitlines()[0] == run_line(m) and "max rel err settled" in stdout and " %" in stdout
    assert stdout.splitlines()[1].startswith(f"real time: {m['periods']} of 200 periods (")
    for name, fig in figures(read_log(out / "log.csv"), m):
        title = fig._suptitle.get_text()
        assert "paper_case1" in title and core_label(m) in title and "float core" in title, name


def test_stream_progress_moves_during_the_real_time_run(build_cache, tmp_path):
    """On a terminal (here a pseudo-terminal nobody sized) the bar counts periods while they run."""
    _tools("native-pty")
    env = dict(os.environ, HEMSMC_CACHE=str(build_cache))
    status, text = stderr_on_a_terminal([sys.executable, "-m", "hemsmc", "stream", "--native-pty", "--config",
                                         str(SAMPLED1), "--periods", "1500", "--out", str(tmp_path / "run"),
                                         "--no-figures"], env=env)
    counts = [int(n) for n in re.findall(r"real time: +\d+%\S* (\d+)/1500", text)]
    assert status in (0, 1) and len(counts) >= 3 and counts == sorted(counts) and counts[0] < 1500
