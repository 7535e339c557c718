"""hemsmc tune: the search finds the known robust optimum of a PI on a linear plant, and the command
writes a complete config and its report."""
import dataclasses
import math

import numpy as np
import pytest

from hemsmc.codegen.science.control import LawParams, LawState, Measurement, baseline_update
from hemsmc.host.tune import ROBUST_FACTOR, ROBUST_GAINS, search
from helpers import CASE1, load

RHO = 2.5            # the linear plant's slope, in units of the poled slope d+ the law assumes
F, A = 10.0, 1e-4
PARAMS = LawParams.from_config(load(CASE1, "controller.law=pi"))
RATE = 1.0 / PARAMS.period              # 1 kHz


def linear_evaluator(params: LawParams):
    """The real PI law (baseline_update) on a static linear plant eps_{k+1} = RHO g v_k (v the PI's
    output in strain), against a sine sampled at the control rate; settled after 1 s."""
    T = params.period
    n, settle = 2000, 1000

    def evaluate(kp, ki_t, g):
        p = dataclasses.replace(params, kp=kp, ki=ki_t / T, v_lo=-1.0, v_hi=1.0)
        st, eps, err = LawState(v=3e-4 / RHO), 3e-4, []
        for k in range(n):
            t = k * T
            ref = 3e-4 + A * math.sin(2 * math.pi * F * t)
            u, _, st = baseline_update(p, st, Measurement(t, eps, ref, A * 2 * math.pi * F * math.cos(2 * math.pi * F * t)))
            if k >= settle:
                err.append(eps - ref)
            eps = RHO * g * u / p.inv_static
            if not abs(eps) < 1.0:
                return math.inf, math.inf, "unstable"
        e = np.abs(err) / (2 * A)
        return float(np.sqrt(np.mean(e ** 2))), float(e.max()), "unstable" if e.max() > 1 else "ok"
    return evaluate


def analytic(kp, kit, g):
    """Steady-state settled rms error / range of the same loop, from its error transfer function
    S(z) = (1 - 1/z) / (1 - 1/z + RHO g (kp (1 - 1/z) + ki T) / z); inf where a pole is outside the unit circle."""
    lg = RHO * g
    if np.max(np.abs(np.roots([1.0, lg * (kp + kit) - 1.0, -lg * kp]))) >= 1.0:
        return math.inf
    zi = np.exp(-1j * 2 * math.pi * F / RATE)
    S = (1 - zi) / (1 - zi + lg * zi * (kp * (1 - zi) + kit))
    return abs(S) / (2 * math.sqrt(2))


def test_search_finds_the_known_robust_gains_of_a_linear_plant():
    best, s = search(linear_evaluator(PARAMS))
    # the known answer: the least nominal error over a fine grid among gains stable with the plant's
    # gain g = x0.7 and x1.3 and within 1.5 max(1, 1/g) of the nominal error there
    known = (math.inf, None)
    for kit in np.geomspace(0.02, 2.0, 300):
        for kp in np.linspace(0.0, 1.2, 121):
            e = analytic(kp, kit, 1.0)
            if e < known[0] and all(analytic(kp, kit, g) <= ROBUST_FACTOR * max(1, 1 / g) * e for g in ROBUST_GAINS):
                known = (e, (kp, kit))
    assert best is not None
    assert best.rms == pytest.approx(known[0], rel=0.03)
    assert best.ki_t == pytest.approx(known[1][1], rel=0.1) and best.kp == pytest.approx(known[1][0], abs=0.05)
    # on a slow sine the error falls with the loop gain: the answer lies past the nominal plant's deadbeat
    # gain 1 / RHO, just inside the stability edge of the +30 % plant, RHO 1.3 ki T < 2
    assert 1 / RHO < best.ki_t < 2 / (ROBUST_GAINS[1] * RHO)
    # the report's trials hold every run, the +-30 % runs of the answer among them
    keys = {(round(best.kp, 12), round(best.ki_t, 12), g) for g in ROBUST_GAINS}
    assert keys <= set(s.trials)
    assert len(s.trials) < 150


def test_tune_writes_a_complete_config_and_its_report(tmp_path, monkeypatch):
    import json
    from hemsmc.codegen import config as C
    from hemsmc.host import tune as tune_mod
    monkeypatch.setattr(tune_mod, "native_evaluator", lambda cfg, law, cache=None: linear_evaluator(PARAMS))
    cfg = load(CASE1)
    report = tune_mod.tune(cfg, "pi", tmp_path / "out", log=lambda s: None)
    tuned = C.load(tmp_path / "out" / "tuned.toml")
    assert tuned.controller.law == "pi" and tuned.controller.kp == report["kp"]
    assert tuned.controller.ki == pytest.approx(report["ki_t"] / PARAMS.period, rel=1e-12)
    assert tuned.hash() == report["tuned_config_hash"]
    saved = json.loads((tmp_path / "out" / "tune_report.json").read_text())
    assert saved["runs"] == len(saved["trials"]) > 40 and saved["found"]
    assert {t["stage"] for t in saved["trials"]} == {"grid", "robustness", "refine"}
    with pytest.raises(C.ConfigError, match="--law discrete: must be one of pi, pi_feedforward"):
        tune_mod.tune(cfg, "discrete", tmp_path / "other", log=lambda s: None)
    assert not (tmp_path / "other").exists()


def test_command_line_help_and_a_bad_law(tmp_path):
    import subprocess
    import sys
    run = lambda *a: subprocess.run([sys.executable, "-m", "hemsmc", *a], capture_output=True, text=True)  # noqa: E731
    top = run("--help")
    assert top.returncode == 0 and "tune" in top.stdout and "compare" in top.stdout
    for cmd in ("tune", "compare"):
        assert run(cmd, "--help").returncode == 0
    bad = run("tune", "--config", str(CASE1), "--law", "discrete", "--out", str(tmp_path / "t"))
    assert bad.returncode == 2 and "--law" in bad.stderr and not (tmp_path / "t").exists()
