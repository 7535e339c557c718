import math

import numpy as np
import pytest

from hemsmc.codegen.science import quadrature as q
from helpers import load


def test_gauss_legendre_is_exact_for_polynomials():
    x, w = q.composite_gauss_legendre(-1.0, 3.0, 12, 4)
    assert np.dot(w, x ** 7) == pytest.approx((3.0 ** 8 - 1.0) / 8, rel=1e-13)


@pytest.mark.parametrize("n", [16, 32, 80])
def test_weights_integrate_the_mixtures_to_one(n):
    cfg = load()
    d, quad = cfg.densities, cfg.quadrature
    # raw quadrature of the mixtures, normalised by the weights' total (c1, c2 over (0, inf) resp. R)
    x, w = q.composite_gauss_legendre(0.0, q.Fc_limit(d, quad), n, 4)
    mass_c = np.dot(w, q.lognormal_mixture(x, d.Fc_median, d.sigma_c, d.Fc_scales, d.Fc_weights))
    x, w = q.composite_gauss_legendre(-q.EI_limit(d, quad), q.EI_limit(d, quad), n, 4)
    mass_i = np.dot(w, q.normal_mixture(x, d.sigma_I, d.EI_scales, d.EI_weights))
    exact_c = q.lognormal_mixture_mass(q.Fc_limit(d, quad), d.Fc_median, d.sigma_c, d.Fc_scales, d.Fc_weights)
    exact_i = q.normal_mixture_mass(q.EI_limit(d, quad), d.sigma_I, d.EI_scales, d.EI_weights)
    # truncation at 4 sigma keeps all but ~3e-5 of the mass
    assert exact_c / sum(d.Fc_weights) == pytest.approx(1.0, abs=1e-4)
    assert exact_i / sum(d.EI_weights) == pytest.approx(1.0, abs=1e-4)
    tol = 2e-2 if n == 16 else 1e-4
    assert mass_c == pytest.approx(exact_c, rel=tol)
    assert mass_i == pytest.approx(exact_i, rel=tol)
    nodes = q.build_nodes(d, quad, n, n)
    assert nodes.weight.sum() == pytest.approx(1.0, abs=1e-14)
    assert nodes.Fc_weight.sum() == pytest.approx(1.0, abs=1e-14)
    assert np.all(nodes.weight > 0) and np.all(nodes.Fc > 0)
    assert nodes.count == n * n


def test_mixture_means_are_right():
    cfg = load()
    d = cfg.densities
    nodes = q.build_nodes(d, cfg.quadrature, 64, 64)
    # zero-mean E_I; Fc mean of the lognormal mixture
    assert abs(np.dot(nodes.EI_weight, nodes.EI_axis)) < 1e-6 * d.sigma_I
    mean_c = sum(a * d.Fc_median * math.exp((s * d.sigma_c) ** 2 / 2) for s, a in zip(d.Fc_scales, d.Fc_weights))
    assert np.dot(nodes.Fc_weight, nodes.Fc_axis) == pytest.approx(mean_c / sum(d.Fc_weights), rel=1e-3)
