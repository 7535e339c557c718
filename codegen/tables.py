"""What the generated C needs, precomputed: quadrature, per-period phase maps, DAC levels, constants.

The firmware core's inverse model uses a reduced quadrature built so that no
exponential is left in the control loop: Fc on a composite Gauss-Legendre rule,
E_I on a uniform grid whose spacing is a whole number of DAC levels (trapezoid
weights). A trial DAC code c then meets node (i, j) at the effective field
index g = c + j * stride, so the affine map of one whole control period
(implicit Euler, `control_period` substeps, field held) is tabulated per
(Fc node i, effective index g). A trial is then six loads and four
multiply-adds per node.

:class:`TableModel` is the numpy twin of the C core; the generated C is checked
against it, and it is checked against the HEM reference.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .config import Config, ConfigError, dac_code_range, dac_field
from .control import LawParams
from .convergence import first_meeting, test_excitation
from .inverse import HemPeriod
from .model import (HemModel, PhaseFractions, implicit_euler_map, map_power, perturbed_densities,
                    plant_model, prepared_state, strain_coefficients, strain_from_fractions,
                    transition_rates)
from .quadrature import EI_limit, Fc_limit, Nodes, composite_gauss_legendre, lognormal_mixture, normal_mixture

FC_CANDIDATES = (4, 8, 12, 16, 20, 24, 32, 40, 48)


def dac_step(cfg: Config) -> float:
    return (cfg.dac.field_max - cfg.dac.field_min) / 2 ** cfg.dac.bits


def ei_grid(cfg: Config) -> tuple[int, int]:
    """(stride in DAC levels, J): E_I nodes at j * stride * dE for |j| <= J, spacing <= the narrowest
    mixture width, so the trapezoid rule resolves every component."""
    dens = perturbed_densities(cfg)
    narrowest = min(dens.EI_scales) * dens.sigma_I
    step = dac_step(cfg)
    stride = max(1, int(narrowest // step))
    J = max(1, int(EI_limit(dens, cfg.quadrature) // (stride * step)))
    return stride, J


def core_nodes(cfg: Config, n_Fc: int) -> tuple[Nodes, np.ndarray]:
    """The core's quadrature on the inverse model's densities, and each node's E_I offset in levels."""
    dens, quad = perturbed_densities(cfg), cfg.quadrature
    stride, J = ei_grid(cfg)
    offsets = stride * np.arange(-J, J + 1)
    EI = offsets * dac_step(cfg)
    wE = np.full(EI.size, offsets[1] - offsets[0], dtype=float)
    wE[[0, -1]] *= 0.5
    wE = wE * normal_mixture(EI, dens.sigma_I, dens.EI_scales, dens.EI_weights)
    Fc, wF = composite_gauss_legendre(0.0, Fc_limit(dens, quad), n_Fc, quad.points_per_panel)
    wF = wF * lognormal_mixture(Fc, dens.Fc_median, dens.sigma_c, dens.Fc_scales, dens.Fc_weights)
    wE, wF = wE / wE.sum(), wF / wF.sum()
    nodes = Nodes(Fc=np.repeat(Fc, EI.size), E_I=np.tile(EI, n_Fc), weight=np.outer(wF, wE).ravel(),
                  Fc_axis=Fc, Fc_weight=wF, EI_axis=EI, EI_weight=wE)
    return nodes, offsets


