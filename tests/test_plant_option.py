"""--plant PLANT.toml: the simulated plant of every engine from a plant config, the controller from
--config. numpy, native and hil give the same codes against the plant; the QEMU image's virtual
actuator is the plant's; a field the two must share and do not is one line, exit 2; without --plant
nothing changes."""
import json

import numpy as np
import pytest

from hemsmc.codegen import vplant
from hemsmc.codegen.config import ConfigError, PLANT_SECTIONS, to_dict
from hemsmc.codegen.science.control import ReferenceController
from hemsmc.codegen.science.simulate import Plant, run
from hemsmc.codegen.tables import TableModel, choose_core_tables
from hemsmc.host.engines import NativeEngine, PlantSpec, ReferenceEngine, plant_of, plant_spec
from hemsmc.host.hil import HilEngine
from hemsmc.host.log import read_log
from helpers import ROOT, load
from test_simulate import hemsmc
from tools import require_tool

MODEL = ROOT / "configs" / "sampled12_case1.toml"
STACK = ROOT / "configs" / "plant_case1_stack.toml"
SHORT = ("simulation.steps=400",)          # 40 control periods: the loop, not its accuracy
DOUBLE = ("firmware.real=double",)


def _spec(*overrides) -> PlantSpec:
    return PlantSpec(load(STACK, *SHORT, *overrides), "plant_case1_stack")


def _rows(engine, cfg) -> dict:
    rows = []
    engine.execute(cfg, "sampled", rows.append)
    return {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}


def test_the_shipped_stack_is_case1_off_by_10_to_30_percent_on_the_plant_side_only():
    model, stack = load(MODEL), load(STACK)
    off = {("densities", "Fc_median"): 1.2, ("densities", "sigma_c"): 0.8, ("densities", "sigma_I"): 1.15,
           ("actuator", "stiffness"): 1.3}
    for (section, key), factor in off.items():
        assert getattr(getattr(stack, section), key) == pytest.approx(factor * getattr(getattr(model, section), key))
    np.testing.assert_allclose(stack.material.eps_R, 0.85 * np.array(model.material.eps_R))
    a, b = to_dict(model), to_dict(stack)
    changed = {s for s in a if a[s] != b[s]}
    assert changed == {"material", "densities", "actuator"} and changed <= set(PLANT_SECTIONS)


def test_the_plant_config_takes_the_plant_sections_only():
    cfg = load(MODEL, *SHORT)
    p = plant_of(cfg, _spec())
    for s in PLANT_SECTIONS:
        assert getattr(p, s) == getattr(load(STACK), s)
    for s in ("controller", "inverse", "firmware", "reference", "simulation", "dac", "link", "realtime", "sensor"):
        assert getattr(p, s) == getattr(cfg, s)
    assert plant_of(cfg, None) is cfg and plant_spec(None) is None
    assert plant_spec(load(STACK)).config == load(STACK)          # a bare plant Config, as identify passes it
    assert cfg.with_plant(cfg).hash() == cfg.hash()          # a plant config equal to the model: the model


@pytest.mark.parametrize("override, field", [
    ("simulation.h=2e-4", "simulation.h"), ("simulation.steps=500", "simulation.steps"),
    ("simulation.control_period=5", "simulation.control_period"), ("dac.bits=10", "dac.bits"),
    ("dac.field_min=-1.5e6", "dac.field_min"), ("dac.mapping=endpoints", "dac.mapping"),
    ("sensor.gain=1.5e-8", "sensor.gain"),
])
def test_a_field_both_need_must_agree(override, field):
    with pytest.raises(ConfigError, match=rf"^--plant: {field} = .* differs from --config's .*make them equal$"):
        load(MODEL, *SHORT).with_plant(load(STACK, *SHORT, override))


