"""The baseline laws of the generated core (pi, feedforward, pi_feedforward): the C against its numpy
twin code for code, the closed loop native against numpy, and what each law is by its formula."""
import numpy as np
import pytest

from hemsmc.codegen.config import dac_field
from hemsmc.codegen.science.control import LawParams, LawState, Measurement, ReferenceController, baseline_update
from hemsmc.codegen.science.simulate import run
from hemsmc.codegen.tables import TableModel, choose_core_tables
from hemsmc.host.engines import NativeEngine
from helpers import CASE1, load
from native import compile_driver, drive
from tools import require_tool

GAINS = ("controller.kp=0.4", "controller.ki=3000", "controller.kd=2e-5", "controller.derivative_filter=3e-4")
BASELINES = ("pi", "feedforward", "pi_feedforward")


@pytest.mark.parametrize("law", BASELINES)
def test_c_matches_its_numpy_twin_code_for_code(tmp_path, law):
    """Random measurements, committed or not: the same code, demand and error in the double C as
    in the twin (uncommitted updates must change nothing the next update reads)."""
    # the whole search range: random demands jump across it (the bounded search is tied to its twin in
    # tests/test_codegen.py)
    cfg = load(CASE1, "firmware.real=double", f"controller.law={law}", "dac.bits=12", "firmware.search_window=0",
               *GAINS)
    exe = compile_driver(cfg, tmp_path)
    twin = ReferenceController(cfg, TableModel(choose_core_tables(cfg)))
    rng = np.random.default_rng(11)
    lines, expect = [], []
    for k in range(150):
        m = Measurement(k * 1e-3, float(rng.uniform(2e-4, 4e-4)), float(rng.uniform(2e-4, 4e-4)),
                        float(rng.uniform(-6e-3, 6e-3)))
        commit = bool(k % 3)
        lines.append(f"update {m.eps!r} {m.eps_ref!r} {m.eps_ref_dot!r} {int(commit)}")
        expect.append(twin.update(m, commit))
    codes = set()
    for line, r in zip(drive(exe, lines), expect):
        code, field, u, s, est, ev = line.split()
        assert int(code) == r.code and int(ev) == r.evaluations
        assert float(u) == pytest.approx(r.u, rel=1e-12, abs=1e-18)
        assert float(s) == pytest.approx(r.s, rel=1e-12, abs=1e-18)
        assert float(field) == dac_field(cfg, int(code))
        codes.add(int(code))
    assert len(codes) > 30                  # the law moved the output over much of the range
    assert (law == "pi") == all(r.evaluations == 0 for r in expect)


@pytest.mark.parametrize("law", BASELINES)
def test_closed_loop_native_matches_numpy_twin(tmp_path, law):
    require_tool("cc")
    cfg = load(CASE1, "firmware.real=double", f"controller.law={law}", "simulation.scheme=sampled",
               "simulation.steps=2000", "controller.ki=300", "controller.kp=0.2")
    native, twin = [], []
    NativeEngine(tmp_path / "cache").execute(cfg, "sampled", native.append)
    run(cfg, ReferenceController(cfg, TableModel(choose_core_tables(cfg))), twin.append, scheme="sampled")
    np.testing.assert_array_equal([r["dac_code"] for r in native], [r["dac_code"] for r in twin])
    assert max(abs(a["eps"] - b["eps"]) for a, b in zip(native, twin)) <= 1e-9


@pytest.mark.parametrize("real", ["float", "double"])
def test_each_baseline_builds_warning_free(tmp_path, real):
    for law in BASELINES:
        compile_driver(load(CASE1, f"firmware.real={real}", f"controller.law={law}", "firmware.n_Fc=8", *GAINS),
                       tmp_path / law)


def _params(law, **gains):
    cfg = load(CASE1, f"controller.law={law}", *(f"controller.{k}={v}" for k, v in gains.items()))
    return LawParams.from_config(cfg)


def test_pi_is_a_velocity_form_pid_with_anti_windup():
    p = _params("pi", kp=0.5, ki=200.0, kd=1e-4, derivative_filter=1e-3)
    T = p.period
    st = LawState(v=1e-4)
    errors = [2e-6, 5e-6, -1e-6, 0.0]
    integral, d, out = 0.0, 0.0, []
    for k, e in enumerate(errors):
        u, s, st = baseline_update(p, st, Measurement(k * T, 3e-4 - e, 3e-4, 0.0))
        assert s == pytest.approx(e, abs=1e-18)
        out.append(u / p.inv_static)
        # positional form of the same controller, from the first error on
        integral += 200.0 * T * e
        d_new = (1e-3 * d + 1e-4 * (e - (errors[k - 1] if k else e))) / (1e-3 + T)
        d = d_new
        assert out[-1] == pytest.approx(1e-4 + 0.5 * (e - errors[0]) + integral + d, rel=1e-9)
    # a large error drives the output to the end of its range and no further (anti-windup)...
    for _ in range(50):
        u, _, st = baseline_update(p, st, Measurement(0.0, 0.0, 1e-2, 0.0))
    assert st.v == p.v_hi
    # ...from where it comes back at once when the error changes sign
    u, _, st = baseline_update(p, st, Measurement(0.0, 3e-4 + 1e-5, 3e-4, 0.0))
    assert st.v < p.v_hi


def test_feedforward_is_the_actuators_inverse_and_ignores_the_measurement():
    p = _params("feedforward")
    st = LawState()
    u1, _, st1 = baseline_update(p, st, Measurement(0.0, 3e-4, 3e-4, 0.01))
    u2, _, _ = baseline_update(p, st, Measurement(0.0, 9e-4, 3e-4, 0.01))
    assert u1 == u2
    target = 3e-4 + 0.5 * p.period * 0.01
    assert u1 == pytest.approx(target * (1 - p.phi) / p.gain, rel=1e-12)
    u3, _, _ = baseline_update(p, st1, Measurement(p.period, 3e-4, 3.1e-4, 0.0))
    # eps_{k+1} = phi eps_k + g u_k reaches the target exactly from the last target
    assert p.phi * target + p.gain * u3 == pytest.approx(3.1e-4, rel=1e-12)
