"""Bad input, table-driven: every case exits with status 2, prints one line on stderr naming the
field (no traceback), and leaves no output behind."""
import socket
import subprocess
import sys
import threading

import pytest

from hemsmc.host import cli
from hemsmc.host.link import protocol as P
from helpers import ROOT

S1 = str(ROOT / "configs" / "sampled_case1.toml")
P1 = str(ROOT / "configs" / "paper_case1.toml")
GEN = ["generate", "--config", S1, "--out", "{out}"]
SIM = ["simulate", "--config", S1, "--out", "{out}", "--no-figures"]
FWD = ["forward", "--config", S1, "--dt", "1e-4"]
HIL = ["hil", "--native-pty", "--config", S1, "--out", "{out}"]
DEEP = "[" * 3000 + "]" * 3000

CASES = {
    # files and paths
    "config-not-utf8": (["simulate", "--config", "{bad_utf8}", "--out", "{out}"], ["--config", "not UTF-8"]),
    "config-is-a-directory": (["simulate", "--config", "{tmp}", "--out", "{out}"], ["--config", "directory"]),
    "config-nested-deeply": (["simulate", "--config", "{deep}", "--out", "{out}"], ["nested too deeply"]),
    "set-nested-deeply": (SIM + ["--set", "material.tau=" + DEEP], ["--set material.tau", "nested"]),
    "out-is-a-file": (["simulate", "--config", S1, "--out", "{afile}"], ["--out", "not a directory"]),
    "out-under-a-file": (["generate", "--config", S1, "--out", "{afile}/gen"], ["--out", "not a directory"]),
    "field-not-utf8": (FWD + ["--field", "{bad_utf8}", "--out", "{out}"], ["--field", "not UTF-8"]),
    "field-is-a-directory": (FWD + ["--field", "{tmp}", "--out", "{out}"], ["--field", "directory"]),
    "forward-out-is-a-directory": (FWD + ["--field", "{fields}", "--out", "{tmp}"], ["--out", "directory"]),
    "log-not-utf8": (["plot", "{bad_log_dir}"], ["log.csv", "not UTF-8"]),
    "log-not-numbers": (["plot", "{junk_log_dir}"], ["log.csv", "not a hemsmc log"]),
    # values that passed validation and then crashed the generator
    "sigma_c-tiny": (GEN + ["--set", "densities.sigma_c=1e-300"], ["densities.sigma_c", ">= 0.01"]),
    "sigma_I-tiny": (GEN + ["--set", "densities.sigma_I=1e-300"], ["densities.sigma_I", ">= 100"]),
    "tau-tiny": (GEN + ["--set", "material.tau=1e-300"], ["material.tau", ">= 1e-06"]),
    "h-one-second": (GEN + ["--set", "simulation.h=1.0"], ["simulation.h", "<= 0.01"]),
    "h-tiny": (GEN + ["--set", "simulation.h=1e-300"], ["simulation.h", ">= 1e-08"]),
    "control_period-65536": (GEN + ["--set", "simulation.control_period=65536", "--set", "simulation.steps=65536"],
                             ["simulation.control_period", "<= 1000"]),
    "Fc_weights-huge": (GEN + ["--set", "densities.Fc_weights=[1e308, 1e308, 1e308]"], ["densities.Fc_weights", "<= 1e+06"]),
    "s_E-tiny": (GEN + ["--set", "material.s_E=1e-300"], ["material.s_E", ">= 1e-13"]),
    "damping-tiny": (GEN + ["--set", "actuator.damping=1e-300"], ["actuator.damping", ">= 0.001"]),
    "length-tiny": (GEN + ["--set", "actuator.length=1e-300"], ["actuator.length", ">= 0.0001"]),
    "poling-frequency-tiny": (GEN + ["--set", "poling.frequency=1e-300"], ["poling.frequency", ">= 0.001"]),
    # cross-field constraints
    "actuator-pole": (GEN + ["--set", "actuator.damping=1e-3", "--set", "material.s_E=1e-13", "--set",
                             "actuator.length=1e-4"], ["actuator.damping", "pole", "<= 1e+12"]),
    "reference-above-half-the-control-rate": (SIM + ["--set", "reference.frequency=1000"], ["reference.frequency", "<= 500"]),
    "poling-unresolved": (GEN + ["--set", "poling.frequency=1000"], ["poling.frequency", ">= 20 steps"]),
    "poling-too-long": (GEN + ["--set", "poling.frequency=0.001"], ["poling.frequency", "steps"]),
    "link-retries-outlast-safe": (HIL + ["--set", "link.timeout=0.3"], ["link.timeout", "link.safe_timeout", "< "]),
    "link-timeout-below-wire": (HIL + ["--set", "link.baud=300"], ["link.timeout", "link.baud = 300"]),
    # command-line values
    "dt-inf": (FWD[:-2] + ["--dt", "inf", "--field", "{fields}", "--out", "{out}"], ["--dt", "<= 1"]),
    "dt-nan": (FWD[:-2] + ["--dt", "nan", "--field", "{fields}", "--out", "{out}"], ["--dt", "> 0"]),
    "field-1e9": (FWD + ["--field", "{huge_fields}", "--out", "{out}"], ["--field", "1e+09 V/m", "dac.field_max"]),
    "experiment-bits-20": (["experiment", "--out", "{out}", "--case", f"c1={P1}", "--bits", "8", "20"],
                           ["m = 20", "dac.bits", "<= 16"]),
    "calibrate-margin-nan": (["calibrate", "--config", P1, "--out", "{out}", "--margin", "nan"], ["--margin"]),
    "calibrate-max-iter-0": (["calibrate", "--config", P1, "--out", "{out}", "--max-iter", "0"], ["--max-iter"]),
    "faults-probability": (HIL + ["--faults", "drop=2"], ["--faults drop=2", "[0, 1]"]),
    "faults-unknown-key": (HIL + ["--faults", "loss=0.1"], ["--faults loss", "allowed"]),
    "faults-not-key-value": (HIL + ["--faults", "drop"], ["--faults", "key=value"]),
    "faults-seed": (HIL + ["--faults", "seed=-3"], ["--faults seed=-3", ">= 0"]),
    "faults-sum": (HIL + ["--faults", "drop=0.6,corrupt=0.6"], ["corrupt + drop + dup", "<= 1"]),
    "faults-delay": (HIL + ["--faults", "delay=0.1"], ["--faults delay=0.1", "link.timeout"]),
    "faults-twice": (HIL + ["--faults", "drop=0.1,drop=0.2"], ["--faults drop", "twice"]),
    "port-missing": (["hil", "--port", "{tmp}/no-such-port", "--config", S1, "--out", "{out}"], ["--port", "cannot open"]),
}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    (tmp / "bad.bin").write_bytes(b"E\n\xff\xfe1.0\n")
    (tmp / "deep.toml").write_text("a = " + DEEP + "\n")
    (tmp / "a_file").write_text("not a directory\n")
    (tmp / "fields.csv").write_text("E\n1e5\n2e5\n")
    (tmp / "huge.csv").write_text("E\n1e5\n1e9\n")
    (tmp / "badlog").mkdir()
    (tmp / "badlog" / "log.csv").write_bytes(b"t,eps_ref\xff\n")
    (tmp / "junklog").mkdir()
    (tmp / "junklog" / "log.csv").write_text("t,eps_ref,eps,E,dac_code,u,inv_err,s\n1,2,3,x,5,6,7,8\n")
    return dict(tmp=str(tmp), bad_utf8=str(tmp / "bad.bin"), deep=str(tmp / "deep.toml"), afile=str(tmp / "a_file"),
                fields=str(tmp / "fields.csv"), huge_fields=str(tmp / "huge.csv"), bad_log_dir=str(tmp / "badlog"),
                junk_log_dir=str(tmp / "junklog"))


