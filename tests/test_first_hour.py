"""What a new user meets first: messages, progress, the generated tree's recipes, the C call sequence."""
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time

import pytest

import hemsmc
from hemsmc.host import cli
from hemsmc.host.build import export_tree, warning_flags
from hemsmc.host.hil import law_warning
from helpers import CASE1, ROOT, load, stderr_on_a_terminal
from tools import require_tool

SAMPLED1 = ROOT / "configs" / "sampled_case1.toml"
SHORT = ["--set", "simulation.steps=1200", "--set", "controller.law=discrete", "--scheme", "sampled"]


def _main(capsys, *argv):
    """cli.main in this process: (exit status, stdout, stderr)."""
    try:
        status = cli.main(list(argv))
    except SystemExit as exc:          # argparse: --help, --version, usage errors
        status = exc.code
    out, err = capsys.readouterr()
    return status, out, err


def test_version_and_help(capsys):
    status, out, _ = _main(capsys, "--version")
    assert status == 0 and out.strip() == f"hemsmc {hemsmc.__version__}"
    status, out, _ = _main(capsys, "plot", "--help")
    assert status == 0 and "a run directory" in out


def test_negative_option_values_and_key_lists(capsys, tmp_path):
    field = tmp_path / "f.csv"
    field.write_text("1.0\n")
    status, _, err = _main(capsys, "forward", "--config", str(CASE1), "--field", str(field), "--dt", "-1e-4",
                           "--out", str(tmp_path / "o.csv"))
    assert status == 2 and "--dt -0.0001: must be > 0" in err and "expected one argument" not in err
    status, _, err = _main(capsys, "simulate", "--config", str(CASE1), "--out", str(tmp_path), "--set", "dac.bit=3")
    assert status == 2 and err.count("\n") == 1 and "unknown key dac.bit; [dac] has: bits, field_min, field_max" in err


def test_run_line_and_metrics_say_percent_real_type_and_nodes(capsys, tmp_path):
    status, out, err = _main(capsys, "simulate", "--config", str(CASE1), "--out", str(tmp_path), "--no-figures",
                             *SHORT)
    assert status == 0, err
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["real"] == "double" and (m["core_n_Fc"], m["core_n_EI"]) == (32, 32) and m["case"] == "paper_case1"
    line = out.splitlines()[0]
    assert f"max rel err settled {100 * m['max_rel_err_settled']:.2f} %" in line
    assert "double inverse, 32 x 32 nodes" in line and "m = 8" in line and "1 kHz control" in line
    # not a terminal: each phase is a plain line, in order
    lines = err.splitlines()
    assert lines == ["numpy sampled: closed loop: 1200 steps ...", lines[1]] and re.match(
        r"numpy sampled: closed loop: done in \d+\.\d\d s$", lines[1])
    # plot without metrics.json says what it cannot draw, and draws the rest
    (tmp_path / "metrics.json").unlink()
    status, out, err = _main(capsys, "plot", str(tmp_path))
    assert status == 0 and "no metrics.json" in err and "the ±e_max/b bound" in err and "settle time" in err
    assert (tmp_path / "fig3_inversion_error.png").exists()


def test_progress_is_one_updating_line_on_a_terminal(tmp_path):
    _, text = stderr_on_a_terminal([sys.executable, "-m", "hemsmc", "calibrate", "--config", str(CASE1), "--out",
                                    str(tmp_path), "--set", "simulation.steps=1100", "--scheme", "sampled",
                                    "--start", "1e-3", "--max-iter", "2"])
    # several runs of the calibration, one line
    assert text.count("closed loop:   0%") == 2 and "figures of" in text and "\r" in text
    assert "\n" not in text.replace("\r\n", "\r").rstrip("\r").replace("\r", "")  # never a new line


def test_hil_warns_for_law21_and_names_the_config(capsys, tmp_path):
    warning = law_warning(load(CASE1), "configs/paper_case1.toml")
    assert "configs/sampled_case1.toml" in warning and "law (21)" in warning
    assert law_warning(load(SAMPLED1), "configs/sampled_case1.toml") is None
    assert "use --config sampled_case1" in law_warning(load(CASE1), "paper_case1")      # a shipped name
    # the warning comes first, before the session fails to connect
    status, _, err = _main(capsys, "hil", "--config", str(CASE1), "--out", str(tmp_path / "h"),
                           "--port", "socket://127.0.0.1:1")
    assert status == 2 and err.startswith("hemsmc: warning: ") and "sampled_case1.toml" in err.splitlines()[0]


def test_hello_mismatch_names_what_differs(tmp_path):
    require_tool("cc")
    from hemsmc.host.build import build
    from hemsmc.host.link.session import ConfigMismatch, Link, RemoteController
    from hemsmc.host.link.transport import native_pty
    cfg = load(SAMPLED1)
    binary = build(cfg, "host", tmp_path / "cache").binary
    other = load(SAMPLED1, "dac.bits=9", "controller.law=paper", "firmware.real=double",
                 "simulation.control_period=5")
    fewer_nodes = load(SAMPLED1, "firmware.n_Fc=8")
    with native_pty(binary, timeout=1.0) as (port, _):
        link = Link(port, 1.0, 1)
        with pytest.raises(ConfigMismatch) as exc:
            RemoteController(link, other, "pty")
        with pytest.raises(ConfigMismatch) as nodes:
            RemoteController(link, fewer_nodes, "pty")
    msg = str(exc.value)
    assert "m (dac.bits) 8 vs 9" in msg and "real type (firmware.real) float vs double" in msg
    assert "law (controller.law) discrete vs paper" in msg and "(simulation.control_period) 10 vs 5" in msg
    assert "core nodes (Fc x E_I) 8 x 17 vs 8 x 33" in str(nodes.value)


