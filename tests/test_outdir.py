"""Output directories hold one run: another run's (or command's) outputs are refused, --force removes
exactly those, and the closing line names what was written."""
import json

import pytest

from hemsmc.host import cli, outdir
from hemsmc.host.fit.synthetic import synthetic_loops, write_csv
from helpers import CASE1, ROOT, load
from tools import require_tool

SAMPLED1 = ROOT / "configs" / "sampled_case1.toml"
SAMPLED2 = ROOT / "configs" / "sampled_case2.toml"
SHORT = ["--set", "simulation.steps=300", "--scheme", "sampled"]


def _main(capsys, *argv):
    status = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def _names(d):
    return sorted(p.name for p in d.iterdir())


@pytest.mark.alone
def test_hil_into_a_stream_run_is_refused_and_force_removes_only_the_stream_files(capsys, tmp_path, build_cache,
                                                                                  monkeypatch):
    require_tool("cc")
    monkeypatch.setenv("HEMSMC_CACHE", str(build_cache))
    d = tmp_path / "D"
    status, _, err = _main(capsys, "stream", "--native-pty", "--config", SAMPLED1, "--periods", 120, "--out", d)
    assert {"log.csv", "telemetry.csv", "metrics.json", "fig1_strain.png"} <= set(_names(d)), err
    (d / "notes.txt").write_text("mine\n")
    before = {n: (d / n).read_bytes() for n in _names(d)}
    status, out, err = _main(capsys, "hil", "--native-pty", "--config", SAMPLED2, "--out", d, "--no-figures",
                             *SHORT)
    assert status == 2 and err.count("\n") == 1 and out == ""
    assert "holds the outputs of a run of `stream`" in err and "--force" in err
    assert {n: (d / n).read_bytes() for n in _names(d)} == before          # nothing written or removed
    status, out, err = _main(capsys, "hil", "--native-pty", "--config", SAMPLED2, "--out", d, "--no-figures",
                             *SHORT, "--force")
    assert status == 0, err
    # the stream's telemetry and figures are gone, the user's file stays, no figure is claimed
    assert _names(d) == [".hemsmc-outputs.json", "log.csv", "metrics.json", "notes.txt"]
    assert "figures" not in out and f"wrote {d}: log.csv, metrics.json\n" in out
    assert json.loads((d / ".hemsmc-outputs.json").read_text())["command"] == "hil"
    assert json.loads((d / "metrics.json").read_text())["config_hash"] == load(SAMPLED2, "simulation.steps=300").hash()


def test_run_and_fit_into_a_simulate_run_are_refused(capsys, tmp_path):
    d = tmp_path / "D"
    status, out, err = _main(capsys, "simulate", "--config", SAMPLED1, "--out", d, *SHORT)
    assert status == 0 and f"wrote {d}: log.csv, metrics.json, 5 figures" in out
    # another command, or the same command of another config: refused before any build or run
    for argv in (["run", "--config", SAMPLED1, *SHORT], ["simulate", "--config", SAMPLED2, *SHORT]):
        status, out, err = _main(capsys, *argv, "--out", d)
        assert status == 2 and err.count("\n") == 1 and "run of `simulate`" in err and "closed loop" not in err
    # the same run again: its own files are replaced (no figure left from the run before)
    status, out, err = _main(capsys, "simulate", "--config", SAMPLED1, "--out", d, *SHORT, "--no-figures")
    assert status == 0 and out.splitlines()[-1] == f"wrote {d}: log.csv, metrics.json"
    assert _names(d) == [".hemsmc-outputs.json", "log.csv", "metrics.json"]
    # fit --no-figures: refused, then forced; its closing line names no figures
    data = tmp_path / "loops.csv"
    small = ["quadrature.n_Fc=8", "quadrature.n_EI=8", "simulation.h=5e-4"]
    write_csv(synthetic_loops(load(CASE1, *small), 60, noise=0.0, seed=0), data)
    fit = ["fit", "--config", CASE1, *[a for s in small for a in ("--set", s)], "--data", data, "--fit",
           "densities.Fc_median", "--nodes", "4x4", "--polish", "0", "--max-nfev", 3, "--out", d, "--no-figures"]
    status, out, err = _main(capsys, *fit)
    assert status == 2 and err.count("\n") == 1 and "run of `simulate`" in err
    status, out, err = _main(capsys, *fit, "--force")
    assert status == 0, err
    assert out.splitlines()[-1] == f"wrote {d}: fit_report.json, fitted.toml"
    assert _names(d) == [".hemsmc-outputs.json", "fit_report.json", "fitted.toml"]