def test_numpy_and_native_give_the_same_codes_against_the_plant(build_cache):
    """The native batch process's plant (hemsmc_plant.c rendered from the plant config) against the
    numpy plant, the controller the core's numpy twin (firmware.real = double): code for code."""
    require_tool("cc")
    cfg = load(MODEL, *SHORT, *DOUBLE)
    spec = _spec()
    native = _rows(NativeEngine(build_cache, plant=spec), cfg)
    twin = []
    run(cfg, ReferenceController(cfg, TableModel(choose_core_tables(cfg))), twin.append, scheme="sampled",
        plant=Plant(plant_of(cfg, spec)))
    np.testing.assert_array_equal(native["dac_code"], [r["dac_code"] for r in twin])
    assert np.max(np.abs(native["eps"] - [r["eps"] for r in twin])) <= 1e-12
    model = _rows(NativeEngine(build_cache), cfg)
    assert np.max(np.abs(model["eps"] - native["eps"])) > 1e-6          # the plant acted
    assert not np.array_equal(model["dac_code"], native["dac_code"])
    # the numpy engine steps the same plant: its eps is the plant's under its own codes
    numpy = _rows(ReferenceEngine(plant=spec), cfg)
    replay = Plant(plant_of(cfg, spec))
    from hemsmc.codegen.config import dac_field
    eps = [replay.advance(float(dac_field(cfg, int(c))))[0] for c in numpy["dac_code"]]
    np.testing.assert_array_equal(numpy["eps"], eps)


def test_hil_on_the_native_pty_gives_the_native_codes(build_cache):
    """hil's plant (numpy, here) and the batch process's (C) are one plant; the firmware's core on a pty
    is the batch process's core: the same codes."""
    require_tool("cc")
    cfg = load(MODEL, *SHORT, *DOUBLE, "link.timeout=1.0", "link.safe_timeout=5.0")
    spec = _spec()
    hil = _rows(HilEngine("native-pty", cache=build_cache, plant=spec), cfg)
    native = _rows(NativeEngine(build_cache, plant=spec), cfg)
    np.testing.assert_array_equal(hil["dac_code"], native["dac_code"])
    assert np.max(np.abs(hil["eps"] - native["eps"])) <= 1e-12


def test_the_virtual_actuator_is_the_plants():
    """The tables of the QEMU image's virtual actuator (codegen/vplant.py) come from the plant config:
    stepped with the same codes they follow the converged numpy plant of the plant config to its
    forward error, and not the model's."""
    cfg = load(MODEL, *SHORT)
    p = plant_of(cfg, _spec())
    codes = np.r_[np.full(10, 2900), np.full(10, 3600), np.full(10, 3100)]
    err = vplant.forward_error(p, vplant.build_vplant_tables(p), codes)
    assert err["eps"] < 5e-3 and err["eps_mat"] < 5e-3
    wrong = vplant.forward_error(p, vplant.build_vplant_tables(cfg), codes)
    assert wrong["eps"] > 10 * err["eps"]


@pytest.mark.alone
def test_qemu_virtual_actuator_is_the_plants_in_a_real_time_run(build_cache, tmp_path):
    """stream --qemu --plant: the M4's virtual actuator, replayed in numpy (the plant config's tables)
    with the codes the firmware wrote, gives the strains it reported; the model's would not."""
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    from hemsmc.host.stream.run import run_stream
    cfg = load(MODEL)
    spec = PlantSpec(load(STACK), "plant_case1_stack")
    m = run_stream(cfg, tmp_path, "qemu", cache=build_cache, figures=False, progress=False, periods=200,
                   reference="target", plant=spec)
    assert m["ended_by"] == "done" and m["plant_config_hash"] == spec.config.hash()
    log = read_log(tmp_path / "log.csv")
    half_count = 0.5 * cfg.sensor.gain

    def replay(tables):
        twin = vplant.VirtualPlant(tables)
        eps = [twin.eps] + [twin.period(int(c))[0] for c in log["dac_code"]]
        return np.max(np.abs(log["eps"] - np.array(eps[:-1])))

    assert replay(vplant.build_vplant_tables(plant_of(cfg, spec))) < half_count + 2e-8
    assert replay(vplant.build_vplant_tables(cfg)) > 1e-6