def test_generate_counts_what_it_writes_and_its_example_runs(capsys, tmp_path):
    require_tool("cc")
    out = tmp_path / "gen"
    status, stdout, err = _main(capsys, "generate", "--config", str(SAMPLED1), "--out", str(out))
    assert status == 0, err
    written = sorted(p.name for p in out.iterdir())
    assert f"generated {len(written)} files" in stdout and "hemsmc_example.c" in written
    assert stdout.splitlines()[0].endswith(": " + ", ".join(written))          # each file it wrote, named
    exe = tmp_path / "example"
    cmd = ["cc", *warning_flags("float"), "-O2", "hemsmc_core.c", "hemsmc_example.c", "-lm", "-o", str(exe)]
    r = subprocess.run(cmd, cwd=out, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    before, during, after = (float(v) for v in re.findall(r"(?:hold|it|after it) ([0-9.e+-]+)", r.stdout))
    # held at the safe code the strain leaves the reference; resumed, the core tracks as before
    assert during > 10 * before and after < 2 * before
    assert "hemsmc_advance(&ws, HEMSMC_SAFE_CODE)" in (out / "hemsmc_example.c").read_text()
    assert "hemsmc_advance(ws, code_applied)" in (out / "hemsmc_core.h").read_text()


def _make(tree, *args, env=None, **kw):
    return subprocess.run(["make", "-C", str(tree), *args], capture_output=True, text=True, env=env, **kw)


@pytest.mark.alone      # its link counts are the host's timeouts (link.timeout)
def test_every_recipe_of_the_generated_makefile_runs(tmp_path):
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    from hemsmc.host.link.qemu import _free_port
    from hemsmc.host.log import read_metrics
    tree = tmp_path / "tree"
    cfg = load(SAMPLED1, "simulation.steps=300")
    export_tree(cfg, tree)
    makefile = (tree / "Makefile").read_text()
    printed = re.findall(r"^#   make ?(\w*)", makefile, re.M)
    assert sorted(printed) == sorted(["", "session", "qemu", "hil", "clean"])
    env = dict(os.environ, HEMSMC=f"{sys.executable} -m hemsmc", PYTHONPATH=os.pathsep.join(sys.path),
               HIL_FLAGS="--no-figures")
    assert _make(tree, env=env).returncode == 0                                   # make
    port = str(_free_port())
    r = _make(tree, "session", f"PORT={port}", f"OUT={tmp_path / 'session'}", "--no-print-directory", env=env,
              timeout=120)                                                          # make session
    assert r.returncode == 0, r.stdout + r.stderr
    m = read_metrics(tmp_path / "session" / "metrics.json")
    assert m["control_updates"] == 30 and m["link"]["retries"] == 0
    assert (m["real"], m["core_n_Fc"], m["core_n_EI"]) == ("float", 8, 17)      # as HELLO announced them
    # make qemu in one terminal, make hil in another
    port = str(_free_port())
    qemu = subprocess.Popen(["make", "-C", str(tree), "qemu", f"PORT={port}"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True, env=env)
    try:
        deadline = time.monotonic() + 30
        while True:                    # QEMU listening (it serves one client at a time; a probe is let go at once)
            try:
                socket.create_connection(("127.0.0.1", int(port)), timeout=0.5).close()
                break
            except OSError:
                assert time.monotonic() < deadline and qemu.poll() is None
                time.sleep(0.1)
        r = _make(tree, "hil", f"PORT={port}", f"OUT={tmp_path / 'hil'}", env=env, timeout=120)   # make hil
        assert r.returncode == 0, r.stdout + r.stderr
        assert read_metrics(tmp_path / "hil" / "metrics.json")["control_updates"] == 30
    finally:
        os.killpg(qemu.pid, signal.SIGTERM)
        qemu.wait(timeout=10)
    assert _make(tree, "clean", env=env).returncode == 0 and not (tree / "build").exists()   # make clean


def test_configs_copy_to_a_missing_directory_or_under_a_file_is_one_line(capsys, tmp_path):
    a_file = tmp_path / "f"
    a_file.write_text("x\n")
    for dest, parent in ((tmp_path / "no" / "dir" / "x.toml", tmp_path / "no" / "dir"),
                         (a_file / "x.toml", a_file)):
        status, out, err = _main(capsys, "configs", "--copy", "sampled_case1", str(dest))
        assert status == 2 and out == "" and err.count("\n") == 1 and f"{parent} is not a directory" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]
    status, out, _ = _main(capsys, "configs", "--copy", "sampled_case1", str(tmp_path / "mine.toml"))
    assert status == 0 and out == f"wrote {tmp_path / 'mine.toml'}\n"
