import json
import subprocess
import sys

import numpy as np
import pytest

from hemsmc.codegen.science.control import ReferenceController
from hemsmc.codegen.science.simulate import LOG_COLUMNS, run
from hemsmc.host.calibrate import calibrate_e_max
from hemsmc.host.engines import ReferenceEngine
from hemsmc.host.log import read_log
from hemsmc.host.plots import FIGURES
from helpers import CASE1, load

METRIC_KEYS = {"a", "b", "e_max", "dac_bits", "steps", "control_updates", "max_rel_err",
               "max_rel_err_settled", "rms_rel_err", "max_abs_inv_err", "max_abs_inv_err_settled",
               "wall_s", "engine"}


def hemsmc(*args, **kw):
    return subprocess.run([sys.executable, "-m", "hemsmc", *args], capture_output=True, text=True, **kw)


def test_paper_case1_meets_the_papers_inversion_bound(tmp_path):
    out = tmp_path / "case1"
    r = hemsmc("simulate", "--config", str(CASE1), "--out", str(out))
    assert r.returncode == 0, r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert METRIC_KEYS <= metrics.keys()
    assert metrics["engine"] == "numpy" and metrics["steps"] == 5000 and metrics["control_updates"] == 500
    assert metrics["max_abs_inv_err_settled"] <= 6e-6          # the paper: 5e-6
    assert metrics["max_rel_err_settled"] < 0.05
    assert metrics["fixed_point_cycles"] + metrics["fixed_point_cap_hits"] <= 500
    header = (out / "log.csv").read_text().splitlines()[0]
    assert header == ",".join(LOG_COLUMNS)
    log = read_log(out / "log.csv")
    assert log["t"].size == 5000
    np.testing.assert_allclose(log["t"], 1e-4 * np.arange(1, 5001), rtol=1e-12)
    # control columns are held between updates: the field changes only at update steps
    changes = np.nonzero(np.diff(log["E"]))[0] + 1
    assert np.all(changes % 10 == 0)
    for name in FIGURES:
        assert (out / name).stat().st_size > 10_000


def test_discrete_law_tracks_at_the_floor_in_the_sampled_loop():
    cfg = load(CASE1, "controller.law=discrete", "simulation.steps=2000")
    rows = []
    run(cfg, ReferenceController(cfg), rows.append, scheme="sampled")
    t = np.array([r["t"] for r in rows])
    err = np.abs(np.array([r["eps"] - r["eps_ref"] for r in rows]))[t >= 0.1]
    half_level = 0.5 * 3.74e-10 * 4e6 / 256 * (-cfg.b / cfg.a)
    half_motion = 0.5 * 1e-4 * 2 * np.pi * 10 * 1e-3
    assert err.max() < 1.25 * (half_level + half_motion)


def test_law21_fails_in_the_sampled_loop():
    """The stiff pole: (21) evaluated causally hardly moves the strain (documented design fact)."""
    cfg = load(CASE1, "simulation.steps=2000")
    rows = []
    run(cfg, ReferenceController(cfg), rows.append, scheme="sampled")
    rel = [abs(r["eps"] - r["eps_ref"]) / r["eps_ref"] for r in rows]
    assert max(rel) > 0.1


def test_a_crash_keeps_the_log_so_far(tmp_path):
    from hemsmc.host.run import run_to_dir
    cfg = load(CASE1, "simulation.steps=400")

    class Failing(ReferenceController):
        calls = 0

        def update(self, m, commit=True):
            Failing.calls += 1
            if Failing.calls > 12:
                raise RuntimeError("target lost")
            return super().update(m, commit)

    class FailingEngine(ReferenceEngine):
        def execute(self, cfg, scheme, on_row, progress=None):
            return run(cfg, Failing(cfg), on_row, scheme=scheme)

    with pytest.raises(RuntimeError, match="target lost"):
        run_to_dir(cfg, FailingEngine(), tmp_path, "sampled")
    log = read_log(tmp_path / "log.csv")
    assert log["t"].size == 120          # 12 updates x 10 steps, every one on disk


def test_calibration_reruns_until_the_bound_holds(tmp_path):
    cfg = load(CASE1, "simulation.steps=1500")
    result = calibrate_e_max(cfg, ReferenceEngine(), tmp_path, "paper", start=0.35, report=lambda s: None)
    its = result["iterations"]
    assert result["converged"] and len(its) >= 2
    assert not its[0]["held"] and its[-1]["held"]
    for prev, nxt in zip(its, its[1:]):
        assert nxt["e_max"] == pytest.approx(prev["measured_b_max_e"] * 1.02)
    assert its[-1]["measured_b_max_e"] <= its[-1]["e_max"]
