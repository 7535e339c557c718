"""The output between updates (dac.shape, dac.substeps): the ramp's codes, the configs it refuses,
every law's ramp in the C core against its numpy twin code for code, and what the ramp buys on the
ideal plant (codegen/science/output.py)."""
import numpy as np
import pytest

from hemsmc.codegen.config import ConfigError
from hemsmc.codegen.science.control import LawParams, ReferenceController
from hemsmc.codegen.science.output import period_codes, ramp_code, step_codes
from hemsmc.codegen.science.simulate import run
from hemsmc.codegen.tables import TableModel, choose_core_tables
from hemsmc.host.engines import NativeEngine
from helpers import CASE1, ROOT, load
from tools import require_tool

RAMP = ('dac.shape="ramp"', "dac.substeps=5")
FAST12 = ROOT / "configs" / "fast12_case1.toml"


def test_a_ramp_walks_from_the_held_code_to_the_new_one_rounded_to_the_nearest():
    rng = np.random.default_rng(4)
    for _ in range(500):
        a, b, n = int(rng.integers(0, 65536)), int(rng.integers(0, 65536)), int(rng.integers(1, 12))
        codes = [ramp_code(a, b, j, n) for j in range(1, n + 1)]
        assert codes[-1] == b
        assert all(abs(c - (a + j * (b - a) / n)) <= 0.5 for j, c in zip(range(1, n + 1), codes))
        assert codes == sorted(codes, reverse=b < a)
        # halves go away from the start, the same both ways
        assert [ramp_code(a, b, j, n) - a for j in range(1, n + 1)] == \
            [-(ramp_code(-a + 70000, -b + 70000, j, n) - (-a + 70000)) for j in range(1, n + 1)]


def test_the_codes_of_a_run_chain_each_period_from_the_last():
    cfg = load(FAST12, *RAMP)
    codes = [100, 140, 90, 90, 130]
    chained, last = [], None
    for c in codes:
        chained += period_codes(cfg, last, c)
        last = c
    np.testing.assert_array_equal(step_codes(cfg, codes), chained)
    assert chained[:5] == [100] * 5                     # the first period is held
    assert chained[5:10] == [108, 116, 124, 132, 140]   # one plant step a substep here
    np.testing.assert_array_equal(step_codes(cfg, codes[2:], before=140), chained[10:])
    held = load(FAST12)
    np.testing.assert_array_equal(step_codes(held, codes), np.repeat(codes, 5))


def test_a_held_output_keeps_the_hash_and_bad_ramps_are_refused_in_one_line():
    assert load(FAST12, 'dac.shape="hold"', "dac.substeps=1").hash() == load(FAST12).hash()
    assert load(FAST12, *RAMP).hash() != load(FAST12).hash()
    with pytest.raises(ConfigError, match=r"^dac.substeps = 3: must divide simulation.control_period \(5\)"):
        load(FAST12, 'dac.shape="ramp"', "dac.substeps=3")
    with pytest.raises(ConfigError, match=r"^controller.law = \"paper\": .*dac.shape = \"ramp\""):
        load(FAST12, *RAMP, "controller.law=paper")
    with pytest.raises(ConfigError, match=r"^simulation.scheme = \"paper\""):
        load(FAST12, *RAMP, "simulation.scheme=paper")
    with pytest.raises(ConfigError, match=r"^dac.shape = 'saw': must be one of 'hold', 'ramp'"):
        load(FAST12, 'dac.shape="saw"')


def test_the_ramps_gain_sums_its_substeps_and_the_hold_is_its_limit():
    p = LawParams.from_config(load(FAST12, *RAMP))
    assert p.ramp == 5 and p.lead == pytest.approx(0.9 * p.period - 1 / p.a)
    assert 0 < p.ramp_gain < p.gain
    one = LawParams.from_config(load(FAST12, 'dac.shape="ramp"', "dac.substeps=1"))
    assert one.ramp == 0 and one.ramp_gain == one.gain and one.lead == 0.5 * one.period


@pytest.mark.parametrize("law, gains", [("discrete", ()), ("pi", ("controller.ki=2000", "controller.kp=0.2")),
                                        ("feedforward", ()), ("pi_feedforward", ("controller.ki=300",))])
def test_every_law_ramps_natively_as_its_numpy_twin(tmp_path, law, gains):
    """The double core and its numpy twin, with the native plant stepping the ramp's codes against the
    numpy plant: the same code at every plant step."""
    require_tool("cc")
    cfg = load(FAST12, *RAMP, "firmware.real=double", f"controller.law={law}", "simulation.steps=3000", *gains)
    native, twin = [], []
    NativeEngine(tmp_path / "cache").execute(cfg, "sampled", native.append)
    run(cfg, ReferenceController(cfg, TableModel(choose_core_tables(cfg))), twin.append, scheme="sampled")
    codes = np.array([r["dac_code"] for r in native])
    np.testing.assert_array_equal(codes, [r["dac_code"] for r in twin])
    assert max(abs(a["eps"] - b["eps"]) for a, b in zip(native, twin)) <= 1e-9
    inside = codes.reshape(-1, 5)
    assert (inside[1:, :-1] != inside[1:, -1:]).any()     # the output moved inside periods


