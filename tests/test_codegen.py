"""The generator: determinism, lossless literals, structure of the C, and the C against numpy."""
import math
import re
import subprocess

import numpy as np
import pytest

from hemsmc.codegen import render
from hemsmc.codegen.config import ConfigError, dac_code_of, dac_field, dac_step
from hemsmc.codegen.science.control import Measurement, ReferenceController
from hemsmc.codegen.science.model import plant_model, prepared_state
from hemsmc.codegen.science.simulate import run
from hemsmc.codegen.tables import TableModel, choose_core_tables
from hemsmc.host.build import BuildError, build, warning_flags
from hemsmc.host.engines import NativeEngine
from hemsmc.host.link.session import TargetLost
from helpers import CASE1, CASE2, ROOT, load
from native import compile_driver, drive, generate_to, have
from tools import require_tool

DOUBLE = ("firmware.real=double",)
ROOT_CONFIGS = ROOT / "configs"


@pytest.fixture(scope="module")
def case1_double():
    return load(CASE1, *DOUBLE)


def strip_hash(text: str) -> str:
    return re.sub(r"[0-9a-f]{64}", "HASH", re.sub(r"HEMSMC_CONFIG_ID \{[^}]*\}", "ID", text))


def test_same_config_gives_byte_identical_files():
    cfg = load(CASE1)
    a, b = render.generate(cfg).files, render.generate(load(CASE1)).files
    assert a == b
    assert cfg.hash() in a["hemsmc_config.h"] and cfg.hash() in a["hemsmc_core.c"]


def test_a_change_of_m_changes_only_what_it_must():
    f8 = render.generate(load(CASE1, "firmware.n_Fc=8"), plant=False).files
    f9 = render.generate(load(CASE1, "firmware.n_Fc=8", "dac.bits=9"), plant=False).files
    assert strip_hash(f8["hemsmc_core.c"]) == strip_hash(f9["hemsmc_core.c"])
    assert strip_hash(f8["hemsmc_core.h"]) == strip_hash(f9["hemsmc_core.h"])
    macros = lambda text: dict(re.findall(r"#define (\w+) (\S+)", strip_hash(text)))  # noqa: E731
    m8, m9 = macros(f8["hemsmc_config.h"]), macros(f9["hemsmc_config.h"])
    changed = {k for k in m8 if m8[k] != m9.get(k)}
    # what depends on the DAC width: its codes, the search range in codes, the map grid in codes
    assert changed <= {"HEMSMC_DAC_BITS", "HEMSMC_DAC_CODES", "HEMSMC_DAC_TOP_CODE", "HEMSMC_CODE_LO",
                       "HEMSMC_CODE_HI", "HEMSMC_SAFE_CODE", "HEMSMC_START_CODE", "HEMSMC_MAX_TRIALS",
                       "HEMSMC_N_GRID", "HEMSMC_GRID_MIN", "HEMSMC_EI_STRIDE", "HEMSMC_PITCH", "HEMSMC_PITCH_BITS",
                       "HEMSMC_N_CELLS", "HEMSMC_ROW_STEP"}, changed
    assert {"HEMSMC_DAC_BITS", "HEMSMC_DAC_CODES", "HEMSMC_DAC_TOP_CODE", "HEMSMC_CODE_LO"} <= changed
    assert m8["HEMSMC_DAC_CODES"] == "256" and m9["HEMSMC_DAC_CODES"] == "512"
    assert m8["HEMSMC_DAC_TOP_CODE"] == "255" and m9["HEMSMC_DAC_TOP_CODE"] == "511"


def _array_literals(text: str, name: str) -> list[str]:
    body = re.search(rf"{name}\[[^\]]*\] = \{{(.*?)\}};", text, re.S).group(1)
    return [tok for tok in re.split(r"[,\s]+", body) if tok]


@pytest.mark.parametrize("real", ["float", "double"])
def test_literals_are_lossless(real):
    cfg = load(CASE1, f"firmware.real={real}", "firmware.n_Fc=8")
    gen = render.generate(cfg, plant=False)
    t = gen.tables
    text = gen.files["hemsmc_tables.h"]
    for name, values in (("hemsmc_maps", t.core_maps), ("hemsmc_consts", t.core_consts),
                         ("hemsmc_init_plus", t.core_init[0])):
        lits = _array_literals(text, name)
        values = np.asarray(values).ravel()
        assert len(lits) == values.size
        if real == "float":
            assert all(lit.endswith("f") for lit in lits)
            parsed = np.array([np.float32(float(lit[:-1])) for lit in lits], dtype=np.float32)
            assert np.array_equal(parsed.view(np.uint32), render.to_float32(values).view(np.uint32))
        else:
            parsed = np.array([float(lit) for lit in lits])
            assert np.array_equal(parsed.view(np.uint64), values.view(np.uint64))
    # weighted fractions far below 1e-7 survive (a %f format would zero them)
    init = t.core_init[0]
    assert 0 < init[init > 0].min() < 1e-8
    assert all(float(x.rstrip("f")) > 0 for x, v in zip(_array_literals(text, "hemsmc_init_plus"), init) if v > 0)


