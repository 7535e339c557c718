import numpy as np

from hemsmc.codegen.science.model import plant_model, prepared_state
from helpers import CASE1, load
from test_simulate import hemsmc


def test_bad_config_is_one_line_and_exit_2(tmp_path):
    r = hemsmc("simulate", "--config", str(CASE1), "--out", str(tmp_path), "--set", "material.tau=-1")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert "material.tau" in r.stderr and ">= 1e-06" in r.stderr
    r = hemsmc("simulate", "--config", str(tmp_path / "nope.toml"), "--out", str(tmp_path))
    assert r.returncode == 2 and "no such file" in r.stderr


def test_forward_matches_the_model(tmp_path):
    fields = 1e6 * (1 - np.cos(2 * np.pi * 10 * 1e-4 * np.arange(300)))
    f = tmp_path / "field.csv"
    f.write_text("# a field sequence\nE_V_per_m\n" + "\n".join(repr(float(v)) for v in fields) + "\n")
    out = tmp_path / "eps.csv"
    r = hemsmc("forward", "--config", str(CASE1), "--field", str(f), "--dt", "1e-4", "--out", str(out),
               "--set", "quadrature.n_Fc=8", "--set", "quadrature.n_EI=8")
    assert r.returncode == 0, r.stderr
    lines = out.read_text().splitlines()
    assert lines[0] == "eps_mat" and len(lines) == 301
    cfg = load(CASE1, "quadrature.n_Fc=8", "quadrature.n_EI=8")
    model = plant_model(cfg)
    expect, _ = model.forward(fields, 1e-4, prepared_state(model, cfg))
    np.testing.assert_array_equal(np.array(lines[1:], dtype=float), expect)


def test_forward_rejects_a_bad_row(tmp_path):
    f = tmp_path / "field.csv"
    f.write_text("E\n1.0\nabc\n")
    r = hemsmc("forward", "--config", str(CASE1), "--field", str(f), "--dt", "1e-4", "--out",
               str(tmp_path / "o.csv"))
    assert r.returncode == 2 and "field.csv:3" in r.stderr and "not a number" in r.stderr
    r = hemsmc("forward", "--config", str(CASE1), "--field", str(f), "--dt", "0", "--out",
               str(tmp_path / "o.csv"))
    assert r.returncode == 2 and "--dt" in r.stderr


def test_plot_redraws_from_a_log(tmp_path):
    r = hemsmc("simulate", "--config", str(CASE1), "--out", str(tmp_path), "--no-figures",
               "--scheme", "sampled", "--set", "simulation.steps=200", "--set", "controller.law=discrete")
    assert r.returncode == 0, r.stderr
    assert not (tmp_path / "fig1_strain.png").exists()
    r = hemsmc("plot", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "fig1_strain.png").exists() and (tmp_path / "fig5_surface.png").exists()
    r = hemsmc("plot", str(tmp_path / "missing"))
    assert r.returncode == 2 and "no log.csv" in r.stderr


def test_generate_reports_nodes_and_footprint(tmp_path):
    r = hemsmc("generate", "--config", str(CASE1), "--out", str(tmp_path / "gen"), "--bits", "9", "--real", "double")
    assert r.returncode == 0, r.stderr
    assert "bytes flash" in r.stdout and "Fc x" in r.stdout
    names = {p.name for p in (tmp_path / "gen").iterdir()}
    assert {"hemsmc_config.h", "hemsmc_tables.h", "hemsmc_core.h", "hemsmc_core.c", "hemsmc_report.json"} <= names
    assert "#define HEMSMC_DAC_BITS 9" in (tmp_path / "gen" / "hemsmc_config.h").read_text()
    r = hemsmc("generate", "--config", str(CASE1), "--out", str(tmp_path / "g2"), "--set", "firmware.flash_budget=2000")
    assert r.returncode == 2 and "firmware.flash_budget" in r.stderr and "bytes" in r.stderr


def test_run_writes_a_native_run(tmp_path):
    import json
    import os
    from tools import require_tool
    require_tool("cc")
    env = dict(os.environ, HEMSMC_CACHE=str(tmp_path / "cache"))
    r = hemsmc("run", "--config", str(CASE1), "--out", str(tmp_path / "run"), "--scheme", "sampled",
               "--set", "controller.law=discrete", "--no-figures", env=env)
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["engine"] == "native" and m["control_updates"] == 500 and m["max_rel_err_settled"] < 0.05
    assert m["update_cost_ticks_mean"] > 0 and "link" not in m      # a batch process: no link
    # the core that computed it: its real type and reduced quadrature
    assert m["real"] == "float" and (m["core_n_Fc"], m["core_n_EI"]) == (8, 17)
    assert "float core, 8 x 17 nodes" in r.stdout and " %" in r.stdout
