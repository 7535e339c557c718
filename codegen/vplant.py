"""The virtual actuator of an MCU target: the plant tabulated like the core, stepped one control period at a time.

A real-time run on QEMU needs a plant on the target (the board's strain read is served by it). The
converged plant (hemsmc_plant.c, double, exponentials) is too heavy for a Cortex-M4, so the M4 gets
the core's construction with the PLANT's densities (the inverse model's may be off, case 2 by 5 %)
and its own node count, over every DAC code the actuator can be given (the inverse's search range
and the safe code): by default the fewest Fc nodes meeting firmware.accuracy against the converged
plant, as the core's study; with firmware.vplant_accuracy (identify asks for IDENTIFY_ACCURACY) the
fewest nodes meeting that, over finer E_I spacings (VPLANT_EI_FACTORS) and as many Fc nodes as the
image's flash holds (VPLANT_FLASH_BYTES): an actuator accurate enough to be identified in place of a
real one.

Per (Fc node, effective-field index) two affine maps of one control period with the field held:
the period map x_N = M x_0 + c of the core, and the weighted sum sum_{k=1..N} q^(N-k) x_k = S x_0 + s
with q = 1 / (1 - h a), which gives the actuator's implicit Euler (23) over the N substeps exactly:
eps_N = q^N eps_0 + g sum_k q^(N-k) eps_mat_k, g = h b q. So the tabulated plant differs from the
converged one by quadrature error only. :class:`VirtualPlant` is the numpy twin of the C.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .config import Config, ConfigError, dac_field, real_size
from .science.model import (Actuator, PhaseFractions, implicit_euler_map, plant_model, prepared_state,
                    strain_from_fractions, transition_rates)
from .science.simulate import reference_strain
from .tables import (FC_CANDIDATES, CoreTables, StudyNotMet, _choose_core_tables, build_core_tables,
                     choose_core_tables, dac_step, ei_grid, safe_code, tables_key)

FILES = ("hemsmc_vplant.h", "hemsmc_vplant.c")


@dataclass(frozen=True)
class VPlantTables:
    core: CoreTables              # maps, offsets, weights, initial state of the plant's densities
    sums: np.ndarray              # (n_Fc, n_grid, 6): S11 S12 S21 S22 s1 s2
    q: float                      # 1 / (1 - h a)
    qN: float                     # q^N
    g: float                      # h b q
    qsum: float                   # sum_{k=1..N} q^(N-k)
    eps0: float                   # eps(0) = eps_d(0)

    def flash_bytes(self, real_size: int) -> int:
        """Its whole maps, weights, initial state and E_I offsets (hemsmc_vplant.c) and the sums."""
        c = self.core
        reals = c.maps.size + c.weight.size + 2 * c.init_plus.size + self.sums.size
        return reals * real_size + c.ei_offsets.size * 2


def _plant_cfg(cfg: Config) -> Config:
    """cfg with the inverse model equal to the plant and the search range over every code the DAC gets."""
    lo, hi = _code_span(cfg)
    inv = dataclasses.replace(cfg.inverse, Fc_median_error=0.0, sigma_c_error=0.0, sigma_I_error=0.0,
                              search_min=float(dac_field(cfg, lo)), search_max=float(dac_field(cfg, hi)))
    # a map for every code (pitch 1): the virtual plant indexes them by code
    return cfg.replace(inverse=inv, firmware=dataclasses.replace(cfg.firmware, flash_budget=1 << 30,
                                                                 map_spacing=dac_step(cfg)))


def _code_span(cfg: Config) -> tuple[int, int]:
    from .config import dac_code_range
    lo, hi = dac_code_range(cfg)
    safe = safe_code(cfg)
    return min(lo, safe), max(hi, safe)


def _sum_maps(cfg: Config, t: CoreTables, q: float) -> np.ndarray:
    """sum_{k=1..N} q^(N-k) (M_k, c_k) per (Fc node, effective index), (M_k, c_k) the k-step map."""
    g = np.arange(t.grid_min, t.grid_min + t.n_grid)
    E_eff = cfg.dac.field_min + g * dac_step(cfg)
    h, N = cfg.simulation.h, cfg.simulation.control_period
    out = np.empty_like(t.maps)
    for i, Fc in enumerate(_fc_axis(cfg, t)):
        (m11, m12, m21, m22), (c1, c2) = implicit_euler_map(
            transition_rates(cfg.material, E_eff, np.full(g.size, Fc)), h)
        P = [m11, m12, m21, m22]
        v = [c1, c2]
        S = [np.zeros_like(m11) for _ in range(6)]
        for k in range(1, N + 1):
            if k > 1:
                P = [m11 * P[0] + m12 * P[2], m11 * P[1] + m12 * P[3],
                     m21 * P[0] + m22 * P[2], m21 * P[1] + m22 * P[3]]
                v = [m11 * v[0] + m12 * v[1] + c1, m21 * v[0] + m22 * v[1] + c2]
            w = q ** (N - k)
            for j, x in enumerate(P + v):
                S[j] = S[j] + w * x
        out[i] = np.stack(S, axis=1)
    return out


def _fc_axis(cfg: Config, t: CoreTables) -> np.ndarray:
    from .tables import core_nodes
    nodes, _ = core_nodes(_plant_cfg(cfg), t.n_Fc)
    return nodes.Fc_axis


def require_90(cfg: Config) -> None:
    """Refuse to serve as a plant of another switching mechanism: the virtual actuator is the 90-degree
    HEM (an image built for a config with [plant] switching carries that one; a lockstep session, whose
    plant is the host's, never uses it; a real-time run, whose plant it is, calls this)."""
    if cfg.plant.switching != "90":
        raise ConfigError(f"plant.switching = {cfg.plant.switching!r}: the virtual actuator of an MCU image "
                          f"(QEMU) has 90-degree switching only; allowed: simulate, run, hil (the numpy and "
                          f"native plants)")


# codes the virtual actuator tabulates at most (a map and a sum for every code of its span, each
# n_Fc x 6 reals): 2^13 codes keep an 8 Fc-node float plant under 4 MiB, the mps2-an386 image's flash
VPLANT_CODES_MAX = 1 << 13


def fits(cfg: Config) -> bool:
    """Whether an MCU image can carry the virtual actuator of cfg (its tables: a map for every code)."""
    lo, hi = _code_span(cfg)
    return hi - lo + 1 <= VPLANT_CODES_MAX


def require_fits(cfg: Config) -> None:
    """Refuse a real-time run on an image that has no virtual actuator: too many codes to tabulate (an
    image is built without one then; a lockstep session, whose plant is the host's, runs on it)."""
    if not fits(cfg):
        lo, hi = _code_span(cfg)
        raise ConfigError(f"dac.bits = {cfg.dac.bits}: the QEMU image's virtual actuator tabulates every code it "
                          f"can be given ({hi - lo + 1} here, from the inverse's search range and the safe code); "
                          f"allowed: <= {VPLANT_CODES_MAX} codes (dac.bits <= 13 over half the range); hil --qemu "
                          f"runs without it, and stream on the host build (--native-pty)")


# the accurate virtual actuator (firmware.vplant_accuracy): E_I spacings in narrowest mixture widths
# (the core's 2 and 1, and finer: its flash does not grow with them, its cost a period does), Fc nodes
# as many as the flash holds
VPLANT_EI_FACTORS = (2, 1, 0.5, 0.25)
VPLANT_FC = tuple(sorted(set(FC_CANDIDATES) | {14, 18}))
# the mps2-an386 image's flash (firmware/boards/mps2-an386/link.ld: 4 MiB); the image's code and
# small tables besides the core's and the virtual actuator's (34,004 B measured for sampled12_case1)
# take at most IMAGE_CODE. What the virtual actuator's tables may take: the flash less IMAGE_CODE and
# the core's tables (render passes them); VPLANT_FLASH_BYTES when the core is not known (256 KiB
# for code and core: the shipped configs' cores take 13,954 B)
IMAGE_FLASH = 4 << 20
IMAGE_CODE = 64 << 10
VPLANT_FLASH_BYTES = IMAGE_FLASH - (256 << 10)
# what identify asks of a virtual actuator that firmware.vplant_accuracy leaves to it (0): the
# weakest key, densities.sigma_c, takes the model difference (docs/fit.md: 8.4e-4 gave it +14.8 %)
IDENTIFY_ACCURACY = 1e-4


def vplant_flash_bytes(pcfg: Config, n_Fc: int, ei_factor: float, size: int) -> int:
    """The tables' flash of an accurate-path candidate before it is built (VPlantTables.flash_bytes)."""
    stride, J = ei_grid(pcfg, ei_factor)
    lo, hi = _code_span(pcfg)
    n_grid, n_EI = hi - lo + 2 * J * stride + 1, 2 * J + 1
    return n_Fc * n_grid * 12 * size + n_Fc * n_EI * 3 * size + n_EI * 2


def vplant_candidates(pcfg: Config, room: int = VPLANT_FLASH_BYTES) -> list[tuple[int, float]]:
    """(n_Fc, E_I factor) pairs whose tables fit `room` bytes, fewest nodes (cost a period) first: a
    real-time run on QEMU keeps up whatever their cost (host/link/qemu.py realtime_shift: a faster
    virtual clock when the core's worst case and the virtual actuator's period exceed the period)."""
    size = real_size(pcfg)
    pairs = [(n, f) for n in VPLANT_FC for f in VPLANT_EI_FACTORS if vplant_flash_bytes(pcfg, n, f, size) <= room]
    return sorted(pairs, key=lambda p: (p[0] * (2 * ei_grid(pcfg, p[1])[1] + 1), p[0]))


_ACCURATE: dict = {}      # the process's accurate virtual actuators, by (tables_key, accuracy)


def _accurate_core(cfg: Config, pcfg: Config, room: int) -> CoreTables:
    accuracy = cfg.firmware.vplant_accuracy
    key = (tables_key(pcfg), accuracy, room)
    if key not in _ACCURATE:
        candidates = vplant_candidates(pcfg, room)
        if not candidates:
            raise ConfigError(f"firmware.vplant_accuracy = {accuracy:g}: no virtual actuator fits the {room} bytes "
                              f"the QEMU image leaves it; allowed: 0 (firmware.accuracy)")
        try:
            _ACCURATE[key] = _choose_core_tables(pcfg, candidates, accuracy, budgets=False)
        except StudyNotMet as exc:
            n_Fc, n_EI, best = exc.best
            raise ConfigError(f"firmware.vplant_accuracy = {accuracy:g}: not met by a virtual actuator that fits "
                              f"the QEMU image's flash ({room} bytes left it, up to "
                              f"{max(n for n, _ in candidates)} Fc nodes; best {best:.3g} at {n_Fc} x {n_EI} nodes); "
                              f"allowed: >= {best:.2g}, or 0 (firmware.accuracy)") from None
    return _ACCURATE[key]


def build_vplant_tables(cfg: Config, room: int = VPLANT_FLASH_BYTES) -> VPlantTables:
    """The virtual actuator of cfg (a plant config: Config.with_plant); `room`: the flash bytes its
    tables may take (firmware.vplant_accuracy's choice only; render passes what the image leaves)."""
    require_fits(cfg)
    pcfg = _plant_cfg(cfg)
    if cfg.firmware.vplant_accuracy:
        core = _accurate_core(cfg, pcfg, room)
    else:
        core = choose_core_tables(pcfg) if not cfg.firmware.n_Fc else build_core_tables(pcfg, cfg.firmware.n_Fc)
    h, N = cfg.simulation.h, cfg.simulation.control_period
    q = 1.0 / (1.0 - h * cfg.a)
    return VPlantTables(core=core, sums=_sum_maps(cfg, core, q), q=q, qN=q ** N, g=h * cfg.b * q,
                        qsum=sum(q ** (N - k) for k in range(1, N + 1)), eps0=reference_strain(cfg, 0.0)[0])


class VirtualPlant:
    """numpy twin of hemsmc_vplant.c: one control period at a DAC code per call."""

    def __init__(self, t: VPlantTables):
        self.t = t
        c = t.core
        self.fc_index = np.repeat(np.arange(c.n_Fc), c.n_EI)
        self.offset = np.tile(c.ei_offsets, c.n_Fc) - c.grid_min
        self.state = PhaseFractions(c.init_plus.copy(), c.init_minus.copy())
        self.eps = t.eps0
        self.eps_mat = math.nan

    def period(self, code: int) -> tuple[float, float]:
        """Advance one control period at `code`; returns (eps, eps_mat) at its end."""
        c, t = self.t.core, self.t
        m = c.maps[self.fc_index, code + self.offset]
        s = t.sums[self.fc_index, code + self.offset]
        xp, xm = self.state.x_plus, self.state.x_minus
        E = float(c.dac_field[code])
        k = c.strain
        SA = float(np.dot(c.weight, s[:, 0] * xp + s[:, 1] * xm + s[:, 4]))
        SB = float(np.dot(c.weight, s[:, 2] * xp + s[:, 3] * xm + s[:, 5]))
        self.state = PhaseFractions(m[:, 0] * xp + m[:, 1] * xm + m[:, 4], m[:, 2] * xp + m[:, 3] * xm + m[:, 5])
        total = (k["K0"] + E * k["D0"]) * t.qsum + (k["KA"] + E * k["DA"]) * SA + (k["KB"] + E * k["DB"]) * SB
        self.eps = t.qN * self.eps + t.g * total
        self.eps_mat = strain_from_fractions(k, c.weight, self.state, E)
        return self.eps, self.eps_mat


def forward_error(cfg: Config, t: VPlantTables, codes) -> dict:
    """The virtual plant against the converged plant, both from their prepared states, one code per
    period: max |eps_mat| and |eps| differences relative to the converged plant's largest value."""
    model = plant_model(cfg)
    state = prepared_state(model, cfg)
    act = Actuator(cfg.a, cfg.b)
    h, N = cfg.simulation.h, cfg.simulation.control_period
    vp = VirtualPlant(t)
    eps = t.eps0
    err_mat = err_eps = scale_mat = scale_eps = 0.0
    for code in codes:
        E = float(t.core.dac_field[code])
        for _ in range(N):
            state = model.step(state, E, h)
            eps_mat = model.strain(state, E)
            eps = act.step(eps, eps_mat, h)
        v_eps, v_mat = vp.period(int(code))
        err_mat, scale_mat = max(err_mat, abs(v_mat - eps_mat)), max(scale_mat, abs(eps_mat))
        err_eps, scale_eps = max(err_eps, abs(v_eps - eps)), max(scale_eps, abs(eps))
    return dict(eps_mat=err_mat / scale_mat, eps=err_eps / scale_eps)
