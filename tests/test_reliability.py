"""Faults from the command line, and the host build under AddressSanitizer and UBSan."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hemsmc.codegen.science.control import Measurement
from hemsmc.host.build import build
from hemsmc.host.engines import NativeEngine
from hemsmc.host.hil import HilEngine
from hemsmc.host.link.faults import FaultInjection, parse_faults
from hemsmc.host.run import run_to_dir
from hemsmc.host.link.session import Link, RemoteController
from hemsmc.host.link.transport import FaultyPort, native_pty
from helpers import ROOT, load
from tools import require_tool

SAMPLED1 = ROOT / "configs" / "sampled_case1.toml"
MUST_SHOW = "corrupt=0.01,drop=0.01,dup=0.01,seed=7"


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.mark.alone      # its link counts are the host's timeouts (link.timeout)
def test_faults_from_the_command_line_leave_the_log_unchanged(cache, tmp_path):
    require_tool("cc")
    cfg = load(SAMPLED1)
    run_to_dir(cfg, HilEngine("native-pty", cache=cache), tmp_path / "clean", "sampled", figures=False)
    r = subprocess.run([sys.executable, "-m", "hemsmc", "hil", "--native-pty", "--config", str(SAMPLED1),
                        "--out", str(tmp_path / "faulty"), "--no-figures", "--faults", MUST_SHOW],
                       env=dict(os.environ, HEMSMC_CACHE=str(cache)), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    clean = (tmp_path / "clean" / "log.csv").read_text().splitlines()
    faulty = (tmp_path / "faulty" / "log.csv").read_text().splitlines()
    assert len(clean) == 5001 and faulty == clean                         # every row
    link = json.loads((tmp_path / "faulty" / "metrics.json").read_text())["link"]
    f = link["faults"]
    assert f["spec"] == dict(corrupt=0.01, drop=0.01, dup=0.01, delay=0.0, seed=7, unit="frame")
    lost = sum(f["injected"][d][k] for d in ("tx", "rx") for k in ("dropped", "corrupted"))
    dups = sum(f["injected"][d]["duplicated"] for d in ("tx", "rx"))
    assert lost > 0 and dups > 0
    # every lost frame costs one retry at most (a lost copy of a duplicate costs none), and all answered
    assert 0 < f["recovered"]["retries"] == link["retries"] <= lost
    assert f["recovered"]["requests_answered"] == link["requests"] == 501
    assert "faults injected" in r.stdout


def test_frame_faults_are_what_they_say():
    import serial
    port = serial.serial_for_url("loop://", timeout=0.05)
    frame = b"\x00\x05\x01\x02\x03\x04\x00"
    f = FaultyPort(port, seed=1, dup=1.0, unit="frame")
    f.write(frame)
    assert port.read(100) == b"\x00" + frame[1:] * 2 and f.injected["duplicated"] == 1
    f = FaultyPort(port, seed=1, drop=1.0, unit="frame")
    f.write(frame)
    assert port.read(100) == b"\x00" and f.injected["dropped"] == 1
    f = FaultyPort(port, seed=1, corrupt=1.0, unit="frame")
    port.write(frame[:4])
    assert f.read(100) == b"\x00"                     # a frame is held until its delimiter arrives
    port.write(frame[4:])
    got = f.read(100)
    assert len(got) == len(frame) - 1 and bin(int.from_bytes(bytes(a ^ b for a, b in zip(got, frame[1:])),
                                                               "big")).count("1") == 1
    spec = parse_faults("drop=0.5,seed=3,unit=byte,delay=0.01", link_timeout=0.1)
    assert (spec.drop, spec.seed, spec.unit, spec.delay) == (0.5, 3, "byte", 0.01)
    wrap = FaultInjection(spec)
    assert wrap(port).p_drop == 0.5 and wrap(port).rng.random() != wrap.ports[0].rng.random()


def _sanitized(monkeypatch, on: bool):
    if on:
        monkeypatch.setenv("HEMSMC_SANITIZE", "1")
    else:
        monkeypatch.delenv("HEMSMC_SANITIZE", raising=False)


def test_native_session_under_address_and_ub_sanitizers(cache, monkeypatch):
    require_tool("cc")
    cfg = load(SAMPLED1)                 # the plain build is the one the faults test made
    runs, reports = {}, []
    for on in (False, True):
        _sanitized(monkeypatch, on)
        binary = build(cfg, "host", cache).binary
        assert (b"__asan_init" in binary.read_bytes()) is on
        rows = []
        NativeEngine(cache).execute(cfg, "sampled", rows.append)      # a finding aborts: the run fails
        runs[on] = rows
        # a HIL session on the same build, its stderr kept: no sanitizer report at all
        with native_pty(binary) as (port, proc):
            ctrl = RemoteController(Link(port, 1.0, 2), cfg, "asan")
            codes = [ctrl.update(Measurement(e, 3e-4, 3e-4, 1e-3)).code for e in np.linspace(0, 6e-4, 50)]
        reports.append(proc.stderr.read().decode(errors="replace"))
        runs[on, "codes"] = codes
    assert runs[True] == runs[False] and runs[True, "codes"] == runs[False, "codes"]
    for err in reports:
        assert "Sanitizer" not in err and "runtime error" not in err, err