def test_a_directory_of_an_earlier_version_is_recognised_by_its_file_names(capsys, tmp_path):
    """No manifest (written by run_to_dir or run_sweep called directly, or an older hemsmc): the names."""
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "sweep.json").write_text("{}\n")
    (sweep / "results.csv").write_text("sample,status\n")
    status, _, err = _main(capsys, "simulate", "--config", SAMPLED1, "--out", sweep, *SHORT)
    assert status == 2 and err.count("\n") == 1 and "results.csv, sweep.json" in err
    status, _, err = _main(capsys, "simulate", "--config", SAMPLED1, "--out", sweep, *SHORT, "--force")
    assert status == 0 and _names(sweep) == [".hemsmc-outputs.json"] + sorted(
        ["log.csv", "metrics.json"] + [f"fig{i}_{n}.png" for i, n in
                                       enumerate(("strain", "hysteresis", "inversion_error", "field", "surface"), 1)])


def test_experiment_of_other_bits_is_refused_and_force_removes_its_run_directories(tmp_path):
    d = tmp_path / "exp"
    d.mkdir()
    (d / "user.txt").write_text("kept\n")
    c = outdir.check(d, "experiment", {"bits": [6]}, force=False)
    (d / "floor_m6").mkdir(parents=True)
    (d / "floor_m6" / "log.csv").write_text("t\n")
    (d / "summary.md").write_text("# report\n")
    assert c.written() == ["floor_m6", "summary.md"]
    c.close()
    with pytest.raises(outdir.OutputDirRefused, match=r"run of `experiment`.*--force to remove its 2 file"):
        outdir.check(d, "experiment", {"bits": [7]}, force=False)
    assert _names(d) == [".hemsmc-outputs.json", "floor_m6", "summary.md", "user.txt"]
    outdir.check(d, "experiment", {"bits": [7]}, force=True)
    assert _names(d) == ["user.txt"]


def test_the_same_run_replaces_its_outputs_but_measured_data_only_with_force(tmp_path):
    d = tmp_path / "id"
    ident = {"config_hash": "abc"}
    c = outdir.check(d, "identify", ident, force=False, measured=cli.MEASURED)
    d.mkdir()
    (d / "loops.csv").write_text("t,E,eps\n")
    (d / "fitted.toml").write_text("[dac]\n")
    c.close()
    with pytest.raises(outdir.OutputDirRefused, match=r"^--out \S+: holds measured data \(loops.csv\) that this run "
                                                      r"would replace; use another --out, or --force to replace it$"):
        outdir.check(d, "identify", ident, force=False, measured=cli.MEASURED)
    assert _names(d) == [".hemsmc-outputs.json", "fitted.toml", "loops.csv"]
    outdir.check(d, "identify", ident, force=True, measured=cli.MEASURED)
    assert _names(d) == []
    # without measured data the same run replaces its files, as every command does
    c = outdir.check(d, "identify", ident, force=False, measured=cli.MEASURED)
    (d / "fitted.toml").write_text("[dac]\n")
    c.close()
    outdir.check(d, "identify", ident, force=False, measured=cli.MEASURED)
    assert _names(d) == []


def test_sweep_resume_keeps_its_rows(tmp_path):
    d = tmp_path / "s"
    c = outdir.check(d, "sweep", {}, force=False, resume=True)
    d.mkdir()
    (d / "results.csv").write_text("sample,status\n0,ok\n")
    c.close()
    c = outdir.check(d, "sweep", {}, force=False, resume=True)
    assert (d / "results.csv").read_text() == "sample,status\n0,ok\n"
    (d / "summary.md").write_text("x\n")
    c.close()
    assert json.loads((d / outdir.MANIFEST).read_text())["files"] == ["results.csv", "summary.md"]


def test_figures_plot_draws_later_belong_to_the_run(capsys, tmp_path):
    d = tmp_path / "D"
    assert _main(capsys, "simulate", "--config", SAMPLED1, "--out", d, *SHORT, "--no-figures")[0] == 0
    assert _main(capsys, "plot", d)[0] == 0
    assert "fig1_strain.png" in json.loads((d / outdir.MANIFEST).read_text())["files"]
    status, out, err = _main(capsys, "simulate", "--config", SAMPLED2, "--out", d, *SHORT, "--no-figures",
                             "--force")
    assert status == 0 and _names(d) == [".hemsmc-outputs.json", "log.csv", "metrics.json"]
