import numpy as np
import pytest

from hemsmc.codegen.config import dac_field
from hemsmc.codegen.science.inverse import BisectionInverse, HemPeriod
from hemsmc.codegen.science.model import plant_model, prepared_state
from helpers import load


@pytest.fixture(scope="module")
def setup():
    cfg = load()
    model = plant_model(cfg, 12, 12)
    return cfg, model, BisectionInverse(HemPeriod(model, cfg), cfg), prepared_state(model, cfg)


def test_inverse_returns_the_nearer_bracketing_level(setup):
    cfg, model, inv, state = setup
    codes = np.arange(inv.code_lo, inv.code_hi + 1)
    table = np.array([inv.trial(state, int(c))[0] for c in codes])
    assert np.all(np.diff(table) > 0)
    rng = np.random.default_rng(3)
    for target in rng.uniform(table[0], table[-1], 40):
        res = inv.solve(state, float(target))
        i = np.searchsorted(table, target) - 1          # table[i] <= target < table[i+1]
        lower, upper = codes[i], codes[i + 1]
        assert res.code in (lower, upper)
        if abs(table[i] - target) > inv.tolerance and abs(table[i + 1] - target) > inv.tolerance:
            nearer = lower if target - table[i] <= table[i + 1] - target else upper
            assert res.code == nearer
        assert res.evaluations <= inv.max_evaluations == 8
        assert res.field == dac_field(cfg, res.code)
        assert res.eps_mat == table[res.code - inv.code_lo]
        # the kept state is the state of the accepted level
        ref = model.step(state, res.field, cfg.simulation.h, cfg.simulation.control_period)
        np.testing.assert_array_equal(res.state.x_plus, ref.x_plus)


def test_inverse_saturates_at_the_search_range(setup):
    cfg, model, inv, state = setup
    assert inv.solve(state, -1.0).code == inv.code_lo
    assert inv.solve(state, 1.0).code == inv.code_hi


def test_tolerance_stops_early(setup):
    cfg, model, inv, state = setup
    mid = (inv.code_lo + inv.code_hi) // 2
    res = inv.solve(state, inv.trial(state, mid)[0])
    assert res.code == mid and res.evaluations == 1
