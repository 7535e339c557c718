"""[reference] kinds: each against its formula, bad keys and files refused in one line, and every
kind through the engines that take the reference from the host."""
import math
import subprocess
import sys

import numpy as np
import pytest

from hemsmc.codegen.science import reference as R
from hemsmc.codegen.config import ConfigError
from hemsmc.codegen.science.simulate import reference_strain, reference_strains
from helpers import CASE1, load

FAST = CASE1.parent / "fast12_case1.toml"


def ref_of(*overrides):
    return load(FAST, *overrides)


def test_sine_is_the_default_and_unchanged():
    cfg = ref_of()
    assert cfg.reference.kind == "sine"
    t = 0.0123
    v, r = reference_strain(cfg, t)
    w = 2 * math.pi * 10.0                  # the operations of the sine as it always was
    assert v == 3e-4 + 1e-4 * math.sin(w * t) and r == 1e-4 * w * math.cos(w * t)
    # the config's dict (and hash) of a sine names no kind: configs written before kinds keep their hash
    from hemsmc.codegen.config import to_dict
    assert set(to_dict(cfg)["reference"]) == {"offset", "amplitude", "frequency"}
    assert cfg.hash() == ref_of("reference.kind=sine").hash()


def test_triangle_sharp_and_rounded():
    f, A, off = 10.0, 1e-4, 3e-4
    sharp = ref_of("reference.kind=triangle", "reference.rounding=0.0").reference
    t = np.array([0.0, 0.0125, 0.025, 0.05, 0.075, 0.0875, 0.1])
    v, r = R.values(sharp, t)
    np.testing.assert_allclose(v, off + A * np.array([0, 0.5, 1, 0, -1, -0.5, 0]), rtol=0, atol=1e-18)
    np.testing.assert_allclose(r[[0, 1, 3, 5]], [4 * A * f, 4 * A * f, -4 * A * f, 4 * A * f])
    rounded = ref_of("reference.kind=triangle", "reference.rounding=0.2").reference
    # peaks at offset +- amplitude, flat there; on a ramp the slope is 4 A f / (1 - rounding)
    v, r = R.values(rounded, np.array([0.025, 0.075, 0.0]))
    np.testing.assert_allclose(v, [off + A, off - A, off], rtol=1e-12)
    np.testing.assert_allclose(r, [0.0, 0.0, 4 * A * f / 0.8], atol=1e-15)
    # the rate is continuous (no jump between neighbouring samples) and is the value's derivative
    tt = np.linspace(0, 0.2, 40001)
    v, r = R.values(rounded, tt)
    assert np.max(np.abs(np.diff(r))) < 4 * A * f / 0.8 * 0.01
    np.testing.assert_allclose(np.diff(v) / np.diff(tt), 0.5 * (r[1:] + r[:-1]), atol=1e-3 * 4 * A * f)


def test_steps_with_and_without_rate_limit():
    jumps = ref_of("reference.kind=steps", "reference.levels=[2.5e-4, 3.5e-4, 3e-4]", "reference.dwell=0.05").reference
    v, r = R.values(jumps, np.array([0.0, 0.049, 0.05, 0.12, 0.151, 0.2]))
    np.testing.assert_array_equal(v, [2.5e-4, 2.5e-4, 3.5e-4, 3e-4, 2.5e-4, 3.5e-4])
    assert np.all(r == 0)
    ramps = ref_of("reference.kind=steps", "reference.levels=[2.5e-4, 3.5e-4]", "reference.dwell=0.05",
                   "reference.rate_limit=0.01").reference
    # 1e-4 at 0.01 /s: a 10 ms ramp at the start of each dwell, then the level
    v, r = R.values(ramps, np.array([0.05, 0.055, 0.061, 0.1, 0.104]))
    np.testing.assert_allclose(v, [2.5e-4, 3.0e-4, 3.5e-4, 3.5e-4, 3.1e-4], rtol=1e-12)
    np.testing.assert_allclose(r, [0.01, 0.01, 0.0, -0.01, -0.01])


