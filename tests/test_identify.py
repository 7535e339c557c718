"""hemsmc identify: the firmware's open-loop excitation (codes, strain, limits on the target), the loops
it records, the fit that gives a plant back, link loss, bad specs in one line."""
import math
import warnings

import numpy as np
import pytest

from hemsmc.codegen.config import ConfigError, dac_field
from hemsmc.codegen.science.model import Actuator, plant_model, prepared_state
from hemsmc.codegen.tables import choose_core_tables
from hemsmc.codegen import vplant
from hemsmc.codegen.vplant import VirtualPlant, build_vplant_tables
from hemsmc.host import cli
from hemsmc.host.identify import Excitation, identify, plan, stand_in, write_loops
from hemsmc.host.link.session import LinkError
from hemsmc.host.log import read_log
from hemsmc.host.stream.run import run_stream
from hemsmc.host.stream.session import StreamError
from helpers import ROOT, load
from tools import require_tool

SAMPLED12 = ROOT / "configs" / "sampled12_case1.toml"
SHORT = Excitation(frequencies=(20.0, 5.0), cycles=1)          # 50 + 200 periods at 1 kHz


def _tools(mode):
    require_tool("cc")
    if mode == "qemu":
        require_tool("arm-none-eabi-gcc")
        require_tool("qemu-system-arm")


