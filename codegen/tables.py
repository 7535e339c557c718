"""What the generated C needs, precomputed: quadrature, per-period phase maps, DAC codes, constants.

The firmware core's inverse model uses a reduced quadrature built so that no
exponential is left in the control loop: Fc on one Gauss-Legendre panel in ln Fc
(where the lognormal mass is), E_I on a uniform grid whose spacing is a whole
number of DAC codes (trapezoid weights). The affine map of one whole control
period (implicit Euler, `control_period` substeps, field held) is tabulated per
(Fc node i, effective field) on a grid every `pitch` codes, a power of two that
divides the E_I spacing: at a grid code c node (i, j) meets the map row of
c + offset_j. The core keeps each node's phase fractions times its density
weight (P = w x+, Q = w x-: the map is linear, so it applies unchanged to them
and the sums A, B the strain needs are plain sums), with the map's affine part
times the weight tabulated per node and grid point (`core_consts`): a pass is
eight loads, four multiply-adds, two adds and two stores per node. A code
between two grid points takes the blend of the two passes' results by its
fraction of the cell, so once the search has bracketed the target between two
grid points the code inside the cell costs no further pass.

:class:`TableModel` is the numpy twin of the C core (model and search); the
generated C is checked against it, and it is checked against the HEM reference.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np

from .config import Config, ConfigError, dac_code_of, dac_code_range, dac_field, dac_step, real_size, to_dict
from .science.control import LawParams
from .science.convergence import first_meeting, test_excitation
from .science.inverse import InverseResult
from .science.model import (HemModel, PhaseFractions, implicit_euler_map, map_power, perturbed_densities,
                    plant_model, prepared_state, prepared_states, strain_coefficients,
                    transition_rates)
from .science.quadrature import EI_limit, Nodes, composite_gauss_legendre, lognormal_mixture, normal_mixture

FC_CANDIDATES = (4, 6, 8, 10, 12, 16, 20, 24, 32, 40, 48)
EI_FACTORS = (2, 1)            # E_I node spacing in narrowest mixture widths


def ei_grid(cfg: Config, factor: int = 1, pitched: bool = False) -> tuple[int, int]:
    """(stride in DAC codes, J): E_I nodes at j * stride * dE for |j| <= J, spacing <= `factor` times
    the narrowest mixture width (factor 1: the trapezoid rule resolves every component). `pitched`:
    the stride rounded down to a multiple of the largest power of two up to an eighth of it (at most
    1/8 finer), so that its maps can be pitched (map_pitch) where an odd stride maps every code."""
    dens = perturbed_densities(cfg)
    narrowest = factor * min(dens.EI_scales) * dens.sigma_I
    step = dac_step(cfg)
    stride = max(1, int(narrowest // step))
    if pitched and stride >= 8:
        unit = 1 << (stride // 8).bit_length() - 1
        stride -= stride % unit
    J = max(1, int(EI_limit(dens, cfg.quadrature) // (stride * step)))
    return stride, J


def map_pitch(cfg: Config, stride: int | None = None) -> int:
    """Codes between two tabulated effective fields: the largest power of two dividing the E_I stride
    whose grid is at least as fine as firmware.map_spacing (1: a map for every code); stride None: the
    map spacing's own power of two, whatever the stride."""
    pitch = 1
    while ((stride is None or stride % (2 * pitch) == 0)
           and 2 * pitch * dac_step(cfg) <= cfg.firmware.map_spacing * (1 + 1e-12)):
        pitch *= 2
    return pitch