@dataclass(frozen=True)
class CoreTables:
    """Everything the core needs; arrays in double (the renderer narrows them for a float build)."""
    n_Fc: int
    n_EI: int
    stride: int
    grid_min: int                 # effective index of maps[:, 0]
    maps: np.ndarray              # (n_Fc, n_grid, 6): M11 M12 M21 M22 c1 c2 over one control period
    ei_offsets: np.ndarray        # (n_EI,) E_I offsets in DAC levels
    weight: np.ndarray            # (n_Fc * n_EI,) density weights, Fc-major
    init_plus: np.ndarray         # poled initial state of the inverse model
    init_minus: np.ndarray
    dac_field: np.ndarray         # (2^m + 1,) field of each code  [V/m]
    code_lo: int
    code_hi: int
    strain: dict                  # K0 KA KB D0 DA DB
    law: LawParams
    tolerance: float
    safe_code: int
    forward_error: float = math.nan   # measured against the plant (choose_core_quadrature)
    study: list = field(default_factory=list)

    @property
    def n_nodes(self) -> int:
        return self.n_Fc * self.n_EI

    @property
    def n_grid(self) -> int:
        return self.maps.shape[1]

    @property
    def max_trials(self) -> int:
        return math.ceil(math.log2(self.code_hi - self.code_lo + 2))

    def flash_bytes(self, real_size: int) -> int:
        reals = self.maps.size + self.weight.size + self.init_plus.size * 2 + self.dac_field.size
        return reals * real_size + self.ei_offsets.size * 2

    def ram_bytes(self, real_size: int) -> int:
        """Three phase-fraction buffers (state, best trial, current trial) plus the law state."""
        return 3 * 2 * self.n_nodes * real_size + 16 * 8


def safe_code(cfg: Config) -> int:
    return int(round((cfg.link.safe_field - cfg.dac.field_min) / dac_step(cfg)))


def build_core_tables(cfg: Config, n_Fc: int) -> CoreTables:
    nodes, offsets = core_nodes(cfg, n_Fc)
    code_lo, code_hi = dac_code_range(cfg)
    J = (offsets.size - 1) // 2
    stride = int(offsets[1] - offsets[0])
    grid_min = code_lo - J * stride
    g = np.arange(grid_min, code_hi + J * stride + 1)
    E_eff = cfg.dac.field_min + g * dac_step(cfg)
    h, n = cfg.simulation.h, cfg.simulation.control_period
    maps = np.empty((n_Fc, g.size, 6))
    for i, Fc in enumerate(nodes.Fc_axis):
        M, c = map_power(*implicit_euler_map(transition_rates(cfg.material, E_eff, np.full(g.size, Fc)), h), n)
        maps[i] = np.stack([*M, *c], axis=1)
    init = prepared_state(HemModel(cfg.material, nodes), cfg)
    return CoreTables(n_Fc=n_Fc, n_EI=offsets.size, stride=stride, grid_min=int(grid_min), maps=maps,
                      ei_offsets=offsets.astype(int), weight=nodes.weight, init_plus=init.x_plus,
                      init_minus=init.x_minus, dac_field=dac_field(cfg, np.arange(2 ** cfg.dac.bits + 1)),
                      code_lo=code_lo, code_hi=code_hi, strain=strain_coefficients(cfg.material),
                      law=LawParams.from_config(cfg), tolerance=cfg.inverse.tolerance,
                      safe_code=safe_code(cfg))


class TableModel:
    """numpy twin of the C core's inverse model (a PeriodModel)."""

    def __init__(self, t: CoreTables):
        self.t = t
        self.fc_index = np.repeat(np.arange(t.n_Fc), t.n_EI)
        self.offset = np.tile(t.ei_offsets, t.n_Fc) - t.grid_min

    def advance(self, state: PhaseFractions, code: int) -> PhaseFractions:
        m = self.t.maps[self.fc_index, code + self.offset]
        xp, xm = state.x_plus, state.x_minus
        return PhaseFractions(m[:, 0] * xp + m[:, 1] * xm + m[:, 4], m[:, 2] * xp + m[:, 3] * xm + m[:, 5])

    def strain(self, state: PhaseFractions, E: float) -> float:
        return strain_from_fractions(self.t.strain, self.t.weight, state, E)

    def initial_state(self) -> PhaseFractions:
        return PhaseFractions(self.t.init_plus.copy(), self.t.init_minus.copy())