def expected_codes(cfg, step, fields, periods):
    """The code the target must apply each period: the field linear between table entries (looped),
    the nearest code of the inverse's search range."""
    core = choose_core_tables(cfg)
    k = np.arange(periods)
    j, at = (k // step) % len(fields), k % step
    e = fields[j] + (fields[(j + 1) % len(fields)] - fields[j]) * (at / step)
    f0, df = float(dac_field(cfg, 0)), float(dac_field(cfg, 1) - dac_field(cfg, 0))
    return np.clip(np.floor((e - f0) / df + 0.5), core.code_lo, core.code_hi).astype(int)


def test_the_default_excitation_fits_the_target_and_the_search_range():
    cfg = load(SAMPLED12)
    step, fields, info = plan(cfg, Excitation())
    core = choose_core_tables(cfg)
    lo, hi = float(dac_field(cfg, core.code_lo)), float(dac_field(cfg, core.code_hi))
    assert info["entries"] == len(fields) <= cfg.realtime.table and info["periods"] == step * len(fields)
    assert lo < fields.min() and fields.max() < hi
    # per frequency in turn: the first cycle at the amplitude (the major loop), then the amplitude
    # falling linearly to `decay` of it at the segment's end (nested minor loops)
    half = (hi - lo) / 2
    assert info["amplitude"] == pytest.approx(0.95 * min(info["center"] - lo, hi - info["center"]))
    T = cfg.simulation.h * cfg.simulation.control_period
    t = np.arange(len(fields)) * step * T
    want, start = np.full(len(fields), info["center"]), 0.0
    for f in (10.0, 2.0):
        dur = 3 / f
        tau = t[(t >= start) & (t < start + dur)] - start
        amp = info["amplitude"] * np.where(tau < 1 / f, 1.0, 1 - 0.7 * (tau - 1 / f) / (dur - 1 / f))
        want[(t >= start) & (t < start + dur)] = info["center"] + amp * np.sin(2 * np.pi * f * tau)
        start += dur
    np.testing.assert_allclose(fields, want, rtol=0, atol=1e-9 * half)


def test_identify_measures_an_actuator_accurate_enough_to_stand_in_for_a_real_one(monkeypatch):
    """On QEMU the excitation measures the image's virtual actuator: identify asks it for
    vplant.IDENTIFY_ACCURACY against the converged plant (the core's firmware.accuracy = 1e-3 left
    densities.sigma_c, the weakest key, 14.8 % off; docs/fit.md). Over the excitation identify plays,
    on plant_case1_stack, it follows the converged plant to 1.3e-4 (the core's construction 1.5e-3),
    within the image's flash; the config's hash, the controller's, is unchanged."""
    cfg = load(SAMPLED12)
    p = cfg.with_plant(load(ROOT / "configs" / "plant_case1_stack.toml"))
    step, fields, info = plan(cfg, Excitation())
    codes = expected_codes(cfg, step, fields, info["periods"])
    accurate, before = stand_in(p), p
    assert accurate.firmware.vplant_accuracy == vplant.IDENTIFY_ACCURACY and accurate.hash() == p.hash()
    t = build_vplant_tables(accurate)
    assert t.core.forward_error <= vplant.IDENTIFY_ACCURACY and t.flash_bytes(4) <= vplant.VPLANT_FLASH_BYTES
    err = vplant.forward_error(accurate, t, codes)["eps"]
    old = vplant.forward_error(before, build_vplant_tables(before), codes)["eps"]
    assert err < 2 * vplant.IDENTIFY_ACCURACY < old / 5, (err, old)
    # a config's own accuracy is kept, and the host build has no virtual actuator to ask
    assert stand_in(load(SAMPLED12, "firmware.vplant_accuracy=3e-4")).firmware.vplant_accuracy == 3e-4
    assert stand_in(p, mode="native-pty") is p
    # one no virtual actuator in the flash meets is one line; identify keeps the config's then, and says so
    said = []
    monkeypatch.setattr(vplant, "IDENTIFY_ACCURACY", 1e-6)
    assert stand_in(p, report=said.append) is p
    assert len(said) == 1 and said[0].startswith("identify: warning: the virtual actuator stays at firmware.accuracy: "
                                                 "firmware.vplant_accuracy = 1e-06: not met")
    with pytest.raises(ConfigError, match=r"^firmware.vplant_accuracy = 1e-06: not met by a virtual actuator "
                                          r"that fits the QEMU image's flash .*; allowed: >= "):
        build_vplant_tables(load(SAMPLED12, "firmware.vplant_accuracy=1e-6").with_plant(p))


@pytest.mark.parametrize("spec, words", [
    ("[excitation]\nfrequencies = [300.0]\n", ["excitation.frequencies = 300.0", "[0.001, 25] Hz"]),
    ("[excitation]\namplitude = 5e6\n", ["excitation.amplitude = 5000000.0", "search range"]),
    ("[excitation]\ncycle = 3\n", ["excitation.cycle", "unknown key", "cycles"]),
    ("[excitation]\nstep = 1\nfrequencies = [0.5]\n", ["excitation.step = 1", "realtime.table", "allowed: >= 6"]),
    ("[excite]\n", ["[excite]", "allowed: [excitation]"]),
])
def test_a_bad_excitation_is_one_line_and_nothing_is_written(spec, words, tmp_path, capsys):
    path = tmp_path / "spec.toml"
    path.write_text(spec)
    out = tmp_path / "out"
    status = cli.main(["identify", "--config", str(SAMPLED12), "--native-pty", "--excitation", str(path),
                       "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and all(w in err[0] for w in words), err
    assert not out.exists()


def test_an_unknown_mechanism_is_one_line_and_nothing_is_written(tmp_path, capsys):
    out = tmp_path / "out"
    status = cli.main(["identify", "--config", str(SAMPLED12), "--native-pty", "--switching", "360", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "--switching '360'" in err[0] and "allowed: 90, 180, both" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("measured", ["loops.csv", "excite"])
def test_measured_loops_are_never_replaced_without_force(measured, tmp_path, capsys):
    """Loops measured on a stage (--port) are not remade at will: a rerun into their DIR, even the same
    one, is refused in one line naming them and --force, before anything runs."""
    out = tmp_path / "out"
    path = out / ("loops.csv" if measured == "loops.csv" else "excite/log.csv")
    path.parent.mkdir(parents=True)
    path.write_text("t,E,eps\n0.001,0.0,3.0e-4\n")
    status = cli.main(["identify", "--config", str(SAMPLED12), "--native-pty", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    name = "loops.csv" if measured == "loops.csv" else "excite/"
    assert status == 2 and len(err) == 1, err
    assert f"holds measured data ({name})" in err[0] and "--force to replace it" in err[0], err
    assert path.read_text() == "t,E,eps\n0.001,0.0,3.0e-4\n" and [p.name for p in out.iterdir()] == [measured]


@pytest.mark.alone
@pytest.mark.parametrize("mode", ["native-pty", "qemu"])
def test_the_target_plays_the_excitation_open_loop(mode, build_cache, tmp_path):
    """Every period the nearest code of the table's field; on QEMU (virtual clock, no stalls) the
    strain read is the virtual actuator's under those codes, to the ADC's half count; on the host build
    the plant's, wherever the host did not stall the process."""
    _tools(mode)
    cfg = load(SAMPLED12)
    step, fields, info = plan(cfg, SHORT)
    m = run_stream(cfg, tmp_path / "x", mode, excitation=(step, list(fields)), periods=info["periods"],
                   figures=False, progress=False, cache=build_cache)
    assert m["ended_by"] == "done" and m["periods"] == info["periods"] and m["safe_at_end"] is True
    assert m["updates"] == 0 and "max_rel_err_settled" not in m           # no control, no tracking error
    tel = np.genfromtxt(tmp_path / "x" / "telemetry.csv", delimiter=",", names=True)
    period = tel["period"].astype(int)
    codes = expected_codes(cfg, step, fields, info["periods"])
    np.testing.assert_array_equal(tel["code"].astype(int), codes[period])
    log = read_log(tmp_path / "x" / "log.csv")
    assert np.all(np.isnan(log["eps_ref"])) and np.all(np.isnan(log["u"]))
    half_count = 0.5 * cfg.sensor.gain
    if mode == "qemu":
        assert np.array_equal(period, np.arange(info["periods"]))
        vp = VirtualPlant(build_vplant_tables(cfg))
        eps = np.array([vp.period(int(c))[0] for c in codes[:-1]])
        # the ADC's half count, and the float actuator's rounding against its double twin (2.5e-6 relative)
        assert np.max(np.abs(log["eps"][1:] - eps)) <= half_count + 2.5e-6 * np.max(np.abs(eps))
    else:                                    # the host build's plant: the converged plant, h substeps
        model, act = plant_model(cfg), Actuator(cfg.a, cfg.b)
        state, e = prepared_state(model, cfg), float(log["eps"][0])
        h, N = cfg.simulation.h, cfg.simulation.control_period
        upto = int(np.argmax(np.diff(period) != 1)) + 1 if np.any(np.diff(period) != 1) else period.size
        sim = [e]
        for c in codes[:upto - 1]:
            E = float(dac_field(cfg, int(c)))
            for _ in range(N):
                state = model.step(state, E, h)
                e = act.step(e, model.strain(state, E), h)
            sim.append(e)
        if upto < period.size:                # what the host's scheduler changes is reported, not asserted
            warnings.warn(f"the host stalled the native build at period {upto}: the strain is compared before it")
        assert np.max(np.abs(log["eps"][:upto] - np.array(sim))) <= half_count * 1.01


@pytest.mark.alone
def test_the_target_refuses_an_excitation_beyond_its_limits(build_cache, tmp_path):
    """A field beyond the inverse's search range, or a step faster than realtime.field_rate_max: RT_ACK
    LIMIT, nothing run (the host's own check bypassed: the table is sent as it is)."""
    _tools("native-pty")
    cfg = load(SAMPLED12)
    core = choose_core_tables(cfg)
    beyond = float(dac_field(cfg, core.code_hi)) + 2 * float(dac_field(cfg, 1) - dac_field(cfg, 0))
    with pytest.raises(StreamError, match="search range"):
        run_stream(cfg, tmp_path / "a", "native-pty", excitation=(1, [1e6, beyond, 1e6]), periods=3,
                   figures=False, progress=False, cache=build_cache)
    assert not (tmp_path / "a").exists()
    slow = load(SAMPLED12, "realtime.field_rate_max=1e8")        # 1e5 V/m a period at 1 kHz
    run_stream(slow, tmp_path / "b", "native-pty", excitation=(2, [1e6, 1.2e6, 1e6]), periods=6,
               figures=False, progress=False, cache=build_cache)  # 1e5 a period: held
    with pytest.raises(StreamError, match="field_rate_max"):
        run_stream(slow, tmp_path / "c", "native-pty", excitation=(1, [1e6, 1.2e6, 1e6]), periods=6,
                   figures=False, progress=False, cache=build_cache)
    with pytest.raises(ConfigError, match="realtime.field_rate_max"):     # the default's 5.8e7 V/m/s
        plan(load(SAMPLED12, "realtime.field_rate_max=1e7"), Excitation())


@pytest.mark.alone
@pytest.mark.parametrize("mode", ["qemu", "native-pty"])
def test_identify_gives_the_plant_back(mode, build_cache, tmp_path, monkeypatch):
    """The plant is the start config's own: the fit must give its values back. Exactly on QEMU, whose
    clock is virtual (its virtual actuator the accurate one identify asks for); on the host build a
    stalled process merges periods of its plant, so there only what the host's scheduler cannot
    change is asserted (the run, the data's form, a fit), and its stalls are reported."""
    _tools(mode)
    monkeypatch.setenv("HEMSMC_CACHE", str(build_cache))
    cfg = load(SAMPLED12)
    s = identify(cfg, tmp_path / "id", mode, excitation=Excitation(frequencies=(10.0, 2.0), cycles=1),
                 keys="densities.Fc_median,material.eps_R", report=lambda line: None, nodes="8x8")
    assert s["excite"]["ended_by"] == "done"
    v = s["fit"]["values"]
    assert set(v) == {"densities.Fc_median", "material.eps_R"}
    if mode == "qemu":
        assert s["fit"]["poorly_determined"] == []
        assert v["densities.Fc_median"] == pytest.approx(cfg.densities.Fc_median, rel=5e-3)
        assert v["material.eps_R"] == pytest.approx(1.0, rel=5e-3)
    elif s["excite"].get("late_ticks"):
        warnings.warn(f"the host stalled the native build: {s['excite']['late_ticks']} late ticks during the "
                      f"excitation; fitted {v}")
    head = (tmp_path / "id" / "loops.csv").read_text().splitlines()
    assert head[0].startswith("#") and head[1] == "t,E,eps"
    assert {"fitted.toml", "fit_report.json", "identify.json"} <= {p.name for p in (tmp_path / "id").iterdir()}


@pytest.mark.alone
def test_link_loss_during_an_excitation_keeps_the_loops_and_fits_nothing(build_cache, tmp_path, monkeypatch):
    """The link dies for 2 s after ~100 rows; under link_loss = "safe" the target ends the run within
    link.safe_timeout (its safe code). Whether the host then gets the end report (the excitation
    "ended early") or gives up on the link first (a loaded host), identify names the loops measured
    so far, keeps them on disk, and fits nothing."""
    _tools("native-pty")
    from test_stream import CutPort
    monkeypatch.setenv("HEMSMC_CACHE", str(build_cache))
    cfg = load(SAMPLED12, 'realtime.link_loss="safe"', "link.safe_timeout=1.0", "link.timeout=0.3",
               "link.retries=2")
    with pytest.raises(LinkError) as exc:
        identify(cfg, tmp_path / "id", "native-pty", excitation=Excitation(frequencies=(2.0,), cycles=3),
                 report=lambda line: None, wrap=lambda port: CutPort(port, after=100 * 60, seconds=2.0))
    text = " ".join([str(exc.value), *getattr(exc.value, "__notes__", [])])
    assert "the loops measured so far" in text and "nothing fitted" in text, text
    if "ended early" in text:
        assert "link lost" in text and "safe code" in text
    samples = int(text.split("loops.csv (")[1].split(" samples")[0])
    rows = (tmp_path / "id" / "loops.csv").read_text().splitlines()
    assert samples == len(rows) - 2 >= 50
    assert not (tmp_path / "id" / "fitted.toml").exists()
    log = read_log(tmp_path / "id" / "excite" / "log.csv")
    assert log["t"].size < 1500 and math.isfinite(log["eps"][-1])


def test_write_loops_pairs_each_field_with_the_strain_read_after_it(tmp_path):
    """Row k's code is held over period k; the strain read at the start of k + 1 answers it; a pair
    across a lost row gives no sample."""
    log = tmp_path / "log.csv"
    log.write_text("t,eps_ref,eps,E,dac_code,u,inv_err,s\n"
                   "0.0,nan,1e-4,10.0,1,nan,nan,nan\n0.001,nan,2e-4,20.0,2,nan,nan,nan\n"
                   "0.003,nan,4e-4,40.0,4,nan,nan,nan\n0.004,nan,5e-4,50.0,5,nan,nan,nan\n")
    assert write_loops(log, tmp_path / "loops.csv", 1e-3) == 2
    rows = [r.split(",") for r in (tmp_path / "loops.csv").read_text().splitlines()[2:]]
    assert [(float(t), float(E), float(e)) for t, E, e in rows] == [(0.001, 10.0, 2e-4), (0.004, 40.0, 5e-4)]
