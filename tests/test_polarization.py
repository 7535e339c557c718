"""Polarization (paper (5)-(7)) next to the strain."""
import numpy as np
import pytest

from hemsmc.codegen.science.model import PhaseFractions, plant_model
from hemsmc.host import cli
from helpers import CASE1, load
from test_simulate import hemsmc

# tests/known_answer_polarization.py (independent evaluation, 80 x 80 nodes): P after the step at t
KNOWN_P = {0.0249: 0.0559801, 0.0499: 0.135995, 0.0999: 0.0670706, 0.1249: 0.120846,
           0.2249: 0.164729, 0.2499: 0.228462, 0.2999: 0.140027}
KNOWN_P_THIRD_CYCLE = (0.112885, 0.229096)


def test_polarization_is_the_sum_of_5_to_7_at_the_same_fractions():
    cfg = load(CASE1, "material.d=[3.1e-10, -2.7e-10, 0.4e-10]", "material.P_R=[0.2, -0.15, 0.03]")
    model = plant_model(cfg, 8, 8)
    rng = np.random.default_rng(3)
    u = rng.dirichlet([1, 1, 1], model.nodes.count)
    state = PhaseFractions(u[:, 0], u[:, 1])
    mat, w = cfg.material, model.nodes.weight
    x = np.stack([state.x_plus, state.x_minus, state.x_90])            # (3, nodes)
    for E in (-1.3e6, 0.0, 7.5e5):
        d_bar = np.asarray(mat.d) @ x                                     # (5)
        P_irr_bar = np.asarray(mat.P_R) @ x
        P_bar = d_bar * mat.sigma0 + mat.chi_sigma * E + P_irr_bar        # (6)
        assert model.polarization(state, E) == pytest.approx(float(w @ P_bar), rel=1e-13)   # (7), (8)
        eps_bar = mat.s_E * mat.sigma0 + d_bar * E + np.asarray(mat.eps_R) @ x
        assert model.strain(state, E) == pytest.approx(float(w @ eps_bar), rel=1e-13)


def test_known_answer_of_the_polarization():
    model = plant_model(load(), 32, 32)
    h = 1e-4
    t = h * np.arange(3000)
    out, _ = model.forward_outputs(1e6 * (1 - np.cos(2 * np.pi * 10 * t)), h, model.initial_state())
    P = out["P"]
    third = P[t >= 0.2 - 1e-12]
    assert third.min() == pytest.approx(KNOWN_P_THIRD_CYCLE[0], rel=1e-4)
    assert third.max() == pytest.approx(KNOWN_P_THIRD_CYCLE[1], rel=1e-4)
    for ti, expect in KNOWN_P.items():
        assert P[int(round(ti / h))] == pytest.approx(expect, rel=1e-4), ti
    # the strain of the same run is the specification's known answer
    assert out["eps_mat"][-1] == pytest.approx(1.9263e-4, rel=1e-3)


def test_forward_outputs_accept_one_step_per_sample():
    model = plant_model(load(), 8, 8)
    E = np.linspace(0, 2e6, 40)
    h = np.full(40, 1e-4)
    a, _ = model.forward_outputs(E, h, model.initial_state())
    b, _ = model.forward_outputs(E, 1e-4, model.initial_state())
    np.testing.assert_array_equal(a["P"], b["P"])
    h[10:] = 3e-4
    c, _ = model.forward_outputs(E, h, model.initial_state())
    assert not np.allclose(c["P"][10:], a["P"][10:], rtol=1e-6)
    np.testing.assert_array_equal(c["P"][:10], a["P"][:10])


def test_forward_writes_the_columns_asked_for(tmp_path, capsys):
    fields = 1e6 * (1 - np.cos(2 * np.pi * 10 * 1e-4 * np.arange(200)))
    f = tmp_path / "field.csv"
    f.write_text("E\n" + "\n".join(repr(float(v)) for v in fields) + "\n")
    out = tmp_path / "out.csv"
    small = ["--set", "quadrature.n_Fc=8", "--set", "quadrature.n_EI=8"]
    r = hemsmc("forward", "--config", str(CASE1), "--field", str(f), "--dt", "1e-4", "--out", str(out),
               "--output", "t,E,eps_mat,P", *small)
    assert r.returncode == 0, r.stderr
    lines = out.read_text().splitlines()
    assert lines[0] == "t,E,eps_mat,P" and len(lines) == 201
    data = np.array([line.split(",") for line in lines[1:]], dtype=float)
    np.testing.assert_allclose(data[:, 0], 1e-4 * np.arange(1, 201), rtol=1e-12)
    np.testing.assert_array_equal(data[:, 1], fields)
    from hemsmc.codegen.science.model import prepared_state
    cfg = load(CASE1, "quadrature.n_Fc=8", "quadrature.n_EI=8")
    model = plant_model(cfg)
    expect, _ = model.forward_outputs(fields, 1e-4, prepared_state(model, cfg))
    np.testing.assert_array_equal(data[:, 2], expect["eps_mat"])
    np.testing.assert_array_equal(data[:, 3], expect["P"])
    code = cli.main(["forward", "--config", str(CASE1), "--field", str(f), "--dt", "1e-4", "--out",
                     str(tmp_path / "bad.csv"), "--output", "eps_mat,Q", *small])
    err = capsys.readouterr().err
    assert code == 2 and "--output" in err and "'Q'" in err and err.count("\n") == 1
    assert not (tmp_path / "bad.csv").exists()