def window_grid_points(cfg: Config, pitch: int) -> int:
    """firmware.search_window in grid points of maps `pitch` codes apart: W map spacings, so that the
    slew limit is the config's whatever the E_I stride leaves of the spacing."""
    return cfg.firmware.search_window * (map_pitch(cfg) // pitch)


def core_nodes(cfg: Config, n_Fc: int, ei_factor: int = 1, pitched: bool = False) -> tuple[Nodes, np.ndarray]:
    """The core's quadrature on the inverse model's densities, and each node's E_I offset in codes.
    Fc: one Gauss-Legendre panel in ln Fc over median * exp(+-Fc_max_sigmas * sigma_c), where the
    lognormal mass is (a uniform rule in Fc spends a third of its nodes below the mass);
    E_I: the uniform grid of ei_grid."""
    dens, quad = perturbed_densities(cfg), cfg.quadrature
    stride, J = ei_grid(cfg, ei_factor, pitched)
    offsets = stride * np.arange(-J, J + 1)
    EI = offsets * dac_step(cfg)
    wE = np.full(EI.size, offsets[1] - offsets[0], dtype=float)
    wE[[0, -1]] *= 0.5
    wE = wE * normal_mixture(EI, dens.sigma_I, dens.EI_scales, dens.EI_weights)
    half = quad.Fc_max_sigmas * dens.sigma_c
    u, wu = composite_gauss_legendre(math.log(dens.Fc_median) - half, math.log(dens.Fc_median) + half, n_Fc, n_Fc)
    Fc, wF = np.exp(u), wu * np.exp(u)                     # dFc = Fc d(ln Fc)
    wF = wF * lognormal_mixture(Fc, dens.Fc_median, dens.sigma_c, dens.Fc_scales, dens.Fc_weights)
    wE, wF = wE / wE.sum(), wF / wF.sum()
    nodes = Nodes(Fc=np.repeat(Fc, EI.size), E_I=np.tile(EI, n_Fc), weight=np.outer(wF, wE).ravel(),
                  Fc_axis=Fc, Fc_weight=wF, EI_axis=EI, EI_weight=wE)
    return nodes, offsets


@dataclass(frozen=True)
class CoreTables:
    """Everything the core needs; arrays in double (the renderer narrows them for a float build).

    The period maps are tabulated every `pitch` codes of effective field (E_I offsets are whole
    multiples of it). Grid point k is the code code_lo + k * pitch; a code between two grid points
    takes the blend (1 - f) y_k + f y_k+1 of the two period results, f = its fraction of the cell."""
    n_Fc: int
    n_EI: int
    stride: int                   # E_I node spacing, codes
    pitch: int                    # map grid spacing, codes (divides stride)
    grid_min: int                 # effective code of maps[:, 0]
    maps: np.ndarray              # (n_Fc, n_grid, 6): M11 M12 M21 M22 c1 c2 over one control period
    ei_offsets: np.ndarray        # (n_EI,) E_I offsets in DAC codes
    weight: np.ndarray            # (n_Fc * n_EI,) density weights, Fc-major
    init_plus: np.ndarray         # poled initial state of the inverse model
    init_minus: np.ndarray
    field_min: float              # field of code 0  [V/m]
    step: float                   # field per code  [V/m]
    code_top: int                 # 2^m - 1
    code_lo: int                  # search range of the inverse (code_hi - code_lo a multiple of pitch)
    code_hi: int
    strain: dict                  # K0 KA KB D0 DA DB
    law: LawParams
    tolerance: float
    safe_code: int
    start_code: int = 0           # warm start of the first update
    window: int = 0               # grid points the search may move (0: the range): window_grid_points
    forward_error: float = math.nan   # measured against the plant (choose_core_tables)
    study: list = field(default_factory=list)

    @property
    def n_nodes(self) -> int:
        return self.n_Fc * self.n_EI

    @property
    def core_maps(self) -> np.ndarray:
        """(n_Fc, n_grid, 4): the linear part M11 M12 M21 M22 of every map row, shared by the E_I nodes
        (hemsmc_maps)."""
        return self.maps[..., :4]

    @functools.cached_property
    def node_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Each node's Fc index and its map row at grid point 0 (its E_I offset in map rows)."""
        return (np.repeat(np.arange(self.n_Fc), self.n_EI),
                np.tile((self.ei_offsets - self.ei_offsets[0]) // self.pitch, self.n_Fc))

    @functools.cached_property
    def core_consts(self) -> np.ndarray:
        """(n_cells + 1, n_nodes, 2): node n's density weight times the affine part (c1, c2) of its map
        at grid point k of the search range (hemsmc_consts): the map of the weighted fractions."""
        fc, row = self.node_rows
        k = np.arange(self.n_cells + 1)[:, None]
        return self.weight[None, :, None] * self.maps[fc[None, :], k + row[None, :], 4:6]

    @property
    def core_init(self) -> tuple[np.ndarray, np.ndarray]:
        """The core's initial state: the poled phase fractions times the density weights."""
        return self.weight * self.init_plus, self.weight * self.init_minus

    @property
    def n_grid(self) -> int:
        return self.maps.shape[1]

    @property
    def n_cells(self) -> int:
        return (self.code_hi - self.code_lo) // self.pitch

    @property
    def max_trials(self) -> int:
        """Bound on the period passes of one search: the first, a walk of steps 1, 1, 2, 4, ... to the
        bracket, bisection inside it. Over the whole range a bound from the cell count; inside a
        search window the exact worst case over every start cell and target (search_window_bound)."""
        if self.window:
            return search_window_bound(self.n_cells, self.window)
        bits = max(1, math.ceil(math.log2(self.n_cells)))
        return 2 * bits + 3

    def update_instructions(self) -> int:
        """Worst-case instructions of one update of the float core on a Cortex-M4F (arm-none-eabi-gcc
        -O2, Thumb-2 and FPv4-SP, as the boards build it): max_trials period passes of M4_PASS_NODE a
        node, M4_PASS_ROW an Fc row and M4_PASS_CALL a pass (counted from grid_pass's code and the
        search's step), the blend of the two bracket states (M4_BLEND_REAL a real, M4_BLEND_ROW a row),
        and the rest (law, search bookkeeping, the in-cell bisection of M4_BISECT_STEP a halving) as
        measured on QEMU's -icount. Within 2 % of hil --qemu's update_instructions_max where the bound
        is reached (tests/test_hil.py)."""
        passes = self.max_trials * (M4_PASS_NODE * self.n_nodes + M4_PASS_ROW * self.n_Fc + M4_PASS_CALL)
        blend = 2 * (M4_BLEND_REAL * self.n_nodes + M4_BLEND_ROW * self.n_Fc)
        bits = max(0, (self.pitch - 1).bit_length())
        return passes + blend + M4_FIXED + M4_BISECT_STEP * bits

    def field_of(self, code):
        return self.field_min + code * self.step

    @property
    def dac_field(self) -> np.ndarray:
        """Field of every DAC code 0 .. 2^m - 1  [V/m]."""
        return self.field_of(np.arange(self.code_top + 1))

    def flash_bytes(self, real_size: int) -> int:
        reals = self.core_maps.size + (self.n_cells + 1) * self.n_nodes * 2 + self.init_plus.size * 2
        return reals * real_size + self.ei_offsets.size * 2

    def ram_bytes(self, real_size: int) -> int:
        """Four phase-fraction buffers (state, lower and upper bracket, trial) plus the law state."""
        return 4 * 2 * self.n_nodes * real_size + 16 * 8


# The cost model of CoreTables.update_instructions (instructions, float core on a Cortex-M4F)
M4_PASS_NODE, M4_PASS_ROW, M4_PASS_CALL = 16, 8, 80
M4_BLEND_REAL, M4_BLEND_ROW = 5, 5
M4_FIXED, M4_BISECT_STEP = 320, 40


def safe_code(cfg: Config) -> int:
    return dac_code_of(cfg, cfg.link.safe_field)


def build_core_tables(cfg: Config, n_Fc: int, ei_factor: int = 1, init: PhaseFractions | None = None,
                      pitched: bool = False) -> CoreTables:
    """The core's tables at (n_Fc, ei_factor[, pitched E_I stride]); `init`: the prepared state of its
    nodes, when the caller has it (prepared_states)."""
    nodes, offsets = core_nodes(cfg, n_Fc, ei_factor, pitched)
    code_lo, code_hi = dac_code_range(cfg)
    pitch = map_pitch(cfg, int(offsets[1] - offsets[0]))
    code_hi = code_lo + (code_hi - code_lo) // pitch * pitch
    J = (offsets.size - 1) // 2
    stride = int(offsets[1] - offsets[0])
    grid_min = code_lo - J * stride
    g = np.arange(grid_min, code_hi + J * stride + 1, pitch)
    E_eff = dac_field(cfg, g)
    h, n = cfg.simulation.h, cfg.simulation.control_period
    maps = np.empty((n_Fc, g.size, 6))
    for i, Fc in enumerate(nodes.Fc_axis):
        M, c = map_power(*implicit_euler_map(transition_rates(cfg.material, E_eff, np.full(g.size, Fc)), h), n)
        maps[i] = np.stack([*M, *c], axis=1)
    if init is None:
        init = prepared_state(HemModel(cfg.material, nodes), cfg)
    t = CoreTables(n_Fc=n_Fc, n_EI=offsets.size, stride=stride, pitch=pitch, grid_min=int(grid_min), maps=maps,
                   ei_offsets=offsets.astype(int), weight=nodes.weight, init_plus=init.x_plus,
                   init_minus=init.x_minus, field_min=cfg.dac.field_min, step=dac_step(cfg),
                   code_top=2 ** cfg.dac.bits - 1, code_lo=code_lo, code_hi=code_hi,
                   strain=strain_coefficients(cfg.material), law=LawParams.from_config(cfg),
                   tolerance=cfg.inverse.tolerance, safe_code=safe_code(cfg), start_code=code_lo,
                   window=window_grid_points(cfg, pitch))
    # the first update starts where the poled model meets the reference's initial strain: found over
    # the whole search range (a search window about code_lo would stop it within W grid points of it)
    twin = TableModel(dataclasses.replace(t, window=0))
    first = twin.solve(twin.initial_state(), reference_offset(cfg), code_lo)
    return dataclasses.replace(t, start_code=first.code)


def search_window_bound(n_cells: int, window: int) -> int:
    """The most period passes a search inside `window` grid points of its start takes, over every start
    cell and every target: the walk of `bracket` on a strain monotone in the grid point (any order of
    answers takes no more: each walk pass either brackets or moves on, the bisection halves)."""
    worst = 0
    for k0 in range(n_cells + 1):
        lo, hi = search_bounds(n_cells, window, k0)
        for pos in range(lo, hi + 2):           # the target between grid points pos - 1 and pos
            worst = max(worst, bracket(k0, lo, hi, lambda k: k < pos)[2])
    return worst


def search_bounds(n_cells: int, window: int, k0: int) -> tuple[int, int]:
    """The grid points a search from cell k0 may visit: the whole range, or `window` either side."""
    return (0, n_cells) if not window else (max(0, k0 - window), min(n_cells, k0 + window))


def bracket(k0: int, lo: int, hi: int, is_low) -> tuple[int | None, int | None, int]:
    """The core's search over grid points lo .. hi from k0 (mirrored by invert() in hemsmc_core.c.j2):
    is_low(k) is one period pass at grid point k and whether its strain is at most the target. A walk
    of steps 1, 1, 2, 4, ... away from k0 until the target is bracketed or the walk meets lo or hi,
    then bisection to adjacent grid points. Returns (the highest grid point found low, the lowest found
    high, passes); None where no grid point was on that side."""
    low = high = None
    if is_low(k0):
        low = k0
    else:
        high = k0
    passes, step, walked = 1, 1, 0
    while low is None or high is None:
        if high is None:
            if low == hi:
                break
            k = min(low + step, hi)
        else:
            if high == lo:
                break
            k = max(high - step, lo)
        passes += 1
        if is_low(k):
            low = k
        else:
            high = k
        walked += 1
        if walked >= 2:                        # steps 1, 1, 2, 4, ...: a move of one cell costs one pass
            step *= 2
    while low is not None and high is not None and high - low > 1:
        k = (low + high) // 2
        passes += 1
        if is_low(k):
            low = k
        else:
            high = k
    return low, high, passes


def reference_offset(cfg: Config) -> float:
    """eps_d(0), where the run starts."""
    from .science.reference import value
    return value(cfg.reference, 0.0)[0]


def _eps(k: dict, A: float, B: float, E: float) -> float:
    """eps_mat from the sums, in the operation order of the C core."""
    return k["K0"] + k["KA"] * A + k["KB"] * B + E * (k["D0"] + k["DA"] * A + k["DB"] * B)


def _node_sums(state: PhaseFractions) -> tuple[float, float]:
    """A, B of a weighted state: its sums, added in node order as the C core adds them."""
    return float(np.cumsum(state.x_plus)[-1]), float(np.cumsum(state.x_minus)[-1])


class TableModel:
    """numpy twin of the C core's inverse model (a PeriodModel) and of its search (solve). Its states
    are the core's: phase fractions times the density weights (`fractions` undoes it)."""

    def __init__(self, t: CoreTables):
        self.t = t
        self.start_code = t.start_code          # where the first search starts (HEMSMC_START_CODE)
        self.fc_index, self.row = t.node_rows
        self.consts = t.core_consts

    # --- one period pass at grid point k (code code_lo + k * pitch) --------------------------
    def pass_at(self, state: PhaseFractions, k: int) -> tuple[PhaseFractions, float, float]:
        """The weighted fractions one period on at grid point k and their sums A, B (summed in node
        order, as the C core adds them)."""
        m, c = self.t.core_maps[self.fc_index, k + self.row], self.consts[k]
        P, Q = state.x_plus, state.x_minus
        y = PhaseFractions(m[:, 0] * P + (m[:, 1] * Q + c[:, 0]), m[:, 2] * P + (m[:, 3] * Q + c[:, 1]))
        return (y, *_node_sums(y))

    def cell(self, code: int) -> tuple[int, int]:
        return divmod(int(code) - self.t.code_lo, self.t.pitch)

    def _blend(self, lo, hi, r: int):
        """(state, A, B) at fraction r / pitch between two passes."""
        (yl, Al, Bl), (yh, Ah, Bh) = lo, hi
        f = r / self.t.pitch
        y = PhaseFractions(yl.x_plus + f * (yh.x_plus - yl.x_plus), yl.x_minus + f * (yh.x_minus - yl.x_minus))
        return y, Al + f * (Ah - Al), Bl + f * (Bh - Bl)

    def advance_eps(self, state: PhaseFractions, code: int) -> tuple[PhaseFractions, float]:
        """The state one period on at `code` (clamped to the search range) and its eps_mat (hemsmc_advance)."""
        code = min(max(int(code), self.t.code_lo), self.t.code_hi)
        k, r = self.cell(code)
        y = self.pass_at(state, k)
        if r:
            y = self._blend(y, self.pass_at(state, k + 1), r)
        return y[0], _eps(self.t.strain, y[1], y[2], self.t.field_of(code))

    def advance(self, state: PhaseFractions, code: int) -> PhaseFractions:
        return self.advance_eps(state, code)[0]

    def strain(self, state: PhaseFractions, E: float) -> float:
        return _eps(self.t.strain, *_node_sums(state), E)

    def initial_state(self) -> PhaseFractions:
        """The weighted poled state (CoreTables.core_init); `fractions` gives the phase fractions."""
        return PhaseFractions(*self.t.core_init)

    def fractions(self, state: PhaseFractions) -> PhaseFractions:
        """The phase fractions of a state of this model (its weighted fractions over the weights)."""
        return PhaseFractions(state.x_plus / self.t.weight, state.x_minus / self.t.weight)

    # --- the search ------------------------------------------------------------------------
    def solve(self, state: PhaseFractions, target: float, start: int):
        """The code whose eps_mat is nearest to `target`, as the C core finds it: period passes at
        grid points from the cell of `start` (with a search window: from the grid point nearest `start`,
        within the window about it), a walk of
        steps 1, 1, 2, 4, ... cells until the target is bracketed (`bracket`), bisection to one cell,
        then the code inside the cell from the blended sums (no more passes)."""
        t, k_eps = self.t, self.t.strain
        K, G = t.n_cells, t.pitch
        passes = {}                            # grid point -> (pass, eps)

        def is_low(k):
            y = self.pass_at(state, k)
            passes[k] = (y, _eps(k_eps, y[1], y[2], t.field_of(t.code_lo + k * G)))
            return passes[k][1] <= target

        k0 = min(max((int(start) - t.code_lo) // G, 0), K)
        if t.window and 2 * ((int(start) - t.code_lo) % G) >= G and k0 < K:
            k0 += 1                            # a window starts at the grid point nearest the last code
        kl, kh, n_passes = bracket(k0, *search_bounds(K, t.window, k0), is_low)
        low = None if kl is None else (kl, *passes[kl])
        high = None if kh is None else (kh, *passes[kh])
        if high is None:                        # every code below the target: the top of the range
            code, (y, _, _), e = t.code_lo + low[0] * G, low[1], low[2]
        elif low is None:                       # every code above it: the bottom
            code, (y, _, _), e = t.code_lo + high[0] * G, high[1], high[2]
        else:                                   # inside the cell: bisection on the blended sums
            base = t.code_lo + low[0] * G
            r_lo, r_hi, e_lo, e_hi = 0, G, low[2], high[2]
            while r_hi - r_lo > 1:
                r = (r_lo + r_hi) // 2
                A, B = self._sums(low[1], high[1], r)
                e = _eps(k_eps, A, B, t.field_of(base + r))
                if e <= target:
                    r_lo, e_lo = r, e
                else:
                    r_hi, e_hi = r, e
            r, e = (r_lo, e_lo) if target - e_lo <= e_hi - target else (r_hi, e_hi)
            code = base + r
            if r == 0:
                y = low[1][0]
            elif r == G:
                y = high[1][0]
            else:
                y = self._blend(low[1], high[1], r)[0]
        return InverseResult(int(code), float(t.field_of(code)), float(e), y, n_passes)

    def _sums(self, lo, hi, r: int) -> tuple[float, float]:
        f = r / self.t.pitch
        return lo[1] + f * (hi[1] - lo[1]), lo[2] + f * (hi[2] - lo[2])


def core_forward_error(cfg: Config, tables: CoreTables, plant: HemModel, codes: np.ndarray,
                       plant_state: PhaseFractions | None = None, plant_eps: np.ndarray | None = None) -> float:
    """max |eps_mat(core) - eps_mat(plant)| / max |eps_mat(plant)| over a code sequence, one period per code,
    both from their prepared states. The plant here has the inverse model's densities, so this is
    quadrature error only. `plant_eps`: the plant's side (plant_strains of the same codes), when the
    caller keeps it for several tables."""
    codes = np.clip(codes, tables.code_lo, tables.code_hi)
    if plant_eps is None:
        plant_eps = plant_strains(cfg, tables, plant, codes, plant_state)
    err, scale = 0.0, 0.0
    for a, b in zip(core_strains(tables, codes).tolist(), plant_eps.tolist()):
        err, scale = max(err, abs(a - b)), max(scale, abs(b))
    return err / scale


def core_strains(tables: CoreTables, codes: np.ndarray) -> np.ndarray:
    """eps_mat of the core's twin after each period of a code sequence (clipped to the search range),
    from its initial state."""
    core = TableModel(tables)
    state, out = core.initial_state(), []
    for code in np.clip(codes, tables.code_lo, tables.code_hi).tolist():
        state, eps = core.advance_eps(state, int(code))
        out.append(eps)
    return np.array(out)


def plant_strains(cfg: Config, tables: CoreTables, plant: HemModel, codes: np.ndarray,
                  plant_state: PhaseFractions | None = None) -> np.ndarray:
    """eps_mat of the plant after each period of a code sequence (clipped to the tables' search range),
    from its prepared state: HemPeriod's numbers, the periods' maps computed together."""
    codes = np.clip(codes, tables.code_lo, tables.code_hi)
    state = plant_state if plant_state is not None else prepared_state(plant, cfg)
    sim = cfg.simulation
    fields = np.array([float(dac_field(cfg, int(c))) for c in codes.tolist()])
    return np.array([plant.strain(s, float(tables.field_of(c)))
                     for s, c in zip(plant.trajectory(fields, sim.h, state, sim.control_period), codes.tolist())])


def study_codes(cfg: Config, cycles: int = 2) -> np.ndarray:
    """The convergence study's excitation swept over the search range, one DAC code per control period."""
    lo, hi = dac_code_range(cfg)
    T = cfg.simulation.h * cfg.simulation.control_period
    sweep = test_excitation(T, cycles, peak=1.0)             # 0 .. 1
    return np.round(lo + (hi - lo) * sweep).astype(int)


def core_candidates(cfg: Config) -> list[tuple[int, int]]:
    """(n_Fc, E_I spacing factor) pairs of the study, fewest nodes first; an explicit firmware.n_Fc
    is taken on the fine E_I grid."""
    if cfg.firmware.n_Fc:
        return [(cfg.firmware.n_Fc, 1)]
    pairs = [(n, f) for n in FC_CANDIDATES for f in EI_FACTORS]
    return sorted(pairs, key=lambda p: (p[0] * (2 * ei_grid(cfg, p[1])[1] + 1), p[0]))


def choose_core_tables(cfg: Config) -> CoreTables:
    """The core's tables at firmware.n_Fc, or the fewest nodes meeting firmware.accuracy; checked
    against the flash and RAM budgets. The same config gives the same tables (kept per process); the
    controller's keys change only the law's constants, so configs that differ in [controller] alone
    (a gain search) share the study, and so do configs that differ only in what the tables do not read
    (tables_key: the plant, the actuator's a and b, the run's length, the reference past eps_d(0), ...)."""
    key = tables_key(cfg)
    if key not in _TABLES:
        if len(_TABLES) >= 16:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[key] = _choose_core_tables(cfg)
    t = _TABLES[key]
    return t if t.law == LawParams.from_config(cfg) else dataclasses.replace(t, law=LawParams.from_config(cfg))


_TABLES: dict = {}        # the process's last tables, by tables_key

# the sections the tables are computed from, whole (besides them: simulation.h and control_period,
# link.safe_field and eps_d(0); the law's constants are replaced per config)
TABLE_SECTIONS = ("material", "densities", "quadrature", "dac", "inverse", "initial", "poling", "firmware")


def tables_key(cfg: Config) -> str:
    """sha256 of what choose_core_tables reads of cfg, but the law's constants."""
    d = to_dict(cfg)
    part = {k: d[k] for k in TABLE_SECTIONS}
    part["firmware"].pop("vplant_accuracy", None)        # the virtual actuator's (codegen/vplant.py)
    for key in ("shape", "substeps"):                    # the output between updates: the law's (LawParams)
        part["dac"].pop(key, None)
    part.update(h=cfg.simulation.h, control_period=cfg.simulation.control_period, safe_field=cfg.link.safe_field,
                eps_d0=reference_offset(cfg))
    return hashlib.sha256(json.dumps(part, sort_keys=True).encode()).hexdigest()


def _choose_core_tables(cfg: Config, candidates: list | None = None, accuracy: float | None = None,
                        budgets: bool = True) -> CoreTables:
    """The study: the first of `candidates` ((n_Fc, E_I factor) pairs, default core_candidates) whose
    forward error against the plant of the inverse model's densities is <= `accuracy` (default
    firmware.accuracy; an explicit firmware.n_Fc is taken whatever its error)."""
    ref_cfg = cfg.replace(densities=perturbed_densities(cfg),
                          inverse=dataclasses.replace(cfg.inverse, Fc_median_error=0.0, sigma_c_error=0.0,
                                                      sigma_I_error=0.0))
    plant = plant_model(ref_cfg)
    codes = study_codes(cfg)
    candidates = candidates or core_candidates(cfg)
    if accuracy is None:
        accuracy = math.inf if cfg.firmware.n_Fc else cfg.firmware.accuracy
    # one poling run for the plant and the first candidates (together at most half the plant's nodes;
    # most studies end among them): the same states as one run each
    first, nodes = [], 0
    for pair in candidates:
        n = pair[0] * (2 * ei_grid(cfg, pair[1])[1] + 1)
        if first and nodes + n > plant.nodes.count // 2:
            break
        first.append(pair)
        nodes += n
    models = [HemModel(cfg.material, core_nodes(cfg, *pair)[0]) for pair in first]
    plant_state, *states = prepared_states([plant, *models], ref_cfg)
    init = dict(zip(first, states))
    built, plant_eps = {}, {}

    def error_of(pair):
        t = built[pair] = build_core_tables(cfg, *pair, init=init.get(pair))
        key = (t.code_lo, t.code_hi)            # the plant's side is the same for every pair of one range
        if key not in plant_eps:
            plant_eps[key] = plant_strains(cfg, t, plant, codes, plant_state)
        err = core_forward_error(cfg, t, plant, codes, plant_eps=plant_eps[key])
        if budgets and err <= accuracy and not within_budgets(cfg, t, real_size(cfg)):
            # accurate, but an odd E_I stride maps every code beyond the budget: the pitched stride's
            # tables, when they fit and meet it (a config whose first meeting fits never gets here)
            p = build_core_tables(cfg, *pair, pitched=True)
            if p.stride != t.stride and within_budgets(cfg, p, real_size(cfg)):
                if (p.code_lo, p.code_hi) not in plant_eps:
                    plant_eps[p.code_lo, p.code_hi] = plant_strains(cfg, p, plant, codes, plant_state)
                e = core_forward_error(cfg, p, plant, codes, plant_eps=plant_eps[p.code_lo, p.code_hi])
                if e <= accuracy:
                    built[pair] = p
                    return e
        return err

    # an explicit firmware.n_Fc is taken whatever its error (reported)
    pair, study = first_meeting(candidates, error_of, accuracy)
    if pair is None:
        best, e = min(study, key=lambda s: s[1])
        raise StudyNotMet(f"firmware.accuracy = {cfg.firmware.accuracy:g}: not met by up to "
                          f"{candidates[-1][0]} Fc nodes (best {e:.3g}); "
                          f"allowed: a larger accuracy or an explicit firmware.n_Fc",
                          best=(built[best].n_Fc, built[best].n_EI, e))
    t = built[pair]
    tables = dataclasses.replace(t, forward_error=study[-1][1],
                                 study=[(b.n_Fc, b.n_EI, e) for (p, e) in study for b in [built[p]]])
    if budgets:
        check_budgets(cfg, tables, real_size(cfg))
    return tables


class StudyNotMet(ConfigError):
    """No candidate met the accuracy; `best`: (n_Fc, n_EI, forward error) of the closest."""

    def __init__(self, message: str, best: tuple):
        super().__init__(message)
        self.best = best


def within_budgets(cfg: Config, tables: CoreTables, real_size: int) -> bool:
    return (tables.flash_bytes(real_size) <= cfg.firmware.flash_budget
            and tables.ram_bytes(real_size) <= cfg.firmware.ram_budget)


def check_budgets(cfg: Config, tables: CoreTables, real_size: int) -> None:
    flash, ram = tables.flash_bytes(real_size), tables.ram_bytes(real_size)
    if flash > cfg.firmware.flash_budget:
        raise ConfigError(f"firmware.flash_budget = {cfg.firmware.flash_budget}: the core's tables need "
                          f"{flash} bytes ({tables.n_Fc} x {tables.n_grid} period maps at dac.bits = "
                          f"{cfg.dac.bits}); allowed: >= {flash}, or fewer nodes / a wider firmware.map_spacing")
    if ram > cfg.firmware.ram_budget:
        raise ConfigError(f"firmware.ram_budget = {cfg.firmware.ram_budget}: the workspace needs {ram} bytes "
                          f"({tables.n_nodes} nodes x 4 buffers); allowed: >= {ram}")