def test_the_commands_record_both_hashes_and_say_plant_is_not_model(tmp_path):
    args = ["--config", "sampled12_case1", "--set", "simulation.steps=300", "--no-figures"]
    plant = ["--plant", "plant_case1_stack", "--plant-set", "simulation.steps=300"]
    r = hemsmc("simulate", *args, *plant, "--out", str(tmp_path / "a"))
    assert r.returncode == 0, r.stderr
    assert "plant plant_case1_stack ≠ model" in r.stdout
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert m["config_hash"] == load(MODEL, "simulation.steps=300").hash()
    assert m["plant_config_hash"] == load(STACK, "simulation.steps=300").hash() != m["config_hash"]
    assert m["plant_is_model"] is False
    from hemsmc.host.report.text import run_title
    assert "plant plant_case1_stack ≠ model" in run_title(m)
    # the model as its own plant: recorded, not called another
    r = hemsmc("simulate", *args, "--plant", "sampled12_case1", "--plant-set", "simulation.steps=300",
               "--out", str(tmp_path / "b"))
    assert r.returncode == 0 and "≠ model" not in r.stdout
    b = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert b["plant_is_model"] is True and b["plant_config_hash"] == b["config_hash"]
    np.testing.assert_array_equal(read_log(tmp_path / "b" / "log.csv")["dac_code"],
                                  read_log(_plain(tmp_path, args) / "log.csv")["dac_code"])


def _plain(tmp_path, args):
    out = tmp_path / "plain"
    r = hemsmc("simulate", *args, "--out", str(out))
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert not {"plant", "plant_config_hash", "plant_is_model"} & set(m)        # without --plant: as before
    return out


@pytest.mark.parametrize("command", ["simulate", "run", "calibrate"])
def test_a_mismatch_is_one_line_exit_2_nothing_written(command, tmp_path):
    r = hemsmc(command, "--config", "sampled12_case1", "--plant", "plant_case1_stack", "--plant-set", "dac.bits=10",
               "--out", str(tmp_path / "x"))
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["hemsmc: --plant plant_case1_stack: dac.bits = 10 differs from "
                                             "--config's 12; the plant and the controller share it: make them equal"]
    assert not (tmp_path / "x").exists()


def test_bad_plant_input_names_the_option(tmp_path):
    base = ["--config", "sampled12_case1", "--out", str(tmp_path / "x")]
    for extra, line in [
        (["--plant", "nope"], "hemsmc: --plant nope: no such file, nor a shipped config"),
        (["--plant", "plant_case1_stack", "--plant-set", "actuator.stiffness=-1"],
         "hemsmc: --plant plant_case1_stack: actuator.stiffness = -1.0: must be >= 0"),
        (["--plant-set", "actuator.stiffness=1e6"], "hemsmc: --plant-set 'actuator.stiffness=1e6': needs --plant"),
    ]:
        r = hemsmc("simulate", *base, *extra)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert r.stderr.startswith(line), r.stderr
    assert not (tmp_path / "x").exists()


def test_hil_qemu_and_native_pty_give_the_same_codes_against_the_plant(build_cache, tmp_path):
    """hil --plant on QEMU's M4 and on the host build over a pty: the same float core, the same plant
    (the plant config's, simulated here): the same codes; the model's plant gives others."""
    require_tool("cc")
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    import os
    env = dict(os.environ, HEMSMC_CACHE=str(build_cache))
    args = ["--config", "sampled12_case1", "--set", "simulation.steps=400", "--set", "link.timeout=1.0",
            "--set", "link.safe_timeout=5.0", "--no-figures"]
    plant = ["--plant", "plant_case1_stack", "--plant-set", "simulation.steps=400"]
    logs, said = {}, {}
    for name, extra in [("qemu", ["--qemu", *plant]), ("pty", ["--native-pty", *plant]), ("model", ["--native-pty"])]:
        r = hemsmc("hil", *args, *extra, "--out", str(tmp_path / name), env=env)
        assert r.returncode == 0, r.stderr
        logs[name], said[name] = read_log(tmp_path / name / "log.csv"), r.stdout
    assert "plant plant_case1_stack ≠ model" in said["qemu"] and "≠ model" not in said["model"]
    m = json.loads((tmp_path / "qemu" / "metrics.json").read_text())
    assert m["plant_config_hash"] == load(STACK, "simulation.steps=400").hash() and m["engine"] == "hil-qemu"
    np.testing.assert_array_equal(logs["qemu"]["dac_code"], logs["pty"]["dac_code"])
    np.testing.assert_array_equal(logs["qemu"]["eps"], logs["pty"]["eps"])
    assert not np.array_equal(logs["pty"]["dac_code"], logs["model"]["dac_code"])


