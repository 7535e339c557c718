"""The native engine's batch process: the columns of a run are the rows of the same run, and a
process that dies mid-run is a clear error."""
import subprocess

import numpy as np
import pytest

from hemsmc.codegen.science.simulate import LOG_COLUMNS
from hemsmc.host.engines import NativeEngine
from hemsmc.host.link.session import TargetLost
from helpers import CASE1, load
from tools import require_tool


@pytest.mark.parametrize("scheme, law", [("paper", "paper"), ("sampled", "discrete")])
def test_columns_are_the_rows_of_the_same_run(tmp_path, scheme, law):
    require_tool("cc")
    cfg = load(CASE1, "simulation.steps=300", f"controller.law={law}", "quadrature.n_Fc=16", "quadrature.n_EI=16")
    engine = NativeEngine(tmp_path / "cache")
    rows = []
    stats_rows = engine.execute(cfg, scheme, rows.append)
    stats_cols, cols = engine.columns(cfg, scheme)
    assert len(rows) == 300 and list(cols) == list(LOG_COLUMNS)
    for c in LOG_COLUMNS:
        np.testing.assert_array_equal(np.array([r[c] for r in rows], dtype=float), cols[c], err_msg=c)
    assert stats_rows.control_updates == stats_cols.control_updates == 30
    assert stats_rows.fixed_point_iterations == stats_cols.fixed_point_iterations
    assert (stats_cols.fixed_point_iterations > 30) == (scheme == "paper")


def test_a_process_ending_early_is_target_lost(tmp_path, monkeypatch):
    require_tool("cc")
    cfg = load(CASE1, "simulation.steps=300", "quadrature.n_Fc=16", "quadrature.n_EI=16")
    real = NativeEngine(tmp_path / "cache").command(cfg)
    wrapper = tmp_path / "dies.sh"
    wrapper.write_text(f"#!/bin/sh\nhead -c 200 | {' '.join(real)}\nexit 4\n")   # 11 periods of input
    wrapper.chmod(0o755)
    monkeypatch.setattr(NativeEngine, "command", lambda self, cfg: [str(wrapper)])
    rows = []
    with pytest.raises(TargetLost, match="exited with status 4"):
        NativeEngine().execute(cfg, "sampled", rows.append)
    assert len(rows) == 110


def _row_path_log(engine, cfg, scheme, path):
    """log.csv as the row path writes it: a dict per row into LogWriter.write."""
    from hemsmc.host.log import LogWriter
    with LogWriter(path) as log:
        engine.execute(cfg, scheme, log.write)
    return path.read_bytes()


@pytest.mark.parametrize("scheme, law", [("paper", "paper"), ("sampled", "discrete")])
def test_the_native_log_is_the_row_paths_byte_for_byte(tmp_path, scheme, law):
    """run_to_dir writes the native run in blocks (C formatting): the same bytes as the rows one by one."""
    require_tool("cc")
    from hemsmc.host.run import run_to_dir
    cfg = load(CASE1, "simulation.steps=600", f"controller.law={law}", "quadrature.n_Fc=16", "quadrature.n_EI=16")
    engine = NativeEngine(tmp_path / "cache")
    engine.prepare(cfg)
    rows = _row_path_log(engine, cfg, scheme, tmp_path / "rows.csv")
    m = run_to_dir(cfg, engine, tmp_path / "run", scheme, figures=False)
    assert (tmp_path / "run" / "log.csv").read_bytes() == rows
    assert m["steps"] == 600 and rows.count(b"\n") == 601


def test_an_interrupted_native_run_keeps_its_rows(tmp_path, monkeypatch):
    """Ctrl-C between two blocks: every row of the blocks before it on disk, the same bytes as the row
    path's first rows, and the note says how many."""
    require_tool("cc")
    from hemsmc.host.run import run_to_dir
    cfg = load(CASE1, "simulation.steps=600", "quadrature.n_Fc=16", "quadrature.n_EI=16")
    engine = NativeEngine(tmp_path / "cache")
    engine.prepare(cfg)
    rows = _row_path_log(engine, cfg, "sampled", tmp_path / "rows.csv")
    real = NativeEngine.periods

    def interrupted(self, cfg, scheme):               # the records in pieces of 7 periods, Ctrl-C after 3
        pieces, pending = 0, None
        for rec in real(self, cfg, scheme):
            pending = rec if pending is None else np.concatenate([pending, rec])
            while pending.size >= 7:
                if pieces == 3:
                    raise KeyboardInterrupt
                pieces += 1
                yield pending[:7]
                pending = pending[7:]
    monkeypatch.setattr(NativeEngine, "periods", interrupted)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt) as exc:
        run_to_dir(cfg, engine, out, "sampled", figures=False)
    assert exc.value.__notes__ == [f"partial log: {out / 'log.csv'} (210 of 600 rows)"]
    kept = (out / "log.csv").read_bytes()
    assert kept == b"".join(rows.splitlines(keepends=True)[:211])
    assert not (out / "metrics.json").exists()


