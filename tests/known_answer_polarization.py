"""Independent evaluation of the polarization known answer (run as a script; prints the numbers that
tests/test_polarization.py carries).

Written apart from codegen/: the densities come from scipy.stats, the phase fractions are stepped as the
full three-state system (x+, x-, x90) by implicit Euler with a 3 x 3 solve per node, and P is summed over
the three orientations as printed in (5)-(7): P = sum_a d_a x_a sigma0 + chi E + sum_a P_R^a x_a,
integrated against the densities. Converged quadrature: 80 x 80 composite 4-point Gauss-Legendre.
Excitation of the specification's known answer: E = 1e6 (1 - cos 2 pi 10 t), h = 1e-4, from the virgin
state, P taken after each step.
"""
import numpy as np
from scipy import stats

# the specification's default material (SPEC.md, section 2)
P_R = np.array([0.1773, -0.1773, 0.0])
EPS_R = np.array([4.638e-4, 4.638e-4, -2e-4])
D = np.array([3.74e-10, -3.74e-10, 0.0])
CHI, SIGMA0, GAMMA, TAU = 5e-8, -10.6e6, 6e-4, 7e-2
FC_MED, SIG_C, SIG_I = 1.2e5, 0.2554, 2.5e5
SCALES, WEIGHTS = (0.25, 0.5, 1.0), (0.1, 0.1, 1.0)
H, STEPS = 1e-4, 3000
INSTANTS = (0.0249, 0.0499, 0.0999, 0.1249, 0.2249, 0.2499, 0.2999)  # s, P after the step ending here


def gauss_legendre(a, b, n, per_panel=4):
    x, w = np.polynomial.legendre.leggauss(per_panel)
    edges = np.linspace(a, b, n // per_panel + 1)
    mid, half = (edges[1:] + edges[:-1]) / 2, (edges[1:] - edges[:-1]) / 2
    return (mid[:, None] + half[:, None] * x).ravel(), (half[:, None] * w).ravel()


def quadrature(n=80):
    Fc, wF = gauss_legendre(0.0, FC_MED * np.exp(4 * SIG_C), n)
    EI, wE = gauss_legendre(-4 * SIG_I, 4 * SIG_I, n)
    wF = wF * sum(a * stats.lognorm.pdf(Fc, s=k * SIG_C, scale=FC_MED) for k, a in zip(SCALES, WEIGHTS))
    wE = wE * sum(b * stats.norm.pdf(EI, scale=k * SIG_I) for k, b in zip(SCALES, WEIGHTS))
    Fc, EI = np.meshgrid(Fc, EI, indexing="ij")
    return Fc.ravel(), EI.ravel(), np.outer(wF / wF.sum(), wE / wE.sum()).ravel()


def rate(alpha, beta, E_eff, Fc):
    F = -(D[alpha] - D[beta]) * E_eff * SIGMA0 - (P_R[alpha] - P_R[beta]) * E_eff \
        - (EPS_R[alpha] - EPS_R[beta]) * SIGMA0
    dG = np.where(F < -Fc, Fc, np.where(F > Fc, 0.0, (1 - F / Fc) ** 2 * Fc / 4))
    return np.exp(-GAMMA * dG) / TAU


def main():
    Fc, EI, w = quadrature()
    x = np.zeros((Fc.size, 3))          # columns +, -, 90
    x[EI > 0, 0] = 1.0
    x[EI < 0, 1] = 1.0
    x[EI == 0, :2] = 0.5
    t = H * np.arange(STEPS)
    P = np.empty(STEPS)
    for k, E in enumerate(1e6 * (1 - np.cos(2 * np.pi * 10 * t))):
        p = {(a, b): rate(a, b, E + EI, Fc) for a, b in ((0, 2), (2, 0), (1, 2), (2, 1))}
        Q = np.zeros((Fc.size, 3, 3))   # dx/dt = Q x, generator of the three-state chain
        for (a, b), r in p.items():
            Q[:, b, a] += r
            Q[:, a, a] -= r
        x = np.linalg.solve(np.eye(3) - H * Q, x[:, :, None])[:, :, 0]
        P_lattice = (D * SIGMA0 + P_R) @ x.T + CHI * E
        P[k] = w @ P_lattice
    third = t >= 0.2 - 1e-12
    print(f"third cycle: P from {P[third].min():.6g} to {P[third].max():.6g} C/m^2")
    for ti in INSTANTS:
        print(f"P(t = {ti:g}) = {P[int(round(ti / H))]:.6g}")


if __name__ == "__main__":
    main()