def period_strains(model, codes: np.ndarray, dac_field_of: np.ndarray) -> np.ndarray:
    """eps_mat of a PeriodModel after each period of a code sequence, from its prepared state."""
    state, out = model.initial_state(), np.empty(len(codes))
    for k, code in enumerate(codes):
        state = model.advance(state, int(code))
        out[k] = model.strain(state, float(dac_field_of[code]))
    return out


def core_forward_error(cfg: Config, tables: CoreTables, plant: HemModel, codes: np.ndarray,
                       reference: np.ndarray | None = None) -> float:
    """max |eps_mat(core) - eps_mat(plant)| / max |eps_mat(plant)| over a code sequence, one period per code,
    both from their prepared states. The plant here has the inverse model's densities, so this is
    quadrature error only. `reference`: the plant's period_strains over `codes`, when the caller keeps them."""
    if reference is None:
        reference = period_strains(HemPeriod(plant, cfg), codes, tables.dac_field)
    core = period_strains(TableModel(tables), codes, tables.dac_field)
    return float(np.max(np.abs(core - reference)) / np.max(np.abs(reference)))


def study_codes(cfg: Config, cycles: int = 2) -> np.ndarray:
    """The convergence study's excitation swept over the search range, one DAC code per control period."""
    lo, hi = dac_code_range(cfg)
    T = cfg.simulation.h * cfg.simulation.control_period
    sweep = test_excitation(T, cycles, peak=1.0)             # 0 .. 1
    return np.round(lo + (hi - lo) * sweep).astype(int)


def choose_core_tables(cfg: Config) -> CoreTables:
    """The core's tables at firmware.n_Fc, or the fewest Fc nodes meeting firmware.accuracy; checked
    against the flash and RAM budgets."""
    ref_cfg = cfg.replace(densities=perturbed_densities(cfg),
                          inverse=dataclasses.replace(cfg.inverse, Fc_median_error=0.0, sigma_c_error=0.0,
                                                      sigma_I_error=0.0))
    plant = plant_model(ref_cfg)
    codes = study_codes(cfg)
    # the plant's side of the study is the same for every candidate: computed once
    reference = period_strains(HemPeriod(plant, cfg), codes, dac_field(cfg, np.arange(cfg.dac_levels)))
    ppp = cfg.quadrature.points_per_panel
    candidates = [cfg.firmware.n_Fc] if cfg.firmware.n_Fc else [n for n in FC_CANDIDATES if n % ppp == 0]
    built = {}

    def error_of(n):
        built[n] = build_core_tables(cfg, n)
        return core_forward_error(cfg, built[n], plant, codes, reference)

    # an explicit firmware.n_Fc is taken whatever its error (reported)
    n, study = first_meeting(candidates, error_of, math.inf if cfg.firmware.n_Fc else cfg.firmware.accuracy)
    if n is None:
        raise ConfigError(f"firmware.accuracy = {cfg.firmware.accuracy:g}: not met by up to "
                          f"{candidates[-1]} Fc nodes (best {min(e for _, e in study):.3g}); "
                          f"allowed: a larger accuracy or an explicit firmware.n_Fc")
    tables = dataclasses.replace(built[n], forward_error=study[-1][1], study=study)
    real = 4 if cfg.firmware.real == "float" else 8
    check_budgets(cfg, tables, real)
    return tables


def check_budgets(cfg: Config, tables: CoreTables, real_size: int) -> None:
    flash, ram = tables.flash_bytes(real_size), tables.ram_bytes(real_size)
    if flash > cfg.firmware.flash_budget:
        raise ConfigError(f"firmware.flash_budget = {cfg.firmware.flash_budget}: the core's tables need "
                          f"{flash} bytes ({tables.n_Fc} x {tables.n_grid} period maps at dac.bits = "
                          f"{cfg.dac.bits}); allowed: >= {flash}, or fewer nodes / DAC bits")
    if ram > cfg.firmware.ram_budget:
        raise ConfigError(f"firmware.ram_budget = {cfg.firmware.ram_budget}: the workspace needs {ram} bytes "
                          f"({tables.n_nodes} nodes x 3 buffers); allowed: >= {ram}")
