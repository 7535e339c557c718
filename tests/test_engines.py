"""The native engine's batch process: the columns of a run are the rows of the same run, and a
process that dies mid-run is a clear error."""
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
    real = NativeEngine(tmp_path / "cache").prepare(cfg)
    wrapper = tmp_path / "dies.sh"
    wrapper.write_text(f"#!/bin/sh\nhead -c 200 | {real}\nexit 4\n")   # 11 periods of input
    wrapper.chmod(0o755)
    monkeypatch.setattr(NativeEngine, "prepare", lambda self, cfg: wrapper)
    rows = []
    with pytest.raises(TargetLost, match="exited with status 4"):
        NativeEngine().execute(cfg, "sampled", rows.append)
    assert len(rows) == 110