def test_c_float_literals_parse_as_c():
    assert render.c_float(1.0) == "1.0f" and render.c_float(2e6) == "2000000.0f"
    assert render.c_float(1.5e-30).endswith("e-30f")
    with pytest.raises(ValueError):
        render.c_float(float("nan"))


def test_tables_match_the_hem_model():
    """The period maps reproduce control_period implicit Euler steps of the HEM on the core's nodes at
    the grid codes; a code between two grid points blends their results by its fraction of the cell."""
    cfg = load(CASE1, "firmware.n_Fc=8")
    t = choose_core_tables(cfg)
    assert t.pitch == 4 and (t.code_hi - t.code_lo) % t.pitch == 0
    model = TableModel(t)
    from hemsmc.codegen.science.inverse import HemPeriod
    from hemsmc.codegen.science.model import HemModel
    from hemsmc.codegen.tables import core_nodes
    nodes, _ = core_nodes(cfg, 8)
    hem = HemPeriod(HemModel(cfg.material, nodes), cfg)
    s1, s2 = model.initial_state(), hem.initial_state()
    np.testing.assert_allclose(model.fractions(s1).x_plus, s2.x_plus, rtol=1e-15, atol=0)
    for code in (t.code_lo, 148, 200, t.code_hi):
        s1, s2 = model.advance(s1, code), hem.advance(s2, code)
        np.testing.assert_allclose(model.fractions(s1).x_plus, s2.x_plus, rtol=0, atol=1e-14)
        assert model.strain(s1, t.field_of(code)) == pytest.approx(hem.strain(s2, t.field_of(code)), rel=1e-12)
    lo, hi, mid = (model.fractions(model.advance(s1, c)) for c in (200, 204, 201))
    np.testing.assert_allclose(mid.x_plus, lo.x_plus + 0.25 * (hi.x_plus - lo.x_plus), rtol=0, atol=1e-14)
    exact = hem.advance(s2, 201)
    assert np.max(np.abs(mid.x_plus - exact.x_plus)) < 0.05


