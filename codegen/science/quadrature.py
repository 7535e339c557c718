"""Quadrature of the (Fc, E_I) densities (paper eqs. 9-10).

Both densities are mixtures: a lognormal mixture in the coercive force Fc and a
zero-mean normal mixture in the interaction field E_I. Each is integrated by a
composite Gauss-Legendre rule on a truncated domain; the density-weighted
weights are normalised so that each marginal sums to one (the constants c1, c2).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import Densities, Quadrature


@dataclass(frozen=True)
class Nodes:
    """Tensor grid of quadrature nodes, flattened Fc-major: node i = (Fc[i // n_EI], E_I[i % n_EI])."""
    Fc: np.ndarray        # (n,) coercive force at each node  [J/m^3]
    E_I: np.ndarray       # (n,) interaction field at each node  [V/m]
    weight: np.ndarray    # (n,) density-weighted weight, sums to 1
    Fc_axis: np.ndarray   # (n_Fc,) nodes along Fc
    Fc_weight: np.ndarray  # (n_Fc,) normalised marginal weights
    EI_axis: np.ndarray   # (n_EI,)
    EI_weight: np.ndarray  # (n_EI,)

    @property
    def count(self) -> int:
        return self.weight.size


def composite_gauss_legendre(a: float, b: float, n: int, points_per_panel: int):
    """Nodes and weights of a composite Gauss-Legendre rule with n // points_per_panel equal panels."""
    if n % points_per_panel:
        raise ValueError("n must be a multiple of points_per_panel")
    x, w = np.polynomial.legendre.leggauss(points_per_panel)
    panels = n // points_per_panel
    edges = np.linspace(a, b, panels + 1)
    half = 0.5 * np.diff(edges)
    mid = 0.5 * (edges[:-1] + edges[1:])
    nodes = (mid[:, None] + half[:, None] * x[None, :]).ravel()
    weights = (half[:, None] * w[None, :]).ravel()
    return nodes, weights


def lognormal_mixture(Fc, median: float, sigma_c: float, scales, weights):
    """Unnormalised sum_k alpha_k phi_k(Fc), phi_k lognormal with mu = ln(median), shape scale_k*sigma_c."""
    Fc = np.asarray(Fc, dtype=float)
    mu = math.log(median)
    total = np.zeros_like(Fc)
    for scale, alpha in zip(scales, weights):
        s = scale * sigma_c
        total += alpha * np.exp(-(np.log(Fc) - mu) ** 2 / (2 * s * s)) / (s * Fc * math.sqrt(2 * math.pi))
    return total


def normal_mixture(E_I, sigma_I: float, scales, weights):
    """Unnormalised sum_k beta_k varphi_k(E_I), varphi_k zero-mean normal of width scale_k*sigma_I."""
    E_I = np.asarray(E_I, dtype=float)
    total = np.zeros_like(E_I)
    for scale, beta in zip(scales, weights):
        s = scale * sigma_I
        total += beta * np.exp(-E_I ** 2 / (2 * s * s)) / (s * math.sqrt(2 * math.pi))
    return total


def lognormal_mixture_mass(upper: float, median: float, sigma_c: float, scales, weights) -> float:
    """Exact integral of the unnormalised lognormal mixture over (0, upper]."""
    z = [(math.log(upper) - math.log(median)) / (scale * sigma_c * math.sqrt(2)) for scale in scales]
    return sum(alpha * 0.5 * (1 + math.erf(zk)) for alpha, zk in zip(weights, z))


def normal_mixture_mass(limit: float, sigma_I: float, scales, weights) -> float:
    """Exact integral of the unnormalised normal mixture over [-limit, limit]."""
    return sum(beta * math.erf(limit / (scale * sigma_I * math.sqrt(2))) for scale, beta in zip(scales, weights))


def Fc_limit(dens: Densities, quad: Quadrature) -> float:
    return dens.Fc_median * math.exp(quad.Fc_max_sigmas * dens.sigma_c)


def EI_limit(dens: Densities, quad: Quadrature) -> float:
    return quad.EI_max_sigmas * dens.sigma_I


def build_nodes(dens: Densities, quad: Quadrature, n_Fc: int | None = None, n_EI: int | None = None) -> Nodes:
    """Density-weighted tensor quadrature; node counts default to the config's."""
    n_Fc = quad.n_Fc if n_Fc is None else n_Fc
    n_EI = quad.n_EI if n_EI is None else n_EI
    Fc, wF = composite_gauss_legendre(0.0, Fc_limit(dens, quad), n_Fc, quad.points_per_panel)
    EI, wE = composite_gauss_legendre(-EI_limit(dens, quad), EI_limit(dens, quad), n_EI, quad.points_per_panel)
    wF = wF * lognormal_mixture(Fc, dens.Fc_median, dens.sigma_c, dens.Fc_scales, dens.Fc_weights)
    wE = wE * normal_mixture(EI, dens.sigma_I, dens.EI_scales, dens.EI_weights)
    wF /= wF.sum()
    wE /= wE.sum()
    return Nodes(Fc=np.repeat(Fc, n_EI), E_I=np.tile(EI, n_Fc), weight=np.outer(wF, wE).ravel(),
                 Fc_axis=Fc, Fc_weight=wF, EI_axis=EI, EI_weight=wE)