def test_a_ramp_takes_the_100_hz_sine_below_the_held_outputs_floor(tmp_path):
    """fast12_case1 at 100 Hz, discrete law: held, the settled rms error sits on the hold's sawtooth
    (omega T / (2 sqrt 24) of the range, 0.64 %); ramped over 5 substeps, below 0.15 of it (0.054 % measured)."""
    require_tool("cc")
    rms = {}
    for shape in ((), RAMP):
        cfg = load(FAST12, "reference.frequency=100", "simulation.steps=15000", "simulation.settle_time=0.1", *shape)
        _, cols = NativeEngine(tmp_path / "cache").columns(cfg, "sampled")
        settled = cols["t"] >= 0.1
        err = (cols["eps"] - cols["eps_ref"])[settled]
        rms[bool(shape)] = np.sqrt(np.mean(err ** 2)) / (2 * cfg.reference.amplitude)
    floor = 2 * np.pi * 100 * 1e-4 / (2 * np.sqrt(24))
    assert rms[False] == pytest.approx(floor, rel=0.15)
    assert rms[True] < 0.15 * floor


@pytest.mark.parametrize("real", ["float", "double"])
def test_a_ramped_core_builds_warning_free(tmp_path, real):
    from native import compile_driver
    for law in ("discrete", "pi", "feedforward", "pi_feedforward"):
        compile_driver(load(FAST12, *RAMP, f"firmware.real={real}", f"controller.law={law}", "firmware.n_Fc=8"),
                       tmp_path / law)


NOTCH = ("controller.notch_frequency=[1500.0, 3000.0]", "controller.notch_depth=[0.05, 0.3]",
         "controller.notch_width=[600.0, 900.0]")
LOADED = ("plant.resonance_frequency=1500", "plant.resonance_damping=0.02", "plant.noise_sigma=2e-8",
          "plant.noise_seed=3", "plant.sensor_bandwidth=5000")


def test_a_notch_has_its_depth_at_its_frequency_and_passes_dc():
    from hemsmc.codegen.science.notch import notches
    cfg = load(FAST12, *NOTCH)
    T = cfg.simulation.h * cfg.simulation.control_period
    (a, b) = notches(cfg)
    assert a.gain(1500.0, T) == pytest.approx(0.05, abs=1e-9) and b.gain(3000.0, T) == pytest.approx(0.3, abs=1e-9)
    assert a.gain(0.0, T) == pytest.approx(1.0, abs=1e-12) and a.gain(100.0, T) == pytest.approx(1.0, abs=1e-2)
    # the -3 dB width of the deep one, about its centre
    assert a.gain(1500.0 - 300.0, T) == pytest.approx(2 ** -0.5, abs=0.05)


def test_bad_notches_are_refused_in_one_line():
    with pytest.raises(ConfigError, match=r"^controller.notch_frequency = 4600.0: must be <= 4500 Hz"):
        load(FAST12, "controller.notch_frequency=[4600.0]", "controller.notch_depth=[0.1]", "controller.notch_width=[100.0]")
    with pytest.raises(ConfigError, match=r"^controller.notch_width: missing"):
        load(FAST12, "controller.notch_frequency=[1500.0]", "controller.notch_depth=[0.1]")
    with pytest.raises(ConfigError, match=r"^controller.notch_depth = \[0.1\]: must have as many entries"):
        load(FAST12, *NOTCH[:1], "controller.notch_depth=[0.1]", NOTCH[2])
    with pytest.raises(ConfigError, match=r"^controller.notch_depth\[0\] = 1.5: must be >= 0 and <= 1"):
        load(FAST12, *NOTCH[:1], "controller.notch_depth=[1.5, 0.1]", NOTCH[2])


@pytest.mark.parametrize("law, shape", [("discrete", ()), ("pi", RAMP), ("feedforward", ()),
                                        ("pi_feedforward", RAMP)])
def test_every_law_filters_its_strain_natively_as_its_numpy_twin(tmp_path, law, shape):
    """Two notches on a resonant, noisy plant: the double core and its twin code for code."""
    require_tool("cc")
    cfg = load(FAST12, *NOTCH, *LOADED, *shape, "firmware.real=double", f"controller.law={law}",
               "simulation.steps=3000", "controller.ki=2000", "controller.kp=0.1")
    native, twin = [], []
    NativeEngine(tmp_path / "cache").execute(cfg, "sampled", native.append)
    run(cfg, ReferenceController(cfg, TableModel(choose_core_tables(cfg))), twin.append, scheme="sampled")
    np.testing.assert_array_equal([r["dac_code"] for r in native], [r["dac_code"] for r in twin])
    assert max(abs(a["u"] - b["u"]) for a, b in zip(native, twin)) <= 1e-15
    plain, bare = [], load(FAST12, *LOADED, *shape, "firmware.real=double", f"controller.law={law}",
                           "simulation.steps=3000", "controller.ki=2000", "controller.kp=0.1")
    run(bare, ReferenceController(bare, TableModel(choose_core_tables(bare))), plain.append, scheme="sampled")
    # the notch changed the loop (the feedforward measures nothing: unchanged)
    assert ([r["dac_code"] for r in plain] == [r["dac_code"] for r in twin]) == (law == "feedforward")