def test_multisine_has_schroeder_phases_by_default():
    cfg = ref_of("reference.kind=multisine", "reference.offset=3e-4", "reference.frequencies=[10.0, 20.0, 30.0]",
                 "reference.amplitudes=[3e-5, 3e-5, 3e-5]")
    t = np.array([0.0, 0.0031, 0.017])
    phi = [0.0, -math.pi * 2 / 3, -math.pi * 6 / 3]
    expect = 3e-4 + sum(3e-5 * np.sin(2 * math.pi * f * t + p) for f, p in zip((10, 20, 30), phi))
    rate = sum(3e-5 * 2 * math.pi * f * np.cos(2 * math.pi * f * t + p) for f, p in zip((10, 20, 30), phi))
    v, r = R.values(cfg.reference, t)
    np.testing.assert_allclose(v, expect, rtol=1e-14)
    np.testing.assert_allclose(r, rate, rtol=1e-12)


def write_csv(path, t, e, header="t,eps_d"):
    path.write_text("# made outside the tool\n" + header + "\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(t, e)))
    return path


def test_file_is_interpolated_and_repeats(tmp_path):
    t = np.array([1.0, 1.01, 1.02, 1.04])          # shifted to start at 0
    e = np.array([3e-4, 3.2e-4, 3.1e-4, 2.9e-4])
    path = write_csv(tmp_path / "ref.csv", t, e)
    cfg = ref_of("reference.kind=file", f"reference.file={str(path)!r}".replace("'", '"'),
                 "reference.file_end=repeat")
    v, r = R.values(cfg.reference, np.array([0.0, 0.005, 0.03, 0.045, 0.06 + 0.005]))
    # period 0.06 s: the last sample (0.04) is followed by the first one sample spacing (0.02) later
    np.testing.assert_allclose(v, [3e-4, 3.1e-4, 3.0e-4, 2.925e-4, 3.1e-4], rtol=1e-12)
    np.testing.assert_allclose(r, [0.002, 0.002, -0.001, 5e-4, 0.002], rtol=1e-9)
    assert reference_strain(cfg, 0.005) == (pytest.approx(3.1e-4, rel=1e-12), pytest.approx(0.002, rel=1e-9))
    # the hash follows the file's contents
    h = cfg.hash()
    write_csv(path, t, e * 1.01)
    assert ref_of("reference.kind=file", f'reference.file="{path}"', "reference.file_end=repeat").hash() != h


def test_a_short_file_is_refused_when_asked(tmp_path):
    path = write_csv(tmp_path / "short.csv", [0.0, 0.1], [3e-4, 3e-4])
    with pytest.raises(ConfigError, match=r"reference\.file = .*covers 0\.1 s, shorter than the run.*file_end"):
        ref_of("reference.kind=file", f'reference.file="{path}"', "reference.file_end=refuse")
    ref_of("reference.kind=file", f'reference.file="{path}"', "reference.file_end=repeat")


@pytest.mark.parametrize("overrides, words", [
    (["reference.levels=[3e-4, 2e-4]"], ["reference.levels", "not a key of kind 'sine'"]),
    (["reference.kind=saw"], ["reference.kind", "'triangle'"]),
    (["reference.kind=triangle"], ["reference.rounding", "missing for kind 'triangle'", ">= 0"]),
    (["reference.kind=triangle", "reference.rounding=0.6"], ["reference.rounding", "<= 0.5"]),
    (["reference.kind=steps", "reference.levels=[3e-4]", "reference.dwell=0.05"], ["reference.levels", "2 .. 1024"]),
    (["reference.kind=steps", "reference.levels=[3e-4, -1e-4]", "reference.dwell=0.05"],
     ["reference.levels", "positive"]),
    (["reference.kind=steps", "reference.levels=[2e-4, 4e-4]", "reference.dwell=0.01",
      "reference.rate_limit=0.001"], ["reference.rate_limit", ">= 0.02"]),
    (["reference.kind=multisine", "reference.offset=3e-4", "reference.frequencies=[10.0, 20.0]",
      "reference.amplitudes=[1e-5]"], ["reference.amplitudes", "as many"]),
    (["reference.kind=multisine", "reference.offset=3e-4", "reference.frequencies=[10.0, 9000.0]",
      "reference.amplitudes=[1e-5, 1e-5]"], ["reference.frequencies", "<= 5000"]),
    (["reference.kind=file", 'reference.file="nope.csv"', "reference.file_end=repeat"],
     ["reference.file", "no such file"]),
    (["reference.kind=file", 'reference.file="x.csv"', "reference.file_end=loop"], ["reference.file_end", "'repeat'"]),
    (["realtime.reference=target", "reference.kind=multisine", "reference.offset=3e-4",
      "reference.frequencies=[10.0, 20.0]", "reference.amplitudes=[1e-5, 1e-5]", "realtime.table=0"],
     ["realtime.reference", "realtime.table = 0", ">= 2 entries"]),
    (["realtime.reference=target", "reference.kind=multisine", "reference.offset=3e-4",
      "reference.frequencies=[7.0, 14.0]", "reference.amplitudes=[1e-5, 1e-5]"],
     ["realtime.reference", "not a whole number"]),
    (["reference.kind=steps", f"reference.levels={[2e-4] * 1025}", "reference.dwell=0.01"],
     ["reference.levels", "2 .. 1024"]),
])
def test_bad_reference_keys_name_key_and_range(overrides, words):
    with pytest.raises(ConfigError) as info:
        _load_kind(overrides)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def _load_kind(overrides):
    """FAST with [reference] replaced by the overrides' keys (a kind other than sine drops the sine's)."""
    import tomllib
    from hemsmc.codegen import config as C
    raw = tomllib.loads(FAST.read_text())
    kind = next((o.split("=", 1)[1] for o in overrides if o.startswith("reference.kind=")), "sine")
    if kind not in ("sine", "triangle", "saw"):
        raw["reference"] = {}
    return C.from_dict(C.apply_overrides(raw, overrides))


@pytest.mark.parametrize("text, words", [
    ("time,strain\n0,3e-4\n1,3e-4\n", ["header", "t (s) and eps_d"]),
    ("t,eps_d\n0,3e-4\n0,3e-4\n", [":3", "must be > the previous t"]),
    ("t,eps_d\n0,3e-4\n1,abc\n", [":3", "not two numbers"]),
    ("t,eps_d\n0,3e-4\n", ["1 sample(s)"]),
])
def test_bad_reference_files_exit_2_in_one_line(tmp_path, text, words):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    cfg = tmp_path / "c.toml"
    body = FAST.read_text()
    start = body.index("[reference]")
    end = body.index("[initial]")
    cfg.write_text(body[:start] + f'[reference]\nkind = "file"\nfile = "bad.csv"\nfile_end = "repeat"\n\n'
                   + body[end:])
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "hemsmc", "simulate", "--config", str(cfg), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not out.exists()


def test_a_file_next_to_its_config_is_found_from_anywhere(tmp_path, monkeypatch):
    write_csv(tmp_path / "scan.csv", [0.0, 0.01, 0.02], [3e-4, 3.1e-4, 3e-4])
    body = FAST.read_text()
    cfg = tmp_path / "c.toml"
    cfg.write_text(body[:body.index("[reference]")] + '[reference]\nkind = "file"\nfile = "scan.csv"\n'
                   'file_end = "repeat"\n\n' + body[body.index("[initial]"):])
    monkeypatch.chdir("/")
    from hemsmc.codegen import config as C
    assert C.load(cfg).reference.file == str(tmp_path / "scan.csv")


def test_rows_and_columns_agree_for_every_kind(tmp_path):
    path = write_csv(tmp_path / "r.csv", [0.0, 0.013, 0.03], [3e-4, 3.3e-4, 2.8e-4])
    kinds = [("reference.kind=triangle", "reference.rounding=0.1"),
             ("reference.kind=steps", "reference.levels=[2.5e-4, 3.5e-4]", "reference.dwell=0.01",
              "reference.rate_limit=0.05"),
             ("reference.kind=multisine", "reference.offset=3e-4", "reference.frequencies=[10.0, 70.0]",
              "reference.amplitudes=[5e-5, 2e-5]"),
             ("reference.kind=file", f'reference.file="{path}"', "reference.file_end=repeat")]
    t = np.arange(1, 2001) * 2e-5
    for ov in kinds:
        cfg = _load_kind(list(ov))
        cols = reference_strains(cfg, t)
        rows = np.array([reference_strain(cfg, x)[0] for x in t.tolist()])
        np.testing.assert_array_equal(cols, rows)


@pytest.mark.parametrize("kind", ["triangle", "file"])
def test_native_and_numpy_twin_give_the_same_codes(tmp_path, kind):
    """The native batch process is fed the host's reference: the same codes as the numpy twin."""
    from hemsmc.codegen.science.control import ReferenceController
    from hemsmc.codegen.science.simulate import run
    from hemsmc.codegen.tables import TableModel, choose_core_tables
    from hemsmc.host.engines import NativeEngine
    from tools import require_tool
    require_tool("cc")
    path = write_csv(tmp_path / "scan.csv", np.arange(0, 0.0301, 0.003),
                     3e-4 + 8e-5 * np.sin(np.linspace(0, 2 * np.pi, 11)) ** 3)
    ov = (["reference.kind=triangle", "reference.rounding=0.1"] if kind == "triangle" else
          ["reference.kind=file", f'reference.file="{path}"', "reference.file_end=repeat"])
    cfg = load(CASE1, "firmware.real=double", "controller.law=discrete", "simulation.scheme=sampled",
               "simulation.steps=1500", *ov)
    native, twin = [], []
    NativeEngine(tmp_path / "cache").execute(cfg, "sampled", native.append)
    run(cfg, ReferenceController(cfg, TableModel(choose_core_tables(cfg))), twin.append, scheme="sampled")
    np.testing.assert_array_equal([r["dac_code"] for r in native], [r["dac_code"] for r in twin])
    np.testing.assert_array_equal([r["eps_ref"] for r in native], [r["eps_ref"] for r in twin])
    assert len({r["dac_code"] for r in native}) > 20          # the loop followed a moving reference


def test_a_file_reference_runs_through_a_hil_session(tmp_path, build_cache):
    """hil: the host sends the reference to the firmware; a CSV made outside the tool gives the same
    codes as the numpy twin of the core on the same numpy plant (double core, host build on a pty)."""
    from hemsmc.codegen.science.control import ReferenceController
    from hemsmc.codegen.science.simulate import run
    from hemsmc.codegen.tables import TableModel, choose_core_tables
    from hemsmc.host.hil import HilEngine
    from tools import require_tool
    require_tool("cc")
    path = write_csv(tmp_path / "scan.csv", np.arange(0, 0.0301, 0.003),
                     3e-4 + 8e-5 * np.sin(np.linspace(0, 2 * np.pi, 11)) ** 3)
    cfg = load(CASE1, "firmware.real=double", "controller.law=discrete", "simulation.scheme=sampled",
               "simulation.steps=800", "reference.kind=file", f'reference.file="{path}"', "reference.file_end=repeat")
    hil, twin = [], []
    HilEngine("native-pty", cache=build_cache).execute(cfg, "sampled", hil.append)
    run(cfg, ReferenceController(cfg, TableModel(choose_core_tables(cfg))), twin.append, scheme="sampled")
    np.testing.assert_array_equal([r["dac_code"] for r in hil], [r["dac_code"] for r in twin])
    np.testing.assert_array_equal([r["eps_ref"] for r in hil], [r["eps_ref"] for r in twin])


@pytest.mark.alone
@pytest.mark.parametrize("mode", ["native-pty", "qemu"])
def test_a_file_reference_plays_from_the_wave_table_on_the_target(tmp_path, build_cache, mode):
    """stream --reference target with a CSV made outside the tool: the target plays one period of it
    (33 control periods, a table entry each) looped from its wave table; every period's reference is
    the file's own, to the float core's rounding, with nothing streamed during the run."""
    from hemsmc.host.log import read_log
    from hemsmc.host.stream.run import run_stream
    from tools import require_tool
    require_tool("cc")
    if mode == "qemu":
        require_tool("arm-none-eabi-gcc")
        require_tool("qemu-system-arm")
    path = write_csv(tmp_path / "scan.csv", np.arange(0, 0.0301, 0.003),
                     3e-4 + 8e-5 * np.sin(np.linspace(0, 2 * np.pi, 11)) ** 3)
    cfg = load(CASE1.parent / "sampled_case1.toml", "reference.kind=file", f'reference.file="{path}"',
               "reference.file_end=repeat")
    m = run_stream(cfg, tmp_path / "rt", mode, reference="target", cache=build_cache, figures=False, progress=False)
    assert m["ended_by"] == "done" and m["reference_underruns"] == 0 and m["samples_sent"] == 0
    log = read_log(tmp_path / "rt" / "log.csv")
    T = cfg.simulation.h * cfg.simulation.control_period
    k = np.rint(log["t"] / T).astype(int)
    want = np.array([reference_strain(cfg, i * T)[0] for i in k])
    np.testing.assert_allclose(log["eps_ref"], want, rtol=0, atol=2 * np.finfo(np.float32).eps * 4e-4)
    assert np.unique(np.round(log["eps_ref"], 12)).size > 10          # the scan, not a constant


@pytest.mark.alone
@pytest.mark.parametrize("mode", ["native-pty", "qemu"])
@pytest.mark.parametrize("kind", [
    ("reference.kind=triangle", "reference.rounding=0.1"),
    ("reference.kind=steps", "reference.levels=[2.4e-4, 3.6e-4, 3e-4]", "reference.dwell=0.05",
     "reference.rate_limit=0.05"),
])
def test_triangle_and_steps_are_generated_on_the_target(tmp_path, build_cache, mode, kind):
    """stream --reference target with a triangle or steps: the target generates it (no table, nothing
    streamed), every period's reference the formula's to the float phase's rounding: k additions of
    f T (or T / dwell) each off by half an ulp, times the largest slope against the phase."""
    from hemsmc.host.log import read_log
    from hemsmc.host.stream.run import run_stream
    from tools import require_tool
    require_tool("cc")
    if mode == "qemu":
        require_tool("arm-none-eabi-gcc")
        require_tool("qemu-system-arm")
    cfg = load(CASE1.parent / "sampled_case1.toml", *kind)
    m = run_stream(cfg, tmp_path / "rt", mode, reference="target", cache=build_cache, figures=False, progress=False)
    assert m["ended_by"] == "done" and m["reference"] == "target" and m["samples_sent"] == 0
    log = read_log(tmp_path / "rt" / "log.csv")
    T = cfg.simulation.h * cfg.simulation.control_period
    want = np.array([reference_strain(cfg, t)[0] for t in log["t"]])
    r = cfg.reference
    slope = 4 * r.amplitude / (1 - r.rounding) if r.kind == "triangle" else r.rate_limit * r.dwell
    eps32 = float(np.finfo(np.float32).eps)
    bound = (log["t"][-1] / T + 1) * eps32 / 2 * slope + 2 * eps32 * np.max(np.abs(want))
    assert np.max(np.abs(log["eps_ref"] - want)) <= bound
    assert np.ptp(log["eps_ref"]) >= 0.99 * np.ptp(want) > 0             # the waveform over its span