def test_a_sweep_runs_every_sample_against_the_plant(tmp_path, monkeypatch):
    """sweep --plant: each sample's keys apply to the base and to the plant config; the rows on the
    cluster are the serial runs against that plant, and sweep.json keeps the plant: the same --out
    without it (or with another) is refused."""
    require_tool("cc")
    from hemsmc.host.sweep import spec as S
    from hemsmc.host.sweep.run import SweepRefused, read_results, run_sweep
    from hemsmc.host.sweep.sample import run_sample
    from test_sweep import BASE, NOT_COMPARED, SMALL, base_raw, write_spec
    monkeypatch.setenv("HEMSMC_CACHE", str(tmp_path / "cache"))
    plant = load(BASE, *SMALL, "densities.Fc_median=1.44e5", "material.eps_R=[3.9423e-4, 3.9423e-4, -1.7e-4]")
    spec_path, out = write_spec(tmp_path, 2), tmp_path / "out"
    assert run_sweep(BASE, SMALL, spec_path, out, workers=1, report=False, plant=plant) == dict(ok=2, failed=0, ran=2)
    rows = read_results(out / "results.csv")
    spec = S.load(spec_path, base_raw())
    for i in (0, 1):
        serial = run_sample(base_raw(), spec, i, str(tmp_path / "cache"), plant_raw=to_dict(plant))
        model = run_sample(base_raw(), spec, i, str(tmp_path / "cache"))
        assert serial["status"] == "ok"
        for c in spec.metrics:
            v = serial[c]
            assert rows[i][c] == (repr(v) if isinstance(v, float) else str(v).lower() if isinstance(v, bool)
                                  else str(v)), c
        assert serial["max_rel_err_settled"] != model["max_rel_err_settled"]          # the plant acted
    assert json.loads((out / "sweep.json").read_text())["plant_config_hash"] == plant.hash()
    with pytest.raises(SweepRefused, match="another plant config"):
        run_sweep(BASE, SMALL, spec_path, out, workers=1, report=False)


def test_compare_and_tune_run_against_the_plant(tmp_path, monkeypatch):
    """compare --plant: each combination's keys (its [plants] options too) apply to the plant config;
    a row is the serial run of its sample against that plant. tune --plant: its runs are the plant's."""
    require_tool("cc")
    from hemsmc.host.sweep import compare as CP
    from hemsmc.host.sweep.run import read_results
    from hemsmc.host.sweep.sample import native_metrics, run_sample
    from hemsmc.host.tune import config_with, native_evaluator
    from test_compare import BASE, SMALL, base_raw
    monkeypatch.setenv("HEMSMC_CACHE", str(tmp_path / "cache"))
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text('[laws.smc]\n"controller.law" = "discrete"\n[references.sine]\n[rates."1 kHz"]\n'
                         '[plants.ideal]\n[plants.noisy]\n"plant.noise_sigma" = 2e-8\n')
    plant = load(BASE, *SMALL, "densities.sigma_I=3e5", "material.eps_R=[3.9423e-4, 3.9423e-4, -1.7e-4]")
    counts = CP.run_compare(BASE, SMALL, spec_path, tmp_path / "out", workers=1, plant_config=plant)
    assert counts == dict(ok=2, failed=0, ran=2)
    spec = CP.load(spec_path, base_raw())
    for i, r in read_results(tmp_path / "out" / "results.csv").items():
        serial = run_sample(base_raw(), spec, i, str(tmp_path / "cache"), plant_raw=to_dict(plant))
        model = run_sample(base_raw(), spec, i, str(tmp_path / "cache"))
        assert repr(serial["rms_range_err_settled"]) == r["rms_range_err_settled"]
        assert serial["rms_range_err_settled"] != model["rms_range_err_settled"]
    cfg, spec_ = load(BASE, *SMALL), PlantSpec(plant, "p")
    period = cfg.simulation.h * cfg.simulation.control_period
    rms = native_evaluator(cfg, "pi", tmp_path / "cache", spec_)(0.3, 0.5, 1.0)[0]
    c = config_with(cfg, "pi", 0.3, 0.5 / period)
    assert rms == native_metrics(c, "sampled", tmp_path / "cache", spec_)[0]["rms_range_err_settled"]
    assert rms != native_metrics(c, "sampled", tmp_path / "cache")[0]["rms_range_err_settled"]
