"""HIL sessions with the real pieces: QEMU's Cortex-M4F and the host build on a pty."""
import contextlib
import subprocess
import time

import numpy as np
import pytest

from hemsmc.codegen.science.control import Measurement
from hemsmc.host.link import protocol as P
from hemsmc.host.build import build
from hemsmc.host.engines import NativeEngine
from hemsmc.host.hil import HilEngine
from hemsmc.host.log import read_log
from hemsmc.host.run import run_to_dir
from hemsmc.host.link.session import ConfigMismatch, Link, LinkError, RemoteController
from hemsmc.host.link.transport import FaultyPort, native_pty
from helpers import ROOT, load
from test_simulate import hemsmc
from tools import require_tool

SAMPLED1 = ROOT / "configs" / "sampled_case1.toml"
SAMPLED2 = ROOT / "configs" / "sampled_case2.toml"


@pytest.fixture(scope="module")
def cache(build_cache):
    return build_cache


def _rows(engine, cfg):
    rows = []
    engine.execute(cfg, "sampled", rows.append)
    return {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}


def _qemu_left(elf) -> bool:
    return subprocess.run(["pgrep", "-f", str(elf)], capture_output=True).returncode == 0


@pytest.mark.parametrize("path", [SAMPLED1, SAMPLED2], ids=["case1", "case2"])
def test_qemu_session_matches_the_native_run(path, cache, tmp_path):
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    require_tool("cc")
    # a host timeout with room for a loaded machine: here a late answer must not count as a retry
    cfg = load(path, "link.timeout=1.0", "link.safe_timeout=5.0")
    engine = HilEngine("qemu", cache=cache)
    metrics = run_to_dir(cfg, engine, tmp_path / "qemu", "sampled", figures=False)
    assert metrics["control_updates"] == 500 and metrics["steps"] == 5000
    assert metrics["link"]["retries"] == 0 and metrics["link"]["crc_errors"] == 0
    assert 1_000 < metrics["update_instructions_mean"] < 1_000_000
    assert not _qemu_left(engine.image.binary)
    hil = read_log(tmp_path / "qemu" / "log.csv")
    # the host build on a pty: the same session, another transport, the same trajectory
    pty = run_to_dir(cfg, HilEngine("native-pty", cache=cache), tmp_path / "pty", "sampled", figures=False)
    assert pty["control_updates"] == 500
    pty_log = read_log(tmp_path / "pty" / "log.csv")
    np.testing.assert_array_equal(pty_log["dac_code"], hil["dac_code"])
    np.testing.assert_array_equal(pty_log["eps"], hil["eps"])
    native = _rows(NativeEngine(cache), cfg)
    # same float core on an M4 and on x86 (IEEE single, no contraction), plants equal to 1e-12
    assert np.mean(hil["dac_code"] == native["dac_code"]) > 0.99
    assert np.max(np.abs(hil["eps"] - native["eps"])) < 2e-5
    double = run_to_dir(load(path, "firmware.real=double"), NativeEngine(cache), tmp_path / "double",
                        "sampled", figures=False)
    for key in ("max_rel_err_settled", "rms_rel_err"):
        assert metrics[key] == pytest.approx(double[key], rel=0.10)


def test_native_pty_session_survives_a_noisy_link(cache):
    require_tool("cc")
    cfg = load(SAMPLED1, "link.timeout=0.05", "link.retries=20", "link.safe_timeout=2.0", "simulation.steps=2000")
    clean = _rows(HilEngine("native-pty", cache=cache), cfg)
    faults = []

    def noisy(port):
        faults.append(FaultyPort(port, rate=0.003, seed=4))
        return faults[-1]

    engine = HilEngine("native-pty", cache=cache, wrap=noisy)
    noisy_rows = _rows(engine, cfg)
    injected = faults[0].injected
    assert sum(injected.values()) > 30
    assert engine.link_stats["retries"] > 0 and engine.link_stats["crc_errors"] > 0
    # nothing lost, nothing applied twice: the same trajectory as on a clean link
    np.testing.assert_array_equal(noisy_rows["dac_code"], clean["dac_code"])
    np.testing.assert_array_equal(noisy_rows["eps"], clean["eps"])