def _compile_core(cfg, out, cc, extra=()):
    generate_to(cfg, out, plant=False)
    obj = out / "core.o"
    cmd = [cc, *warning_flags(cfg.firmware.real), *extra, "-O2", "-c", str(out / "hemsmc_core.c"), "-o", str(obj)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    return obj


def _symbols(nm, obj):
    out = subprocess.run([nm, str(obj)], capture_output=True, text=True, check=True).stdout
    defined = {line.split()[-1] for line in out.splitlines() if re.search(r" [TDRB] ", line)}
    undefined = {line.split()[-1] for line in out.splitlines() if re.search(r" U ", line)}
    return defined, undefined


@pytest.mark.parametrize("real", ["float", "double"])
def test_core_object_is_prefixed_and_self_contained(tmp_path, real):
    require_tool("cc")
    cfg = load(CASE1, f"firmware.real={real}", "firmware.n_Fc=8")
    obj = _compile_core(cfg, tmp_path, "cc")
    defined, undefined = _symbols("nm", obj)
    assert defined and all(s.startswith("hemsmc_") for s in defined), defined
    forbidden = {"malloc", "calloc", "realloc", "free", "printf", "fprintf", "puts", "fopen", "exp", "expf"}
    assert not (undefined & forbidden), undefined
    if have("clang"):
        _compile_core(cfg, tmp_path / "clang", "clang")


def test_float_core_is_free_of_double_maths_on_the_m4(tmp_path):
    require_tool("arm-none-eabi-gcc")
    arch = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
    found = {}
    for real in ("float", "double"):
        cfg = load(CASE1, f"firmware.real={real}", "firmware.n_Fc=8")
        obj = _compile_core(cfg, tmp_path / real, "arm-none-eabi-gcc", arch)
        _, undefined = _symbols("arm-none-eabi-nm", obj)
        found[real] = {s for s in undefined if s.startswith("__aeabi_d")}
    assert found["float"] == set()
    assert found["double"], "the check must see double helpers in the double build"
    text = render.generate(load(CASE1, "firmware.n_Fc=8"), plant=False).files
    assert "typedef float hemsmc_real;" in text["hemsmc_config.h"]
    assert "#define HEMSMC_REAL_SIZE 4" in text["hemsmc_config.h"]
    assert "hemsmc_real_size_check[sizeof(hemsmc_real) == HEMSMC_REAL_SIZE ? 1 : -1]" in text["hemsmc_core.h"]
    # the check bites: the float header with a double real type does not compile
    bad = tmp_path / "bad"
    generate_to(load(CASE1, "firmware.n_Fc=8"), bad, plant=False)
    cfg_h = bad / "hemsmc_config.h"
    cfg_h.write_text(cfg_h.read_text().replace("typedef float hemsmc_real;", "typedef double hemsmc_real;"))
    proc = subprocess.run(["arm-none-eabi-gcc", *arch, "-std=c99", "-c", str(bad / "hemsmc_core.c"), "-o",
                           str(bad / "x.o")], capture_output=True, text=True)
    assert proc.returncode != 0 and "hemsmc_real_size_check" in proc.stderr


def test_double_forward_matches_numpy(tmp_path, case1_double):
    exe = compile_driver(case1_double, tmp_path)
    rng = np.random.default_rng(5)
    fields = np.concatenate([1e6 * (1 - np.cos(2 * np.pi * 10 * 1e-4 * np.arange(600))),
                             rng.uniform(-2e6, 2e6, 200)])
    got = np.array(drive(exe, [f"plant {E!r}" for E in map(float, fields)]), dtype=float)
    model = plant_model(case1_double)
    expect, _ = model.forward(fields, case1_double.simulation.h, prepared_state(model, case1_double))
    np.testing.assert_allclose(got, expect, rtol=1e-12, atol=0)
    # the core's own model against its numpy twin, on DAC codes
    t = choose_core_tables(case1_double)
    codes = rng.integers(t.code_lo, t.code_hi + 1, 300)
    got = np.array(drive(exe, [f"core {c}" for c in codes]), dtype=float)
    twin, expect = TableModel(t), []
    state = twin.initial_state()
    for c in codes:
        state, eps = twin.advance_eps(state, int(c))
        expect.append(eps)
    np.testing.assert_allclose(got, expect, rtol=1e-12, atol=0)


@pytest.mark.parametrize("law, bits, window", [("paper", 8, 0), ("discrete", 8, 0), ("discrete", 12, 0),
                                               ("discrete", 12, 1), ("paper", 8, 3)])
def test_double_inverse_picks_the_same_code(tmp_path, law, bits, window):
    """The C search against its numpy twin, code for code and pass for pass: random measurements
    make it walk far and near from the last committed code (inside a search window: to its ends);
    uncommitted updates must not move it."""
    cfg = load(CASE1, *DOUBLE, f"controller.law={law}", f"dac.bits={bits}", f"firmware.search_window={window}")
    exe = compile_driver(cfg, tmp_path)
    tables = choose_core_tables(cfg)
    twin = ReferenceController(cfg, TableModel(tables))
    rng = np.random.default_rng(7)
    lines, expect = [], []
    for k in range(120):
        m = Measurement(k * 1e-3, float(rng.uniform(2e-4, 4e-4)), float(rng.uniform(2e-4, 4e-4)),
                        float(rng.uniform(-6e-3, 6e-3)))
        commit = bool(k % 3)
        lines.append(f"update {m.eps!r} {m.eps_ref!r} {m.eps_ref_dot!r} {int(commit)}")
        expect.append(twin.update(m, commit))
    blended = 0
    for line, r in zip(drive(exe, lines), expect):
        code, field, u, s, est, ev = line.split()
        assert int(code) == r.code and int(ev) == r.evaluations
        assert float(u) == pytest.approx(r.u, rel=1e-12) and float(est) == pytest.approx(r.eps_mat_est, rel=1e-12)
        assert float(field) == dac_field(cfg, int(code))           # the core's field of a code is the config's
        assert 1 <= int(ev) <= tables.max_trials
        blended += (int(code) - tables.code_lo) % tables.pitch != 0
    # codes between grid points were exercised (inside a window of one, random targets reach its ends)
    assert blended > 0 or tables.pitch == 1 or window == 1
    if window:
        assert tables.max_trials == {1: 2, 3: 4}[window]
        assert max(int(line.split()[5]) for line in drive(exe, lines)) == tables.max_trials   # the bound is met


def test_a_search_window_bounds_the_move_and_the_passes():
    """firmware.search_window = W map spacings: W grid points where the maps are map_spacing apart, more
    where the E_I stride makes them finer (here 4 codes apart against a spacing of 8: 2 W). From every
    start cell, for targets across and beyond the range, the twin's search keeps the code nearest the
    target among the codes within that many grid points of the grid point nearest the start, in at
    most max_trials passes, the exact worst case (1 grid point: 2 passes, 2: 3, 4: 5; the whole
    range: 2 log2(cells) + 3)."""
    from hemsmc.codegen.tables import search_window_bound
    assert [search_window_bound(32, w) for w in (1, 2, 3, 4, 8)] == [2, 3, 4, 5, 7]
    cfg = load(CASE1, "firmware.n_Fc=4", "firmware.search_window=0")
    for W in (1, 2, 5):
        t = choose_core_tables(load(CASE1, "firmware.n_Fc=4", "firmware.map_spacing=125000",
                                    f"firmware.search_window={W}"))
        assert t.pitch * t.step == 62500.0 and t.window == 2 * W       # maps every 4 codes, a spacing of 8
        window = t.window
        twin = TableModel(t)
        state = twin.initial_state()
        codes = np.arange(t.code_lo, t.code_hi + 1)
        table = np.array([twin.advance_eps(state, int(c))[1] for c in codes])
        targets = np.concatenate([[table[0] - 1e-4, table[-1] + 1e-4],
                                  np.random.default_rng(1).uniform(table[0], table[-1], 12)])
        worst = 0
        for start in range(t.code_lo, t.code_hi + 1, t.pitch // 2):
            k0 = (start - t.code_lo) // t.pitch
            k0 += 2 * ((start - t.code_lo) % t.pitch) >= t.pitch and k0 < t.n_cells   # the nearest grid point
            lo = max(0, k0 - window) * t.pitch
            hi = min(t.n_cells, k0 + window) * t.pitch
            for target in targets:
                res = twin.solve(state, float(target), start)
                worst = max(worst, res.evaluations)
                assert lo <= res.code - t.code_lo <= hi
                near = np.min(np.abs(table[lo:hi + 1] - target))
                assert abs(table[res.code - t.code_lo] - target) == pytest.approx(near, rel=1e-9, abs=1e-15)
        assert worst == t.max_trials == search_window_bound(t.n_cells, window)
    assert choose_core_tables(cfg).max_trials == 2 * math.ceil(math.log2(choose_core_tables(cfg).n_cells)) + 3


def test_search_finds_the_nearest_code_within_its_bound():
    """From every start cell, for targets across and beyond the range: the code the twin's search
    keeps is the nearest of all codes of the range, in at most max_trials passes."""
    cfg = load(CASE1, "firmware.n_Fc=4", "firmware.search_window=0")
    t = choose_core_tables(cfg)
    twin = TableModel(t)
    state = twin.initial_state()
    codes = np.arange(t.code_lo, t.code_hi + 1)
    table = np.array([twin.advance_eps(state, int(c))[1] for c in codes])
    assert np.all(np.diff(table) > 0)
    targets = np.concatenate([[table[0] - 1e-4, table[-1] + 1e-4],
                              np.random.default_rng(1).uniform(table[0], table[-1], 12)])
    for start in range(t.code_lo, t.code_hi + 1, t.pitch):
        for target in targets:
            res = twin.solve(state, float(target), start)
            assert res.evaluations <= t.max_trials
            assert abs(table[res.code - t.code_lo] - target) == pytest.approx(np.min(np.abs(table - target)),
                                                                              rel=1e-9, abs=1e-15)
            assert res.eps_mat == pytest.approx(table[res.code - t.code_lo], rel=1e-12)


@pytest.mark.parametrize("bits, mapping", [(8, "reference"), (12, "reference"), (8, "endpoints")])
def test_dac_codes_agree_across_core_plant_and_simulation(bits, mapping):
    """An m-bit DAC: codes 0 .. 2^m - 1 in the core's header, the host plant's field table and the
    config; the safe code and the field of every code are the same in all three."""
    cfg = load(CASE1, f"dac.bits={bits}", f"dac.mapping={mapping}", "firmware.n_Fc=4")
    files = render.generate(cfg).files
    macros = dict(re.findall(r"#define (\w+) (\S+)", files["hemsmc_config.h"]))
    top = 2 ** bits - 1
    assert int(macros["HEMSMC_DAC_CODES"]) == top + 1 and int(macros["HEMSMC_DAC_TOP_CODE"]) == top
    assert int(macros["HEMSMC_SAFE_CODE"]) == dac_code_of(cfg, cfg.link.safe_field)
    assert 0 <= int(macros["HEMSMC_CODE_LO"]) < int(macros["HEMSMC_CODE_HI"]) <= top
    plant = [float(x) for x in _array_literals(files["hemsmc_plant.c"], "plant_dac_field")]
    assert len(plant) == top + 1
    np.testing.assert_array_equal(plant, dac_field(cfg, np.arange(top + 1)))
    step = float(re.search(r"HEMSMC_DAC_STEP = ([^;f]+)f?;", files["hemsmc_tables.h"]).group(1))
    field_min = float(re.search(r"HEMSMC_FIELD_MIN = ([^;f]+)f?;", files["hemsmc_tables.h"]).group(1))
    assert field_min == cfg.dac.field_min and step == pytest.approx(dac_step(cfg), rel=1e-7)
    span = cfg.dac.field_max - cfg.dac.field_min
    assert dac_field(cfg, top) == pytest.approx(cfg.dac.field_max - (span / 2 ** bits if mapping == "reference" else 0))


def test_m12_fits_the_budgets(tmp_path):
    """m = 12: the core's tables within 768 KiB of flash, its workspace within 96 KiB of RAM less the stack."""
    cfg = load(ROOT_CONFIGS / "sampled12_case1.toml")
    t = choose_core_tables(cfg)
    assert t.flash_bytes(4) <= cfg.firmware.flash_budget <= 768 * 1024
    assert t.ram_bytes(4) <= cfg.firmware.ram_budget <= 96 * 1024 - 16 * 1024
    # (the mps2-an386 image also carries the virtual plant, which tabulates every code: not the core's budget)


def test_an_odd_e_i_stride_beyond_the_budget_takes_the_pitched_one():
    """The densities identify fits for plant_case1_stack (docs/fit.md): sigma_I = 286,002 V/m gives an E_I
    stride of 73 codes, odd, so the first pair meeting firmware.accuracy (8 x 33) maps every code:
    844,962 bytes over the 786,432 of the budget. The same pair on the stride rounded to 72 (maps every
    8 codes) meets the accuracy in 107,682 bytes; configs whose first meeting fits are not touched."""
    from hemsmc.codegen.tables import ei_grid
    cfg = load(ROOT_CONFIGS / "sampled12_case1.toml", "densities.Fc_median=143887.8", "densities.sigma_c=0.2098634",
               "densities.sigma_I=286001.5", "material.eps_R=[3.93544e-4, 3.93544e-4, -1.69704e-4]",
               "material.d=[3.72667e-10, -3.72667e-10, 0.0]")
    assert ei_grid(cfg, 1) == (73, 16) and ei_grid(cfg, 1, pitched=True) == (72, 16)
    assert ei_grid(cfg, 2, pitched=True)[0] == 144 and ei_grid(load(ROOT_CONFIGS / "sampled12_case1.toml"), 1,
                                                                  pitched=True)[0] == 64
    t = choose_core_tables(cfg)
    assert (t.n_Fc, t.n_EI, t.stride, t.pitch) == (8, 33, 72, 8)
    assert t.forward_error <= cfg.firmware.accuracy and t.flash_bytes(4) <= cfg.firmware.flash_budget
    assert t.study[-1] == (8, 33, t.forward_error)


def test_a_search_window_starts_where_the_whole_range_would():
    """The first update's code (HEMSMC_START_CODE, where the poled model meets eps_d(0)) is found over the
    whole search range whatever firmware.search_window: fast16_case1 (W = 1, maps every 1,024 codes)
    starts at the unbounded search's code, not within one grid point of the range's bottom (which its
    first periods then climbed a cell at a time)."""
    bounded = choose_core_tables(load(ROOT_CONFIGS / "fast16_case1.toml"))
    whole = choose_core_tables(load(ROOT_CONFIGS / "fast16_case1.toml", "firmware.search_window=0"))
    assert bounded.window == 1 and whole.window == 0
    assert bounded.start_code == whole.start_code > bounded.code_lo + 2 * bounded.pitch


def test_core_rejects_bad_input(tmp_path, case1_double):
    exe = compile_driver(case1_double, tmp_path)
    out = drive(exe, ["update nan 3e-4 0 1", "update 3e-4 inf 0 1", "update 0.5 3e-4 0 1",
                      "update 3e-4 3e-4 1e9 1", "update 3e-4 3e-4 0 1"])
    assert out[:4] == ["rejected"] * 4 and out[4] != "rejected"


def _twin_run(cfg, scheme):
    rows = []
    run(cfg, ReferenceController(cfg, TableModel(choose_core_tables(cfg))), rows.append, scheme=scheme)
    return np.array([r["eps"] for r in rows]), np.array([r["dac_code"] for r in rows])


def _native_run(cfg, scheme, tmp_path):
    rows = []
    NativeEngine(tmp_path / "cache").execute(cfg, scheme, rows.append)
    return np.array([r["eps"] for r in rows]), np.array([r["dac_code"] for r in rows])


@pytest.mark.parametrize("scheme, law", [("paper", "paper"), ("sampled", "discrete")])
def test_double_closed_loop_matches_numpy(tmp_path, scheme, law):
    require_tool("cc")
    cfg = load(CASE1, *DOUBLE, f"controller.law={law}")
    eps_c, codes_c = _native_run(cfg, scheme, tmp_path)
    eps_p, codes_p = _twin_run(cfg, scheme)
    assert eps_c.size == eps_p.size == 5000
    np.testing.assert_array_equal(codes_c, codes_p)
    assert np.max(np.abs(eps_c - eps_p)) <= 1e-9


def test_float_against_double(tmp_path):
    require_tool("cc")
    from hemsmc.host.log import compute_metrics
    runs = {}
    for real in ("float", "double"):
        cfg = load(CASE2, f"firmware.real={real}", "controller.law=discrete")
        rows = []
        NativeEngine(tmp_path / "cache").execute(cfg, "sampled", rows.append)
        log = {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}
        runs[real] = compute_metrics(cfg, log, None, 0.0, "native", "sampled")
    for key in ("max_rel_err_settled", "rms_rel_err", "max_abs_inv_err_settled"):
        assert runs["float"][key] == pytest.approx(runs["double"][key], rel=0.10), key
    # forward of the core's model: float within 1e-5 relative of double
    exes = {real: compile_driver(load(CASE1, f"firmware.real={real}"), tmp_path / real) for real in ("float", "double")}
    t = choose_core_tables(load(CASE1))
    codes = [str(c) for c in np.random.default_rng(2).integers(t.code_lo, t.code_hi + 1, 200)]
    f, d = (np.array(drive(exes[r], [f"core {c}" for c in codes]), dtype=float) for r in ("float", "double"))
    np.testing.assert_allclose(f, d, rtol=1e-5)


def test_build_cache_key_covers_the_generator(tmp_path, monkeypatch):
    """A change in how the tables are computed (codegen/**/*.py) gives another build directory."""
    from hemsmc.host import build as build_mod
    names = {p.name for p in build_mod.build_inputs()}
    assert {"tables.py", "render.py", "model.py", "hemsmc_core.c.j2", "main.c", "boards.py", "netduinoplus2.toml"} <= names
    before = build_mod._sources_digest()
    tables_py = render.TEMPLATES.parent / "tables.py"
    original = type(tables_py).read_bytes
    monkeypatch.setattr(type(tables_py), "read_bytes",
                        lambda self: original(self) + (b"#" if self.name == "tables.py" else b""))
    assert build_mod._sources_digest() != before


def test_missing_compiler_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "no-such-cc")
    with pytest.raises(BuildError, match="no compiler 'no-such-cc'"):
        build(load(CASE1), "host", tmp_path)


def test_failed_compile_keeps_the_output(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "false")
    with pytest.raises(BuildError, match="compile failed"):
        build(load(CASE1), "host", tmp_path)


def test_native_crash_keeps_the_partial_log(tmp_path, monkeypatch):
    """The native process dies mid-run: a clear error, every row so far on disk."""
    require_tool("cc")
    from hemsmc.host import engines
    from hemsmc.host.log import read_log
    from hemsmc.host.run import run_to_dir
    cfg = load(CASE1, "link.timeout=0.2", "link.retries=0")
    real = build(cfg, "sim", tmp_path / "cache").command()
    wrapper = tmp_path / "dies.sh"
    # the target dies after about 60 frames of input
    wrapper.write_text(f"#!/bin/sh\ndd bs=1 count=3000 2>/dev/null | {' '.join(real)}\nexit 3\n")
    wrapper.chmod(0o755)
    monkeypatch.setattr(engines.NativeEngine, "command", lambda self, cfg: [str(wrapper)])
    with pytest.raises(TargetLost, match="exited with status 3|no answer"):
        run_to_dir(cfg, engines.NativeEngine(), tmp_path / "run", "sampled")
    log = read_log(tmp_path / "run" / "log.csv")
    assert 100 <= log["t"].size < 5000 and log["t"].size % 10 == 0


def test_the_generated_core_links_into_a_cxx_program_and_says_what_made_it(tmp_path):
    """The generated C as a library: its headers' extern "C" guards let a C++ program link it (a guard
    missing: a mangled, undefined name); HEMSMC_GENERATOR_VERSION and the config hash are in it and in
    every file's first comment."""
    import hemsmc
    from native import HERE, generate_to
    require_tool("cc")
    require_tool("c++")
    cfg = load(CASE1, "firmware.n_Fc=8")
    generate_to(cfg, tmp_path)
    objs = []
    for src in ("hemsmc_core.c", "hemsmc_plant.c"):
        obj = tmp_path / (src[:-2] + ".o")
        subprocess.run(["cc", "-std=c99", "-O2", "-c", str(tmp_path / src), "-o", str(obj)], check=True)
        objs.append(str(obj))
    exe = tmp_path / "cxx_user"
    proc = subprocess.run(["c++", "-std=c++11", "-Wall", "-Wextra", "-Werror", "-O2", f"-I{tmp_path}",
                           str(HERE / "c" / "cxx_user.cpp"), *objs, "-lm", "-o", str(exe)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    version, config_hash, status, code, field = subprocess.run([str(exe)], capture_output=True, text=True,
                                                               check=True).stdout.split()
    assert version == hemsmc.__version__ and config_hash == cfg.hash() and status == "0"
    assert float(field) == pytest.approx(float(dac_field(cfg, int(code))), rel=1e-6)
    for name in ("hemsmc_core.h", "hemsmc_core.c", "hemsmc_tables.h", "hemsmc_config.h"):
        assert f"Generated by hemsmc {hemsmc.__version__} from config {cfg.hash()}" in (tmp_path / name).read_text()


def test_a_prefix_puts_two_configs_cores_in_one_image(tmp_path):
    """generate --prefix: two configs' cores (float m = 8 and double m = 10) under left_ and right_,
    both headers in one translation unit (-pedantic -Werror: no macro or type defined twice), linked
    into one image that exports no hemsmc_ name; each core's code for the same input is the
    unprefixed core's, and its text is the unprefixed text with the names replaced."""
    from hemsmc.host.cli import main as cli_main
    from native import HERE
    require_tool("cc")
    require_tool("c++")
    require_tool("nm")
    configs = {"left": [], "right": ["dac.bits=10", "firmware.real=double", "firmware.n_Fc=6"]}
    objs, expected = [], {}
    for name, sets in configs.items():
        cfg = load(CASE1, "firmware.n_Fc=8", *sets)
        plain = tmp_path / f"{name}_plain"
        generate_to(cfg, plain)
        exe = plain / "cxx_user"
        subprocess.run(["c++", "-std=c++11", "-O2", f"-I{plain}", str(HERE / "c" / "cxx_user.cpp"),
                        str(plain / "hemsmc_core.c"), str(plain / "hemsmc_plant.c"), "-lm", "-o", str(exe)],
                       check=True, capture_output=True)
        _, h, status, code, _ = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
        expected[name] = (h, status, code)
        out = tmp_path / name
        args = ["generate", "--config", str(CASE1), "--set", "firmware.n_Fc=8", "--out", str(out), "--prefix", name]
        for s in sets:
            args += ["--set", s]
        assert cli_main(args) == 0
        assert (out / f"{name}_report.json").exists() and not any(out.glob("hemsmc_*"))
        for f in ("core.c", "core.h", "tables.h", "config.h"):
            text = (out / f"{name}_{f}").read_text()
            assert "hemsmc_" not in text and "HEMSMC_" not in text, f
            assert text == re.sub(r"\bhemsmc_", f"{name}_", re.sub(r"\bHEMSMC_", f"{name.upper()}_",
                                                                    (plain / f"hemsmc_{f}").read_text())), f
        obj = tmp_path / f"{name}_core.o"
        subprocess.run(["cc", *warning_flags(cfg.firmware.real), "-O2", "-c", str(out / f"{name}_core.c"), "-o",
                        str(obj)], check=True)
        objs.append(str(obj))
    exe = tmp_path / "two_cores"
    proc = subprocess.run(["cc", *warning_flags("double"), "-O2", f"-I{tmp_path / 'left'}", f"-I{tmp_path / 'right'}",
                           str(HERE / "c" / "two_cores.c"), *objs, "-lm", "-o", str(exe)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    symbols = subprocess.run(["nm", "-g", "--defined-only", str(exe)], capture_output=True, text=True, check=True).stdout
    assert "left_update" in symbols and "right_update" in symbols and "hemsmc_" not in symbols
    lines = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.splitlines()
    assert [tuple(line.split()) for line in lines] == [expected["left"], expected["right"]]


def test_a_prefix_that_is_not_a_c_identifier_is_refused_in_one_line(tmp_path, capsys):
    from hemsmc.host.cli import main as cli_main
    for bad in ("2core", "Core", "a-b", "x" * 25):
        assert cli_main(["generate", "--config", str(CASE1), "--out", str(tmp_path / "g"), "--prefix", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--prefix" in err[0] and "1-24 characters" in err[0]
    assert cli_main(["generate", "--config", str(CASE1), "--out", str(tmp_path / "t"), "--prefix", "left",
                     "--target", "mps2-an386"]) == 2
    assert "--target" in capsys.readouterr().err
    assert not (tmp_path / "g").exists() and not (tmp_path / "t").exists()


def test_tables_are_shared_by_configs_that_differ_only_in_what_they_do_not_read():
    """choose_core_tables is cached by tables_key: configs that differ in the actuator (a, b), the run's
    length, the plant or the reference past eps_d(0) share the tables, and computing them afresh gives
    the same arrays; a key the tables read gives another key."""
    import dataclasses
    from hemsmc.codegen.tables import _choose_core_tables, tables_key
    sampled1 = ROOT / "configs" / "sampled_case1.toml"
    base = load(sampled1)
    t = choose_core_tables(base)
    for ov in ("actuator.damping=2500.0", "simulation.steps=770", "plant.noise_sigma=1e-7",
               "reference.amplitude=5e-5", "controller.lam=12.0"):
        cfg = load(sampled1, ov)
        assert tables_key(cfg) == tables_key(base), ov
        shared, fresh = choose_core_tables(cfg), _choose_core_tables(cfg)
        assert shared.law == fresh.law
        for f in dataclasses.fields(fresh):
            a, b = getattr(shared, f.name), getattr(fresh, f.name)
            assert (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), (ov, f.name)
        assert np.shares_memory(shared.maps, t.maps), ov              # the cached study, not a new one
    for ov in ("inverse.Fc_median_error=0.01", "simulation.h=5e-5", "link.safe_field=1e5", "reference.offset=2.9e-4",
               "poling.cycles=3", "firmware.accuracy=2e-3", "dac.bits=9", "material.tau=0.08"):
        assert tables_key(load(sampled1, ov)) != tables_key(base), ov


def test_a_16_bit_dac_at_25_khz_fits_its_budget_and_tracks_at_its_floor(tmp_path):
    """fast16_case1 (m = 16 at 25 kHz, the search bounded to two passes): the core's tables within
    firmware.flash_budget; the generated float core against the converged plant lands within 1.3 times
    the floor (half a DAC level + half a period of reference motion); the QEMU image cannot hold a virtual actuator of 2^15 codes (a map for
    every code): it is built without one (hil --qemu steps the host's plant), and a real-time run on it
    is refused in one line before anything is written."""
    from hemsmc.codegen.vplant import build_vplant_tables
    from hemsmc.host.experiment import predicted_floor
    from hemsmc.host.run import run_to_dir
    from hemsmc.host.stream.run import run_stream
    require_tool("cc")
    require_tool("arm-none-eabi-gcc")
    cfg = load(ROOT / "configs" / "fast16_case1.toml")
    t = choose_core_tables(cfg)
    assert cfg.dac.bits == 16 and t.flash_bytes(4) <= cfg.firmware.flash_budget
    assert cfg.simulation.h * cfg.simulation.control_period == pytest.approx(40e-6) and t.max_trials == 2
    m = run_to_dir(cfg, NativeEngine(tmp_path / "cache"), tmp_path / "run", "sampled", figures=False)
    assert m["max_abs_err_settled"] <= 1.3 * predicted_floor(cfg)
    with pytest.raises(ConfigError, match=r"dac.bits = 16: the QEMU image's virtual actuator .* allowed: <= 8192"):
        build_vplant_tables(cfg)
    image = build(cfg, "mps2-an386", tmp_path / "cache")
    assert image.binary.exists() and not (image.directory / "gen" / "hemsmc_vplant.c").exists()
    with pytest.raises(ConfigError, match=r"dac.bits = 16: .* hil --qemu runs without it"):
        run_stream(cfg, tmp_path / "rt", "qemu", cache=tmp_path / "cache", figures=False, progress=False)
    assert not (tmp_path / "rt").exists()