def test_configs_that_differ_in_the_tables_share_one_core_and_each_runs_its_own(tmp_path):
    """The batch build loads the core's tables and the law's gains at start (HEMSMC_TABLES_LOADED): two
    inverse models of different densities compile the core once, two PI gains once more, and each
    process runs its own tables and gains (their outputs differ); a tables file missing, short or long
    is refused before any period."""
    require_tool("cc")
    from hemsmc.host.build import build
    cache = tmp_path / "cache"
    runs = {}
    for err in (0.0, 0.04):
        cfg = load(CASE1, "simulation.steps=300", "quadrature.n_Fc=16", "quadrature.n_EI=16",
                   f"inverse.Fc_median_error={err}")
        runs[err] = NativeEngine(cache).columns(cfg, "sampled")[1]
    assert len(list((cache / "obj").glob("hemsmc_core-*.o"))) == 1
    assert not np.array_equal(runs[0.0]["u"], runs[0.04]["u"])
    # so do the gains of a law (a tune's trials): one more core for the PI, each run its own gains
    pi = [NativeEngine(cache).columns(load(CASE1, "simulation.steps=300", "quadrature.n_Fc=16", "quadrature.n_EI=16",
                                           "controller.law=pi", f"controller.ki={ki}"), "sampled")[1]
          for ki in (300.0, 900.0)]
    assert len(list((cache / "obj").glob("hemsmc_core-*.o"))) == 2
    assert not np.array_equal(pi[0]["dac_code"], pi[1]["dac_code"])
    b = build(cfg, "sim", cache)
    blob = (b.directory / "gen" / "hemsmc_tables.bin").read_bytes()
    for name, data in (("short", blob[:-1]), ("long", blob + b"\0")):
        bad = tmp_path / f"{name}.bin"
        bad.write_bytes(data)
        proc = subprocess.run([str(b.binary), str(bad)], input=b"", capture_output=True)
        assert proc.returncode == 2 and b"not this build's" in proc.stderr, name
    proc = subprocess.run([str(b.binary)], input=b"", capture_output=True)
    assert proc.returncode == 2 and b"no file named" in proc.stderr
    # its tables header declares what it loads and carries none of the arrays' literals; compiled as a
    # firmware core's (without HEMSMC_TABLES_LOADED) it stops with an error, not empty tables
    header = (b.directory / "gen" / "hemsmc_tables.h").read_text()
    assert "extern hemsmc_real hemsmc_consts[" in header and "hemsmc_maps[HEMSMC_MAPS_SIZE] = {" not in header
    proc = subprocess.run(["cc", "-std=c99", "-fsyntax-only", "-Igen", "gen/hemsmc_core.c"], cwd=b.directory,
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "define HEMSMC_TABLES_LOADED" in proc.stderr


def test_a_build_another_process_put_in_the_cache_meanwhile_is_kept(tmp_path):
    """Two runs on one cache building the same config: the second to finish keeps the first's
    directory (it may be running) and drops its own; a directory left without its report (a crash)
    is replaced."""
    import json
    from hemsmc.host.build import Build, _publish

    def tree(path, who):
        (path / "gen").mkdir(parents=True)
        (path / "hemsmc_host").write_text(who)
        (path / "gen" / "hemsmc_report.json").write_text(json.dumps({"who": who}))
    place, tmp = tmp_path / "host-key", tmp_path / "host-key.tmp1"
    tree(place, "theirs")
    tree(tmp, "mine")
    b = _publish(tmp, Build("host", place, place / "hemsmc_host", {"who": "mine"}))
    assert b.report == {"who": "theirs"} and (place / "hemsmc_host").read_text() == "theirs" and not tmp.exists()
    (place / "gen" / "hemsmc_report.json").unlink()
    tree(tmp, "mine")
    b = _publish(tmp, Build("host", place, place / "hemsmc_host", {"who": "mine"}))
    assert b.report == {"who": "mine"} and (place / "hemsmc_host").read_text() == "mine" and not tmp.exists()