def test_hello_refuses_firmware_of_another_config(cache):
    require_tool("cc")
    built = build(load(SAMPLED1), "host", cache)
    with native_pty(built.binary) as (port, proc):
        link = Link(port, 1.0, 1)
        with pytest.raises(ConfigMismatch, match="built from config"):
            RemoteController(link, load(SAMPLED1, "controller.lam=11"), "x")
        # the same firmware is accepted by its own config
        assert RemoteController(link, load(SAMPLED1), "x").hello.real_size == 4


@pytest.mark.alone
@pytest.mark.parametrize("target", ["native-pty", "qemu"])
def test_firmware_drives_the_safe_code_on_silence(target, cache):
    require_tool("cc")
    # QEMU's clock is virtual: 2^0 ns per instruction, and a polling loop of MMIO reads runs at only
    # tens of MIPS on a loaded host, so its silence is set in instructions (5 ms = 5e6)
    # the config's own tries must end before its safe state (link.timeout * (retries + 1) < safe_timeout)
    cfg = load(SAMPLED1, f"link.safe_timeout={0.005 if target == 'qemu' else 0.05}", "link.baud=2000000",
               f"link.timeout={0.001 if target == 'qemu' else 0.01}", "link.retries=3")
    with contextlib.ExitStack() as stack:
        if target == "qemu":
            require_tool("arm-none-eabi-gcc")
            require_tool("qemu-system-arm")
            from hemsmc.host.link import qemu
            from hemsmc.host.link.transport import open_url
            q = stack.enter_context(qemu.launch(build(cfg, "mps2-an386", cache).binary))
            port = open_url(q.url, timeout=1.0)
            stack.callback(port.close)
        else:
            port, _ = stack.enter_context(native_pty(build(cfg, "host", cache).binary))
        link = Link(port, 1.0, 2)
        ctrl = RemoteController(link, cfg, target)
        assert link.listen(0.3) == 0                     # no update yet: nothing to make safe
        r = ctrl.update(Measurement(0.0, 3e-4, 3e-4, 0.0))
        assert r.code != ctrl.hello.safe_code
        assert link.listen(3.0) == 1                     # reported once
        assert link.stats.safe_reports == 1 and link.last_safe[0] == P.SAFE_SILENCE
        # rejected input is never fed to the model: an error, and the state is unchanged
        probe = Measurement(1e-3, 3.1e-4, 3e-4, 1e-3)
        before = ctrl.update(probe, commit=False)
        for bad in (Measurement(0.0, float("nan"), 3e-4, 0.0), Measurement(0.0, 3e-4, float("inf"), 0.0),
                    Measurement(0.0, 0.5, 3e-4, 0.0)):
            with pytest.raises(LinkError, match="rejected"):
                ctrl.update(bad)
        after = ctrl.update(probe, commit=False)
        assert (after.code, after.u, after.s, after.eps_mat_est) == (before.code, before.u, before.s,
                                                                      before.eps_mat_est)
        # a committed update leaves the safe state; the next silence is reported again
        ctrl.update(Measurement(1e-3, 3e-4, 3e-4, 0.0))
        link.listen(3.0)
        assert link.stats.safe_reports == 2


def test_hil_rejects_the_paper_scheme(tmp_path):
    r = hemsmc("hil", "--config", str(SAMPLED1), "--out", str(tmp_path), "--native-pty", "--scheme", "paper")
    assert r.returncode == 2 and "invalid choice: 'paper'" in r.stderr and "Traceback" not in r.stderr
    # and its help offers only what it accepts
    help_text = hemsmc("hil", "--help").stdout
    assert "{sampled}" in help_text and "paper" not in help_text.split("--scheme")[1].split("--out")[0]


def test_exported_tree_builds_anywhere_and_answers_hello(tmp_path):
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    import shutil
    from hemsmc.host.link import qemu
    from hemsmc.host.build import export_tree
    from hemsmc.host.link.transport import open_url
    cfg = load(SAMPLED1)
    report = export_tree(cfg, tmp_path / "tree")
    assert report["size"]["text"] > report["flash_bytes"] and report["size"]["bss"] >= report["ram_bytes"]
    moved = tmp_path / "elsewhere"
    shutil.copytree(tmp_path / "tree", moved, ignore=shutil.ignore_patterns("build"))
    subprocess.run(["make", "-s", "-C", str(moved)], check=True, capture_output=True)
    symbols = subprocess.run(["arm-none-eabi-nm", str(moved / "build" / "hemsmc.elf")], capture_output=True,
                             text=True, check=True).stdout.split()
    # the whole float image: no double helpers, no allocation, no stdio
    assert "hemsmc_update" in symbols
    assert not [s for s in symbols if s.startswith("__aeabi_d") or s in ("malloc", "printf", "free")]
    with qemu.launch(moved / "build" / "hemsmc.elf") as q:
        port = open_url(q.url, timeout=1.0)
        try:
            hello = RemoteController(Link(port, 1.0, 2), cfg, "tree").hello
        finally:
            port.close()
    assert hello.dac_bits == 8 and hello.real_size == 4 and not hello.virtual_plant


