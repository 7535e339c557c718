"""hemsmc compare: the spec's combinations on the sweep machinery, the table first with unstable loops
flagged, rows equal to serial runs, resume, bad specs in one line."""
import json

import pytest

from hemsmc.codegen import config as C
from hemsmc.codegen.config import ConfigError
from hemsmc.host.sweep import compare as CP
from hemsmc.host.sweep.run import read_results
from hemsmc.host.sweep.sample import run_sample
from helpers import ROOT
from tools import require_tool

BASE = ROOT / "configs" / "sampled_case1.toml"
SMALL = ["quadrature.n_Fc=8", "quadrature.n_EI=8", "firmware.n_Fc=4", "simulation.steps=1000",
         "simulation.settle_time=0.05", "poling.cycles=1", "poling.frequency=20.0"]
SPEC = """
[laws.smc]
"controller.law" = "discrete"
[laws.pi]
"controller.law" = "pi"
"controller.ki" = 300.0
[laws."pi too hot"]
"controller.law" = "pi"
"controller.ki" = 5000.0
[laws.ff]
"controller.law" = "feedforward"

[references.sine]
"reference.frequency" = 10.0
[references.steps]
"reference.kind" = "steps"
"reference.levels" = [2.4e-4, 3.6e-4]
"reference.dwell" = 0.025

[rates."1 kHz"]

[plants.ideal]
[plants.noisy]
"plant.noise_sigma" = 2e-8
"""


def base_raw():
    return C.to_dict(C.load(BASE, SMALL))


def test_a_comparison_flags_what_did_not_hold(tmp_path, monkeypatch):
    require_tool("cc")
    monkeypatch.setenv("HEMSMC_CACHE", str(tmp_path / "cache"))
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(SPEC)
    out = tmp_path / "out"
    counts = CP.run_compare(BASE, SMALL, spec_path, out, workers=2)
    assert counts == dict(ok=16, failed=0, ran=16)
    rows = read_results(out / "results.csv")
    assert {(r["law"], r["reference"], r["plant"]) for r in rows.values()} == \
        {(law, ref, p) for law in ("smc", "pi", "pi too hot", "ff") for ref in ("sine", "steps")
         for p in ("ideal", "noisy")}
    hot = [r for r in rows.values() if r["law"] == "pi too hot"]
    assert all(r["loop_status"] == "unstable" for r in hot)          # ki T = 5: far past the edge
    assert all(r["loop_status"] == "ok" for r in rows.values() if r["law"] in ("smc", "pi"))
    summary = (out / "summary.md").read_text().splitlines()
    head = summary.index("## 1 kHz · plant ideal")
    assert summary[head + 2] == "| law | sine | steps |"
    hot_line = next(line for line in summary[head:] if line.startswith("| pi too hot |"))
    assert hot_line.count("**UNSTABLE**") == 2
    smc_line = next(line for line in summary[head:] if line.startswith("| smc |"))
    r = next(r for r in rows.values() if (r["law"], r["reference"], r["plant"]) == ("smc", "sine", "ideal"))
    assert f"{100 * float(r['rms_range_err_settled']):.3f} / {100 * float(r['max_range_err_settled']):.3f}" in smc_line
    for fig in ("compare_rms_by_reference.png", "compare_rms_vs_rate.png", "compare_traces.png"):
        assert (out / fig).stat().st_size > 1000
    # a row is the serial run of its sample
    spec = CP.load(spec_path, base_raw())
    serial = run_sample(base_raw(), spec, int(r["sample"]), str(tmp_path / "cache"))
    assert repr(serial["rms_range_err_settled"]) == r["rms_range_err_settled"]
    # a rerun on the same DIR runs nothing again
    assert CP.run_compare(BASE, SMALL, spec_path, out, workers=1)["ran"] == 0


class _Now:
    """A dask client that runs what it is given at once, in this process."""

    def submit(self, fn, *args, pure=True, **kw):
        result = fn(*args, **kw)
        return type("Done", (), {"result": lambda self: result})()

    def close(self):
        pass


def test_ctrl_c_says_which_tunes_and_runs_are_kept(tmp_path, monkeypatch, capsys):
    """Ctrl-C in the tunes (the second of four) and in the runs: the one line counts the finished tunes
    (a rerun reuses them) and the rows of results.csv."""
    from hemsmc.host import cli
    from hemsmc.host.sweep import run as R
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(SPEC.replace('[rates."1 kHz"]', '[rates."1 kHz"]\n[rates."2 kHz"]\n"simulation.h" = 5e-5')
                         .replace('[laws.pi]\n"controller.law" = "pi"\n"controller.ki" = 300.0',
                                  '[laws.pi]\n"controller.law" = "pi"') + '\n[compare]\ntune = ["pi"]\n')
    monkeypatch.setattr(R, "_client", lambda scheduler, workers: (_Now(), None, "none"))
    tunes = []

    def tune(cfg, law, out, cache=None, log=None, plant=None):           # a tune's report, as hemsmc tune's
        if len(tunes) == stop_after:
            raise KeyboardInterrupt
        out.mkdir(parents=True)
        report = dict(law=law, base_config_hash=cfg.hash(), found=True, kp=0.0, ki=300.0,
                      rms_range_err_settled=1e-3)
        (out / "tune_report.json").write_text(json.dumps(report))
        tunes.append(out)
        return report
    monkeypatch.setattr("hemsmc.host.tune.tune", tune)
    argv = ["compare", "--config", str(BASE), *[a for s in SMALL for a in ("--set", s)], "--spec", str(spec_path),
            "--out", str(tmp_path / "out")]
    stop_after = 1
    assert cli.main(argv) == 130
    out = tmp_path / "out"
    assert capsys.readouterr().err.splitlines()[-1] == (
        f"hemsmc: interrupted; kept: 1 of 4 tunes in {out / 'tune'}, 0 of 32 runs in {out / 'results.csv'}; "
        f"the same command reuses them and runs the rest")

    def stop(base_raw, spec, pending, out, *args, **kw):                  # the first run finished, then Ctrl-C
        writer = R.ResultsWriter(out / "results.csv", R.columns(spec))
        writer.write(dict(sample=pending[0], **spec.values(pending[0]), status="ok"))
        writer.close()
        raise KeyboardInterrupt
    monkeypatch.setattr(R, "_distribute", stop)
    stop_after = 4
    assert cli.main(argv) == 130
    assert len(tunes) == 4                                              # the first tune reused
    assert capsys.readouterr().err.splitlines()[-1] == (
        f"hemsmc: interrupted; kept: 4 of 4 tunes in {out / 'tune'}, 1 of 32 runs in {out / 'results.csv'}; "
        f"the same command reuses them and runs the rest")


@pytest.mark.parametrize("text, words", [
    ("[laws.a]\n\"controller.law\" = \"pi\"\n", ["[references]", "missing"]),
    (SPEC + "\n[compare]\ntune = [\"smc\"]\n", ["compare.tune", "'smc'", "pi_feedforward"]),
    (SPEC + "\n[compare]\ntune = [\"nope\"]\n", ["compare.tune", "'nope' is not a [laws] name"]),
    (SPEC.replace('"reference.dwell" = 0.025', '"reference.dwel" = 0.025'), ["reference.dwel", "unknown key"]),
    (SPEC.replace('[plants.ideal]', '[plants.ideal]\n"plant.gain" = 50.0'), ["plant.gain", "<= 10"]),
    (SPEC + "\n[extra]\n", ["extra", "unknown section"]),
])
def test_bad_specs_are_one_line(tmp_path, text, words):
    path = tmp_path / "spec.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        CP.load(path, base_raw())
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)