def _snapshot(root):
    import pathlib
    return sorted(str(p) for p in pathlib.Path(root).rglob("*"))


@pytest.mark.parametrize("name", CASES)
def test_bad_input_is_one_line_and_exit_2_and_leaves_nothing(name, files, tmp_path, capsys):
    argv, words = CASES[name]
    out = tmp_path / "out"
    argv = [a.format(out=out, **files) for a in argv]
    before = _snapshot(files["tmp"])
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hemsmc: ") and "\n" not in err and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)
    assert not out.exists(), f"{name} left {out}"
    assert _snapshot(files["tmp"]) == before
    assert open(files["afile"]).read() == "not a directory\n"


def test_a_real_process_prints_no_traceback(files, tmp_path):
    for argv in (["simulate", "--config", files["bad_utf8"], "--out", str(tmp_path / "o")],
                 GEN[:-1] + [str(tmp_path / "g"), "--set", "material.s_E=1e-300"]):
        r = subprocess.run([sys.executable, "-m", "hemsmc", *argv], capture_output=True, text=True)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert not any((tmp_path / d).exists() for d in ("o", "g"))


def test_what_fails_deeper_is_still_one_line(monkeypatch, tmp_path, capsys):
    # the last net: a numeric failure no up-front check foresaw is reported, not thrown
    from hemsmc.codegen import render

    def broken(*_a, **_k):
        return 1.0 / 0.0
    monkeypatch.setattr(render, "generate", broken)
    assert cli.main(["generate", "--config", S1, "--out", str(tmp_path / "g")]) == 2
    err = capsys.readouterr().err.strip()
    # after the phase lines ("generate the core ..."), the error: one line, the last
    assert "Traceback" not in err and [line for line in err.splitlines() if line.startswith("hemsmc:")] == \
        err.splitlines()[-1:]
    assert "ZeroDivisionError" in err and "nothing written" in err
    assert not (tmp_path / "g").exists()


def _fake_target(reply_body: bytes):
    """A TCP target answering every request with a HELLO_ACK of `reply_body`."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)

    def serve():
        conn, _ = srv.accept()
        dec = P.FrameDecoder()
        with conn:
            while True:
                data = conn.recv(4096)
                if not data:
                    return
                for payload in dec.feed(data):
                    conn.sendall(P.encode_frame(bytes([P.HELLO_ACK, payload[1]]) + reply_body))

    threading.Thread(target=serve, daemon=True).start()
    return srv, f"socket://127.0.0.1:{srv.getsockname()[1]}"


def test_a_malformed_answer_is_a_protocol_error_in_one_line(tmp_path, capsys):
    srv, url = _fake_target(b"\x01\x00\x02")           # HELLO_ACK 3 bytes long
    try:
        rc = cli.main(["hil", "--port", url, "--config", S1, "--out", str(tmp_path / "o"), "--no-figures"])
    finally:
        srv.close()
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "HELLO_ACK of 3 bytes" in err, err
    assert not (tmp_path / "o").exists()