def _children(pid: int) -> list[int]:
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return [int(c) for c in f.read().split()]


def _alive(pid: int) -> bool:
    """Running (a zombie, waiting for its parent to collect it, no longer runs)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _session_under_way(cache, tmp_path, *args):
    """`hemsmc hil ARGS` in a process of its own, once 2 kB of log.csv are on disk; and its children."""
    import os
    import sys
    log = tmp_path / "run" / "log.csv"
    proc = subprocess.Popen([sys.executable, "-m", "hemsmc", "hil", *args, "--config", str(SAMPLED1),
                             "--out", str(tmp_path / "run"), "--no-figures"],
                            env=dict(os.environ, HEMSMC_CACHE=str(cache)), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not log.exists() or log.stat().st_size < 2000:
        assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    children = _children(proc.pid)
    assert children and all(_alive(p) for p in children)
    return proc, children, log


@pytest.mark.parametrize("sig, status, word", [("SIGINT", 130, "interrupted"), ("SIGTERM", 143, "SIGTERM"),
                                               ("SIGHUP", 129, "SIGHUP")])
def test_stop_signals_leave_no_process_and_the_partial_log(sig, status, word, cache, tmp_path):
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    import signal
    build(load(SAMPLED1), "mps2-an386", cache)          # built before, so the session starts at once
    proc, qemu_pids, log = _session_under_way(cache, tmp_path, "--qemu")
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == status, err
    lines = [line for line in err.strip().splitlines() if line.startswith("hemsmc:")]   # not the phases
    assert len(lines) == 1 and lines[0] == err.strip().splitlines()[-1], err
    assert word in lines[0] and "partial log" in lines[0], err
    assert not any(_alive(p) for p in qemu_pids)
    rows = read_log(log)["t"].size
    assert rows > 0 and f"({rows} of 5000 rows)" in lines[0]


def test_sigterm_ends_the_native_firmware_too(cache, tmp_path):
    require_tool("cc")
    import signal
    build(load(SAMPLED1), "host", cache)
    proc, firmware, log = _session_under_way(cache, tmp_path, "--native-pty", "--faults", "delay=0.002")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    errors = [line for line in err.splitlines() if line.startswith("hemsmc:")]
    assert proc.returncode == 143 and len(errors) == 1 and "SIGTERM" in errors[0] and "Traceback" not in err, err
    assert not any(_alive(p) for p in firmware)
    assert read_log(log)["t"].size > 0


def test_a_bounded_search_keeps_the_update_within_25_khz_on_qemu(cache, tmp_path):
    """fast16_case1 (m = 16 at 25 kHz, firmware.search_window = 1): on QEMU's Cortex-M4F every update
    takes the two period passes the generator proves, its instructions (QEMU -icount, exact) at most
    6,720 (40 us at 168 MHz) and within 2 % of the generator's estimate; the run tracks."""
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    from hemsmc.codegen.tables import choose_core_tables
    cfg = load(ROOT / "configs" / "fast16_case1.toml", "simulation.steps=7500", "link.timeout=1.0",
               "link.safe_timeout=5.0")
    t = choose_core_tables(cfg)
    assert t.max_trials == 2
    m = run_to_dir(cfg, HilEngine("qemu", cache=cache), tmp_path / "qemu", "sampled", figures=False)
    assert m["control_updates"] == 3750 and m["inverse_evaluations"] == 2 * 3750
    assert m["update_instructions_max"] <= 6_720
    assert m["update_instructions_max"] == pytest.approx(t.update_instructions(), rel=0.02)
    assert m["max_rel_err_settled"] < 0.002
