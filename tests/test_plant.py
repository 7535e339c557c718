"""[plant]: every option off by default, each element against its formula, and the native plant
against the numpy plant code for code with every option on."""
import math

import numpy as np
import pytest

from hemsmc.codegen.config import ConfigError, to_dict
from hemsmc.codegen.science.control import ReferenceController
from hemsmc.codegen.science.plant import Noise, PlantConstants, amplifier_step, resonance_step, sensor_step
from hemsmc.codegen.science.simulate import run
from hemsmc.codegen.tables import TableModel, choose_core_tables
from hemsmc.host.engines import NativeEngine
from helpers import CASE1, load
from tools import require_tool


def test_off_by_default_and_out_of_the_hash():
    cfg = load(CASE1)
    assert cfg.plant.ideal and "plant" not in to_dict(cfg)
    assert not PlantConstants.of(cfg).dynamic and not PlantConstants.of(cfg).amplifier
    assert load(CASE1, "plant.gain=1.0", "plant.noise_sigma=0").hash() == cfg.hash()
    assert load(CASE1, "plant.gain=1.3").hash() != cfg.hash()


def test_amplifier_slews_then_lags():
    c = PlantConstants.of(load(CASE1, "plant.slew_rate=1e9", "plant.amplifier_bandwidth=1000"))
    h = 1e-4
    E, out = 0.0, []
    for _ in range(40):
        E = amplifier_step(c, E, 1e6)
        out.append(E)
    lag = 1 - math.exp(-2 * math.pi * 1000 * h)
    # far from the command the slew rate (1e9 V/m/s x 1e-4 s = 1e5 a step) limits; near it the lag does
    assert out[0] == pytest.approx(1e5) and out[1] == pytest.approx(2e5)
    gap = [1e6 - e for e in out]
    k = next(i for i in range(1, 40) if gap[i - 1] * lag < 1e5)
    assert gap[k] == pytest.approx(gap[k - 1] * (1 - lag), rel=1e-12)


def test_resonance_is_the_exact_second_order_step_response():
    f, zeta, h = 2000.0, 0.05, 2e-5
    c = PlantConstants.of(load(CASE1, f"plant.resonance_frequency={f}", f"plant.resonance_damping={zeta}",
                               f"simulation.h={h}", "simulation.control_period=50"))
    y, v, ys = 0.0, 0.0, []
    for _ in range(500):
        y, v = resonance_step(c, y, v, 1.0)
        ys.append(y)
    w = 2 * math.pi * f
    wd = w * math.sqrt(1 - zeta ** 2)
    t = h * np.arange(1, 501)
    exact = 1 - np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t))
    np.testing.assert_allclose(ys, exact, atol=1e-12)
    # the overshoot of a second order (sampled 25 times a period: within 0.5 %)
    assert max(ys) == pytest.approx(1 + math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2)), rel=5e-3)


def test_sensor_lag_and_noise():
    c = PlantConstants.of(load(CASE1, "plant.sensor_bandwidth=100"))
    m = sensor_step(c, 0.0, 1.0)
    assert m == pytest.approx(1 - math.exp(-2 * math.pi * 100 * 1e-4), rel=1e-12)
    a, b = Noise(7), Noise(7)
    x = np.array([a.normal() for _ in range(20000)])
    assert [b.normal() for _ in range(5)] == x[:5].tolist()            # seeded: the same draws
    assert abs(x.mean()) < 0.03 and x.std() == pytest.approx(1.0, abs=0.03)
    assert Noise(8).normal() != x[0]


def test_the_paper_scheme_refuses_a_dynamic_plant():
    cfg = load(CASE1, "plant.noise_sigma=1e-8")
    with pytest.raises(ConfigError, match=r"plant\.noise_sigma: the paper scheme.*--scheme sampled"):
        run(cfg, ReferenceController(cfg), lambda r: None, scheme="paper")


@pytest.mark.parametrize("options", [
    ("plant.gain=1.3",),
    ("plant.noise_sigma=2e-8", "plant.noise_seed=5"),
    ("plant.resonance_frequency=2000", "plant.resonance_damping=0.05", "plant.sensor_bandwidth=3000"),
    ("plant.slew_rate=2e9", "plant.amplifier_bandwidth=5000", "plant.noise_sigma=1e-8"),
    ("plant.switching=180",),
    ("plant.switching=180_norelax", "plant.noise_sigma=1e-8"),
])
def test_native_plant_matches_numpy_plant(tmp_path, options):
    require_tool("cc")
    cfg = load(CASE1, "firmware.real=double", "controller.law=discrete", "simulation.scheme=sampled",
               "simulation.steps=1500", *options)
    native, twin = [], []
    NativeEngine(tmp_path / "cache").execute(cfg, "sampled", native.append)
    run(cfg, ReferenceController(cfg, TableModel(choose_core_tables(cfg))), twin.append, scheme="sampled")
    np.testing.assert_array_equal([r["dac_code"] for r in native], [r["dac_code"] for r in twin])
    assert max(abs(a["eps"] - b["eps"]) for a, b in zip(native, twin)) <= 1e-12
    ideal = []
    NativeEngine(tmp_path / "cache").execute(load(CASE1, "firmware.real=double", "controller.law=discrete",
                                                  "simulation.steps=1500"), "sampled", ideal.append)
    assert [r["dac_code"] for r in ideal] != [r["dac_code"] for r in native]     # the option acted


def test_a_real_time_run_refuses_plant_options(tmp_path):
    from hemsmc.host.stream.run import StreamUsageError, run_stream
    with pytest.raises(StreamUsageError, match=r"plant\.noise_sigma: a real-time run's plant is the target's"):
        run_stream(load(CASE1, "plant.noise_sigma=1e-8"), tmp_path / "out", "native-pty")
    assert not (tmp_path / "out").exists()
